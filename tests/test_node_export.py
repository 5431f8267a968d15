"""The exported node set: boundary nodes at the interior spacing by default, its mesh ratio,
spread and interior-boundary gap, the named choices, and a conforming tetrahedral mesh on every
kind of node set (default, wall, thinned, sampled STL, multi-volume)."""

import numpy as np
import pytest
from conftest import inside_bracket, inside_cube
from scipy.spatial import cKDTree

import packmesh
from packmesh import carve, node_export, tetra, wall_projection
from packmesh.boundary_nodes import feature_class
from packmesh.errors import InputError
from packmesh.metrics import node_quality

# The bracket STL (conftest, size 0.05) facets the hole of radius 0.12 with chords of sagitta
# 0.05^2 / (8 * 0.12) = 0.0026.
STL_SAGITTA = 0.003
CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)


@pytest.fixture(scope="module")
def cube_packing(geometries):
    return packmesh.pack(geometries / "cube.geo", n=500, seed=0)


@pytest.fixture(scope="module")
def cube_quality(cube_packing):
    c = cube_packing.cloud()
    return node_quality(c["points"], cube_packing.container, c["kind"], coverage_samples=20_000)


def _spacing(packing) -> float:
    return 2.0 * float(np.mean(packing.radius))


def test_default_mesh_ratio_and_spread(cube_quality, cube_packing):
    whole = cube_quality["all"]
    # the boundary spheres (overlap 0.5) give about 2.3 on this cube; FCC would be 0.707
    assert 0.75 < whole["mesh_ratio"] < 1.1
    assert whole["nearest_neighbour"]["cv"] < 0.04
    # no pair much closer than the spacing, no point of the cube much farther than it from a node
    d = _spacing(cube_packing)
    assert whole["nearest_neighbour"]["min"] > 0.85 * d
    assert whole["fill_distance"] < d


def test_interior_boundary_gap(cube_quality, cube_packing):
    d = _spacing(cube_packing)
    gap = cube_quality["interior_boundary_gap"]
    assert gap["min"] >= node_export.MIN_GAP * d
    assert gap["closer_than_half_spacing"] == 0


def test_boundary_nodes_on_the_wall_at_the_interior_spacing(cube_packing):
    c = cube_packing.cloud()
    b = c["points"][c["kind"] == 1]
    d = _spacing(cube_packing)
    # every boundary node on a face of the cube, every corner a node
    assert np.all(np.min(np.minimum(np.abs(b), np.abs(b - 1.0)), axis=1) < 1e-12)
    assert np.min(np.linalg.norm(CORNERS[:, None] - b[None], axis=2), axis=1).max() < 1e-12
    cls = feature_class(b, cube_packing.container.wall, 1e-9)
    nn = np.sort(np.linalg.norm(b[:, None] - b[None], axis=2), axis=1)[:, 1]
    assert np.median(nn) == pytest.approx(d, rel=0.05)
    assert np.median(nn[cls == 1]) == pytest.approx(d, rel=0.1)
    # the normals point out of the cube
    assert np.all(np.einsum("ij,ij->i", c["normal"][c["kind"] == 1], b - 0.5) > 0)


def test_packing_report_keeps_the_spheres(cube_packing, geometries):
    """The packing and its sphere numbers do not depend on the exported node set."""
    wall = packmesh.pack(geometries / "cube.geo", n=500, seed=0, boundary_nodes="wall")
    assert np.array_equal(wall.centres, cube_packing.centres)
    skip = {"seconds", "phase_seconds", "nodes"}
    assert {k: v for k, v in wall.report.items() if k not in skip} == {
        k: v for k, v in cube_packing.report.items() if k not in skip}
    assert cube_packing.report["n_boundary"] == len(cube_packing.boundary)
    nodes = cube_packing.report["nodes"]
    assert nodes["boundary_nodes"] == "interior"
    assert nodes["n_internal"] + nodes["n_boundary"] == len(cube_packing.cloud()["points"])
    assert wall.report["nodes"]["n_boundary"] == len(wall.boundary)
    assert np.array_equal(wall.cloud()["points"][: len(wall.centres)], wall.centres)


def test_same_seed_same_nodes(cube_packing, geometries):
    again = packmesh.pack(geometries / "cube.geo", n=500, seed=0)
    a, b = cube_packing.cloud(), again.cloud()
    assert all(np.array_equal(a[k], b[k]) for k in a)


def test_unknown_choice_refused(geometries):
    with pytest.raises(InputError, match="boundary nodes must be one of"):
        packmesh.pack(geometries / "cube.geo", n=50, boundary_nodes="half")


def _check_mesh(mesh, points, inside, tol=0.0):
    """Conforming, on exactly the nodes (each used), every tetrahedron positive and inside."""
    assert np.array_equal(mesh.points, points)
    assert np.array_equal(np.unique(mesh.tets), np.arange(len(points)))
    faces = np.sort(mesh.tets[:, [0, 1, 2, 1, 2, 3, 0, 2, 3, 0, 1, 3]].reshape(-1, 3), axis=1)
    key, counts = np.unique(faces, axis=0, return_counts=True)
    assert counts.max() == 2
    # the faces in one tetrahedron only are exactly the boundary triangles, on boundary nodes
    assert {tuple(f) for f in key[counts == 1].tolist()} == {tuple(f) for f in np.sort(mesh.faces, 1).tolist()}
    assert np.all(mesh.kind[mesh.faces] == 1)
    assert tetra.tet_volumes(mesh.points, mesh.tets).min() > 0
    assert inside(mesh.points[mesh.tets].mean(axis=1), tol).all()
    assert mesh.report["min_dihedral"] >= 10.0


@pytest.mark.parametrize("choice", ["interior", "wall", "thinned"])
def test_every_choice_tetrahedralised(choice, cube_packing, geometries):
    packing = cube_packing if choice == "interior" else packmesh.pack(
        geometries / "cube.geo", n=500, seed=0, boundary_nodes=choice)
    mesh = packmesh.mesh_packing(packing)
    _check_mesh(mesh, packing.cloud()["points"], inside_cube)
    assert abs(mesh.report["volume_error"]) < 1e-9


@pytest.fixture(scope="module")
def bracket_packing(geometries):
    return packmesh.pack(geometries / "bracket.geo", n=400, seed=0)


def test_bracket_default_tetrahedralised(bracket_packing):
    packing = bracket_packing
    mesh = packmesh.mesh_packing(packing)
    # the hole is facetted by chords: allow for their sagitta
    _check_mesh(mesh, packing.cloud()["points"], inside_bracket, -2e-3)


def test_sampled_stl_wall_tetrahedralised(bracket_stl):
    """An STL wall whose reparametrisation fails is sampled (no triangles): the mesh then takes
    the boundary faces of the carved Delaunay tetrahedralisation as its surface."""
    packing = packmesh.pack(bracket_stl, n=400, seed=0, boundary_nodes="thinned")
    arrays = tetra._source_arrays(packing)[1]
    assert len(arrays["boundary_triangles"]) == 0
    mesh = packmesh.mesh_packing(arrays)
    _check_mesh(mesh, arrays["points"], inside_bracket, -STL_SAGITTA)
    assert abs(mesh.report["volume_error"]) < 0.01


def test_stl_default_tetrahedralised(bracket_stl):
    packing = packmesh.pack(bracket_stl, n=400, seed=0)
    mesh = packmesh.mesh_packing(packing)
    _check_mesh(mesh, packing.cloud()["points"], inside_bracket, -STL_SAGITTA)


def test_multi_volume_tetrahedralised(geometries):
    packing = packmesh.pack(geometries / "two_blocks.geo", n=600, seed=0)

    def inside(p, tol):
        return np.all((p > [tol, tol, tol]) & (p < [2 - tol, 1 - tol, 1 - tol]), axis=1)

    mesh = packmesh.mesh_packing(packing)
    _check_mesh(mesh, packing.cloud()["points"], inside)
    assert mesh.report["volume"] == pytest.approx(2.0, rel=1e-9)


def test_open_wall_refused_clearly(bracket_packing):
    """Boundary nodes missing along the bracket's re-entrant edge (x = z = 0.25) cannot close
    the node set there: a one-line GeometryError, not a mesh with a face through the interior
    nodes. (In a convex container the hull of the nodes always closes.)"""
    arrays = tetra._source_arrays(bracket_packing)[1]
    d = _spacing(bracket_packing)
    p = arrays["points"]
    gone = (arrays["kind"] == 1) & (np.hypot(p[:, 0] - 0.25, p[:, 2] - 0.25) < 2.0 * d)
    sparse = {k: (v[~gone] if k in ("points", "radius", "kind", "normal", "surface_tag", "physical_tag") else v)
              for k, v in arrays.items()}
    sparse["boundary_triangles"] = np.zeros((0, 3), np.int64)
    sparse["boundary_triangle_surface"] = np.zeros(0, np.int32)
    with pytest.raises(packmesh.GeometryError, match="do not close the node set"):
        packmesh.mesh_packing(sparse)


def test_relax_band_keeps_nodes_inside(cube_packing):
    """Relaxed against the boundary spheres (half the spacing apart), every node stays inside."""
    c = cube_packing.container
    moved, free = node_export.relax_band(cube_packing.centres, cube_packing.boundary.points, _spacing(cube_packing), c)
    assert free > 0 and c.contains(moved).all()


def _brute_closest(p, tri, samples=60):
    """The closest of a dense barycentric grid of points of each triangle, and its distance."""
    i, j = np.meshgrid(np.arange(samples + 1), np.arange(samples + 1), indexing="ij")
    ok = i + j <= samples
    bary = np.stack([1.0 - (i[ok] + j[ok]) / samples, i[ok] / samples, j[ok] / samples], axis=1)
    grid = np.einsum("mb,tbd->tmd", bary, tri)
    dist = np.linalg.norm(grid - p[:, None], axis=2)
    return dist.min(axis=1)


def test_closest_point_on_triangles_including_degenerate_ones():
    """The closest point lies on its triangle and is no farther than any point of a dense grid
    on it, also for triangles without area (collinear corners, one point)."""
    rng = np.random.default_rng(0)
    p = rng.normal(size=(300, 3))
    tri = rng.normal(size=(300, 3, 3))
    tri[:20, 2] = tri[:20, 0] + 0.4 * (tri[:20, 1] - tri[:20, 0])
    tri[20:30, 1:] = tri[20:30, :1]
    q = wall_projection.closest_on_triangles(p, tri)
    dist = np.linalg.norm(q - p, axis=1)
    assert np.all(dist <= _brute_closest(p, tri) + 1e-12)
    # on the triangle: the areas of the three sub-triangles add up to the triangle's
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]

    def area(u, v, w):
        return 0.5 * np.linalg.norm(np.cross(v - u, w - u), axis=1)

    assert np.allclose(area(q, b, c) + area(a, q, c) + area(a, b, q), area(a, b, c), atol=1e-9)
    line = np.linalg.norm(np.cross(q[:20] - a[:20], b[:20] - a[:20]), axis=1)
    assert np.allclose(line, 0.0, atol=1e-9) and np.allclose(q[20:30], a[20:30])


def test_wall_projector_finds_the_closest_wall_point(geometries):
    """Points within the reach of the wall of the bracket (curved hole, re-entrant edge): the
    projection is the closest point of all the wall's triangles."""
    container = packmesh.load_geometry(geometries / "bracket.geo")
    wall = container.wall
    rng = np.random.default_rng(1)
    start = wall.corners[rng.integers(0, len(wall.corners), 200)].mean(axis=1)
    start = start + rng.normal(scale=0.01, size=start.shape)
    near, which = wall_projection.wall_projector(wall, start, 0.03)(start)
    every = wall_projection.closest_on_triangles(np.repeat(start, len(wall.corners), axis=0),
                                             np.tile(wall.corners, (len(start), 1, 1)))
    best = np.linalg.norm(every.reshape(len(start), -1, 3) - start[:, None], axis=2).min(axis=1)
    assert np.allclose(np.linalg.norm(near - start, axis=1), best, atol=1e-14)
    assert np.all(which >= 0)
    dist, _ = node_export._off_wall(start, np.arange(len(start))[:, None].repeat(3, axis=1), wall, 0.04)
    assert np.allclose(dist, best, atol=1e-14)


def test_surface_relaxation_spreads_the_closest_pairs(geometries, monkeypatch):
    """The bracket's boundary nodes at the spacing of 1,500 spheres: after the surface
    relaxation no two are closer than 0.93 d, where the first phase alone leaves a pair under
    it; every node stays on the wall and a face node on its own surface."""
    container = packmesh.load_geometry(geometries / "bracket.geo")
    d = 2.0 * packmesh.estimate_radius(container.volume, 1500)
    nodes = node_export.surface_nodes(container, d, np.random.default_rng(0))

    def relaxed():
        x = node_export.relax_surface(nodes.points, nodes.normal, nodes.surface_tag, container.wall, d)
        return x, cKDTree(x).query(x, k=2)[0][:, 1].min()

    x, closest = relaxed()
    assert closest > 0.93 * d
    near, which = wall_projection.wall_projector(container.wall, x, 0.1 * d)(x)
    assert np.linalg.norm(near - x, axis=1).max() < 1e-9 * d
    face = feature_class(nodes.points, container.wall, node_export._FEATURE_TOLERANCE * d) == 2
    assert np.array_equal(container.wall.surface[which[face]], nodes.surface_tag[face])
    monkeypatch.setattr(node_export, "_REPAIR_ITERATIONS", 0)
    assert relaxed()[1] < 0.93 * d


def test_coincident_wall_nodes_merge_into_one(geometries):
    """Two nodes at one place (a feature edge's free end stops every node pushed past it) become
    one: its triangles re-indexed, a triangle left with a repeated node dropped, and a fin (one
    triangle twice, facing both ways) dropped with its apex, so the surface stays closed."""
    from dataclasses import replace

    walls = packmesh.pack(geometries / "cube.geo", n=200, seed=0, boundary_nodes="wall").boundary
    tri = walls.triangles
    # node b joins a: a and b share an edge, so the two triangles on it lose that edge
    a, b = tri[0, 0], tri[0, 1]
    points = walls.points.copy()
    points[b] = points[a]
    merged, count = node_export._merge_coincident(replace(walls, points=points), 0.1)
    assert count == 1 and len(merged) == len(walls) - 1
    assert len(merged.triangles) == len(tri) - 2 and carve.unshared_edges(merged.triangles) == 0
    assert len(cKDTree(merged.points).query_pairs(1e-12)) == 0
    # with a fin as well (a triangle glued to its mirror image, on an edge p-q away from a and b,
    # its apex c on nothing else): the fin and c go
    p, q = next(t[:2] for t in tri if not ({a, b} & set(t.tolist())))
    c = len(walls)
    apex = 0.5 * (walls.points[p] + walls.points[q]) + 0.3 * walls.normal[p]
    extra = replace(walls, points=np.concatenate([points, [apex]]), radius=np.append(walls.radius, walls.radius[p]),
                    normal=np.concatenate([walls.normal, walls.normal[[p]]]),
                    surface_tag=np.append(walls.surface_tag, walls.surface_tag[p]),
                    physical_tag=np.append(walls.physical_tag, walls.physical_tag[p]),
                    triangles=np.concatenate([tri, [[p, q, c], [q, p, c]]]),
                    triangle_surface=np.append(walls.triangle_surface, walls.triangle_surface[:2]))
    merged, count = node_export._merge_coincident(extra, 0.1)
    assert count == 2 and len(merged) == len(walls) - 1
    assert len(merged.triangles) == len(tri) - 2 and carve.unshared_edges(merged.triangles) == 0


def _with_node_under_a_face(nodes, depth: float):
    """``nodes`` with one interior node (first) ``depth`` inside the centroid of a surface
    triangle, and the triangles re-indexed."""
    from dataclasses import replace

    tri = nodes.triangles[0]
    centre = nodes.points[tri].mean(axis=0)
    inward = -nodes.normal[tri].mean(axis=0)
    point = centre + depth * inward / np.linalg.norm(inward)
    return replace(nodes, points=np.concatenate([[point], nodes.points]), radius=np.r_[nodes.radius[0], nodes.radius],
                   kind=np.r_[np.int8(0), nodes.kind], normal=np.concatenate([[[0.0, 0.0, 0.0]], nodes.normal]),
                   surface_tag=np.r_[-1, nodes.surface_tag].astype(np.int32),
                   physical_tag=np.r_[-1, nodes.physical_tag].astype(np.int32), triangles=nodes.triangles + 1,
                   target_size=np.r_[nodes.target_size[0], nodes.target_size])


def test_interior_nodes_beside_a_chord_are_dropped_for_the_carve(cube_packing, monkeypatch):
    """An interior node under a surface triangle, nearer than _FACE_GAP spacings (beside wall
    detail finer than the spacing, where the boundary nodes chord across it), is dropped and the
    carve closes on the rest; a set without one is carved as it is; past the share allowed the
    carve is refused (the export then keeps gmsh's triangles)."""
    nodes, container = cube_packing.nodes, cube_packing.container
    d = _spacing(cube_packing)
    keep, _ = carve.carved_surface_without_exposed(nodes.points, nodes.kind, container, "cube", d)
    assert keep.all()
    near = _with_node_under_a_face(nodes, 0.1 * d)
    keep, faces = carve.carved_surface_without_exposed(near.points, near.kind, container, "cube", d)
    assert not keep[0] and 1 <= np.count_nonzero(~keep) <= carve._EXPOSED_SHARE * nodes.n_internal
    assert np.all(keep[near.kind == 1])
    points, kind = near.points[keep], near.kind[keep]
    assert carve.unshared_edges(faces) == 0 and np.all(kind[faces] == 1)
    assert np.array_equal(np.unique(faces), np.flatnonzero(kind == 1))
    assert len(carve._under_faces(points, kind, faces, carve._FACE_GAP * d)) == 0
    monkeypatch.setattr(carve, "_EXPOSED_SHARE", 0.0)
    with pytest.raises(packmesh.errors.GeometryError, match="carved surface"):
        carve.carved_surface_without_exposed(near.points, near.kind, container, "cube", d)


def test_a_void_of_the_core_wider_than_the_bound_is_filled(cube_packing):
    """A node taken out of the middle of the cube's default node set leaves a void of the
    interior core wider than 0.8 d: fill_voids puts a node there, after which no void of the
    core is wider than 0.8 d, no two nodes are closer than 0.95 d (or than before, or for a
    boundary node than the boundary nodes' closest pair, if that is less) and the whole set's
    fill distance is not larger, within the allowed slack; with no rounds allowed the set is returned as it is."""
    from packmesh import node_relax
    from packmesh.metrics.nodes import InteriorCore

    nodes, container = cube_packing.nodes, cube_packing.container
    d = _spacing(cube_packing)
    inner, fixed = nodes.points[nodes.kind == 0], nodes.points[nodes.kind == 1]
    gap = np.delete(inner, np.argmin(np.linalg.norm(inner - 0.5, axis=1)), axis=0)
    core = InteriorCore.of(container, np.concatenate([gap, fixed]), gap)
    assert len(core.voids(gap, container, 0.8 * d)[0]) > 0
    reach = node_export.SPREAD * d
    filled, added = node_relax.fill_voids(gap, fixed, container, d, core, reach, **node_export._FILL)
    assert added >= 1 and len(filled) == len(gap) + added
    assert len(core.voids(filled, container, 0.8 * d)[0]) == 0
    assert np.all(container.contains(filled))
    before, after = (node_relax._spread(x, fixed, container, core) for x in (gap, filled))
    among = cKDTree(fixed).query(fixed, k=2)[0][:, 1].min()
    assert after[0] >= min(0.95 * d, before[0]) and after[1] >= min(0.95 * d, before[1], among)
    assert after[2] <= before[2] + node_relax._FILL_SLACK * d
    same, none = node_relax.fill_voids(gap, fixed, container, d, core, reach, **{**node_export._FILL, "rounds": 0})
    assert none == 0 and same is gap
