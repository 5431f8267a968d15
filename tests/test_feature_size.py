"""--size auto: the wall thickness of a thin plate, the field inside thin and thick parts of a
T, the grading rate, and exactness of the field's evaluation."""

from __future__ import annotations

import numpy as np
import pytest

from packmesh import feature_size as fs
from packmesh import geometry, sizes
from packmesh.errors import InputError

T = 0.05  # plate thickness
FIN = 0.1  # thickness of the T's fin
D = 0.1  # global diameter


@pytest.fixture(scope="module")
def plate(tmp_path_factory):
    path = tmp_path_factory.mktemp("plate") / "plate.geo"
    path.write_text(f'SetFactory("OpenCASCADE");\nBox(1) = {{0, 0, 0, 1, 1, {T}}};\n')
    return geometry.load(path)


@pytest.fixture(scope="module")
def tee(tmp_path_factory):
    """A 1 x 1 x 1 block with a fin 1 long, 1 wide and FIN thick on its x = 1 face."""
    path = tmp_path_factory.mktemp("tee") / "tee.geo"
    z0 = 0.5 - FIN / 2
    path.write_text(
        'SetFactory("OpenCASCADE");\nBox(1) = {0, 0, 0, 1, 1, 1};\n'
        f"Box(2) = {{1, 0, {z0}, 1, 1, {FIN}}};\n"
        "BooleanUnion{ Volume{1}; Delete; }{ Volume{2}; Delete; }\n"
    )
    return geometry.load(path)


@pytest.fixture(scope="module")
def plate_field(plate):
    return sizes.resolve_size("auto", plate, D)


@pytest.fixture(scope="module")
def tee_field(tee):
    return fs.auto_field(tee, D)


def test_plate_thickness_comes_out_right(plate):
    wt = fs.wall_thickness(plate.wall, limit=fs.K_LAYERS * D, spacing=0.5 * D)
    face = np.abs(wt.normals[:, 2]) > 0.99  # the two big faces
    inner = face & np.all((wt.points[:, :2] > 2 * T) & (wt.points[:, :2] < 1 - 2 * T), axis=1)
    t = wt.thickness[inner]
    # the shrinking ball overestimates by about s^2 / (3 t), s <= t / 3 after resampling (the
    # low-discrepancy samples leave gaps up to about 1.3 s): within 7 %
    assert inner.sum() > 1000
    assert np.all(t >= T * (1 - 1e-9)) and np.all(t <= 1.07 * T)
    assert wt.percentiles()[50] == pytest.approx(T, rel=0.05)
    # the rim faces see the plate's length, capped at the limit
    rim = np.abs(wt.normals[:, 0]) > 0.99
    assert np.all(wt.thickness[rim] == pytest.approx(fs.K_LAYERS * D))


def test_field_inside_the_plate_holds_two_interior_layers(plate, plate_field):
    rng = np.random.default_rng(1)
    p = rng.uniform([0, 0, 0], [1, 1, T], size=(5000, 3))
    h = plate_field(p)
    a = T / fs.K_LAYERS
    assert np.all(h >= a * (1 - 1e-9))
    # h rises from t / k by g times the distance to the nearest chord source, and stays within
    # t >= 3 h: two interior layers between the boundary spheres
    assert T / h.max() >= 3.0
    assert plate_field.info["k"] == fs.K_LAYERS and plate_field.info["grading"] == fs.GRADING


def test_tee_thin_fin_is_fine_and_block_is_coarse(tee, tee_field):
    rng = np.random.default_rng(2)
    fin = rng.uniform([1.1, 0, 0.5 - FIN / 2], [2, 1, 0.5 + FIN / 2], size=(3000, 3))
    h_fin = tee_field(fin)
    a = FIN / fs.K_LAYERS
    assert np.all(h_fin >= a * (1 - 1e-9)) and FIN / h_fin.max() >= 3.0
    # the block farther from the fin than (D - a) / g (plus the fin's sampling) is at D exactly
    reach = (D - a) / fs.GRADING + 0.05
    block = rng.uniform([0, 0, 0], [1 - reach, 1, 1], size=(3000, 3))
    assert np.array_equal(tee_field(block), np.full(3000, D))
    # including next to the block's convex edges and corners: they are not thin
    edges = np.array([[0.01, 0.01, 0.5], [0.01, 0.5, 0.99], [0.01, 0.99, 0.01], [0.3, 0.01, 0.01]])
    assert np.array_equal(tee_field(edges), np.full(4, D))
    # between the two, the field grades from the fin root
    ramp = np.c_[np.linspace(1.0, 1 - reach, 20), np.full(20, 0.5), np.full(20, 0.5)]
    h_ramp = tee_field(ramp)
    assert np.all(np.diff(h_ramp) >= -1e-12) and h_ramp[0] < 1.3 * a and h_ramp[-1] == D


def test_grading_rate_holds(tee, tee_field):
    rng = np.random.default_rng(3)
    x = tee.sample(4000, rng)
    y = x + rng.normal(scale=0.05, size=x.shape)
    dh = np.abs(tee_field(x) - tee_field(y))
    assert np.all(dh <= fs.GRADING * np.linalg.norm(x - y, axis=1) * (1 + 1e-9) + 1e-15)
    # and the rate is reached somewhere: the field is not flatter than it needs to be
    assert np.max(dh / np.linalg.norm(x - y, axis=1)) > 0.5 * fs.GRADING


@pytest.mark.parametrize("listed", [True, False])
def test_evaluation_is_the_exact_minimum_over_sources(tee, tee_field, listed, monkeypatch):
    """Both compiled searches (the cells' sorted lists, and the rings where the lists would be
    too large or the point lies outside the grid) give the brute-force minimum."""
    graded = tee_field.function
    if not listed:
        monkeypatch.setattr(fs, "_MAX_LISTED", 0)
    field = fs._GradedMinimum(graded.centres, graded.sizes, fs.GRADING, D, *tee.bbox)
    assert (field.lists is not None) == listed
    rng = np.random.default_rng(4)
    outside = rng.uniform(-1.0, 3.0, size=(200, 3))
    p = np.concatenate([tee.sample(400, rng), outside])
    brute = np.minimum(D, (field.sizes[None, :] + fs.GRADING * np.linalg.norm(
        p[:, None] - field.centres[None], axis=2)).min(1))
    assert np.allclose(field(p), brute, rtol=0, atol=1e-14)
    assert np.array_equal(field(p), tee_field(p))


def test_field_is_deterministic_and_bounded(tee):
    f1, f2 = fs.auto_field(tee, D), fs.auto_field(tee, D)
    p = tee.sample(1000, np.random.default_rng(5))
    h = f1(p)
    assert np.array_equal(h, f2(p))
    assert np.all((h >= D / fs.MAX_RATIO) & (h <= D))


def test_a_thick_part_needs_no_refinement(tmp_path):
    path = tmp_path / "cube.geo"
    path.write_text('SetFactory("OpenCASCADE");\nBox(1) = {0, 0, 0, 1, 1, 1};\n')
    field = fs.auto_field(geometry.load(path), D)
    p = np.random.default_rng(6).uniform(0, 1, size=(2000, 3))
    assert np.array_equal(field(p), np.full(2000, D)) and field.info["sources"] == 0


@pytest.mark.parametrize("d", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_global_diameter_is_refused(tee, d):
    with pytest.raises(InputError, match="--size auto"):
        fs.auto_field(tee, d)


def test_with_n_the_thin_fin_keeps_its_size_and_the_block_coarsens(tee):
    """With n given, ``auto`` meets it by coarsening the thick block (up to MAX_CAP_RISE times
    the uniform spacing), not by scaling the fin's spheres: the plan's common scale stays 1 and
    the fin keeps its FIN / k, while the block's size rises above the uniform spacing."""
    from packmesh import pipeline

    n = 20000  # the fin alone holds about 8000 at FIN / k
    plan = pipeline.plan_sizes(tee, n, None, "auto", None, 0.64)
    info = plan.diameter.info
    d0 = info["uniform_diameter"]
    assert d0 < info["diameter"] <= fs.MAX_CAP_RISE * d0 * (1 + 1e-12)
    assert plan.scale == pytest.approx(1.0, abs=0.03)
    fin = np.array([[1.5, 0.5, 0.5]])
    assert plan.diameter(fin)[0] == pytest.approx(FIN / fs.K_LAYERS, rel=0.15)
    assert plan.diameter(np.array([[0.2, 0.5, 0.5]]))[0] == pytest.approx(info["diameter"])


def test_with_too_small_an_n_the_finest_sections_coarsen_first(tee):
    """With fewer spheres than the fin needs at FIN / k even with the block at the largest cap,
    the cap stays there and the floor (the finest size) rises until n is met: the common scale
    still stays 1, and the fin is at the floor."""
    from packmesh import pipeline

    plan = pipeline.plan_sizes(tee, 1500, None, "auto", None, 0.64)
    info = plan.diameter.info
    assert info["diameter"] == pytest.approx(fs.MAX_CAP_RISE * info["uniform_diameter"])
    assert info["min_size"] > FIN / fs.K_LAYERS
    assert plan.scale == pytest.approx(1.0, abs=0.03)
    assert plan.diameter(np.array([[1.5, 0.5, 0.5]]))[0] == pytest.approx(info["min_size"])


def test_the_fallback_coarsens_the_thin_sections_together(tee):
    """The same count's fallback field: the cap stays at the largest and the thin sections'
    sizes rise by one scale until n is met: the fin keeps its share of the spacings across it
    (FIN / (k scale)), the graded zone around it grows at scale times the rate, and the common
    scale of its plan stays 1."""
    from packmesh import pipeline

    fallback = pipeline.plan_sizes(tee, 1500, None, "auto", None, 0.64).diameter.fallback
    plan = pipeline.plan_sizes(tee, 1500, None, fallback, None, 0.64)
    info = plan.diameter.info
    top = fs.MAX_CAP_RISE * info["uniform_diameter"]
    assert info["diameter"] == pytest.approx(top)
    scale = info["thin_scale"]
    assert scale > 1.05
    assert info["grading"] == pytest.approx(scale * fs.GRADING)
    assert plan.scale == pytest.approx(1.0, abs=0.03)
    fin = plan.diameter(np.array([[1.5, 0.5, 0.5]]))[0]
    assert fin == pytest.approx(scale * FIN / fs.K_LAYERS, rel=0.15)
    assert plan.diameter(np.array([[0.2, 0.5, 0.5]]))[0] == pytest.approx(top)
    # where the fin meets the block the size grades at scale times the rate, not more
    x = np.column_stack([np.linspace(0.6, 0.95, 36), np.full(36, 0.5), np.full(36, 0.5)])
    h = plan.diameter(x)
    assert np.all(np.abs(np.diff(h)) <= scale * fs.GRADING * 0.01 * (1 + 1e-9))


def _corpus_file(name: str):
    from pathlib import Path

    for folder in Path(__file__).resolve().parents:
        candidate = folder / "shared" / "cad-corpus" / name
        if candidate.is_file():
            return candidate
    return None


ANGLE_BLOCK = _corpus_file("angle_block.STL")


@pytest.mark.skipif(ANGLE_BLOCK is None, reason="the CAD corpus (shared/cad-corpus) is not beside the repository")
def test_angle_block_at_too_small_an_n_is_refused_before_packing_with_the_n_that_fits():
    """At -n 1000 neither of angle_block's auto fields (the finest sections floored, or every
    thin section coarsened together) holds its slabs (about 3.4 local radii thick) without
    trapping more spheres than a run may remove: the thickness check refuses it in one line,
    naming an n above 1000 (the smaller of the two fields' counts), before any boundary sphere is
    placed; at the n it names, one of the two passes."""
    import packmesh
    from packmesh import checks, pipeline
    from packmesh.errors import GeometryError

    with pytest.raises(GeometryError) as err:
        packmesh.pack(ANGLE_BLOCK, 1000, seed=0, size="auto")
    msg = str(err.value)
    assert "\n" not in msg and "angle_block.STL" in msg and "too thin for the local sphere sizes" in msg
    suggested = int(msg.split("(-n ")[1].split(" ")[0])
    assert suggested > 1000
    container = geometry.load(ANGLE_BLOCK)
    floored = pipeline.plan_sizes(container, 1000, None, "auto", None, 0.64)
    with pytest.raises(GeometryError) as alone:
        checks.check_thickness(container, 1000, floored.boundary_radius(), np.random.default_rng(0))
    assert suggested <= alone.value.fits_n  # the smaller of the two fields' counts

    def replan(field):
        return pipeline.plan_sizes(container, suggested, None, field, None, 0.64)

    assert checks.thick_enough(container, replan("auto"), np.random.default_rng(0), replan).n == suggested


@pytest.mark.skipif(ANGLE_BLOCK is None, reason="the CAD corpus (shared/cad-corpus) is not beside the repository")
def test_angle_block_at_2000_is_held_by_the_fallback():
    """At -n 2000 the floored field leaves angle_block's thinnest slabs too thin (the floor
    rises to about the uniform spacing), and the fallback, every thin section coarsened
    together, holds them: the check hands back the fallback's plan, which meets the same n."""
    from packmesh import checks, pipeline
    from packmesh.errors import GeometryError

    container = geometry.load(ANGLE_BLOCK)

    def replan(field):
        return pipeline.plan_sizes(container, 2000, None, field, None, 0.64)

    plan = replan("auto")
    with pytest.raises(GeometryError, match="too thin"):
        checks.check_thickness(container, plan.n, plan.boundary_radius(), np.random.default_rng(0))
    held = checks.thick_enough(container, plan, np.random.default_rng(0), replan)
    assert held.diameter is plan.diameter.fallback and held.n == 2000
    assert held.diameter.info["thin_scale"] > 1.0 and held.scale == pytest.approx(1.0, abs=0.03)
