"""Structure metrics on configurations whose answer is known: lattices."""

import numpy as np
import pytest
from conftest import fcc_lattice

from packmesh import metrics


def test_rdf_of_fcc_lattice():
    a, cells = 1.0, 10
    x = fcc_lattice(cells, a)
    rho = 4 / a**3
    r_max = 1.2 * a
    ref = np.all((x > r_max) & (x < cells * a - r_max - a), axis=1)
    r, g = metrics.radial_distribution(x, ref, rho, r_max, bins=240)
    dr = r[1] - r[0]
    shell = rho * g * 4 * np.pi * r**2 * dr
    nn = a / np.sqrt(2)
    # 12 nearest neighbours at a / sqrt(2), then 6 at a, and nothing in between
    assert shell[np.abs(r - nn) < 0.05].sum() == pytest.approx(12, abs=0.05)
    assert shell[np.abs(r - a) < 0.05].sum() == pytest.approx(6, abs=0.05)
    assert shell[(r > nn + 0.05) & (r < a - 0.05)].sum() == 0
    assert r[np.argmax(g)] == pytest.approx(nn, abs=dr)


def test_coordination_histogram():
    h = metrics.coordination_histogram(np.array([0, 4, 6, 6, 12]))
    assert h.tolist() == [1, 0, 0, 0, 1, 0, 2, 0, 0, 0, 0, 0, 1]


def test_wall_profile_of_simple_cubic_lattice():
    # spheres of diameter 1 on a simple cubic lattice filling [0, 6]^3; walls are the box faces
    L = 6
    g = np.arange(L) + 0.5
    centres = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    radius = np.full(len(centres), 0.5)
    s = np.linspace(0, L, 121)
    u, v = [m.ravel() for m in np.meshgrid(s, s)]
    faces = []
    for k in range(3):
        for c in (0.0, L):
            f = np.zeros((len(u), 3))
            f[:, k] = c
            f[:, (k + 1) % 3], f[:, (k + 2) % 3] = u, v
            faces.append(f)
    walls = np.concatenate(faces)
    # random sample points: a grid aligned with the lattice would bias the quadrature
    pts = np.random.default_rng(0).uniform(0, L, size=(150_000, 3))
    lattice = metrics.Lattice(pts, L**3 / len(pts))
    d, phi = metrics.wall_density_profile(lattice, centres, radius, walls, bin_width=1.0, max_distance=3.0)
    # every layer one diameter thick holds one sphere per unit cell: pi / 6
    assert d.tolist() == [0.5, 1.5, 2.5]
    assert np.allclose(phi, np.pi / 6, atol=0.03)
    d, phi = metrics.wall_density_profile(lattice, centres, radius, walls, bin_width=0.25, max_distance=1.0)
    # layering: the first layer's centres sit half a diameter off the wall, so the profile is
    # symmetric about 0.5; per unit cell the area fraction at height z is pi (1/4 - (z - 1/2)^2),
    # whose means over the quarter-diameter bins are 0.327 and 0.720 (edges of the box aside)
    assert phi[0] == pytest.approx(0.327, abs=0.05)
    assert phi[1] == pytest.approx(0.720, abs=0.05)
    assert phi[2] == pytest.approx(phi[1], abs=0.06) and phi[3] == pytest.approx(phi[0], abs=0.06)


def test_envelope_volume_agrees_with_monte_carlo(geometries):
    """The sample lattice is unbiased next to flat walls (an axis-aligned lattice was not:
    it undercounted a cube's envelope volume by 0.8 %)."""
    import packmesh
    from packmesh import boundary, geometry

    cube = geometry.load(geometries / "cube.geo")
    walls = boundary.make_boundary(cube, packmesh.estimate_radius(1.0, 3000), 0.5)
    lattice_estimate = metrics.envelope_volume(metrics.Lattice.inside(cube, 300_000), walls.points, walls.radius)
    pts = np.random.default_rng(1).uniform(0.0, 1.0, size=(600_000, 3))
    free = np.count_nonzero(~metrics.covered(pts, walls.points, walls.radius))
    sigma = np.sqrt(free * (1 - free / len(pts))) / len(pts)
    assert lattice_estimate == pytest.approx(free / len(pts), abs=4 * sigma + 2e-4)


def test_contacts_of_a_polydisperse_set_are_every_close_pair():
    """Contacts searched per pair of radius classes (radii spread 1:30 over 5 classes) are
    exactly the pairs a brute-force comparison of every pair finds, internal and boundary."""
    rng = np.random.default_rng(0)
    x = rng.random((2000, 3))
    r = 0.002 + 0.058 * rng.random(2000) ** 3
    b = rng.random((400, 3))
    rb = 0.005 + 0.02 * rng.random(400)
    assert len(metrics.spheres.radius_classes(r)) == 5
    pairs, bpairs = metrics.contacts(x, r, b, rb, tol=0.01)
    close = np.linalg.norm(x[:, None] - x[None], axis=2) < 1.01 * (r[:, None] + r[None])
    assert sorted(map(tuple, pairs.tolist())) == sorted(zip(*np.nonzero(np.triu(close, 1))))
    bclose = np.linalg.norm(x[:, None] - b[None], axis=2) < 1.01 * (r[:, None] + rb[None])
    assert sorted(map(tuple, bpairs.tolist())) == sorted(zip(*np.nonzero(bclose)))
    assert len(metrics.spheres.radius_classes(np.full(10, 0.3))) == 1


def test_covered_by_a_polydisperse_set_is_exact():
    """Points covered by spheres of radii spread 1:13 (grids per radius class) are exactly those
    a brute-force comparison with every sphere finds, and equal spheres give the same."""
    rng = np.random.default_rng(1)
    x = rng.random((3000, 3))
    r = 0.005 + 0.06 * rng.random(3000) ** 3
    points = rng.random((20000, 3))
    dist = np.linalg.norm(points[:, None] - x[None], axis=2)
    assert np.array_equal(metrics.covered(points, x, r), (dist < r[None]).any(axis=1))
    assert np.array_equal(metrics.covered(points, x, np.full(3000, 0.03)), (dist < 0.03).any(axis=1))
