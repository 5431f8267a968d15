"""Numbers that describe a sphere packing: densities, contacts, coordination, overlaps, structure.

Volumes of regions that have no closed form (the inside of the boundary spheres' inner
envelope, the bulk region far from the walls) are measured on a regular lattice of sample
points inside the container, scaled by the container volume.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import Container
from ..packing.neighbours import CellGrid
from ..packing.verlet import size_classes


@dataclass(frozen=True)
class Lattice:
    """Sample points of a regular lattice that lie inside a container.

    points: (K, 3); weight: container volume per point, so a sum over points of an
    indicator times ``weight`` estimates the volume of that region.
    """

    points: np.ndarray
    weight: float

    @classmethod
    def inside(cls, container: Container, count: int) -> Lattice:
        """About ``count`` lattice points in the bounding box, those inside kept."""
        pts = container.lattice_points(count)
        return cls(pts, container.volume / max(len(pts), 1))


def covered(points: np.ndarray, centres: np.ndarray, radius: np.ndarray, chunk: int = 1_000_000) -> np.ndarray:
    """(K,) bool: whether each of the (K, 3) points lies inside one of the spheres (centres
    (m, 3), radius (m,)): linked cells per radius class (:func:`radius_classes`, largest first,
    each searching only the points not yet covered; a single grid of the largest radius would
    hold a thousand fine spheres per cell in a 10:1 graded packing), ``chunk`` points at a time
    to bound the temporaries."""
    out = np.zeros(len(points), dtype=bool)
    if len(centres) == 0 or len(points) == 0:
        return out
    centres = np.asarray(centres, dtype=np.float64)
    radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(centres),))
    for members in radius_classes(radius):
        r = radius[members]
        grid = CellGrid(np.ascontiguousarray(centres[members].T), float(r.max()))
        todo = np.flatnonzero(~out)
        for lo in range(0, len(todo), chunk):
            part = todo[lo : lo + chunk]
            out[part] = grid.covers(np.ascontiguousarray(points[part].T, dtype=np.float64), r)
    return out


def envelope_volume(lattice: Lattice, boundary_points: np.ndarray, boundary_radius: np.ndarray) -> float:
    """Volume of the container not covered by boundary spheres: the paper's hatched region.

    At overlap rates of about 0.2 and above the boundary spheres leave no hole in the wall
    layer, so this is exactly the region enclosed by their inner envelope.
    """
    free = ~covered(lattice.points, boundary_points, boundary_radius)
    return float(np.count_nonzero(free) * lattice.weight)


def wall_distance(points: np.ndarray, boundary_points: np.ndarray, upper: float = np.inf) -> np.ndarray:
    """(K,) distance to the wall, measured to the nearest boundary sphere centre; ``inf``
    beyond ``upper`` (a bound makes the search far from the wall cheap)."""
    d, _ = cKDTree(boundary_points).query(points, k=1, distance_upper_bound=upper)
    return d


def bulk_density(
    lattice: Lattice, centres: np.ndarray, radius: np.ndarray, boundary_points: np.ndarray,
    diameters: float = 3.0, min_samples: int = 2000,
) -> tuple[float | None, float]:
    """Solid fraction of the region more than ``diameters`` mean diameters from every wall.

    Returns (density or None where the region has fewer than ``min_samples`` lattice points,
    region volume).
    """
    reach = diameters * 2.0 * float(radius.mean())
    far = ~covered(lattice.points, boundary_points, np.full(len(boundary_points), reach))
    region = lattice.points[far]
    volume = float(len(region) * lattice.weight)
    if len(region) < min_samples:
        return None, volume
    return float(np.count_nonzero(covered(region, centres, radius)) / len(region)), volume


def radius_classes(radius: np.ndarray) -> list[np.ndarray]:
    """The indices of the spheres of radii ``radius`` (n,) by the engine's size class
    (:func:`~packmesh.packing.verlet.size_classes`: powers of 2 below the largest radius), the
    largest class first, each in index order; equal spheres are one class."""
    cls, k = size_classes(np.asarray(radius, dtype=np.float64))
    return [np.flatnonzero(cls == c) for c in range(k)] if len(radius) else []


def _class_pairs(
    P: np.ndarray, rp: np.ndarray, Q: np.ndarray | None, rq: np.ndarray, tol: float
) -> np.ndarray:
    """(K, 2) the pairs (i into P, j into Q) with a gap below ``tol * (ri + rj)``, each pair
    of size classes searched with its own cutoff (a single cutoff at the largest radii would
    list, in the fine part of a 10:1 graded packing, about a thousand times the contacts);
    Q None: the pairs within P, i < j."""
    classes_p = radius_classes(rp)
    classes_q = classes_p if Q is None else radius_classes(rq)
    trees_p = [cKDTree(P[c]) for c in classes_p]
    trees_q = trees_p if Q is None else [cKDTree(Q[c]) for c in classes_q]
    found = [np.zeros((0, 2), dtype=np.intp)]
    for a, ca in enumerate(classes_p):
        for b, cb in enumerate(classes_q):
            if Q is None and b < a:
                continue
            reach = (1.0 + tol) * (float(rp[ca].max()) + float(rq[cb].max()))
            if Q is None and a == b:
                # a class lists its spheres in index order, so the tree's i < j stays i < j
                local = trees_p[a].query_pairs(reach, output_type="ndarray")
                i, j = ca[local[:, 0]], ca[local[:, 1]]
                d = np.linalg.norm(P[i] - P[j], axis=1)
            else:
                m = trees_p[a].sparse_distance_matrix(trees_q[b], reach, output_type="ndarray")
                i, j, d = ca[m["i"]], cb[m["j"]], m["v"]
                if Q is None:
                    i, j = np.minimum(i, j), np.maximum(i, j)
            keep = d < (1.0 + tol) * (rp[i] + rq[j])
            found.append(np.stack([i[keep], j[keep]], axis=1))
    return np.concatenate(found)


def contacts(
    centres: np.ndarray,
    radius: np.ndarray,
    boundary_points: np.ndarray,
    boundary_radius: np.ndarray,
    tol: float = 2.0e-3,
) -> tuple[np.ndarray, np.ndarray]:
    """Contact pairs: a gap below ``tol * (ri + rj)`` (overlaps included), found per pair of
    radius classes (:func:`radius_classes`).

    Returns (internal pairs (P, 2), internal-boundary pairs (Q, 2) with the internal index
    first).
    """
    centres = np.asarray(centres, dtype=float)
    radius = np.broadcast_to(np.asarray(radius, dtype=float), (len(centres),))
    pairs = _class_pairs(centres, radius, None, radius, tol)
    if len(boundary_points) and len(centres):
        boundary_radius = np.broadcast_to(np.asarray(boundary_radius, dtype=float), (len(boundary_points),))
        bpairs = _class_pairs(centres, radius, np.asarray(boundary_points, dtype=float), boundary_radius, tol)
    else:
        bpairs = np.zeros((0, 2), dtype=np.intp)
    return pairs, bpairs


def coordination_numbers(n: int, pairs: np.ndarray, bpairs: np.ndarray) -> np.ndarray:
    """(n,) contacts of every internal sphere, boundary contacts included."""
    return (
        np.bincount(pairs[:, 0], minlength=n)
        + np.bincount(pairs[:, 1], minlength=n)
        + np.bincount(bpairs[:, 0], minlength=n)
    )


def max_overlap_rate(
    centres: np.ndarray, radius: np.ndarray, boundary_points: np.ndarray, boundary_radius: np.ndarray
) -> float:
    """Largest ``(ri + rj - dij) / (ri + rj)`` over internal-internal and internal-boundary pairs."""
    pairs, bpairs = contacts(centres, radius, boundary_points, boundary_radius, tol=0.0)
    worst = 0.0
    if len(pairs):
        rs = radius[pairs[:, 0]] + radius[pairs[:, 1]]
        d = np.linalg.norm(centres[pairs[:, 0]] - centres[pairs[:, 1]], axis=1)
        worst = max(worst, float(np.max((rs - d) / rs)))
    if len(bpairs):
        rs = radius[bpairs[:, 0]] + boundary_radius[bpairs[:, 1]]
        d = np.linalg.norm(centres[bpairs[:, 0]] - boundary_points[bpairs[:, 1]], axis=1)
        worst = max(worst, float(np.max((rs - d) / rs)))
    return worst


def sphere_volume(radius: np.ndarray) -> float:
    return float(4.0 / 3.0 * math.pi * np.sum(radius**3))


def radial_distribution(
    centres: np.ndarray,
    reference: np.ndarray,
    number_density: float,
    r_max: float,
    bins: int = 200,
) -> tuple[np.ndarray, np.ndarray]:
    """Radial distribution function g(r).

    centres: (n, 3); reference: (n,) bool, the spheres whose neighbours are counted (choose
    them at least ``r_max`` from every wall, so no edge correction is needed); number_density:
    spheres per unit volume of the bulk. Returns (bin centres (bins,), g (bins,)).
    """
    edges = np.linspace(0.0, r_max, bins + 1)
    ref = np.flatnonzero(reference)
    if len(ref) == 0:
        return 0.5 * (edges[1:] + edges[:-1]), np.zeros(bins)
    m = cKDTree(centres[ref]).sparse_distance_matrix(cKDTree(centres), r_max, output_type="ndarray")
    d = m["v"][m["v"] > 0.0]
    counts, _ = np.histogram(d, bins=edges)
    shell = 4.0 / 3.0 * math.pi * (edges[1:] ** 3 - edges[:-1] ** 3)
    return 0.5 * (edges[1:] + edges[:-1]), counts / (len(ref) * number_density * shell)


def coordination_histogram(contacts_per_sphere: np.ndarray) -> np.ndarray:
    """(Z_max + 1,) number of spheres with 0, 1, 2, ... contacts."""
    return np.bincount(np.asarray(contacts_per_sphere, dtype=np.int64))


def wall_density_profile(
    lattice: Lattice,
    centres: np.ndarray,
    radius: np.ndarray,
    boundary_points: np.ndarray,
    *,
    bin_width: float = 0.1,
    max_distance: float = 6.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Solid fraction against distance from the wall, in mean sphere diameters.

    The distance of a lattice sample point is to the nearest boundary sphere centre (the
    wall); the solid fraction of a bin is the share of its sample points inside an internal
    sphere. Returns (bin centres (B,), solid fraction (B,), NaN for empty bins).
    """
    diameter = 2.0 * float(radius.mean())
    edges = np.arange(0.0, max_distance + 0.5 * bin_width, bin_width)
    dist = wall_distance(lattice.points, boundary_points, upper=1.01 * max_distance * diameter) / diameter
    keep = dist < edges[-1]
    which = np.digitize(dist[keep], edges) - 1
    solid = covered(lattice.points[keep], centres, radius)
    total = np.bincount(which, minlength=len(edges) - 1)[: len(edges) - 1]
    full = np.bincount(which, weights=solid, minlength=len(edges) - 1)[: len(edges) - 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        return 0.5 * (edges[1:] + edges[:-1]), np.where(total > 0, full / np.maximum(total, 1), np.nan)
