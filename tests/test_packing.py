"""The engine on small packings: converged, no overlaps above tolerance, no escapes,
densities and coordination in stated bands, and reproducible."""

import numpy as np
import pytest
from conftest import inside_bracket, inside_cube

import packmesh
from packmesh.metrics import max_overlap_rate
from packmesh.packing import OverlapSystem, SphereState, forces, growth_factor, neighbours

TOL = 2.0e-4


def test_equations():
    # eq. 5 at phi 0.64: n spheres of this radius fill 0.64 of the volume
    r = packmesh.estimate_radius(2.0, 1000)
    assert 1000 * 4 / 3 * np.pi * r**3 == pytest.approx(0.64 * 2.0)
    # eq. 1: 1 + 0.2 / lg(k + 2)
    assert growth_factor(0) == pytest.approx(1 + 0.2 / np.log10(2))
    assert growth_factor(8) == pytest.approx(1.2)


@pytest.fixture(scope="module", params=["fire", "paper"])
def cube_packing(request, geometries):
    return packmesh.pack(geometries / "cube.geo", 600, seed=1, method=request.param)


def _check(p, inside):
    rep = p.report
    assert rep["converged"]
    assert rep["max_overlap_rate"] < TOL * 1.0001
    # an independent recomputation of the largest overlap from the arrays themselves
    assert max_overlap_rate(p.centres, p.radius, p.boundary.points, p.boundary.radius) < TOL * 1.0001
    assert inside(p.centres).all()
    assert rep["n_outside"] == 0
    assert rep["n_internal"] == len(p.centres)
    assert rep["n_boundary"] == len(p.boundary)
    solid = np.sum(4 / 3 * np.pi * p.radius**3)
    assert rep["packing_density_container"] == pytest.approx(solid / rep["container_volume"])
    assert rep["packing_density"] == pytest.approx(solid / rep["envelope_volume"])
    assert rep["envelope_volume"] < rep["container_volume"]
    assert rep["mean_coordination"] == pytest.approx(p.contacts_per_sphere.mean())
    assert rep["rattler_fraction"] == pytest.approx(np.mean(p.contacts_per_sphere < 4))


def test_cube_packing_quality(cube_packing):
    _check(cube_packing, lambda x: inside_cube(x))
    rep = cube_packing.report
    # at n = 600 the walls dominate; bands measured over seeds with both methods
    assert 0.56 < rep["packing_density"] < 0.65
    assert 0.38 < rep["packing_density_container"] < 0.48
    assert rep["mean_coordination"] > 4.8
    assert rep["rattler_fraction"] < 0.15
    # internal centres sit about one radius off the faces, held by the boundary spheres
    assert inside_cube(cube_packing.centres, 0.5 * cube_packing.radius.mean()).all()


def test_bracket_packing_no_escape(geometries):
    p = packmesh.pack(geometries / "bracket.step", 600, seed=2)
    _check(p, lambda x: inside_bracket(x))
    assert 0.5 < p.report["packing_density"] < 0.65


def test_multi_volume_selection_packs_one_block(geometries):
    p = packmesh.pack(geometries / "two_blocks.geo", 300, volumes=[2], seed=3)
    _check(p, lambda x: np.all((x > [1, 0, 0]) & (x < [2, 1, 1]), axis=1))


def test_stl_packing(bracket_stl):
    p = packmesh.pack(bracket_stl, 500, seed=4)
    _check(p, lambda x: inside_bracket(x))


def test_same_seed_same_packing(geometries):
    a = packmesh.pack(geometries / "cube.geo", 200, seed=7)
    b = packmesh.pack(geometries / "cube.geo", 200, seed=7)
    c = packmesh.pack(geometries / "cube.geo", 200, seed=8)
    assert np.array_equal(a.centres, b.centres) and np.array_equal(a.radius, b.radius)
    assert not np.array_equal(a.centres, c.centres)


def test_radius_instead_of_count(geometries):
    p = packmesh.pack(geometries / "cube.geo", radius=0.08, seed=0)
    assert p.report["n_internal"] == round(0.64 / (4 / 3 * np.pi * 0.08**3))


def test_bad_parameters(geometries):
    with pytest.raises(packmesh.InputError, match="overlap rate must be in"):
        packmesh.pack(geometries / "cube.geo", 100, overlap=1.2)
    with pytest.raises(packmesh.InputError, match="at least 1"):
        packmesh.pack(geometries / "cube.geo", 0)
    with pytest.raises(packmesh.InputError, match="unknown method"):
        packmesh.pack(geometries / "cube.geo", 100, method="magic")
    with pytest.raises(packmesh.ResourceError, match="GiB of memory"):
        packmesh.pack(geometries / "cube.geo", 10**11)


def test_sphere_trapped_in_thin_fin_is_removed(tmp_path):
    # a fin 0.2 thick: wider than two boundary radii (2 x 0.068), narrower than two boundary radii
    # plus a sphere diameter, so a sphere that starts in it can never be free of overlaps
    geo = tmp_path / "fin.geo"
    geo.write_text(
        'SetFactory("OpenCASCADE");\nBox(1) = {0, 0, 0, 1, 1, 1};\nBox(2) = {1, 0.35, 0.4, 0.35, 0.3, 0.2};\n'
        "BooleanUnion(3) = { Volume{1}; Delete; }{ Volume{2}; Delete; };\n"
    )
    p = packmesh.pack(geo, 500, seed=0)
    rep = p.report
    assert rep["converged"] and rep["max_overlap_rate"] < TOL * 1.0001
    assert 1 <= rep["n_removed"] <= 10
    assert rep["n_internal"] == 500 - rep["n_removed"] == len(p.centres)
    # the rest of the packing stays jammed instead of shrinking into a gas
    assert rep["mean_coordination"] > 4.8


def _brute_force(x, r, b, rb, nb, outside, reach):
    """Forces, contact counts, molr and energy of the overlap system, pair by pair; an escaped
    centre is pushed back by the boundary spheres within ``reach`` that it is behind."""
    n = len(x)
    force, count, rates, energy = np.zeros((n, 3)), np.zeros(n, int), [0.0], 0.0
    for a in range(n):
        for c in range(a + 1, n):
            d = x[a] - x[c]
            dist, rs = np.linalg.norm(d), r[a] + r[c]
            if dist < rs:
                force[a] += (rs - dist) * d / dist
                force[c] -= (rs - dist) * d / dist
                count[[a, c]] += 1
                rates.append((rs - dist) / rs)
                energy += 0.5 * (rs - dist) ** 2
        for c in range(len(b)):
            d, rs = x[a] - b[c], r[a] + rb[c]
            if np.linalg.norm(d) > reach:
                continue
            out = d @ nb[c]
            if outside[a] and out > 0:  # one-sided: pushed back along the inward normal
                ov = rs + out
                force[a] -= nb[c] * ov
            elif np.linalg.norm(d) < rs:
                ov = rs - np.linalg.norm(d)
                force[a] += ov * d / np.linalg.norm(d)
            else:
                continue
            count[a] += 1
            rates.append(ov / rs)
            energy += 0.5 * ov**2
    return force, count, max(rates), energy


def test_force_kernel_matches_pairwise_sums():
    rng = np.random.default_rng(3)
    x = rng.uniform(0.05, 0.95, (300, 3))
    x[:3, 2] = [1.01, 1.02, 0.99]  # two centres above the lid z = 1, one just below
    r = rng.uniform(0.04, 0.06, len(x))
    g = np.linspace(0.0, 1.0, 12)
    b = np.stack(np.meshgrid(g, g, [1.0], indexing="ij"), -1).reshape(-1, 3)  # the lid
    rb = np.full(len(b), 0.05)
    nb = np.tile([0.0, 0.0, 1.0], (len(b), 1))

    def inside(p):
        return p[:, 2] < 1.0

    system = OverlapSystem.of(x, r, b, rb, 0.3, nb, inside)
    force, count, molr, energy = system.forces()
    reach = 1.3 * r.max() + rb.max()  # the boundary list's cutoff: both radii and the skin
    f_ref, c_ref, m_ref, e_ref = _brute_force(x, r, b, rb, nb, ~inside(x), reach)
    assert np.allclose(force.T, f_ref, rtol=1e-12, atol=1e-14)
    assert np.array_equal(count, c_ref)
    assert molr == pytest.approx(m_ref, rel=1e-12) and energy == pytest.approx(e_ref, rel=1e-12)
    assert count[:2].min() > 0 and molr > 1.0  # the escaped centres are held at touching depth

    # the branch-free kernels of the compiled FIRE loop give the same forces and molr
    pull = np.zeros((3, system.n))
    lists = system.lists
    w = forces.internal_pull(system.X, system.r, lists.i, lists.j, pull)
    w_b, molr_out = forces.boundary_pull(system.X, system.r, system.walls, lists.bi, lists.bj, system.escaped(), pull)
    assert np.allclose(pull.T, f_ref, rtol=1e-12, atol=1e-14)
    w = max(w, w_b)
    assert max(w / (1.0 + w), molr_out) == pytest.approx(m_ref, rel=1e-12)


def test_plugs_only_in_a_packing_that_has_come_apart():
    # a simple cubic grid of spheres just apart, except a compressed row of three in a corner
    g = np.arange(6) * 0.21
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    r = np.full(len(x), 0.1)
    x[1] = x[0] + [0.0, 0.0, 0.19]
    x[2] = x[1] + [0.0, 0.0, 0.19]
    system = OverlapSystem.of(x, r, np.zeros((0, 3)), np.zeros(0), 0.3)
    plug = system.plugs(TOL)
    assert plug is not None and list(plug) == [1]  # the middle sphere carries both overlaps
    # the same overlaps in a packing whose contacts span it: jammed, no plug
    system = OverlapSystem.of(x, np.full(len(x), 0.1055), np.zeros((0, 3)), np.zeros(0), 0.3)
    assert system.plugs(TOL) is None


def test_linked_cell_pairs_match_a_kd_tree():
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(7)
    x = rng.uniform(-1.0, 2.0, (2000, 3)) * [1.0, 0.2, 3.0]  # a flat, tall box: uneven cell counts
    b = rng.uniform(-1.0, 2.0, (700, 3))
    cutoff = 0.15
    i, j = neighbours.grid_pairs(np.ascontiguousarray(x.T), None, cutoff)
    found = {tuple(sorted(p)) for p in zip(i.tolist(), j.tolist())}
    assert len(found) == len(i)  # each pair once
    assert found == set(map(tuple, cKDTree(x).query_pairs(cutoff, output_type="ndarray").tolist()))
    i, j = neighbours.grid_pairs(np.ascontiguousarray(x.T), np.ascontiguousarray(b.T), cutoff)
    m = cKDTree(x).sparse_distance_matrix(cKDTree(b), cutoff, output_type="ndarray")
    assert set(zip(i.tolist(), j.tolist())) == set(zip(m["i"].tolist(), m["j"].tolist()))


def test_surface_grid_keeps_cells_of_the_cutoff_and_sizes_its_blocks_from_the_last_search(monkeypatch):
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(11)
    cutoff = 0.05
    inner = rng.uniform(-1.0, 1.0, (60000, 3))
    P = np.ascontiguousarray(inner.T)
    P = np.ascontiguousarray(P[:, neighbours.cell_order(P, cutoff)])  # as the spheres are stored
    sparse = rng.normal(size=(3000, 3))
    sparse /= np.linalg.norm(sparse, axis=1)[:, None]  # a surface: few of its box's cells hold points
    own = neighbours.CellGrid(np.ascontiguousarray(sparse.T), cutoff)  # 8 cells per shell point: coarse
    assert own.size > 1.4 * cutoff
    assert neighbours.CellGrid(np.ascontiguousarray(sparse.T), cutoff, points=P.shape[1]).size == cutoff
    shell = np.column_stack([np.full(30000, 0.9), rng.uniform(-1.0, 1.0, (30000, 2))])  # one face
    Q = np.ascontiguousarray(shell.T)
    grid = neighbours.CellGrid(Q, cutoff, points=P.shape[1])
    own = neighbours.CellGrid(Q, 1.5 * cutoff)
    m = cKDTree(P.T).sparse_distance_matrix(cKDTree(shell), cutoff, output_type="ndarray")
    want = set(zip(m["i"].tolist(), m["j"].tolist()))
    passes = []
    search = neighbours._grid_pairs
    monkeypatch.setattr(neighbours, "_grid_pairs", lambda *a: passes.append(1) or search(*a))
    first = grid.pairs(P, cutoff, expect=len(want))  # sized from the mean: the blocks at the face overflow
    assert set(zip(first[0].tolist(), first[1].tolist())) == want and len(first[0]) == len(want)
    assert len(passes) == 2 and grid.most > 2 * len(want) / -(-P.shape[1] // neighbours._SEARCH_BLOCK)
    again = grid.pairs(P, cutoff, expect=len(want))  # sized from the last search's fullest block
    assert len(passes) == 3 and all(np.array_equal(a, b) for a, b in zip(first, again))
    coarse = own.pairs(P, cutoff, expect=len(want))
    assert set(zip(coarse[0].tolist(), coarse[1].tolist())) == want


def test_cell_order_resort_keeps_every_sphere_its_identity():
    rng = np.random.default_rng(3)
    x = rng.uniform(0.0, 1.0, (400, 3)) * [1.0, 0.3, 2.0]
    P = np.ascontiguousarray(x.T)
    order = neighbours.cell_order(P, 0.1)
    assert np.array_equal(np.sort(order), np.arange(400))
    assert len(neighbours.cell_order(np.zeros((3, 0)), 0.1)) == 0
    # along the order the cell keys (x-major, z fastest) never decrease, ties in input order
    size, lo, dims = neighbours._layout(P, 0.1)
    c = np.clip(np.floor((P - lo[:, None]) / size).astype(np.int64), 1, dims[:, None] - 2)
    keys = (c[0] * dims[1] + c[1]) * dims[2] + c[2]
    assert np.array_equal(order, np.argsort(keys, kind="stable"))
    # a grid built on the sorted points visits them in memory order
    assert np.array_equal(neighbours.CellGrid(np.ascontiguousarray(P[:, order]), 0.1).order, np.arange(400))

    # every per-sphere array of the state follows a permutation and a removal
    state = SphereState(x, np.full(400, 0.05))
    v = state.register("v", np.arange(1200.0).reshape(3, 400))
    state.permute(order)
    assert np.array_equal(state.X.T, x[state.ids]) and np.array_equal(state.ids, order)
    assert np.array_equal(state["v"], v[:, state.ids]) and state.X.flags.c_contiguous
    state.remove(np.array([0, 7]))
    assert state.n == 398 and len(state.r) == 398 and state["v"].shape == (3, 398)
    assert np.array_equal(state.X.T, x[state.ids]) and np.array_equal(state["v"], v[:, state.ids])
    assert set(order[[0, 7]]).isdisjoint(state.ids)

def test_method_given_in_the_parameters_runs(geometries):
    # pack(method=...) overrides params.method only when given
    params = packmesh.PackingParameters(method="paper")
    a = packmesh.pack(geometries / "cube.geo", 100, seed=5, params=params)
    b = packmesh.pack(geometries / "cube.geo", 100, seed=5, method="paper")
    assert a.report["method"] == a.report["parameters"]["method"] == "paper"
    assert np.array_equal(a.centres, b.centres) and a.report["iterations"] == b.report["iterations"]
    c = packmesh.pack(geometries / "cube.geo", 100, seed=5, method="fire", params=params)
    assert c.report["method"] == "fire" and c.report["iterations"] != a.report["iterations"]


def test_container_sample_is_inside_and_honours_exclude(geometries):
    cube = packmesh.load_geometry(geometries / "cube.geo")

    def left(p):
        return p[:, 0] < 0.5

    p = cube.sample(3000, np.random.default_rng(4), exclude=left)
    assert p.shape == (3000, 3) and inside_cube(p).all() and not left(p).any()
    assert np.array_equal(p, cube.sample(3000, np.random.default_rng(4), exclude=left))
    # uniform: each octant of the kept half holds about a quarter of the points
    octant = (p[:, 1] < 0.5).astype(int) + 2 * (p[:, 2] < 0.5)
    assert np.all(np.abs(np.bincount(octant, minlength=4) / 3000 - 0.25) < 0.03)
