import numpy as np
import pytest
from conftest import BRACKET_VOLUME, gmsh_export, inside_bracket, inside_cube

from packmesh import GeometryError, InputError, UnsafeGeometryError, load_geometry


def test_cube_volume_and_inside(geometries):
    c = load_geometry(geometries / "cube.geo")
    assert c.volume == pytest.approx(1.0, rel=1e-9)
    assert c.wall.enclosed_volume() == pytest.approx(1.0, rel=1e-6)
    p = np.random.default_rng(1).uniform(-0.3, 1.3, size=(200_000, 3))
    assert np.array_equal(c.contains(p), inside_cube(p))


@pytest.mark.parametrize("name", ["bracket.geo", "bracket.step"])
def test_bracket_volume_and_inside(geometries, name):
    c = load_geometry(geometries / name)
    assert c.volume == pytest.approx(BRACKET_VOLUME, rel=5e-3)
    assert c.wall.enclosed_volume() == pytest.approx(BRACKET_VOLUME, rel=5e-3)
    p = np.random.default_rng(2).uniform([-0.1, -0.1, -0.1], [1.1, 0.7, 0.9], size=(200_000, 3))
    got = c.contains(p)
    # the reference wall facets the hole, so only points clear of the wall must agree
    clear = inside_bracket(p, 0.01) | ~inside_bracket(p, -0.01)
    assert np.array_equal(got[clear], inside_bracket(p)[clear])


def test_multi_volume_builtin_kernel(geometries):
    path = geometries / "two_blocks.geo"
    union = load_geometry(path)
    assert union.volumes == (1, 2)
    assert union.volume_method == "surface mesh"
    assert union.volume == pytest.approx(2.0, rel=5e-3)
    # the shared face x = 1 is not a wall of the union
    p = np.array([[0.999, 0.5, 0.5], [1.001, 0.5, 0.5], [1.5, 0.5, 0.5], [2.5, 0.5, 0.5]])
    assert union.contains(p).tolist() == [True, True, True, False]
    left = load_geometry(path, volumes=[1])
    right = load_geometry(path, physical=["right"])
    assert left.volume == pytest.approx(1.0, rel=5e-3)
    assert right.volume == pytest.approx(1.0, rel=5e-3)
    assert left.contains(p).tolist() == [True, False, False, False]
    assert right.contains(p).tolist() == [False, True, True, False]
    with pytest.raises(InputError, match="no volume with tag 7"):
        load_geometry(path, volumes=[7])
    with pytest.raises(InputError, match="no physical volume 'middle'"):
        load_geometry(path, physical=["middle"])


def test_stl_volume_and_inside(bracket_stl):
    c = load_geometry(bracket_stl)
    assert c.discrete
    assert c.volume == pytest.approx(BRACKET_VOLUME, rel=5e-3)
    p = np.random.default_rng(3).uniform([-0.1, -0.1, -0.1], [1.1, 0.7, 0.9], size=(100_000, 3))
    clear = inside_bracket(p, 0.01) | ~inside_bracket(p, -0.01)
    assert np.array_equal(c.contains(p)[clear], inside_bracket(p)[clear])


def test_open_stl_is_refused(bracket_stl, tmp_path):
    lines = bracket_stl.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.strip().startswith("facet"))
    open_stl = tmp_path / "open.stl"
    open_stl.write_text("\n".join(lines[:start] + lines[start + 7 :]) + "\n")
    with pytest.raises(GeometryError, match=r"open\.stl: the surface is not closed"):
        load_geometry(open_stl)


def test_cavity_is_a_wall(tmp_path):
    geo = tmp_path / "hollow.geo"
    geo.write_text(
        'SetFactory("OpenCASCADE");\nBox(1) = {0,0,0,1,1,1};\nSphere(2) = {0.5,0.5,0.5,0.25};\n'
        "BooleanDifference(3) = { Volume{1}; Delete; }{ Volume{2}; Delete; };\n"
    )
    c = load_geometry(geo)
    assert c.volume == pytest.approx(1.0 - 4.0 / 3.0 * np.pi * 0.25**3, rel=1e-6)
    assert c.wall.enclosed_volume() == pytest.approx(c.volume, rel=5e-3)
    assert c.contains(np.array([[0.5, 0.5, 0.5], [0.1, 0.1, 0.1], [0.5, 0.5, 0.8]])).tolist() == [False, True, True]


def test_shell_commands_are_refused(tmp_path):
    inc = tmp_path / "evil.geo"
    inc.write_text('Point(1) = {0,0,0};\n  SystemCall "touch pwned";\n')
    main = tmp_path / "main.geo"
    main.write_text('// System "commented out is fine"\nInclude "evil.geo";\n')
    with pytest.raises(UnsafeGeometryError, match=r"evil\.geo:2: refusing 'SystemCall': runs another program"):
        load_geometry(main)
    assert not (tmp_path / "pwned").exists()
    other = tmp_path / "exit.geo"
    other.write_text("Point(1) = {0,0,0};\nExit;\n")
    with pytest.raises(UnsafeGeometryError, match=r"exit\.geo:2: refusing 'Exit'"):
        load_geometry(other)


def test_trust_script_runs_the_script(tmp_path):
    geo = tmp_path / "shell.geo"
    geo.write_text(f'SystemCall "touch {tmp_path}/ran";\nSetFactory("OpenCASCADE");\nBox(1) = {{0,0,0,1,1,1}};\n')
    c = load_geometry(geo, trust_script=True)
    assert c.volume == pytest.approx(1.0)
    assert (tmp_path / "ran").exists()


def test_bad_files(tmp_path):
    with pytest.raises(GeometryError, match="nothere.geo: no such file"):
        load_geometry(tmp_path / "nothere.geo")
    (tmp_path / "x.obj").write_text("v 0 0 0\n")
    with pytest.raises(GeometryError, match=r"x\.obj: unsupported file type"):
        load_geometry(tmp_path / "x.obj")
    bad = tmp_path / "bad.geo"
    bad.write_text("Point(1) = {0,0,0;\nBox(\n")
    with pytest.raises(GeometryError, match=r"bad\.geo: "):
        load_geometry(bad)
    flat = tmp_path / "flat.geo"
    flat.write_text('SetFactory("OpenCASCADE");\nRectangle(1) = {0,0,0,1,1};\n')
    with pytest.raises(GeometryError, match=r"flat\.geo: no closed volume"):
        load_geometry(flat)


@pytest.mark.parametrize(
    "name, suffix, volume",
    [("bracket", ".brep", BRACKET_VOLUME), ("bracket", ".msh", BRACKET_VOLUME), ("cube", ".iges", 1.0)],
)
def test_other_input_formats(geometries, tmp_path, name, suffix, volume):
    """BREP keeps the solid; IGES (as OpenCASCADE writes it) carries faces only, which are sewn
    into a solid; a .msh surface mesh is read as triangles."""
    out = gmsh_export(geometries / f"{name}.geo", tmp_path / f"{name}{suffix}", 0.04 if suffix == ".msh" else None)
    c = load_geometry(out)
    assert c.discrete == (suffix == ".msh")
    assert c.volume == pytest.approx(volume, rel=5e-3)
