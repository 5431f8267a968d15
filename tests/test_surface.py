"""Surface validation and hostile STL / STEP inputs: each one packs correctly or is refused with a
one-line reason, and a refused run writes nothing."""

from __future__ import annotations

import struct
import sys
from pathlib import Path

import numpy as np
import pytest

import packmesh
from packmesh import boundary, checks, geometry, surface
from packmesh.cli import main
from packmesh.errors import GeometryError

QUADS = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]


def cube(offset=0.0, size=1.0) -> tuple[np.ndarray, np.ndarray]:
    """An outward-wound cube: (8, 3) vertices, (12, 3) triangles."""
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float) * size + offset
    t = [tri for a, b, c, d in QUADS for tri in ((a, b, c), (a, c, d))]
    return v, np.array(t)


def fine_cube(k: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """An outward-wound unit cube with every face split into k x k squares."""
    v, t = [], []
    g = np.linspace(0.0, 1.0, k + 1)
    for axis in range(3):
        for side in (0.0, 1.0):
            u, w = [a for a in range(3) if a != axis]
            base = len(v)
            for a in g:
                for b in g:
                    p = np.zeros(3)
                    p[axis], p[u], p[w] = side, a, b
                    v.append(p)
            for i in range(k):
                for j in range(k):
                    q = [base + i * (k + 1) + j, base + (i + 1) * (k + 1) + j,
                         base + (i + 1) * (k + 1) + j + 1, base + i * (k + 1) + j + 1]
                    t += [(q[0], q[1], q[2]), (q[0], q[2], q[3])]
    v, t = np.array(v), np.array(t)
    clean = surface.validate(v, t, None, "fine")
    return clean.vertices, clean.triangles


def box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    v, t = cube()
    return np.asarray(lo, float) + v * (np.asarray(hi, float) - np.asarray(lo, float)), t


def join(*parts):
    vs, ts, k = [], [], 0
    for v, t in parts:
        vs.append(v)
        ts.append(t + k)
        k += len(v)
    return np.concatenate(vs), np.concatenate(ts)


def flip(t, rows):
    t = t.copy()
    t[rows] = t[rows][:, [0, 2, 1]]
    return t


def write_ascii_stl(path: Path, v, t) -> Path:
    lines = ["solid test"]
    for tri in t:
        lines += ["facet normal 0 0 0", " outer loop"]
        lines += ["  vertex " + " ".join(repr(float(x)) for x in v[i]) for i in tri]
        lines += [" endloop", "endfacet"]
    path.write_text("\n".join(lines + ["endsolid test"]) + "\n")
    return path


def binary_stl(v, t, count=None) -> bytes:
    body = b"".join(struct.pack("<12fH", 0, 0, 0, *v[tri].ravel(), 0) for tri in t)
    header = b"binary STL of packmesh's tests".ljust(80, b" ")  # gmsh cannot read an all-zero header
    return header + struct.pack("<I", len(t) if count is None else count) + body


def volume(clean: surface.CleanSurface) -> float:
    return float(surface.shell_volumes(clean.vertices, clean.triangles, clean.shells).sum())


# --- surface.validate on arrays ---------------------------------------------------------------


def test_two_inward_faces_are_reoriented_by_propagation():
    v, t = cube()
    clean = surface.validate(v, flip(t, [0, 1, 4, 5]), None, "c.stl")
    assert volume(clean) == pytest.approx(1.0, rel=1e-12)
    assert clean.repairs == ("re-oriented 4 triangles (outer shells outward, cavities inward)",)


def test_inside_out_cube_is_turned_outward():
    v, t = cube()
    clean = surface.validate(v, t[:, [0, 2, 1]], None, "c.stl")
    assert volume(clean) == pytest.approx(1.0)


def test_far_cube_volume_about_centroid():
    v, t = cube(offset=1e6)
    clean = surface.validate(v, flip(t, [2, 3]), None, "c.stl")
    assert volume(clean) == pytest.approx(1.0, rel=1e-9)
    wall = geometry.Wall(clean.vertices, clean.triangles, clean.surface)
    assert wall.enclosed_volume() == pytest.approx(1.0, rel=1e-9)


@pytest.mark.parametrize("cavity_wound_inward", [True, False])
def test_cavity_shell_is_kept_and_oriented_inward(cavity_wound_inward):
    outer = cube()
    iv, it = box([0.25] * 3, [0.75] * 3)
    inner = (iv, it[:, [0, 2, 1]] if cavity_wound_inward else it)
    clean = surface.validate(*join(outer, inner), None, "c.stl")
    vols = surface.shell_volumes(clean.vertices, clean.triangles, clean.shells)
    assert sorted(vols) == pytest.approx([-0.125, 1.0])


def test_island_in_cavity_is_a_body_again():
    parts = [box([0] * 3, [1] * 3), box([0.2] * 3, [0.8] * 3), box([0.4] * 3, [0.6] * 3)]
    clean = surface.validate(*join(*parts), None, "c.stl")
    assert volume(clean) == pytest.approx(1.0 - 0.216 + 0.008)


def test_second_inward_body_is_not_dropped():
    a = cube()
    bv, bt = box([2, 0, 0], [3, 1, 1])
    clean = surface.validate(*join(a, (bv, bt[:, [0, 2, 1]])), None, "c.stl")
    assert volume(clean) == pytest.approx(2.0)
    assert len(np.unique(clean.shells)) == 2


def test_duplicated_shell_is_healed_to_one():
    clean = surface.validate(*join(cube(), cube()), None, "c.stl")
    assert volume(clean) == pytest.approx(1.0)
    assert any("duplicated triangle" in r for r in clean.repairs)
    assert any("merged 8 duplicate vertices" == r for r in clean.repairs)


def test_degenerate_triangles_are_removed():
    v, t = cube()
    t = np.concatenate([t, [[0, 0, 1], [3, 3, 3]]])
    clean = surface.validate(v, t, None, "c.stl")
    assert len(clean.triangles) == 12 and "removed 2 degenerate triangles" in clean.repairs


def test_nearly_coincident_vertices_are_merged():
    v, t = cube()
    v = np.concatenate([v, v[:1] + 1e-13])
    t = t.copy()
    t[0, 0] = 8  # the first triangle uses the near copy of vertex 0
    clean = surface.validate(v, t, None, "c.stl")
    assert volume(clean) == pytest.approx(1.0) and "merged 1 duplicate vertex" in clean.repairs


# (kind, vertices, triangles, words the one-line reason must contain)
def _refused_cases():
    v, t = cube()
    cases = [("open", v, t[:-1], "not closed"), ("two holes", v, t[2:], "not closed")]
    fv = np.concatenate([v, [[-1.0, -0.5, 0.5], [-0.5, -1.0, 0.5]]])  # a tetrahedron on the cube's edge 0-1
    fin = [[0, 8, 1], [0, 9, 8], [1, 8, 9], [0, 1, 9]]
    cases.append(("tetrahedron on an edge", fv, np.concatenate([t, fin]), "not manifold"))
    cases.append(("corner touch", *join(cube(), cube(offset=1.0)), "not manifold"))
    a, b = cube(), box([1, 0, 0], [2, 1, 1])
    cases.append(("shared face", *join(a, b), "not manifold"))
    cases.append(("overlap", *join(cube(), cube(offset=0.5)), "overlap"))
    cases.append(("overlap x only", *join(cube(), box([0.5, 0, 0], [1.5, 1, 1])), "overlap"))
    cases.append(("nearly duplicated", *join(cube(), cube(offset=1e-3)), "overlap"))
    cases.append(("contained, crossing", *join(cube(), box([0.2, 0.2, 0.2], [0.8, 0.8, 1.3])), "overlap"))
    sv, st = fine_cube()
    top = np.flatnonzero(np.all(np.isclose(sv, [0.5, 0.5, 1.0]), axis=1))[0]
    sv = sv.copy()
    sv[top] = [0.43, 0.58, -0.5]  # the centre of the top face pushed through the bottom face
    cases.append(("self-intersection", sv, st, "intersects itself"))
    nv = v.copy()
    nv[3, 1] = np.nan
    cases.append(("NaN", nv, t, "NaN or infinite"))
    iv = v.copy()
    iv[5, 2] = np.inf
    cases.append(("inf", iv, t, "NaN or infinite"))
    cases.append(("no triangles", v, t[:0], "no closed volume"))
    cases.append(("all degenerate", v, np.array([[0, 0, 1], [2, 2, 2]]), "degenerate"))
    cases.append(("bad index", v, np.concatenate([t, [[0, 1, 99]]]), "do not exist"))
    cases.append(("one point", np.zeros((8, 3)), t, "coincide"))
    flat = v.copy()
    flat[:, 2] = 0.0
    cases.append(("flat", flat, t, "not closed"))  # the merged faces leave a sheet
    # a Moebius-like strip closed by two tetrahedron caps is hard to build; a consistently wound
    # tetrahedron with one triangle repeated reversed is non-manifold instead
    return cases


@pytest.mark.parametrize(("kind", "v", "t", "words"), _refused_cases(), ids=[c[0] for c in _refused_cases()])
def test_broken_surfaces_are_refused_with_a_reason(kind, v, t, words):
    with pytest.raises(GeometryError) as exc:
        surface.validate(v, t, None, "bad.stl")
    msg = str(exc.value)
    assert msg.startswith("bad.stl: ") and words in msg and "\n" not in msg


def test_intersection_test_finds_every_crossing_of_a_random_soup():
    """Against a brute-force count of crossings on a small random soup."""
    rng = np.random.default_rng(3)
    v = rng.random((60, 3))
    t = rng.integers(0, 60, (20, 3))
    t = t[(t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])]
    found = {tuple(p) for p in surface.intersecting_pairs(v, t)}
    i, j = np.triu_indices(len(t), 1)
    shared = np.array([len(set(t[a]) & set(t[b])) > 0 for a, b in zip(i, j)])
    i, j = i[~shared], j[~shared]
    c = v[t]
    eps = np.zeros(len(i))
    brute = np.zeros(len(i), dtype=bool)
    for x, y in ((c[i], c[j]), (c[j], c[i])):
        for k in range(3):
            brute |= surface._segment_crosses_triangle(x[:, k], x[:, (k + 1) % 3], y[:, 0], y[:, 1], y[:, 2], eps)
    assert found == {(a, b) for a, b in zip(i[brute], j[brute])}
    assert brute.sum() > 0


# --- files through the CLI ---------------------------------------------------------------------


def _refused(path: Path, tmp_path: Path, capsys, words: str, n: int = 200) -> None:
    out = tmp_path / "out.vtu"
    report = tmp_path / "out.json"
    code = main(["pack", str(path), "-n", str(n), "-o", str(out), "--report", str(report), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 1, err
    assert len(err.splitlines()) == 1 and err.startswith("packmesh: error: ") and words in err, err
    assert not out.exists() and not report.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([path.name] if path.parent == tmp_path else [])


def _stl_files(tmp: Path) -> list[tuple[str, Path, str]]:
    """(kind, file, words of the reason) of every hostile STL."""
    v, t = cube()
    cases = []
    for kind, cv, ct, words in _refused_cases():
        if kind in ("no triangles", "bad index", "all degenerate", "one point", "flat"):
            continue  # not expressible as STL facets, or gmsh already drops them
        if not np.all(np.isfinite(cv)):
            continue  # written below as text
        cases.append((kind, write_ascii_stl(tmp / f"{kind.replace(' ', '_')}.stl", cv, ct), words))
    text = write_ascii_stl(tmp / "nan.stl", v, t).read_text().replace("vertex 1.0 1.0 1.0", "vertex nan 1.0 1.0", 1)
    (tmp / "nan.stl").write_text(text)
    cases.append(("NaN text", tmp / "nan.stl", "NaN or infinite"))
    for name, word in (("inf", "inf"), ("minus_inf", "-inf"), ("nan_z", "NaN")):
        spelled = text.replace("vertex nan 1.0 1.0", f"vertex 1.0 1.0 {word}", 1)
        (tmp / f"{name}.stl").write_text(spelled)
        cases.append((f"{word} text", tmp / f"{name}.stl", "NaN or infinite"))
    for name, value in (("bininf", np.inf), ("binnan", np.nan)):
        bad = v.copy()
        bad[2, 0] = value
        (tmp / f"{name}.stl").write_bytes(binary_stl(bad, t))
        cases.append((f"binary {value}", tmp / f"{name}.stl", "NaN or infinite"))
    (tmp / "empty.stl").write_bytes(b"")
    cases.append(("empty", tmp / "empty.stl", "error"))
    (tmp / "garbage.stl").write_text("this is not an STL file at all\n" * 20)
    cases.append(("ASCII garbage", tmp / "garbage.stl", "error"))
    (tmp / "random.stl").write_bytes(np.random.default_rng(1).bytes(3000))
    cases.append(("random bytes", tmp / "random.stl", "error"))
    (tmp / "header.stl").write_bytes(b"\0" * 80)
    cases.append(("header only", tmp / "header.stl", "error"))
    (tmp / "toomany.stl").write_bytes(binary_stl(v, t, count=1000))
    cases.append(("binary count too large", tmp / "toomany.stl", "error"))
    (tmp / "truncated.stl").write_bytes(binary_stl(v, t)[:-100])
    cases.append(("binary truncated", tmp / "truncated.stl", "error"))
    (tmp / "binopen.stl").write_bytes(binary_stl(v, t[:-1]))
    cases.append(("binary open", tmp / "binopen.stl", "not closed"))
    (tmp / "binoverlap.stl").write_bytes(binary_stl(*join(cube(), cube(offset=0.5))))
    cases.append(("binary overlapping shells", tmp / "binoverlap.stl", "overlap"))
    ascii_text = write_ascii_stl(tmp / "cut.stl", v, t).read_text()
    (tmp / "cut.stl").write_text(ascii_text[: len(ascii_text) // 2])
    cases.append(("ASCII truncated", tmp / "cut.stl", "error"))
    (tmp / "solidonly.stl").write_text("solid x\nendsolid x\n")
    cases.append(("ASCII no facets", tmp / "solidonly.stl", "error"))
    plate = box([0, 0, 0], [1, 1, 0.001])
    cases.append(("thin plate", write_ascii_stl(tmp / "plate.stl", *plate), "too thin"))
    return cases


def test_hostile_stl_files_are_refused(tmp_path, capsys):
    cases = _stl_files(tmp_path)
    assert len(cases) >= 20
    for _kind, path, words in cases:
        run = tmp_path / "run"
        run.mkdir()
        target = run / path.name
        target.write_bytes(path.read_bytes())
        _refused(target, run, capsys, words, n=500)
        target.unlink()
        run.rmdir()


STEP_HEADER = """ISO-10303-21;
HEADER;
FILE_DESCRIPTION((''),'2;1');
FILE_NAME('x.step','2026-01-01T00:00:00',(''),(''),'','','');
FILE_SCHEMA(('AUTOMOTIVE_DESIGN'));
ENDSEC;
DATA;
"""


def test_hostile_step_files_are_refused(tmp_path, capsys):
    cases = [
        ("empty.step", b"", "error"),
        ("header.step", (STEP_HEADER + "ENDSEC;\nEND-ISO-10303-21;\n").encode(), "error"),
        ("garbage.step", b"ISO-10303-21;\nthis is garbage\n", "error"),
        ("random.step", np.random.default_rng(2).bytes(2000), "error"),
        ("cut.step", (STEP_HEADER + "#1=CARTESIAN_POINT('',(0.,0.,").encode(), "error"),
        ("point.step", (STEP_HEADER + "#1=CARTESIAN_POINT('',(0.,0.,0.));\nENDSEC;\nEND-ISO-10303-21;\n").encode(),
         "error"),
    ]
    for name, data, words in cases:
        run = tmp_path / name.replace(".", "_")
        run.mkdir()
        (run / name).write_bytes(data)
        _refused(run / name, run, capsys, words)


def test_step_of_faces_only_is_sewn_or_refused(tmp_path, capsys):
    """Six separate faces of a box: sewn into the unit box (volume 1) or refused, never packed
    as if they bounded something else."""
    import gmsh

    path = tmp_path / "faces.step"
    gmsh.initialize(readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("faces")
        box_tag = gmsh.model.occ.addBox(0, 0, 0, 1, 1, 1)
        gmsh.model.occ.synchronize()
        faces = gmsh.model.getBoundary([(3, box_tag)], oriented=False)
        copies = gmsh.model.occ.copy(faces)
        gmsh.model.occ.remove([(3, box_tag)], recursive=True)
        gmsh.model.occ.synchronize()
        assert len(copies) == 6
        gmsh.write(str(path))
    finally:
        gmsh.finalize()
    try:
        c = geometry.load(path)
    except GeometryError as exc:
        assert "faces.step" in str(exc) and "\n" not in str(exc)
        return
    assert c.volume == pytest.approx(1.0, rel=1e-3)
    assert c.wall.enclosed_volume() == pytest.approx(1.0, rel=1e-3)


def test_flipped_faces_stl_packs_with_volume_one(tmp_path):
    v, t = cube()
    path = write_ascii_stl(tmp_path / "flipped.stl", v, flip(t, [0, 1, 6, 7]))
    result = packmesh.pack(path, 300, seed=0)
    rep = result.report
    assert rep["container_volume"] == pytest.approx(1.0, rel=1e-9)
    assert any("re-oriented" in r for r in rep["repairs"])
    assert rep["converged"] and rep["n_outside"] == 0
    assert np.all((result.centres > 0) & (result.centres < 1))
    assert 0.45 < rep["packing_density"] < 0.66


def test_cube_with_cavity_stl_keeps_the_cavity(tmp_path):
    parts = join(cube(), box([0.3] * 3, [0.7] * 3))  # the cavity wound outward, as a naive export does
    path = write_ascii_stl(tmp_path / "hollow.stl", *parts)
    c = geometry.load(path)
    assert c.volume == pytest.approx(1.0 - 0.064, rel=1e-9)
    assert not c.contains(np.array([[0.5, 0.5, 0.5]]))[0] and c.contains(np.array([[0.1, 0.5, 0.5]]))[0]


def test_binary_stl_with_flipped_faces_and_a_second_body(tmp_path):
    a = cube()
    bv, bt = box([2, 0, 0], [3, 1, 1])
    path = tmp_path / "two.stl"
    path.write_bytes(binary_stl(*join((a[0], flip(a[1], [0, 1])), (bv, bt[:, [0, 2, 1]]))))
    c = geometry.load(path)
    assert c.volume == pytest.approx(2.0, rel=1e-9) and any("re-oriented" in r for r in c.repairs)
    assert c.contains(np.array([[0.5, 0.5, 0.5], [2.5, 0.5, 0.5]])).all()


def test_far_cube_stl_has_volume_one(tmp_path):
    v, t = cube(offset=1e6)
    path = write_ascii_stl(tmp_path / "far.stl", v, t)
    assert geometry.load(path).volume == pytest.approx(1.0, rel=1e-9)


def test_thin_plate_is_refused_before_packing_with_the_n_that_fits(tmp_path, capsys):
    path = write_ascii_stl(tmp_path / "plate.stl", *box([0, 0, 0], [1, 1, 0.001]))
    out = tmp_path / "plate.vtu"
    assert main(["pack", str(path), "-n", "500", "-o", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert "too thin" in err and "-n " in err and "0.001" in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_sampler_terminates_on_a_thin_slab_and_the_gmsh_tutorial_stl(tmp_path):
    slab = write_ascii_stl(tmp_path / "slab.stl", *box([0, 0, 0], [1, 1, 0.001]))
    tutorial = Path(sys.prefix) / "share" / "doc" / "gmsh" / "tutorials" / "t13_data.stl"
    for path, radius in ((slab, 0.02), (tutorial, 3.0)):
        c = geometry.load(path)
        walls = boundary.sample_surface(c, radius, radius, np.random.default_rng(0))
        assert len(walls) > 8
        d = boundary.nearest_neighbour_distance(walls.points)
        assert np.median(d) == pytest.approx(radius, rel=0.05)


def test_independent_inside_test_agrees_with_the_container():
    c = geometry.load(Path(__file__).resolve().parent.parent / "geometries" / "bracket.geo")
    rng = np.random.default_rng(0)
    p = rng.uniform(*c.bbox, size=(20_000, 3))
    assert np.array_equal(c.contains(p), checks.independent_inside(c, p))
