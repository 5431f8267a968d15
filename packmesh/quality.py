"""Node-set quality for meshless methods, and boundary node sets thinned to the interior spacing.

For a node set X in a container Ω the numbers of the node-generation literature are:

- nearest-neighbour distance statistics (min / mean / max, max/min, coefficient of variation);
- separation distance q = ½ min_{i≠j} |x_i − x_j|;
- fill distance (covering radius) h = max_{y ∈ Ω} min_i |y − x_i|;
- mesh ratio h / (2 q): 0.707 for an FCC lattice, about 1.5 for gmsh's tetrahedral vertices;
- coverage: the share of Ω inside balls of radius q around the nodes.

How exact h is. The distance to the nearest node has its local maxima inside Ω at Voronoi
vertices, i.e. the circumcentres of the Delaunay tetrahedra, which are all evaluated; the other
candidates lie on the wall, which is sampled on a barycentric grid of every reference wall
triangle (vertices, so the wall's corners, edge points and face points). The distance is
1-Lipschitz, so the reported h is a lower bound within ``surface_resolution`` (the covering
radius of the wall samples on the wall) of the exact covering radius of the faceted wall. The
coverage share is counted on ``coverage_samples`` seeded uniform random points in the container.

Boundary nodes of a packing at 50 % overlap sit one radius apart, half the interior spacing 2 r.
:func:`thin_boundary` keeps a maximal subset of them, pairwise farther apart than an exclusion
distance, taking corners first, then nodes on feature edges, then face nodes, so corners and
edges stay covered; the exclusion distance is chosen so that the median spacing comes as close
to 2 r as a subset allows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay, QhullError, cKDTree

from . import export, geometry
from .boundary import _feature_edges, _priority_independent_set, nearest_neighbour_distance
from .errors import InputError
from .geometry import Container, Wall
from .pipeline import seed_points

# Wall sample spacing as a fraction of the median nearest-neighbour distance of the nodes.
_SURFACE_RESOLUTION = 0.25
# A tetrahedron whose 6 |volume| is below this times its longest edge cubed is flat: its
# circumcentre is numerically meaningless (cospherical lattice points give such slivers).
_FLAT_TET = 1e-9
# A node within this fraction of the boundary spacing of a feature edge / corner lies on it.
_FEATURE_TOLERANCE = 0.1
# Exclusion distances tried by the thinning, over the target spacing; how much farther (relative
# to the target) than the closest try the median spacing of a kept set may be; and the wall
# sample spacing, over the target, of the wall fill distance that ranks the sets.
_THIN_FACTORS = np.linspace(0.5, 1.0, 11)
_THIN_TOLERANCE = 0.02
_THIN_WALL_RESOLUTION = 0.25


@dataclass(frozen=True)
class SurfaceSamples:
    """Points on a wall: points (S, 3); weight (S,) wall area per point; resolution: an upper
    bound of the distance from any wall point to the nearest sample."""

    points: np.ndarray
    weight: np.ndarray
    resolution: float


def surface_samples(wall: Wall, spacing: float) -> SurfaceSamples:
    """Barycentric grid points on every wall triangle, at most ``spacing`` apart along edges.

    A triangle with longest edge L gets k = ceil(L / spacing) subdivisions; every sub-triangle
    has edges at most L / k, so every wall point is within (L / k) / sqrt(3) of a sample (the
    circumradius bound of an acute triangle; an obtuse one is covered within half its longest
    edge, which is smaller).
    """
    c = wall.corners
    lengths = np.linalg.norm(c[:, [1, 2, 0]] - c, axis=2)
    longest = lengths.max(1)
    area = 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)
    k = np.maximum(np.ceil(longest / spacing).astype(np.int64), 1)
    pts, wts = [], []
    for kk in np.unique(k):
        i, j = np.meshgrid(np.arange(kk + 1), np.arange(kk + 1), indexing="ij")
        ok = i + j <= kk
        bary = np.stack([1.0 - (i[ok] + j[ok]) / kk, i[ok] / kk, j[ok] / kk], axis=1)
        sel = k == kk
        pts.append(np.einsum("mb,tbd->tmd", bary, c[sel]).reshape(-1, 3))
        wts.append(np.repeat(area[sel] / len(bary), len(bary)))
    return SurfaceSamples(np.concatenate(pts), np.concatenate(wts), float(np.max(longest / k)) / math.sqrt(3.0))


def circumcentres(points: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Circumcentres (K, 3) of the (K, 4) tetrahedra on ``points`` (N, 3), and (K,) bool: not flat."""
    a = points[tets[:, 0]]
    u, v, w = (points[tets[:, k]] - a for k in (1, 2, 3))
    vw, wu, uv = np.cross(v, w), np.cross(w, u), np.cross(u, v)
    det = np.einsum("ij,ij->i", u, vw)
    edge = np.max(np.linalg.norm(np.stack([u, v, w, v - u, w - u, w - v]), axis=2), axis=0)
    ok = np.abs(det) > _FLAT_TET * edge**3
    num = (u * u).sum(1)[:, None] * vw + (v * v).sum(1)[:, None] * wu + (w * w).sum(1)[:, None] * uv
    centre = a + num / np.where(ok, 2.0 * det, 1.0)[:, None]
    return centre, ok


def voronoi_candidates(nodes: np.ndarray, container: Container) -> np.ndarray:
    """(K, 3) circumcentres of the Delaunay tetrahedra of ``nodes`` that lie inside the container."""
    if len(nodes) < 5:
        return np.zeros((0, 3))
    try:
        tets = Delaunay(nodes).simplices
    except QhullError:  # all nodes coplanar: no tetrahedra, the wall samples alone decide
        return np.zeros((0, 3))
    cc, ok = circumcentres(nodes, tets)
    cc = np.unique(cc[ok], axis=0)
    return cc[container.contains(cc)]


def spacing_statistics(points: np.ndarray) -> dict[str, float] | None:
    """Nearest-neighbour distance within the (n, 3) ``points``: min, mean, max, max/min, cv."""
    if len(points) < 2:
        return None
    nn = nearest_neighbour_distance(points)
    return {
        "min": float(nn.min()),
        "mean": float(nn.mean()),
        "max": float(nn.max()),
        "max_over_min": float(nn.max() / nn.min()) if nn.min() > 0 else math.inf,
        "cv": float(nn.std() / nn.mean()),
    }


def _covering(nodes: np.ndarray, candidates: np.ndarray) -> tuple[float | None, list[float] | None]:
    """The largest distance from a candidate point to its nearest node, and that point."""
    if len(nodes) == 0 or len(candidates) == 0:
        return None, None
    d, _ = cKDTree(nodes).query(candidates)
    return float(d.max()), candidates[int(np.argmax(d))].tolist()


def _covered_share(nodes: np.ndarray, samples: np.ndarray, weight: np.ndarray, radius: float) -> float | None:
    if len(nodes) == 0 or len(samples) == 0:
        return None
    d, _ = cKDTree(nodes).query(samples, distance_upper_bound=radius)
    return float(weight[d < radius].sum() / weight.sum())


def _group(nodes: np.ndarray, candidates: np.ndarray, samples: np.ndarray, weight: np.ndarray, domain: str) -> dict:
    stats = spacing_statistics(nodes)
    q = None if stats is None else 0.5 * stats["min"]
    h, where = _covering(nodes, candidates)
    return {
        "n": int(len(nodes)),
        "domain": domain,
        "nearest_neighbour": stats,
        "separation_distance": q,
        "fill_distance": h,
        "fill_distance_point": where,
        "mesh_ratio": None if q is None or h is None or q == 0 else h / (2.0 * q),
        "coverage": None if q is None else _covered_share(nodes, samples, weight, q),
    }


def _gap(interior: np.ndarray, boundary: np.ndarray) -> dict | None:
    """How close interior nodes come to boundary nodes, against the interior spacing."""
    if len(interior) < 2 or len(boundary) == 0:
        return None
    d, _ = cKDTree(boundary).query(interior)
    spacing = float(nearest_neighbour_distance(interior).mean())
    return {
        "min": float(d.min()),
        "mean": float(d.mean()),
        "min_over_interior_spacing": float(d.min()) / spacing,
        "closer_than_half_spacing": int(np.count_nonzero(d < 0.5 * spacing)),
    }


def node_quality(
    points: np.ndarray,
    container: Container,
    kind: np.ndarray | None = None,
    *,
    coverage_samples: int = 200_000,
    resolution: float | None = None,
    seed: int = 0,
) -> dict:
    """Quality numbers of a node set (N, 3) in ``container``, for the whole set and by kind.

    kind: (N,) 0 interior, 1 boundary (all interior when omitted). Each of "all", "interior"
    and "boundary" gets nearest-neighbour statistics within the group, q, h, h / (2 q) and the
    covered share, each over its own domain: the container for "all", the wall for
    "boundary", and for "interior" the core of the container farther than the mean interior
    nearest-neighbour distance from the wall (an interior node set is not meant to cover the
    wall layer). ``resolution``: wall sample spacing (default a quarter of the median
    nearest-neighbour distance). The covered share is counted on ``coverage_samples`` points
    drawn uniformly in the container from a generator seeded with ``seed`` (standard error
    below 0.0012 at the default 200,000). Groups without nodes get ``None`` entries.
    """
    points = np.asarray(points, dtype=float)
    kind = np.zeros(len(points), np.int8) if kind is None else np.asarray(kind)
    if len(points) < 2:
        raise InputError(f"{container.source}: a node set needs at least 2 nodes, got {len(points)}")
    interior, boundary = points[kind == 0], points[kind == 1]
    if resolution is None:
        resolution = _SURFACE_RESOLUTION * float(np.median(nearest_neighbour_distance(points)))
    surface = surface_samples(container.wall, resolution)
    # Monte Carlo rather than a lattice: a lattice aliases with the layer of q-balls on a flat wall
    samples = seed_points(container, coverage_samples, np.random.default_rng(seed))
    ones = np.ones(len(samples))
    wall_tree = cKDTree(np.unique(surface.points, axis=0))  # shared triangle edges repeat points
    margin = float(nearest_neighbour_distance(interior).mean()) if len(interior) >= 2 else 0.0
    core_candidates = voronoi_candidates(interior, container)
    # a bounded query: far from a wall of sample points an unbounded nearest search is slow
    core_candidates = core_candidates[wall_tree.query(core_candidates, distance_upper_bound=margin)[0] > margin]
    core = wall_tree.query(samples, distance_upper_bound=margin)[0] > margin
    return {
        "all": _group(points, np.concatenate([voronoi_candidates(points, container), surface.points]),
                      samples, ones, "container"),
        "interior": _group(interior, core_candidates, samples[core], ones[core],
                           f"container farther than {margin:.6g} from the wall"),
        "boundary": _group(boundary, surface.points, surface.points, surface.weight, "wall"),
        "interior_boundary_gap": _gap(interior, boundary),
        "surface_resolution": surface.resolution,
        "surface_samples": int(len(surface.points)),
        "coverage_samples": int(len(samples)),
        "coverage_seed": seed,
    }


def feature_class(points: np.ndarray, wall: Wall, tolerance: float) -> np.ndarray:
    """(m,) int8 for the (m, 3) wall points: 0 on a corner, 1 on a feature edge, 2 on a face.

    Feature edges and corners are those of the reference wall, as the STL sampler finds them
    (dihedral angle above 30 degrees or a change of surface; a corner ends or joins other than
    two feature edges); a point within ``tolerance`` of one lies on it.
    """
    edges, _ = _feature_edges(wall)
    v = wall.vertices
    incidence = np.bincount(edges.ravel(), minlength=len(v))
    corners = v[(incidence > 0) & (incidence != 2)]
    out = np.full(len(points), 2, dtype=np.int8)
    if len(edges):
        a, b = v[edges[:, 0]], v[edges[:, 1]]
        reach = 0.5 * float(np.linalg.norm(b - a, axis=1).max()) + tolerance
        m = cKDTree(points).sparse_distance_matrix(cKDTree(0.5 * (a + b)), reach, output_type="ndarray")
        i, j = m["i"], m["j"]
        ab = b[j] - a[j]
        t = np.clip(np.einsum("ij,ij->i", points[i] - a[j], ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
        d = np.linalg.norm(points[i] - (a[j] + t[:, None] * ab), axis=1)
        out[i[d < tolerance]] = 1
    if len(corners):
        d, _ = cKDTree(corners).query(points, distance_upper_bound=tolerance)
        out[d < tolerance] = 0
    return out


def thin_boundary(
    points: np.ndarray, wall: Wall, spacing: float, rng: np.random.Generator
) -> tuple[np.ndarray, dict]:
    """Indices of a subset of the (m, 3) boundary ``points`` with median spacing ``spacing``.

    A maximal set of points more than an exclusion distance apart, corners preferred over
    edge nodes over face nodes (ties broken at random by ``rng``). Exclusion distances of 0.5
    to 1.0 ``spacing`` are tried; of the sets whose median nearest-neighbour distance is within
    2 % (of ``spacing``) as close to ``spacing`` as the closest one, the one with the smallest
    mesh ratio on the wall (fill distance over the wall / smallest spacing) is kept. A subset
    can only reach spacings near sqrt(3) and 2 times the boundary spacing, so the median
    misses ``spacing`` when the boundary radius is not about 1.15 times the interior one.
    Returns (sorted indices (k,), a description: exclusion distance, median spacing and the
    nodes of each class before and after).
    """
    if len(points) < 2:
        return np.arange(len(points)), {"exclusion_distance": 0.0, "median_spacing": None}
    cls = feature_class(points, wall, _FEATURE_TOLERANCE * float(np.median(nearest_neighbour_distance(points))))
    priority = cls + rng.random(len(points))
    # A subset of nodes on a triangulation of spacing s has its median spacing on plateaus near
    # sqrt(3) s and 2 s, over ranges of the exclusion distance in which the smallest spacing and
    # the holes still change: of the sets on the plateau closest to the target, keep the one
    # with the best mesh ratio on the wall.
    wall_points = surface_samples(wall, _THIN_WALL_RESOLUTION * spacing).points
    tries = []
    for factor in _THIN_FACTORS:
        keep = _priority_independent_set(points, priority, factor * spacing)
        nn = nearest_neighbour_distance(points[keep])
        h = float(cKDTree(points[keep]).query(wall_points)[0].max())
        tries.append((abs(float(np.median(nn)) / spacing - 1.0), h / float(nn.min()), factor * spacing, keep))
    closest = min(t[0] for t in tries)
    _, _, delta, keep = min((t for t in tries if t[0] <= closest + _THIN_TOLERANCE), key=lambda t: t[1])
    nn = nearest_neighbour_distance(points[keep])
    median = float(np.median(nn))
    h = float(cKDTree(points[keep]).query(wall_points)[0].max())
    names = ("corner", "edge", "face")
    return keep, {
        "target_spacing": float(spacing),
        "exclusion_distance": float(delta),
        "median_spacing": median,
        "wall_fill_distance": h,
        "min_spacing": float(nn.min()),
        "nodes_before": {names[c]: int(np.count_nonzero(cls == c)) for c in range(3)},
        "nodes_kept": {names[c]: int(np.count_nonzero(cls[keep] == c)) for c in range(3)},
    }


def interior_spacing(cloud: dict[str, np.ndarray]) -> float:
    """d = 2 r: the mean internal sphere diameter of a packing cloud."""
    r = cloud["radius"][cloud["kind"] == 0]
    if len(r) == 0:
        raise InputError("the packing has no internal spheres")
    return 2.0 * float(r.mean())


def thin_cloud(
    cloud: dict[str, np.ndarray], container: Container, spacing: float | None = None, seed: int = 0
) -> tuple[dict[str, np.ndarray], dict]:
    """The packing cloud with its boundary nodes thinned to ``spacing`` (default the interior
    spacing 2 r), all interior nodes kept, and the thinning description.

    The boundary triangles are dropped (they join removed nodes), as for a sampled STL wall.
    """
    d = interior_spacing(cloud) if spacing is None else spacing
    b = np.flatnonzero(cloud["kind"] == 1)
    keep, info = thin_boundary(cloud["points"][b], container.wall, d, np.random.default_rng(seed))
    rows = np.concatenate([np.flatnonzero(cloud["kind"] == 0), b[keep]])
    out = {k: v[rows] for k, v in cloud.items() if k in export.FIELDS}
    out.update({k: v for k, v in cloud.items() if k in export.CONTAINER_FIELDS})
    if "boundary_triangles" in cloud:
        out["boundary_triangles"] = np.zeros((0, 3), np.int64)
        out["boundary_triangle_surface"] = np.zeros(0, np.int32)
    return out, info


def load_packing(path: str | Path) -> tuple[dict[str, np.ndarray], Container]:
    """A packing ``.npz`` and its container; InputError naming the file when it is not one."""
    cloud = export.read_packing(path)
    return cloud, geometry.from_arrays(path, cloud)


def quality_report(
    cloud: dict[str, np.ndarray], container: Container, *, coverage_samples: int = 200_000, seed: int = 0
) -> dict:
    """Node quality of a packing with its full boundary set and with the boundary thinned to
    the interior spacing; the thinning description under "thinning"."""
    thinned, info = thin_cloud(cloud, container, seed=seed)
    resolution = _SURFACE_RESOLUTION * float(np.median(nearest_neighbour_distance(cloud["points"])))

    def measure(c: dict[str, np.ndarray]) -> dict:
        return node_quality(c["points"], container, c["kind"], coverage_samples=coverage_samples,
                            resolution=resolution, seed=seed)

    return {
        "packing": str(container.source),
        "n_interior": int(np.count_nonzero(cloud["kind"] == 0)),
        "n_boundary": int(np.count_nonzero(cloud["kind"] == 1)),
        "interior_spacing": interior_spacing(cloud),
        "full": measure(cloud),
        "thinned": measure(thinned),
        "thinning": info,
        "seed": seed,
    }
