"""The thickness check before packing: slabs between facing walls too close for the spheres are
refused with the radius and n that fit; wedges, whose walls push spheres out, are not."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

import packmesh
from packmesh import checks, pipeline
from packmesh.errors import GeometryError


def _geo(tmp_path, name: str, body: str):
    path = tmp_path / f"{name}.geo"
    path.write_text('SetFactory("OpenCASCADE");\n' + body)
    return packmesh.load_geometry(path)


@pytest.fixture(scope="module")
def plate(tmp_path_factory):
    """A 1 x 1 x 0.1 plate."""
    return _geo(tmp_path_factory.mktemp("plate"), "plate", "Box(1) = {0, 0, 0, 1, 1, 0.1};\n")


def _radius(container, n: int) -> float:
    return pipeline.plan_sizes(container, n, None, None, None, 0.64).boundary_radius()


def test_a_plate_thinner_than_the_slab_bound_is_refused_and_the_n_that_fits_passes(plate):
    rng = np.random.default_rng(0)
    n = 500
    r = _radius(plate, n)
    assert 0.1 / r < checks._SLAB_RADII  # the plate is thinner than the bound at this n
    with pytest.raises(GeometryError, match="too thin for spheres") as exc:
        checks.check_thickness(plate, n, r, rng)
    msg = str(exc.value)
    assert "\n" not in msg and plate.source.name in msg
    assert float(re.search(r"about ([0-9.e-]+) apart", msg).group(1)) == pytest.approx(0.1, rel=0.05)
    n_fit = int(re.search(r"-n (\d+) or more", msg).group(1))
    r_fit = float(re.search(r"radius ([0-9.e-]+) or less", msg).group(1))
    assert 0.1 / r_fit >= checks._FIT_RADII * 0.99  # the suggested spheres clear the plate
    assert n_fit > n
    checks.check_thickness(plate, n_fit, _radius(plate, n_fit), rng)  # and pass the check


def test_a_plate_thicker_than_the_bound_passes(plate):
    n = math.ceil(2000 * (_radius(plate, 2000) * checks._SLAB_RADII * 1.1 / 0.1) ** 3)
    assert 0.1 / _radius(plate, n) > checks._SLAB_RADII
    checks.check_thickness(plate, n, _radius(plate, n), np.random.default_rng(0))


def test_wedge_walls_do_not_count_as_facing(tmp_path):
    """A prism whose cross-section is a trapezoid with 70 degree base corners: near them it is
    thin along the normal, but the walls there are 110 degrees apart, not facing, so they push a
    sphere out of the corner and nothing is a trapping slab."""
    top = 0.5 / math.tan(math.radians(70.0))
    prism = _geo(tmp_path, "wedge", (
        f"Point(1) = {{0, 0, 0}}; Point(2) = {{1, 0, 0}};\n"
        f"Point(3) = {{{1 - top}, 0.5, 0}}; Point(4) = {{{top}, 0.5, 0}};\n"
        "Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4}; Line(4) = {4, 1};\n"
        "Curve Loop(1) = {1, 2, 3, 4}; Plane Surface(1) = {1};\n"
        "Extrude {0, 0, 1} { Surface{1}; }\n"))
    r = 0.04
    t, a, p, facing = checks.local_thickness(prism, checks._SLAB_RADII * r, np.random.default_rng(0))
    assert np.isfinite(t).sum() > 50  # thin near the acute corners...
    assert not facing.any()  # ...but not between facing walls
    assert checks.trapped_share(t, a, facing, r, prism.volume) == 0.0
    checks.check_thickness(prism, 1000, r, np.random.default_rng(0))


def test_trapped_share_counts_the_gap_between_the_wall_layers(plate):
    """On the plate (3.1 r_b thick) the share is the gap between the two layers (0.1 - 2 sqrt(2/3) r_b thick)
    over the region the spheres are seeded in, to within the samples' noise."""
    r = 0.032
    t, a, p, facing = checks.local_thickness(plate, checks._FIT_RADII * r, np.random.default_rng(0))
    share = checks.trapped_share(t, a, facing, r, plate.volume)
    depth = math.sqrt(2.0 / 3.0) * r
    faces = 2 * 1.0  # the two large faces; the rim's samples see the 1 x 1 plate across
    gap = 0.1 - 2 * depth
    seeding = plate.volume - faces * depth - 4 * 0.1 * min(depth, 0.5)
    assert share == pytest.approx(gap * 1.0 / seeding, rel=0.1)


def test_against_a_smooth_wall_a_slab_needs_a_diameter_and_the_spheres_wall_names_it(plate):
    rng = np.random.default_rng(0)
    n = 60
    r = _radius(plate, n)
    assert 2.0 * r > 0.1  # wider than the plate
    with pytest.raises(GeometryError, match="between the smooth walls") as exc:
        checks.check_thickness(plate, n, r, rng, smooth=True)
    msg = str(exc.value)
    assert "\n" not in msg and "--wall smooth" not in msg
    n_fit = int(re.search(r"-n (\d+) or more", msg).group(1))
    assert 0.1 / _radius(plate, n_fit) >= checks._SMOOTH_FIT_RADII * 0.99
    result = packmesh.pack(plate, n_fit, seed=0, wall="smooth")  # packs there: one layer across
    assert result.report["converged"] and result.report["n_outside"] == 0
    assert np.all(np.abs(result.centres[:, 2] - 0.05) <= 0.05 - 0.99 * result.radius)
    # 500 spheres do not fit between the wall layers, but do against the smooth wall
    r = _radius(plate, 500)
    checks.check_thickness(plate, 500, r, rng, smooth=True)
    with pytest.raises(GeometryError, match="--wall smooth .no wall layers. holds these spheres"):
        checks.check_thickness(plate, 500, r, rng)
    with pytest.raises(GeometryError) as exc:  # 60 fit neither: the spheres wall names no smooth wall
        checks.check_thickness(plate, 60, _radius(plate, 60), rng)
    assert "--wall smooth" not in str(exc.value)
