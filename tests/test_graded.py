"""Graded and polydisperse packings end to end: count and scale, boundary spheres that follow
the field, the rule that keeps the smallest sphere inside, the checks, the metrics, the CLI."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import fcc_lattice, inside_cube

import packmesh
from packmesh import boundary, checks, sizes, sizing
from packmesh.boundary_nodes import independent_set, nearest_neighbour_distance
from packmesh.cli import main
from packmesh.distributions import parse_psd
from packmesh.errors import GeometryError, InputError
from packmesh.metrics import sizes as size_metrics


@pytest.fixture(scope="module")
def cube(geometries):
    return packmesh.load_geometry(geometries / "cube.geo")


@pytest.fixture(scope="module")
def cylinder(tmp_path_factory):
    geo = tmp_path_factory.mktemp("cyl") / "cylinder.geo"
    geo.write_text('SetFactory("OpenCASCADE");\nCylinder(1) = {0, 0, 0, 0, 0, 1, 0.5};\n')
    return geo


def _usage(argv) -> int:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    return exc.value.code


# --- specs, combinations, count -------------------------------------------------------------


@pytest.mark.parametrize("args, message", [
    (["--size", "x +"], "--size"),
    (["--size", "__import__('os').system('touch MARKER')"], "--size"),
    (["--size", "-0.1"], "positive"),
    (["--size", "sqrt(x"], "--size"),
    (["--size", "open(x)"], "open"),
    (["--psd", "gamma:1,2"], "unknown distribution"),
    (["--psd", "lognormal:0.1"], "--psd"),
    (["--psd", "uniform:0.2,0.1"], "--psd"),
    (["--psd", "uniform:0.01,1"], "exceeds"),
    (["--psd", "discrete:"], "--psd"),
    (["--psd", "sieve:no-such-file.csv"], "no-such-file.csv"),
])
def test_bad_spec_is_a_one_line_usage_error(geometries, tmp_path, capsys, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "x.npz"
    assert _usage(["pack", str(geometries / "cube.geo"), "-n", "100", "-o", str(out), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert message in err, err
    assert list(tmp_path.iterdir()) == []  # no output, and the expression ran nothing


def test_combination_rules(geometries, cube, capsys):
    cubefile = str(geometries / "cube.geo")
    assert _usage(["pack", cubefile, "--radius", "0.05", "--size", "0.1"]) == 2
    assert "--radius sets the size of equal spheres" in capsys.readouterr().err
    assert _usage(["pack", cubefile, "--radius", "0.05", "--psd", "uniform:0.05,0.1"]) == 2
    capsys.readouterr()
    with pytest.raises(InputError, match="not both"):
        packmesh.pack(cube, radius=0.05, size=0.1)
    with pytest.raises(InputError, match="not both"):
        packmesh.pack(cube, radius=0.05, psd="uniform:0.05,0.1")
    with pytest.raises(InputError, match="auto needs n"):
        packmesh.pack(cube, size="auto")
    assert main(["pack", cubefile, "--size", "auto", "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "auto needs n" in err


def test_count_and_scale_follow_eq5_generalised(cube):
    """n from a linear field f = a + b x (diameters) against the exact integral of
    phi / (pi f^3 / 6), and the scale at a given n that gives back that count."""
    a, b, phi = 0.04, 0.12, 0.64
    exact = phi * (a**-2 - (a + b) ** -2) / (2.0 * b) / (math.pi / 6.0)
    field = sizes.resolve_size(f"{a} + {b} * x", cube, 0.1)
    plan = sizing.make_plan(cube, None, field, None, phi, field.spec, None)
    assert plan.n_estimated and plan.scale == 1.0
    assert plan.n == pytest.approx(exact, rel=0.01)
    with_n = sizing.make_plan(cube, round(exact / 8), field, None, phi, field.spec, None)
    assert with_n.scale == pytest.approx(2.0, rel=0.01)  # an eighth of the spheres: twice the size
    psd = parse_psd("uniform:0.05,0.1")
    plan = sizing.make_plan(cube, None, None, psd, phi, None, psd.spec)
    bound = phi + plan.phi_increase
    assert plan.n == pytest.approx(bound / (math.pi / 6.0 * psd.moment(3)), rel=0.01)
    assert 0.0 < plan.phi_increase < 0.05  # Desmond & Weeks: a narrow distribution packs a little denser


# --- boundary spheres that follow the field ------------------------------------------------


def _slab_ratio(points, ratio, edges):
    which = np.digitize(points[:, 0], edges) - 1
    return [float(np.median(ratio[which == k])) for k in range(len(edges) - 1)]


def test_gmsh_boundary_follows_a_graded_field(cube):
    """A 4:1 radius along x: the spacing over the local target is within 0.85-1.1 in every
    slab, each sphere has the local radius, and the layer passes the coverage check."""
    def rb(p):
        return 0.015 + 0.045 * p[:, 0]

    b = boundary.make_boundary(cube, rb, 0.5)
    assert b.method == "gmsh surface mesh"
    assert np.allclose(b.radius, rb(b.points))
    ratio = nearest_neighbour_distance(b.points) / boundary.target_spacing(rb(b.points), 0.5)
    slabs = _slab_ratio(b.points, ratio, np.linspace(0.0, 1.0, 5))
    assert all(0.85 < m < 1.1 for m in slabs), slabs
    assert boundary.estimate_count(cube, rb, 0.5) == pytest.approx(len(b), rel=0.25)


def test_sampled_boundary_follows_a_graded_field(cube):
    def rb(p):
        return 0.015 + 0.045 * p[:, 0]

    def d(p):
        return boundary.target_spacing(rb(p), 0.5)

    b = boundary.check_coverage(cube, boundary.sample_surface(cube, rb, d, np.random.default_rng(3)), d)
    ratio = nearest_neighbour_distance(b.points) / d(b.points)
    slabs = _slab_ratio(b.points, ratio, np.linspace(0.0, 1.0, 5))
    assert all(0.85 < m < 1.15 for m in slabs), slabs
    assert np.allclose(b.radius, rb(b.points))


def test_sampled_boundary_covers_long_triangles_across_a_graded_field(tmp_path, monkeypatch):
    """An STL cube of 12 triangles, each spanning the whole 10:1 field: sampled at their
    centroids' spacing they leave a hole at the fine end; sampled at the finest spacing a
    triangle meets (what the boundary falls back to), none."""
    from conftest import box_surface

    corners, tri = box_surface((0, 0, 0), (1, 1, 1))
    lines = ["solid cube"]
    for t in tri:
        lines += ["facet normal 0 0 0", "outer loop", *[f"vertex {' '.join(map(str, corners[k]))}" for k in t],
                  "endloop", "endfacet"]
    stl = tmp_path / "cube.stl"
    stl.write_text("\n".join(lines + ["endsolid cube"]) + "\n")
    cube = packmesh.geometry.load(stl)

    def rb(p):
        return 0.02 + 0.18 * p[:, 0]

    def d(p):
        return boundary.target_spacing(rb(p), 0.5)

    with pytest.raises(GeometryError, match="leave a hole"):
        boundary.check_coverage(cube, boundary.sample_surface(cube, rb, d, np.random.default_rng(3)), d)
    b = boundary.check_coverage(cube, boundary.sample_surface(cube, rb, d, np.random.default_rng(3), spanned=True), d)
    fine = b.points[:, 0] < 0.1
    ratio = nearest_neighbour_distance(b.points) / d(b.points)
    assert 0.8 < np.median(ratio[fine]) < 1.2

    def failed(*args, **kwargs):
        raise GeometryError(f"{stl}: the gmsh surface mesh failed")

    monkeypatch.setattr(boundary, "_meshed_boundary", failed)  # the boundary falls back to both samples in turn
    placed = boundary.place_boundary(cube, rb, 0.5, np.random.default_rng(3))
    assert placed.method.startswith(boundary.SPANNED_METHOD) and "gmsh surface mesh failed" in placed.method
    boundary.check_coverage(cube, placed, d)


def test_independent_set_with_local_exclusion():
    """Per-point exclusion distances: kept points are never closer than the mean of their two
    distances, and every dropped point has a kept one within its own."""
    rng = np.random.default_rng(0)
    p = rng.random((4000, 3)) * [1.0, 1.0, 0.0]
    delta = 0.01 + 0.05 * p[:, 0]
    keep = independent_set(p, rng.random(len(p)), delta)
    k = p[keep]
    d = np.linalg.norm(k[:, None] - k[None], axis=2)
    np.fill_diagonal(d, np.inf)
    assert np.all(d >= 0.5 * (delta[keep][:, None] + delta[keep][None]) - 1e-12)
    dropped = np.setdiff1d(np.arange(len(p)), keep)
    dd = np.linalg.norm(p[dropped][:, None] - k[None], axis=2)
    assert np.all(np.any(dd < 0.5 * (delta[dropped][:, None] + delta[keep][None]), axis=1))


def _wall_gap(container, walls, m: int = 20000) -> np.ndarray:
    """(m,) distance from random wall points to the nearest boundary centre."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(1)
    wall = container.wall.corners
    t = rng.integers(len(wall), size=m)
    u, v = rng.random((2, m))
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    pts = wall[t, 0] + u[:, None] * (wall[t, 1] - wall[t, 0]) + v[:, None] * (wall[t, 2] - wall[t, 0])
    return cKDTree(walls.points).query(pts)[0]


def test_smallest_sphere_cannot_pass_the_boundary_layer(cube):
    """The rule for a distribution: every wall point lies within r_b + r_min of a boundary
    centre (checked on random wall points, finer than the check's samples), so a sphere of the
    smallest radius cannot put its centre on the wall; a layer that leaves wider openings is
    refused for small spheres and accepted for spheres as large as the boundary ones."""
    r = 0.04
    b = boundary.make_boundary(cube, r, 0.5, passing=0.5)
    assert np.all(_wall_gap(cube, b) - r < 0.5 * r)
    loose = boundary.make_boundary(cube, r, 0.04)  # spacing 1.92 r: openings near 0.2 r
    boundary.check_coverage(cube, loose, boundary.target_spacing(r, 0.04))
    with pytest.raises(GeometryError, match="leave a hole"):
        boundary.check_coverage(cube, loose, boundary.target_spacing(r, 0.04), passing=0.1)


# --- checks -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def plate(tmp_path_factory):
    geo = tmp_path_factory.mktemp("plate") / "plate.geo"
    geo.write_text('SetFactory("OpenCASCADE");\nBox(1) = {0, 0, 0, 1, 1, 0.06};\n')
    return packmesh.load_geometry(geo)


def test_thickness_precheck_uses_the_local_size(plate):
    """A 0.06 plate: refused for equal spheres of radius 0.03 and for a field of that radius,
    accepted for a field of radius 0.012 (five across)."""
    rng = np.random.default_rng(0)
    with pytest.raises(GeometryError, match="too thin for spheres of radius 0.03"):
        checks.check_thickness(plate, 1000, 0.03, rng)
    with pytest.raises(GeometryError, match="local sphere sizes"):
        checks.check_thickness(plate, 1000, lambda p: np.full(len(p), 0.03), rng)
    checks.check_thickness(plate, 1000, lambda p: 0.012 + 0.0 * p[:, 0], rng)


def test_density_bound_for_distributions(cube):
    """Equal spheres keep the 0.75 bound; a distribution allows Desmond & Weeks' rise."""
    x = np.array([[0.5, 0.5, 0.5]])
    checks.check_result(cube, x, 0.74)
    with pytest.raises(packmesh.errors.PackingError, match="0.75 equal spheres"):
        checks.check_result(cube, x, 0.76)
    rise = sizing.rcp_increase(parse_psd("lognormal:0.05,0.45"))
    assert 0.02 < rise < 0.06
    checks.check_result(cube, x, 0.75 + 0.9 * rise, rise)
    with pytest.raises(packmesh.errors.PackingError, match="this size distribution"):
        checks.check_result(cube, x, 0.76 + rise, rise)


# --- metrics ------------------------------------------------------------------------------


def test_grading_metrics_on_a_lattice():
    """On an FCC lattice of spacing s: nearest distance over target s is 1, the local mesh
    ratio of interior nodes is the lattice's 1/sqrt(2), and a linear target of slope 0.1 is a
    requested grading rate of 0.1."""
    p = fcc_lattice(6, 1.0)
    s = 1.0 / math.sqrt(2.0)
    ratio = size_metrics.spacing_over_target(p, np.full(len(p), s))
    assert np.allclose(ratio, 1.0)
    inner = np.all((p > 1.0) & (p < 4.5), axis=1)
    assert np.allclose(size_metrics.local_mesh_ratio(p)[inner], s, atol=1e-6)
    rate = size_metrics.grading_rate(p, 0.1 * p[:, 0])
    assert rate.max() <= 0.1 + 1e-12 and np.median(rate) > 0.03
    rep = size_metrics.grading_report(p, np.full(len(p), s), np.full(len(p), s / 2))
    assert rep["spacing_over_target"]["median"] == pytest.approx(1.0)
    assert rep["grading_rate_achieved"]["q95"] == pytest.approx(0.0, abs=1e-9)


def test_distribution_report_of_an_exact_sample():
    psd = parse_psd("lognormal:0.05,0.3")
    d = psd.ppf((np.arange(4000) + 0.5) / 4000)
    rep = size_metrics.distribution_report(psd, d, relative=False)
    assert rep["ks_distance"] < 1e-3
    assert np.allclose(rep["achieved_by_number"], rep["requested_by_number"], rtol=2e-3)
    assert np.allclose(rep["achieved_by_volume"], rep["requested_by_volume"], rtol=1e-2)
    assert rep["requested_by_volume"][2] > rep["requested_by_number"][2]  # the volume median is larger


# --- outputs of an equal-sphere run ----------------------------------------------------------


def test_target_size_in_every_output(geometries, tmp_path, capsys):
    out = tmp_path / "a.npz"
    assert main(["pack", str(geometries / "cube.geo"), "-n", "150", "-o", str(out), "--quiet",
                 "--report", str(tmp_path / "a.json")]) == 0
    capsys.readouterr()
    cloud = packmesh.read_npz(out)
    assert np.allclose(cloud["target_size"], 2.0 * cloud["radius"])
    rep = json.loads((tmp_path / "a.json").read_text())
    assert "size_spec" not in rep  # an equal-sphere run reports as before
    assert main(["pack", str(geometries / "cube.geo"), "-n", "150", "-o", str(tmp_path / "a.csv"), "--quiet"]) == 0
    assert (tmp_path / "a.csv").read_text().splitlines()[0].endswith(",target_size")
    assert inside_cube(cloud["points"][cloud["kind"] == 0]).all()


# --- graded and polydisperse packings (the engine's shape and field) ------------------------------


def _packed_well(p, inside):
    rep = p.report
    assert rep["converged"] and rep["n_outside"] == 0
    assert inside(p.centres).all()
    assert rep["max_overlap_rate"] < 2.0e-4 * 1.0001


@pytest.fixture(scope="module")
def linear(cube):
    """A 5:1 linear field of diameters along x, n estimated from it."""
    return packmesh.pack(cube, size="0.03 + 0.12 * x", seed=0)


def test_graded_spacing_follows_the_field_in_slabs(linear):
    """In five slabs along x the median nearest-neighbour distance over the field's local
    diameter (at the final scale) is within 0.9-1.1, the number of spheres per slab follows
    the integral of f^-3 within 15 %, the estimated n holds the sizes within 4 % (scale), and
    the grading rate produced is within 30 % of the one the field asks."""
    p, rep = linear, linear.report
    _packed_well(p, inside_cube)
    assert rep["n_estimated"] == rep["n_requested"] and rep["size_spec"] == "0.03 + 0.12 * x"
    assert abs(rep["scale"] - 1.0) < 0.04
    f = rep["scale"] * (0.03 + 0.12 * p.centres[:, 0])
    nn = nearest_neighbour_distance(p.centres)
    edges = np.linspace(0.0, 1.0, 6)
    which = np.clip(np.digitize(p.centres[:, 0], edges) - 1, 0, 4)
    # spheres expected per slab: the density 1 / f^3 integrated over the slab, on the same share
    mids = np.linspace(0.0, 1.0, 2001)
    dens = (0.03 + 0.12 * mids) ** -3.0
    for k in range(5):
        m = which == k
        ratio = float(np.median(nn[m] / f[m]))
        assert 0.9 < ratio < 1.1, (k, ratio)
    inner = (which >= 1) & (which <= 3)  # the end slabs lose spheres to the walls
    share = np.array([dens[(mids >= edges[k]) & (mids < edges[k + 1])].sum() for k in (1, 2, 3)])
    got = np.array([np.count_nonzero(which == k) for k in (1, 2, 3)])
    assert np.allclose(got / got.sum(), share / share.sum(), rtol=0.15)
    assert inner.any()
    g = rep["grading"]
    assert 0.95 < g["spacing_over_target"]["median"] < 1.05
    assert g["grading_rate_achieved"]["median"] == pytest.approx(g["grading_rate_requested"]["median"], rel=0.3)
    assert 0.5 < g["local_mesh_ratio"]["median"] < 1.5


def test_ten_to_one_graded_converges_with_no_escape(cube):
    p = packmesh.pack(cube, 2000, size="0.01 + 0.09 * x", seed=1)
    _packed_well(p, inside_cube)
    target = p.cloud()["target_size"][: len(p.centres)]
    assert target.max() / target.min() > 6.0  # the spheres really span the field


@pytest.mark.parametrize("where", ["cube", "cylinder"])
def test_ten_to_one_distribution_stays_inside(cube, cylinder, where):
    """A 10:1 uniform distribution of diameters: converged, no centre outside (the boundary
    rule: r_b = min(median, 4 r_min), openings below r_min), by an analytic inside test too."""
    container = cube if where == "cube" else packmesh.load_geometry(cylinder)
    p = packmesh.pack(container, 800, psd="uniform:0.01,0.1", seed=2)
    if where == "cube":
        inside = inside_cube
    else:
        def inside(x):
            return (np.hypot(x[:, 0], x[:, 1]) < 0.5) & (x[:, 2] > 0) & (x[:, 2] < 1)
    _packed_well(p, inside)
    assert np.max(p.radius) / np.min(p.radius) > 7.0
    assert np.allclose(p.boundary.radius, p.boundary.radius[0])
    # the smallest sphere of the packing cannot reach the wall between the boundary spheres
    assert np.all(_wall_gap(container, p.boundary) - p.boundary.radius[0] < np.min(p.radius))


def test_distribution_is_reproduced(cube):
    """A lognormal without n: the n spheres' diameters are the requested distribution (the
    Kolmogorov-Smirnov distance below 1.63 / sqrt(n), the 1 % level of a sample of n; the
    stratified draw makes it far smaller), quantiles by number and volume within 3 %, the final
    scale within 4 % of 1, and the bulk density within 0.03 of Desmond & Weeks' estimate."""
    from packmesh.distributions import rcp_density_estimate

    psd = parse_psd("lognormal:0.06,0.3")
    p = packmesh.pack(cube, psd=psd, seed=3)
    rep = p.report
    _packed_well(p, inside_cube)
    d = rep["distribution"]
    assert d["n"] == len(p.centres) == rep["n_estimated"] - rep["n_removed"]
    assert d["ks_distance"] < 1.63 / math.sqrt(d["n"])
    assert np.allclose(d["achieved_by_number"], d["requested_by_number"], rtol=0.03)
    assert np.allclose(d["achieved_by_volume"], d["requested_by_volume"], rtol=0.03)
    assert abs(rep["scale"] - 1.0) < 0.04
    assert abs(rep["packing_density_bulk"] - rcp_density_estimate(psd)) < 0.03


def test_size_and_distribution_combine(cube):
    """size and psd together: each sphere's diameter over the field there (at the final scale)
    follows the distribution over its median."""
    psd = parse_psd("uniform:0.5,1.5")
    p = packmesh.pack(cube, 1200, size="0.05 + 0.1 * x", psd=psd, seed=4)
    _packed_well(p, inside_cube)
    rep = p.report
    xi = 2.0 * p.radius / (rep["scale"] * (0.05 + 0.1 * p.centres[:, 0]))
    assert np.median(xi) == pytest.approx(1.0, rel=0.05)
    assert rep["distribution"]["ks_distance"] < 1.63 / math.sqrt(len(xi))
    assert {"size_spec", "psd_spec", "scale", "n_estimated", "grading", "distribution"} <= set(rep)


def test_cli_graded_and_polydisperse_with_tetra_and_quality(geometries, tmp_path, capsys):
    """The CLI with --size and with --psd: summary rows, report entries, target_size in the
    npz; packmesh tetra and packmesh quality on both sets."""
    cubefile = str(geometries / "cube.geo")
    runs = (("graded", ["--size", "0.06 + 0.12 * x"]), ("poly", ["-n", "500", "--psd", "uniform:0.05,0.15"]))
    for name, args in runs:
        out = tmp_path / f"{name}.npz"
        assert main(["pack", cubefile, *args, "-o", str(out), "--report", str(tmp_path / f"{name}.json"),
                     "--quiet"]) == 0
        summary = capsys.readouterr().out
        assert "size / psd" in summary and "final scale" in summary
        rep = json.loads((tmp_path / f"{name}.json").read_text())
        assert rep["n_outside"] == 0 and rep["converged"]
        cloud = packmesh.read_npz(out)
        inner = cloud["kind"] == 0
        assert np.allclose(cloud["target_size"][inner], 2.0 * cloud["radius"][inner], rtol=0.05)
        assert main(["tetra", str(out), "-o", str(tmp_path / f"{name}.msh"), "--report",
                     str(tmp_path / f"{name}-tet.json")]) == 0
        tet = json.loads((tmp_path / f"{name}-tet.json").read_text())
        assert abs(tet["volume_error"]) < 0.02 and tet["n_nodes_used"] == tet["n_nodes"]
        capsys.readouterr()
        assert main(["quality", str(out), "--report", str(tmp_path / f"{name}-q.json"), "--samples", "20000"]) == 0
        q = json.loads((tmp_path / f"{name}-q.json").read_text())
        assert q["nodes"]["all"]["mesh_ratio"] > 0
        assert q["n_boundary"] == rep["nodes"]["n_boundary"] == rep["n_boundary"]  # the spheres: wall
        capsys.readouterr()
    assert "n_estimated" in json.loads((tmp_path / "graded.json").read_text())


def test_example_graded_section(tmp_path, capsys):
    import runpy

    main_ = runpy.run_path(str(Path(__file__).resolve().parent.parent / "examples" / "graded_section.py"))["main"]
    out = main_(["--out", str(tmp_path), "--n", "600", "--size", "0.05 + 0.1 * x"])
    assert (tmp_path / "graded.png").read_bytes()[:4] == b"\x89PNG"
    assert out["report"]["converged"] and len(out["slabs"]) == 5
    assert "nn/target" in capsys.readouterr().out


def test_same_seed_same_graded_polydisperse_packing(cube, tmp_path):
    """Seeding, the drawn sizes and the engine all flow from the one seed."""
    def run(seed):
        p = packmesh.pack(cube, 300, size="0.05 + 0.1 * x", psd="uniform:0.7,1.3", seed=seed)
        p.write(tmp_path / f"{seed}-{len(list(tmp_path.iterdir()))}.npz")
        return p

    a, b, c = run(7), run(7), run(8)
    assert np.array_equal(a.centres, b.centres) and np.array_equal(a.radius, b.radius)
    assert not np.array_equal(a.radius, c.radius)
    first, second = sorted(tmp_path.glob("7-*.npz"))
    assert first.read_bytes() == second.read_bytes()


@pytest.mark.parametrize("over", [1.5, 10.0])
def test_trim_scale_cuts_a_small_overshoot_and_leaves_a_large_one(over):
    """Two spheres in the field g = 1 + x overlapping at ``over`` times molr_tol: a cut of the
    scale below fire_bracket resolves 1.5 times (molr below the tolerance, the centres where they
    were, the radii still the field's there); 10 times needs a larger cut, and the state is left
    exactly as it was."""
    from packmesh.packing import PackingParameters
    from packmesh.packing.relax import trim_scale
    from packmesh.packing.run import Run
    from packmesh.packing.state import SphereState
    from packmesh.packing.system import OverlapSystem, make_walls

    p = PackingParameters()
    s, q = 0.1, over * p.molr_tol
    d = 2.0 * s * (1.0 - q) / (1.0 - s * (1.0 - q))  # the gap at which r0 + r1 = s (2 + d) overlap at rate q
    field = lambda x: 1.0 + x[:, 0]  # noqa: E731
    state = SphereState(np.array([[0.0, 0.0, 0.0], [d, 0.0, 0.0]]), np.ones(2), s, field)
    system = OverlapSystem(state, make_walls(np.zeros((0, 3)), np.zeros(0), None), p.skin)
    molr = system.forces()[2]
    assert molr == pytest.approx(q, rel=1e-9)
    X, r = system.X.copy(), system.r.copy()
    got = trim_scale(system, Run(p, 1.0, None), molr)
    assert np.array_equal(system.X, X)
    np.testing.assert_allclose(system.r, state.scale * field(X.T), rtol=1e-15)
    if over < 2.0:
        assert got < p.molr_tol and system.forces()[2] == got
        assert s * (1.0 - p.fire_bracket) <= state.scale < s
    else:
        assert got == molr and state.scale == s and np.array_equal(system.r, r)
