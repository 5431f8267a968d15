"""Tetrahedral meshes on packings: node set, containment, volume, boundary, quality, FEM error."""

import json
import runpy
from pathlib import Path

import gmsh
import meshio
import numpy as np
import pytest
from conftest import BRACKET_VOLUME, box_surface, inside_bracket, inside_cube

import packmesh
from packmesh import bodies, carve, cli, gmsh_adapter, tet_quality, tetra
from packmesh.errors import GeometryError, InputError

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.fixture(scope="module")
def fem_vs_gmsh():
    return runpy.run_path(str(EXAMPLES / "fem_vs_gmsh.py"))


@pytest.fixture(scope="module")
def cube(geometries):
    packing = packmesh.pack(geometries / "cube.geo", n=300, seed=0)
    return packing, packmesh.mesh_packing(packing)


@pytest.fixture(scope="module")
def bracket(geometries):
    packing = packmesh.pack(geometries / "bracket.geo", n=500, seed=0)
    return packing, packmesh.mesh_packing(packing)


@pytest.fixture(scope="module")
def cube_npz(cube, tmp_path_factory):
    path = tmp_path_factory.mktemp("tetra") / "cube.npz"
    cube[0].write(path)
    return path


@pytest.mark.parametrize("case", ["cube", "bracket"])
def test_nodes_are_exactly_the_packing(case, request):
    packing, mesh = request.getfixturevalue(case)
    cloud = packing.cloud()
    assert np.array_equal(mesh.points, cloud["points"])
    assert np.array_equal(np.unique(mesh.tets), np.arange(len(cloud["points"])))
    # a conforming mesh: every face in one tetrahedron (boundary) or two (interior), no tet twice
    _, counts = np.unique(np.sort(mesh.tets[:, [0, 1, 2, 1, 2, 3, 0, 2, 3, 0, 1, 3]].reshape(-1, 3), 1), axis=0,
                          return_counts=True)
    assert counts.max() == 2
    assert len(np.unique(np.sort(mesh.tets, 1), axis=0)) == len(mesh.tets)


# The bracket's hole is facetted by chords: allow for their sagitta (spacing^2 / 8 R, about 1e-3).
@pytest.mark.parametrize("case, inside, volume, tol",
                         [("cube", inside_cube, 1.0, 0.0), ("bracket", inside_bracket, BRACKET_VOLUME, -2e-3)])
def test_inside_and_volume(case, inside, volume, tol, request):
    _, mesh = request.getfixturevalue(case)
    v = tetra.tet_volumes(mesh.points, mesh.tets)
    assert v.min() > 0
    # every tetrahedron's centroid and face centroids inside: none bridges the hole or the L's re-entrant corner
    c = mesh.points[mesh.tets]
    probes = np.concatenate([c.mean(1)] + [c[:, list(f)].mean(1) for f in ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3))])
    interior_faces = probes[len(c):][~np.isin(np.arange(4 * len(c)), _boundary_face_rows(mesh))]
    assert inside(c.mean(1), tol).all()
    assert inside(interior_faces, tol).all()
    assert abs(v.sum() / volume - 1.0) < 0.005
    assert abs(mesh.report["volume_error"]) < 0.005


def _boundary_face_rows(mesh):
    """Rows (face k of tet i -> k * M + i) of the probe array that are boundary faces."""
    faces = np.concatenate([mesh.tets[:, list(f)] for f in ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3))])
    key = np.sort(faces, axis=1)
    bnd = {tuple(f) for f in np.sort(mesh.faces, axis=1).tolist()}
    return np.flatnonzero([tuple(k) in bnd for k in key.tolist()])


def test_cube_boundary_on_faces_with_physical_tags(cube):
    packing, mesh = cube
    p = mesh.points[mesh.faces]  # (F, 3, 3)
    on_plane = np.zeros(len(p), dtype=bool)
    for axis in range(3):
        for side in (0.0, 1.0):
            on_plane |= np.all(np.abs(p[:, :, axis] - side) < 1e-12, axis=1)
    assert on_plane.all()
    assert np.all(mesh.kind[mesh.faces] == 1)
    names = {tag: name for (dim, tag), name in mesh.physical_names.items() if dim == 2}
    z = p[:, :, 2]
    assert {names[t] for t in mesh.face_physical[np.all(z < 1e-12, axis=1)]} == {"bottom"}
    assert {names[t] for t in mesh.face_physical[np.all(z > 1 - 1e-12, axis=1)]} == {"top"}
    # the faces are exactly the boundary nodes' surface triangles
    tri = packing.container_arrays()["boundary_triangles"]
    assert {tuple(t) for t in np.sort(tri, 1).tolist()} == {tuple(t) for t in np.sort(mesh.faces, 1).tolist()}


def _sagitta(radius: float, chord: np.ndarray) -> np.ndarray:
    return radius - np.sqrt(radius**2 - 0.25 * chord**2)


def test_bracket_boundary_on_surface(bracket):
    packing, mesh = bracket
    corners = mesh.points[mesh.faces]
    x, y, z = corners.mean(1).T
    # face centroids lie on a plane of the bracket or on the hole's facetted cylinder: within the
    # sagitta of the face's longest edge as a chord, plus that of the wall's facets the boundary
    # nodes are relaxed on (a chord's midpoint lies inside the circle by its sagitta, a centroid
    # of points on an arc inside the chord of its extremes)
    planes = (np.isclose(x, 0) | np.isclose(x, 1) | np.isclose(x, 0.25) | np.isclose(y, 0) | np.isclose(y, 0.6)
              | np.isclose(z, 0) | np.isclose(z, 0.25) | np.isclose(z, 0.8))
    wall = packing.container.wall
    on_hole = np.all(np.abs(np.hypot(wall.corners[..., 0] - 0.65, wall.corners[..., 1] - 0.3) - 0.12) < 1e-9, axis=1)
    facet = np.linalg.norm(wall.corners[on_hole] - np.roll(wall.corners[on_hole], 1, axis=1), axis=2).max()
    edge = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).max(axis=1)
    inside_by = 0.12 - np.hypot(x - 0.65, y - 0.3)
    hole = (inside_by > -1e-9) & (inside_by <= _sagitta(0.12, edge) + _sagitta(0.12, facet) + 1e-9)
    assert np.count_nonzero(hole) > 50 and (planes | hole).all()


@pytest.mark.parametrize("case", ["cube", "bracket"])
def test_dihedral_bound_and_report(case, request):
    _, mesh = request.getfixturevalue(case)
    worst = tetra.dihedral_angles(mesh.points, mesh.tets).min()
    rep = mesh.report
    assert worst >= 10.0
    assert rep["min_dihedral"] == pytest.approx(worst)
    assert rep["n_below_10deg"] == 0
    assert rep["before_optimisation"]["min_dihedral"] < rep["min_dihedral"]
    assert sum(rep["radius_ratio_histogram"]["counts"]) == rep["n_tetrahedra"]


def test_quality_of_known_tetrahedra():
    regular = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float)
    q = tetra.quality(regular, np.array([[0, 1, 2, 3]]))
    assert q["min_dihedral"] == pytest.approx(np.degrees(np.arccos(1 / 3)))
    assert q["radius_ratio_min"] == pytest.approx(1.0)
    flat = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 1e-3]], dtype=float)
    q = tetra.quality(flat, np.array([[0, 1, 2, 3]]))
    assert q["n_below_5deg"] == 1 and q["radius_ratio_min"] < 0.05


def _raw_tets(packing, algorithm: str) -> tuple[np.ndarray, np.ndarray]:
    """gmsh's tetrahedra on the packing's nodes before any optimisation: (points, tets)."""
    cloud = tetra._source_arrays(packing)[1]
    points = cloud["points"]
    raw, _ = gmsh_adapter.mesh_on_nodes(points, cloud["boundary_triangles"], cloud["boundary_triangle_surface"],
                                        np.flatnonzero(cloud["kind"] == 0), algorithm, optimize=False)
    return points, raw.tets


def test_flips_raise_min_angle_and_keep_nodes(cube):
    # the algorithm mesh_packing settled on (the first that adds no node of its own)
    points, raw = _raw_tets(cube[0], cube[1].report["algorithm"])
    tets, flips = tetra.repair_slivers(points, raw, 10.0)
    assert flips > 0
    assert np.array_equal(np.unique(tets), np.arange(len(points)))
    assert tetra.tet_volumes(points, tets).sum() == pytest.approx(1.0, rel=1e-12)
    assert tetra.dihedral_angles(points, tets).min() > tetra.dihedral_angles(points, raw).min()
    assert tetra.tet_volumes(points, tets).min() > 0


def test_writers_keep_tags(cube, tmp_path):
    _, mesh = cube
    for suffix in (".msh", ".vtu", ".xdmf"):
        mesh.write(tmp_path / f"m{suffix}")
        back = meshio.read(tmp_path / f"m{suffix}")
        assert len(back.points) == len(mesh.points)
        tris = [i for i, c in enumerate(back.cells) if c.type == "triangle"]
        phys = np.concatenate([back.cell_data["gmsh:physical"][i] for i in tris])
        assert sorted(np.unique(phys)) == sorted(np.unique(mesh.face_physical))
        assert sum(len(back.cells[i].data) for i in tris) == len(mesh.faces)
    gmsh.initialize(readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(str(tmp_path / "m.msh"))
        groups = {gmsh.model.getPhysicalName(d, t): (d, t) for d, t in gmsh.model.getPhysicalGroups()}
        assert set(groups) == {"bottom", "top", "sides", "cube"}
        bottom = gmsh.model.getEntitiesForPhysicalGroup(*groups["bottom"])
        assert list(bottom) == [5]
    finally:
        gmsh.finalize()


def test_to_skfem_boundaries(cube):
    _, mesh = cube
    m = packmesh.to_skfem(mesh)
    assert m.nvertices == len(mesh.points) and m.nelements == len(mesh.tets)
    named = np.concatenate([m.boundaries[k] for k in ("bottom", "top", "sides")])
    assert np.array_equal(np.sort(named), np.sort(m.boundary_facets()))
    assert np.allclose(m.p[2, m.facets[:, m.boundaries["top"]]], 1.0)


def test_poisson_error_bounded_and_decreasing(fem_vs_gmsh, geometries, cube):
    coarse = packmesh.mesh_packing(packmesh.pack(geometries / "cube.geo", n=60, seed=0))
    errors = [fem_vs_gmsh["poisson_errors"](packmesh.to_skfem(m)) for m in (coarse, cube[1])]
    (l2_c, h1_c), (l2_f, h1_f) = errors
    assert l2_f < 0.05 and h1_f < 0.8
    assert l2_f < 0.7 * l2_c and h1_f < h1_c


def test_wall_without_triangles_is_carved(bracket_stl):
    """Boundary nodes without surface triangles (a sampled STL wall) get those of the carved
    Delaunay tetrahedralisation: the same nodes, each used, the volume kept."""
    packing = packmesh.pack(bracket_stl, n=400, seed=0)
    arrays = tetra._source_arrays(packing)[1]
    arrays["boundary_triangles"] = np.zeros((0, 3), np.int64)  # what a sampled STL wall gives
    arrays["boundary_triangle_surface"] = np.zeros(0, np.int32)
    mesh = packmesh.mesh_packing(arrays)
    assert np.array_equal(np.unique(mesh.tets), np.arange(len(arrays["points"])))
    assert abs(mesh.report["volume_error"]) < 0.02


def test_duplicate_nodes_refused(cube):
    cloud = tetra._source_arrays(cube[0])[1]
    cloud["points"] = cloud["points"].copy()
    cloud["points"][0] = cloud["points"][1]
    with pytest.raises(InputError, match="duplicate nodes"):
        packmesh.mesh_packing(cloud)


def test_flat_tetrahedron_refused(cube, monkeypatch):
    """A mesh that still holds a tetrahedron of zero volume (four co-planar nodes) after the
    repair is refused, not returned: its Jacobian would be singular in any FEM code."""
    cloud = tetra._source_arrays(cube[0])[1]
    points, kind = cloud["points"], cloud["kind"]
    floor = np.flatnonzero((kind == 1) & (np.abs(points[:, 2] - points[:, 2].min()) < 1e-12))
    flat = floor[:4].reshape(1, 4)
    assert abs(tetra.tet_volumes(points, flat)[0]) < 1e-15
    repair = tetra.repair_slivers
    monkeypatch.setattr(tetra, "repair_slivers", lambda *a, **k: (np.vstack([repair(*a, **k)[0], flat]), 0))
    with pytest.raises(GeometryError, match="1 flat tetrahedra"):
        packmesh.mesh_packing(cloud)


def _grid_cube(k: int, jitter: float) -> dict:
    """Boundary nodes on a k x k grid on every face of the unit cube (four co-circular points per
    square), split into triangles; interior lattice nodes moved by up to ``jitter`` spacings."""
    g = np.linspace(0, 1, k)
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    idx = np.arange(k**3).reshape(k, k, k)
    on_wall = np.any((p == 0) | (p == 1), axis=1)
    tris, tags = [], []
    for axis in range(3):
        for side, tag in ((0, 1 + 2 * axis), (k - 1, 2 + 2 * axis)):
            f = np.take(idx, side, axis=axis)
            a, b, c, d = f[:-1, :-1], f[1:, :-1], f[1:, 1:], f[:-1, 1:]
            t = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
            tris.append(t)
            tags.append(np.full(len(t), tag))
    order = np.concatenate([np.flatnonzero(~on_wall), np.flatnonzero(on_wall)])
    new = np.empty_like(order)
    new[order] = np.arange(len(order))
    p = p[order]
    inner = ~on_wall[order]
    p[inner] += np.random.default_rng(0).uniform(-jitter, jitter, (int(inner.sum()), 3)) / (k - 1)
    return {"points": p, "kind": on_wall[order].astype(np.int8), "boundary_triangles": new[np.concatenate(tris)],
            "boundary_triangle_surface": np.concatenate(tags).astype(np.int32), "container_volume": np.array([1.0])}


@pytest.mark.parametrize("k, jitter", [(5, 0.0), (9, 0.0), (9, 0.25)])
def test_grid_boundary_fast_and_never_wrong(k, jitter):
    """Co-planar grids of boundary nodes and co-spherical lattices: either a valid mesh on exactly
    the nodes or a clear GeometryError, within the gmsh worker's deadline (a stall raises
    GmshTimeoutError, which fails the test)."""
    cloud = _grid_cube(k, jitter)
    try:
        mesh = packmesh.mesh_packing(cloud, gmsh_timeout=120.0)
    except GeometryError as exc:
        assert "nodes of its own" in str(exc)
    else:
        assert np.array_equal(np.unique(mesh.tets), np.arange(len(cloud["points"])))
        assert tetra.tet_volumes(mesh.points, mesh.tets).min() > 0
        assert abs(mesh.report["volume_error"]) < 1e-12


def test_cli_tetra(cube_npz, tmp_path, capsys):
    out, rep = tmp_path / "m.vtu", tmp_path / "r.json"
    assert cli.main(["tetra", str(cube_npz), "-o", str(out), "--report", str(rep)]) == 0
    report = json.loads(rep.read_text())
    assert report["n_nodes_used"] == report["n_nodes"] == len(meshio.read(out).points)
    assert "min / mean dihedral" in capsys.readouterr().out
    bad = tmp_path / "m.stl"
    assert cli.main(["tetra", str(cube_npz), "-o", str(bad)]) == 1
    assert not bad.exists()
    assert "unknown mesh format" in capsys.readouterr().err
    assert cli.main(["tetra", str(tmp_path / "missing.npz"), "-o", str(out)]) == 1
    assert "no such file" in capsys.readouterr().err


def test_cli_pack_tet(geometries, tmp_path):
    out = tmp_path / "cube.msh"
    assert cli.main(["pack", str(geometries / "cube.geo"), "-n", "40", "--quiet", "--tet", str(out)]) == 0
    back = meshio.read(out)
    assert len(back.cells_dict["tetra"]) > 0


def test_cli_pack_tet_that_fails_writes_nothing(geometries, tmp_path, monkeypatch, capsys):
    """--tet whose mesh cannot be made: a one-line error naming the mesh, exit 1, and neither
    the packing, its report nor the mesh on disk."""
    def refuse(*args, **kwargs):
        raise GeometryError("packing: no tetrahedral mesh on exactly the packing's nodes (test)")

    monkeypatch.setattr(tetra, "mesh_packing", refuse)
    out = tmp_path / "cube.npz"
    args = ["pack", str(geometries / "cube.geo"), "-n", "40", "--quiet", "-o", str(out), "--report",
            str(tmp_path / "r.json"), "--tet", str(tmp_path / "cube.msh")]
    assert cli.main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cube.msh" in err[0] and "nothing written" in err[0]
    assert list(tmp_path.iterdir()) == []


def test_fem_vs_gmsh_example(fem_vs_gmsh):
    rows = fem_vs_gmsh["main"](["--geometry", "cube", "--n", "100", "300"])
    ours = [r for r in rows if r["mesher"] == "packmesh"]
    theirs = [r for r in rows if r["mesher"] == "gmsh"]
    assert len(ours) == len(theirs) == 2
    for a, b in zip(ours, theirs):
        assert abs(b["nodes"] / a["nodes"] - 1) < 0.1
        assert a["min_dihedral"] >= 10.0
    assert ours[1]["l2"] < ours[0]["l2"] and ours[1]["l2_rate"] > 1.0


def test_skfem_poisson_example(tmp_path):
    result = runpy.run_path(str(EXAMPLES / "skfem_poisson.py"))["main"](["--n", "100", "--out", str(tmp_path)])
    assert result["max_nodal_error"] < 0.02  # exact u = z - z^2 / 2, u_max = 0.5
    assert abs(result["u_max"] - 0.5) < 0.02
    assert Path(result["output"]).is_file()


def test_skfem_elasticity_example(tmp_path):
    args = ["--geometry", "bracket", "--n", "400", "--out", str(tmp_path)]
    result = runpy.run_path(str(EXAMPLES / "skfem_elasticity.py"))["main"](args)
    assert result["clamped_facets"] > 0
    # sags under its own weight: downwards, of the order rho g H^2 / E
    assert result["min_uz_m"] < 0 and result["max_uz_m"] <= 1e-12
    assert 1e-8 < result["max_displacement_m"] < 1e-5
    back = meshio.read(result["output"])
    assert back.point_data["displacement"].shape == (len(back.points), 3)


def test_carve_refuses_parts_that_touch_along_an_edge():
    """Two carved tetrahedra that share an edge and no face bound a surface whose shared edge
    has four faces: not a surface gmsh can mesh inside, so the carve refuses it (the node
    export then keeps gmsh's own surface triangles)."""
    from types import SimpleNamespace

    from scipy.spatial import Delaunay

    rng = np.random.default_rng(0)
    points = rng.random((40, 3))
    tets = Delaunay(points).simplices
    vol = tetra.tet_volumes(points, tetra.orient_positive(points, tets.astype(np.int64)))
    big = np.flatnonzero(vol > vol.mean())
    a, b = next((p, q) for p in big for q in big if len(set(tets[p]) & set(tets[q])) == 2)
    chosen = points[tets[[a, b]]].mean(axis=1)
    corners, triangles = box_surface([0, 0, 0], [1, 1, 1])  # one body around every point, far from the caps
    wall = packmesh.geometry.Wall(corners, triangles.astype(np.int64), np.ones(len(triangles), np.int32))
    container = SimpleNamespace(contains=lambda c: np.any(np.linalg.norm(c[:, None] - chosen[None], axis=2) < 1e-12,
                                                          axis=1), wall=wall)
    kind = np.zeros(len(points), np.int8)
    kind[np.unique(tets[[a, b]])] = 1
    with pytest.raises(GeometryError, match="not a manifold surface"):
        carve.carved_surface(points, kind, container, "two tetrahedra")
    kind[:] = 0
    kind[tets[a]] = 1  # one of them alone is a closed manifold surface
    chosen = chosen[:1]
    assert len(carve.carved_surface(points, kind, container, "one tetrahedron")) == 4


def test_bodies_of_nested_and_separate_shells():
    """A hollow box with a box in its cavity and a box apart: three bodies, the cavity with the
    box around it, each interior node with the innermost outer shell around it."""
    shells = [box_surface([0, 0, 0], [3, 3, 3]), box_surface([0.5] * 3, [2.5] * 3, inward=True),
              box_surface([1] * 3, [2] * 3), box_surface([4, 0, 0], [5, 1, 1])]
    points = np.concatenate([c for c, _ in shells])
    triangles = np.concatenate([t + 8 * k for k, (_, t) in enumerate(shells)])
    nodes = np.array([[0.25, 0.25, 0.25], [1.5, 1.5, 1.5], [4.5, 0.5, 0.5], [2.8, 0.2, 2.9]])
    points = np.concatenate([points, nodes])
    interior = np.arange(32, 36)
    tri_body, node_body = bodies.bodies(points, triangles, interior)
    shell_body = tri_body.reshape(4, 12)
    assert np.all(shell_body == shell_body[:, :1])  # each shell in one body
    outer, cavity, inner, apart = shell_body[:, 0]
    assert outer == cavity and len({outer, inner, apart}) == 3
    assert node_body.tolist() == [outer, inner, apart, outer]
    with pytest.raises(GeometryError, match="outside every shell"):
        bodies.bodies(np.concatenate([points, [[3.5, 0.5, 0.5]]]), triangles, np.append(interior, 36))
    with pytest.raises(GeometryError, match="in a cavity"):
        bodies.bodies(np.concatenate([points, [[0.7, 0.7, 0.7]]]), triangles, np.append(interior, 36))


def test_carve_refuses_a_body_without_nodes_and_a_node_in_no_body():
    """The carve of a container of two boxes apart, each body from its own nodes: a node set
    with no nodes in one box, or with an interior node between the boxes, is refused in one
    line (a packmesh error, not qhull's)."""
    from types import SimpleNamespace

    shells = [box_surface([0, 0, 0], [1, 1, 1]), box_surface([2, 0, 0], [3, 1, 1])]
    wall = packmesh.geometry.Wall(np.concatenate([c for c, _ in shells]),
                                  np.concatenate([t + 8 * k for k, (_, t) in enumerate(shells)]).astype(np.int64),
                                  np.ones(24, np.int32))
    container = SimpleNamespace(wall=wall, contains=lambda c: np.ones(len(c), bool))
    first = np.concatenate([shells[0][0], [[0.5, 0.5, 0.5]]])
    kind = np.r_[np.ones(8, np.int8), 0]
    with pytest.raises(GeometryError, match="body 1 of the container holds 0 nodes"):
        carve.carved_surface(first, kind, container, "one box empty")
    both = np.concatenate([shells[0][0], shells[1][0], [[0.5, 0.5, 0.5], [1.5, 0.5, 0.5]]])
    with pytest.raises(GeometryError, match="lies in no body"):
        carve.carved_surface(both, np.r_[np.ones(16, np.int8), 0, 0], container, "between the boxes")


def test_bodies_apart_are_meshed_each(tmp_path):
    """Two boxes apart in one file: one volume per body, every node used, the volume exact and
    no tetrahedron outside (one surface loop over both would give gmsh no volume at all)."""
    geo = tmp_path / "apart.geo"
    geo.write_text('SetFactory("OpenCASCADE");\nBox(1) = {0, 0, 0, 1, 1, 1};\nBox(2) = {1.6, 0, 0, 1, 1, 1};\n')
    packing = packmesh.pack(geo, n=300, seed=0)
    mesh = packmesh.mesh_packing(packing)
    assert np.array_equal(np.unique(mesh.tets), np.arange(len(mesh.points)))
    assert tetra.tet_volumes(mesh.points, mesh.tets).sum() == pytest.approx(2.0, rel=1e-9)
    assert mesh.report["n_outside"] == 0
    left = mesh.points[mesh.tets][:, :, 0] < 1.3
    assert np.all(left.all(axis=1) | ~left.any(axis=1))  # no tetrahedron spans the gap


@pytest.mark.parametrize("gap", [0.02, 0.05])
def test_thinned_bodies_close_together_are_carved_apart(tmp_path, gap):
    """Two boxes a fraction of the spacing apart, their walls thinned boundary spheres (no
    triangles, so the surface is carved from the Delaunay tetrahedra of each box's nodes): no
    tetrahedron joins the boxes, the mesh uses every node and fills both boxes but for the hull's
    cut at their edges."""
    geo = tmp_path / "close.geo"
    geo.write_text(f'SetFactory("OpenCASCADE");\nBox(1) = {{0, 0, 0, 1, 1, 1}};\n'
                   f"Box(2) = {{{1 + gap}, 0, 0, 1, 1, 1}};\n")
    packing = packmesh.pack(geo, n=300, seed=0, boundary_nodes="thinned")
    mesh = packmesh.mesh_packing(packing)
    assert np.array_equal(np.unique(mesh.tets), np.arange(len(mesh.points)))
    x = mesh.points[mesh.tets][:, :, 0]
    assert np.all((x <= 1 + 1e-9).all(axis=1) | (x >= 1 + gap - 1e-9).all(axis=1))
    # a thinned wall keeps no node on the boxes' edges and corners: the hull of its nodes cuts them
    volume = tetra.tet_volumes(mesh.points, mesh.tets).sum()
    assert 0.98 * 2.0 < volume <= 2.0 * (1 + 1e-9)
    assert mesh.report["n_outside"] == 0


def test_tetrahedra_across_the_wall_are_refused(cube):
    """Nodes meshed against a container they do not fill (the wall shrunk to 0.8 about the
    centre): the mesh would reach outside it, so it is refused rather than written."""
    cloud = dict(tetra._source_arrays(cube[0])[1])
    cloud["wall_vertices"] = 0.5 + 0.8 * (cloud["wall_vertices"] - 0.5)
    with pytest.raises(GeometryError, match="cut across the wall"):
        packmesh.mesh_packing(cloud)
    cloud["wall_vertices"] = tetra._source_arrays(cube[0])[1]["wall_vertices"] + 10.0  # far from every node
    with pytest.raises(GeometryError, match="cut across the wall"):
        packmesh.mesh_packing(cloud)
    assert cube[1].report["n_outside"] == 0 and cube[1].report["max_outside_per_edge"] == 0.0


def test_a_wall_without_surface_tags_still_checks_the_mesh(cube):
    cloud = dict(tetra._source_arrays(cube[0])[1])
    del cloud["wall_surface"]
    assert packmesh.mesh_packing(cloud).report["n_outside"] == 0


def _fibonacci_sphere(count: int, radius: float = 1.0) -> np.ndarray:
    k = np.arange(count) + 0.5
    z = 1.0 - 2.0 * k / count
    phi = np.pi * (1.0 + 5**0.5) * k
    s = np.sqrt(1.0 - z * z)
    return radius * np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


def _caps(points, kind, tets):
    exposed = tet_quality.exposed_faces(tets).sum(axis=1) == 2
    flat = tetra.dihedral_angles(points, tets).min(axis=1) < tetra.REPAIR_ANGLE
    return np.flatnonzero(np.all(kind[tets] == 1, axis=1) & exposed & flat)


def test_caps_of_a_curved_wall_are_peeled():
    """Wall nodes of a sphere (up to a thousandth inside it, as on a faceted wall) with interior
    nodes away from them: the Delaunay tetrahedra keep flat slivers of four wall nodes at the
    boundary; peeling leaves none, a closed surface on every wall node and the volume within the
    chords' sagitta."""
    from types import SimpleNamespace

    from scipy.spatial import ConvexHull, Delaunay

    fine = _fibonacci_sphere(4000)
    hull = ConvexHull(fine).simplices
    normal = np.cross(fine[hull[:, 1]] - fine[hull[:, 0]], fine[hull[:, 2]] - fine[hull[:, 0]])
    hull = np.where((np.einsum("ij,ij->i", normal, fine[hull[:, 0]]) < 0)[:, None], hull[:, ::-1], hull)
    wall = tetra.geometry.Wall(fine, hull, np.zeros(len(hull), np.int32))
    rng = np.random.default_rng(0)
    inner = rng.uniform(-1.0, 1.0, (6000, 3))
    inner = inner[np.linalg.norm(inner, axis=1) < 0.75][:800]
    nb = 600
    points = np.concatenate([_fibonacci_sphere(nb) * (1.0 - 1e-3 * rng.random((nb, 1))), inner])
    kind = np.r_[np.ones(nb, np.int8), np.zeros(len(inner), np.int8)]
    tets = tetra.orient_positive(points, Delaunay(points).simplices.astype(np.int64))
    assert len(_caps(points, kind, tets)) > 10
    peeled = carve._peel_caps(points, kind, tets, wall)
    assert len(_caps(points, kind, peeled)) == 0
    faces = tetra.boundary_faces(peeled)
    assert carve.unshared_edges(faces) == 0 and np.all(kind[faces] == 1)
    assert np.array_equal(np.unique(faces), np.arange(nb))
    volume = tetra.tet_volumes(points, peeled).sum()
    assert 0.97 * 4.0 / 3.0 * np.pi < volume <= 4.0 / 3.0 * np.pi
    container = SimpleNamespace(contains=lambda c: np.linalg.norm(c, axis=1) < 1.0, wall=wall)
    assert len(carve.carved_surface(points, kind, container, "sphere")) == len(faces)


def test_a_thin_tetrahedron_across_a_feature_edge_is_not_peeled():
    """Two nodes on a cube's edge and one close to it on each face: a sliver (6.6 deg) with two
    boundary faces, but its other two faces cut across the edge, so it stays."""
    corners, tri = box_surface([0, 0, 0], [1, 1, 1])
    wall = tetra.geometry.Wall(corners, tri, np.zeros(len(tri), np.int32))
    points = np.array([[0.2, 0, 0], [0.8, 0, 0], [0.25, 0.04, 0], [0.75, 0, 0.04], [0.5, 0.3, 0.3]])
    kind = np.array([1, 1, 1, 1, 0], np.int8)
    tets = tetra.orient_positive(points, np.array([[0, 1, 2, 3], [0, 2, 3, 4], [1, 2, 3, 4]]))
    assert len(_caps(points, kind, tets)) == 1  # a cap by shape and count of boundary faces
    assert len(carve._peel_caps(points, kind, tets, wall)) == 3
