"""The exported node set's relaxation: circumcentres, ODT smoothing and the short repulsion
(packmesh.node_relax), and what they do to the default export of a packing."""

import numpy as np
import pytest
from conftest import fcc_lattice
from scipy.spatial import cKDTree

import packmesh
from packmesh import node_export, node_relax
from packmesh.metrics import node_quality

CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)


@pytest.fixture(scope="module")
def cube(geometries):
    return packmesh.load_geometry(geometries / "cube.geo")


@pytest.fixture(scope="module")
def packing(cube):
    return packmesh.pack(cube, n=1000, seed=0)


def test_circumcentres_are_equidistant_and_volumes_exact():
    rng = np.random.default_rng(0)
    p = rng.random((40, 3))
    tets = np.array([rng.choice(40, 4, replace=False) for _ in range(30)])
    cc, vol = node_relax.circumcentres(p, tets)
    dist = np.linalg.norm(p[tets] - cc[:, None], axis=2)
    assert np.allclose(dist, dist[:, :1], rtol=1e-8)
    a, b, c, d = (p[tets[:, k]] for k in range(4))
    assert np.allclose(vol, np.abs(np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a))) / 6.0)


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_odt_ignores_flat_tetrahedra(cube):
    """Coplanar nodes make flat Delaunay tetrahedra (no finite circumcentre): the step stays
    finite and inside, and a node with only flat neighbours does not move."""
    grid = np.array([[i, j, k] for i in (0.25, 0.5, 0.75) for j in (0.25, 0.5, 0.75) for k in (0.0, 1.0)])
    x = np.array([[0.5, 0.5, 0.5], [0.3, 0.3, 0.5]])
    out = node_relax.odt_smooth(x, np.concatenate([CORNERS, grid]), cube, 3, 0.5)
    assert np.all(np.isfinite(out)) and cube.contains(out).all()
    tets = np.array([[0, 1, 2, 3]])
    cc, vol = node_relax.circumcentres(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float), tets)
    assert vol[0] == 0.0 and not np.all(np.isfinite(cc))


def test_odt_moves_a_displaced_node_towards_the_centre_of_a_symmetric_cage(cube):
    """The cube's corners and face centres fixed, one node displaced from the centre: each ODT
    step brings it closer to the centre (the cage's optimal position), and it never leaves."""
    faces = np.array([[0.5, 0.5, 0], [0.5, 0.5, 1], [0.5, 0, 0.5], [0.5, 1, 0.5], [0, 0.5, 0.5], [1, 0.5, 0.5]])
    fixed = np.concatenate([CORNERS, faces])
    x = np.array([[0.62, 0.45, 0.55]])
    before = np.linalg.norm(x - 0.5)
    one = node_relax.odt_smooth(x, fixed, cube, 1, 0.5)
    three = node_relax.odt_smooth(x, fixed, cube, 3, 0.5)
    assert np.linalg.norm(three - 0.5) < np.linalg.norm(one - 0.5) < before
    assert cube.contains(three).all()


def test_relax_spreads_a_close_pair_and_keeps_fixed_nodes_and_the_container(cube):
    x = np.array([[0.5, 0.5, 0.5], [0.52, 0.5, 0.5], [0.99, 0.5, 0.5]])
    fixed = CORNERS.copy()
    out = node_relax.relax(x, fixed, 0.2, cube, np.array([True, True, False]), 40)
    assert np.linalg.norm(out[0] - out[1]) > 0.19  # the pair reaches (almost) the range
    assert np.array_equal(out[2], x[2])  # not free: stays
    assert cube.contains(out).all()
    # a node pushed against the wall stays inside it
    wall = node_relax.relax(np.array([[0.995, 0.5, 0.5], [0.9, 0.5, 0.5]]), fixed, 0.3, cube, np.ones(2, bool), 40)
    assert cube.contains(wall).all()


def _quality(points, kind, container):
    return node_quality(points, container, kind, coverage_samples=5000)


def test_interior_relaxation_improves_the_node_set(packing, cube, monkeypatch):
    """The default export against the same export without the interior relaxation, on the same
    packing: the whole set's fill distance and mesh ratio drop, no internal pair is closer than
    0.9 d (the spread's range keeps them apart), every node is inside, the wall nodes and the
    spheres are untouched."""
    rng = np.random.default_rng(0)
    d = 2.0 * float(np.mean(packing.radius))
    centres = packing.centres.copy()
    relaxed = node_export.export_nodes(cube, packing.centres, packing.radius, packing.boundary, "interior", rng)
    assert np.array_equal(packing.centres, centres)
    monkeypatch.setattr(node_export, "_ODT_ITERATIONS", 0)
    monkeypatch.setattr(node_export, "_SPREAD_ITERATIONS", 0)
    monkeypatch.setattr(node_export, "_VOID_ROUNDS", 0)
    plain = node_export.export_nodes(cube, packing.centres, packing.radius, packing.boundary, "interior",
                                     np.random.default_rng(0))
    q1, q0 = _quality(relaxed.points, relaxed.kind, cube), _quality(plain.points, plain.kind, cube)
    assert q1["all"]["mesh_ratio"] < q0["all"]["mesh_ratio"] - 0.03
    assert q1["all"]["fill_distance"] < 0.97 * q0["all"]["fill_distance"]
    inner = relaxed.points[relaxed.kind == 0]
    assert cKDTree(inner).query(inner, k=2)[0][:, 1].min() > 0.9 * d
    assert cube.contains(inner).all()
    assert np.array_equal(relaxed.points[relaxed.kind == 1], plain.points[plain.kind == 1])  # the wall as it was


def test_default_export_meets_the_cube_targets(packing, cube):
    """At the defaults on a small cube (about 1,700 nodes, a thick boundary layer): whole-set
    h / (2 q) <= 1.0, the interior core's <= 0.85 and nearest-neighbour spread <= 3.5 % (issue
    16's targets at 10,000 nodes are 1.0, 0.85 and 3 %; examples/node_quality.py measures those)."""
    c = packing.cloud()
    q = _quality(c["points"], c["kind"], cube)
    assert q["all"]["mesh_ratio"] <= 1.0
    assert q["interior"]["mesh_ratio"] <= 0.85
    assert q["all"]["nearest_neighbour"]["cv"] <= 0.035


def test_node_choice_defaults_and_refusal():
    """Equal spheres default to interior, a graded or polydisperse run to wall (its spheres
    follow the sizes); an explicit choice is kept, except interior (one spacing) with sizes."""
    from types import SimpleNamespace

    from packmesh import pipeline
    from packmesh.errors import InputError

    equal, sized = SimpleNamespace(uniform=True), SimpleNamespace(uniform=False)
    assert pipeline._node_choice(None, equal) == "interior"
    assert pipeline._node_choice(None, sized) == "wall"
    assert pipeline._node_choice("thinned", sized) == "thinned"
    assert pipeline._node_choice("wall", equal) == "wall"
    with pytest.raises(InputError, match="one spacing"):
        pipeline._node_choice("interior", sized)


def test_displacement_is_tiny_and_drawn_from_the_generator():
    a = node_relax.displacement(np.random.default_rng(3), 0.1, 50)
    b = node_relax.displacement(np.random.default_rng(3), 0.1, 50)
    assert a.shape == (50, 3) and np.array_equal(a, b)
    assert 0 < np.abs(a).max() < 10 * node_relax.JITTER * 0.1


@pytest.fixture(scope="module")
def bracket(geometries):
    return packmesh.load_geometry(geometries / "bracket.geo")


def test_clearance_is_a_lower_bound_of_the_wall_distance(cube):
    """On the cube the distance to the wall is known: the bound never exceeds it, and it is
    within the wall samples' covering radius of it (up to its cap)."""
    p = np.random.default_rng(0).random((5000, 3))
    exact = np.min(np.minimum(p, 1.0 - p), axis=1)
    clear = node_relax.Clearance(cube, 0.05)
    bound = clear(p)
    assert np.all(bound <= exact)
    near = exact < 0.05
    assert np.all(bound[near] > exact[near] - 0.05)


def test_clearance_moves_and_cells_agree_with_the_winding_test(bracket):
    """The shortcut decides as the container's own test does: a move is taken exactly when its
    end lies inside, a tetrahedron kept exactly when its centroid does (on the bracket, whose
    hole and re-entrant edge the Delaunay tetrahedra span)."""
    rng = np.random.default_rng(1)
    clear = node_relax.Clearance(bracket, 0.05)
    x = bracket.sample(3000, rng)
    budget = clear(x)
    for _ in range(5):
        trial = x + rng.normal(scale=0.02, size=x.shape)
        expect = np.where(bracket.contains(trial)[:, None], trial, x)
        clear.move(x, np.arange(len(x)), trial, budget)
        assert np.array_equal(x, expect)
    wall = bracket.wall.vertices[rng.choice(len(bracket.wall.vertices), 400, replace=False)]
    p = np.concatenate([x, wall])
    tets = node_relax.delaunay(p, None, "bracket")
    keep = clear.inside_cells(p, tets, clear(x))
    assert np.array_equal(keep, bracket.contains(p[tets].mean(axis=1)))
    assert 0 < np.count_nonzero(~keep) < len(tets)


def test_repulsion_neighbour_list_matches_a_fresh_search():
    """The neighbour list, kept across small moves and rebuilt after large ones, gives the
    forces of a fresh pair search every time."""
    rng = np.random.default_rng(2)
    x = rng.random((800, 3))
    moving = rng.random(800) < 0.7
    force = node_relax.Repulsion(0.08)
    for scale in (0.0, 0.002, 0.002, 0.03, 0.001):
        x = x + rng.normal(scale=scale, size=x.shape)
        dist = np.linalg.norm(x[:, None] - x[None], axis=2)
        i, j = np.nonzero(np.triu(dist < 0.08, 1))
        f = (0.5 * (0.08 - dist[i, j]) / dist[i, j])[:, None] * (x[i] - x[j])
        expect = np.zeros_like(x)
        np.add.at(expect, i, f)
        np.add.at(expect, j, -f)
        expect[~moving] = 0.0
        assert np.allclose(force(x, moving), expect, atol=1e-15)


def test_odt_with_the_given_tetrahedra_is_the_odt_that_makes_them(packing, cube):
    """Handing odt_smooth the Delaunay tetrahedra of its start (as the pocket search does)
    changes nothing; sharing one tetrahedralisation between steps keeps every node inside."""
    inner, fixed = packing.centres, packing.boundary.points
    shift = node_relax.displacement(np.random.default_rng(0), 0.1, len(inner) + len(fixed))
    tets = node_relax.delaunay(np.concatenate([inner, fixed]), shift, "cube")
    a = node_relax.odt_smooth(inner, fixed, cube, 2, 0.5, shift)
    b = node_relax.odt_smooth(inner, fixed, cube, 2, 0.5, shift, tets)
    assert np.array_equal(a, b) and not np.array_equal(a, inner)
    shared = node_relax.odt_smooth(inner, fixed, cube, 3, 0.5, shift, tets, triangulations=1)
    assert cube.contains(shared).all()


def test_shrink_voids_closes_a_vacancy_and_leaves_the_lattice_alone(cube):
    """An FCC lattice 1.08 spacings d apart (holes 0.66 and 0.76 d wide, under the limit) with one
    node taken out leaves a void 1.08 d wide: the rounds pull its twelve neighbours in until
    they meet the spread's range (the void narrows to under d, no pair closer than 0.95 d),
    nodes two spacings away stay exactly where they were, the outer layer (fixed) too, and
    every node stays inside."""
    d = 0.1
    a = 1.08 * d * np.sqrt(2.0)  # the cubic cell's edge for nearest neighbours 1.08 d apart
    lattice = 0.1 + fcc_lattice(int(0.8 / a), a, closed=True)
    outer = np.any((lattice < 0.1 + 0.5 * d) | (lattice > 0.9 - 0.5 * d), axis=1)
    fixed, inner = lattice[outer], lattice[~outer]
    hole = int(np.argmin(np.linalg.norm(inner - 0.5, axis=1)))
    centre = inner[hole]
    inner = np.delete(inner, hole, axis=0)
    before = cKDTree(inner).query(centre)[0]
    assert before == pytest.approx(1.08 * d)
    out = node_relax.shrink_voids(inner, fixed, cube, d, 8, node_export._VOID, node_export._VOID_OMEGA,
                                  node_export._VOID_CAP, node_export.SPREAD * d, node_export._VOID_SPREAD_ITERATIONS,
                                  np.random.default_rng(0))
    assert cKDTree(out).query(centre)[0] < d
    allp = np.concatenate([out, fixed])
    assert cKDTree(allp).query(allp, k=2)[0][:, 1].min() > 0.95 * d
    far = np.linalg.norm(inner - centre, axis=1) > 2.0 * d
    assert np.array_equal(out[far], inner[far])
    assert cube.contains(out).all()


def test_void_rounds_narrow_the_widest_voids_of_a_packing(packing, cube, monkeypatch):
    """The default export against the same export without the void rounds, on the same packing:
    the interior core's fill distance falls by at least 2 % and the whole set's does not rise,
    no internal pair comes closer than 0.95 d, every node is inside, the wall nodes are the same."""
    d = 2.0 * float(np.mean(packing.radius))
    with_rounds = node_export.export_nodes(cube, packing.centres, packing.radius, packing.boundary, "interior",
                                           np.random.default_rng(0))
    monkeypatch.setattr(node_export, "_VOID_ROUNDS", 0)
    without = node_export.export_nodes(cube, packing.centres, packing.radius, packing.boundary, "interior",
                                       np.random.default_rng(0))
    q1, q0 = _quality(with_rounds.points, with_rounds.kind, cube), _quality(without.points, without.kind, cube)
    assert q1["interior"]["fill_distance"] < 0.98 * q0["interior"]["fill_distance"]
    assert q1["all"]["fill_distance"] <= q0["all"]["fill_distance"]
    inner = with_rounds.points[with_rounds.kind == 0]
    assert cKDTree(inner).query(inner, k=2)[0][:, 1].min() > 0.95 * d
    assert cube.contains(inner).all()
    assert np.array_equal(with_rounds.points[with_rounds.kind == 1], without.points[without.kind == 1])


def test_export_undoes_the_void_rounds_where_their_carve_fails(packing, cube, monkeypatch):
    """Where the surface carve does not close on the void-narrowed nodes, the export writes the
    nodes as the spread left them (the same nodes as an export without the void rounds), with
    their carved surface, and the report says why."""
    from dataclasses import replace

    real, seen = node_export._retriangulated, []

    def first_fails(nodes, container, d, shift=None):
        seen.append(nodes.points)
        if len(seen) == 1:
            return replace(nodes, info={**nodes.info, "triangles": "none (a carved triangle lies off the wall)"})
        return real(nodes, container, d, shift)

    monkeypatch.setattr(node_export, "_retriangulated", first_fails)
    out = node_export.export_nodes(cube, packing.centres, packing.radius, packing.boundary, "interior",
                                   np.random.default_rng(0))
    assert len(seen) == 2 and not np.array_equal(seen[0], seen[1])
    assert out.info["triangles"] == node_export.CARVED and len(out.triangles)
    assert "void rounds undone" in out.info["interior_relaxation"]
    monkeypatch.setattr(node_export, "_retriangulated", real)
    monkeypatch.setattr(node_export, "_VOID_ROUNDS", 0)
    plain = node_export.export_nodes(cube, packing.centres, packing.radius, packing.boundary, "interior",
                                     np.random.default_rng(0))
    assert np.array_equal(out.points, plain.points) and np.array_equal(out.kind, plain.kind)


def test_export_keeps_the_void_rounds_where_neither_carve_closes(packing, cube, monkeypatch):
    """Where the carve closes neither on the void-narrowed nodes nor on the nodes before the
    rounds, both would get gmsh's mended triangles, so the export keeps the narrowed nodes."""
    from dataclasses import replace

    real, seen = node_export._retriangulated, []

    def never_closes(nodes, container, d, shift=None):
        seen.append(nodes.points)
        return replace(nodes, info={**nodes.info, "triangles": "none (a carved triangle lies off the wall)"})

    monkeypatch.setattr(node_export, "_retriangulated", never_closes)
    out = node_export.export_nodes(cube, packing.centres, packing.radius, packing.boundary, "interior",
                                   np.random.default_rng(0))
    assert len(seen) == 2 and np.array_equal(out.points, seen[0]) and not np.array_equal(seen[0], seen[1])
    assert "rounds shrinking the voids" in out.info["interior_relaxation"]
    assert "undone" not in out.info["interior_relaxation"]
    monkeypatch.setattr(node_export, "_retriangulated", real)
