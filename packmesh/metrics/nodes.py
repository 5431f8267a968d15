"""Node-set quality for meshless methods.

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
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay, QhullError, cKDTree

from .. import export, geometry
from ..boundary_nodes import interior_spacing, nearest_neighbour_distance, surface_samples
from ..errors import InputError
from ..geometry import Container

# Wall sample spacing as a fraction of the median nearest-neighbour distance of the nodes.
_SURFACE_RESOLUTION = 0.25
# A tetrahedron whose 6 |volume| is below this times its longest edge cubed is flat: its
# circumcentre is numerically meaningless (cospherical lattice points give such slivers).
_FLAT_TET = 1e-9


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


def voronoi_candidates(
    nodes: np.ndarray, container: Container, shift: np.ndarray | None = None, *, tets: np.ndarray | None = None,
    min_radius: float = 0.0,
) -> np.ndarray:
    """(K, 3) circumcentres of the Delaunay tetrahedra of ``nodes`` that lie inside the container.

    shift: (N, 3) a tiny displacement of the nodes for the triangulation only
    (:func:`packmesh.node_relax.displacement`); the circumcentres are those of ``nodes``.
    tets: (T, 4) that triangulation where it is already known. min_radius: only the centres
    farther than this from the vertices of their tetrahedron (an empty ball wider than it
    needs one of those)."""
    if tets is None:
        if len(nodes) < 5:
            return np.zeros((0, 3))
        try:
            tets = Delaunay(nodes if shift is None else nodes + shift).simplices
        except QhullError:  # all nodes coplanar: no tetrahedra, the wall samples alone decide
            return np.zeros((0, 3))
    cc, ok = circumcentres(nodes, tets)
    if min_radius > 0.0:
        ok &= np.linalg.norm(cc - nodes[tets[:, 0]], axis=1) > min_radius
    cc = np.unique(cc[ok], axis=0)
    return cc[container.contains(cc)]


class InteriorCore:
    """The interior core of a node set: the container farther from its wall than ``margin``,
    the mean nearest-neighbour distance of the (n, 3) ``interior`` nodes (an interior node set
    is not meant to cover the wall layer), the wall being its ``surface`` samples."""

    def __init__(self, surface, interior: np.ndarray):
        self.tree = cKDTree(np.unique(surface.points, axis=0))  # shared triangle edges repeat points
        self.margin = float(nearest_neighbour_distance(interior).mean()) if len(interior) >= 2 else 0.0

    @classmethod
    def of(cls, container: Container, points: np.ndarray, interior: np.ndarray) -> InteriorCore:
        """The core of the (n, 3) ``interior`` nodes of the (N, 3) ``points`` as
        :func:`node_quality` measures it (its default wall sample spacing)."""
        resolution = _SURFACE_RESOLUTION * float(np.median(nearest_neighbour_distance(points)))
        return cls(surface_samples(container.wall, resolution), interior)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(m,) bool: whether each of the (m, 3) ``points`` is farther than the margin from the
        wall samples (a bounded query: far from a wall of samples an unbounded one is slow)."""
        return self.tree.query(points, distance_upper_bound=self.margin)[0] > self.margin

    def voids(self, interior: np.ndarray, container: Container,
              min_radius: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(K, 3) the Voronoi vertices of the (n, 3) ``interior`` nodes in the core and (K,) the
        radius of each one's empty ball (its distance to the nearest node): where the interior
        fill distance is; only the balls wider than ``min_radius`` (:func:`voronoi_candidates`
        keeps those)."""
        centres = voronoi_candidates(interior, container, min_radius=min_radius)
        centres = centres[self.inside(centres)]
        radius = cKDTree(interior).query(centres)[0] if len(interior) else np.zeros(len(centres))
        return centres, radius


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
    samples = container.sample(coverage_samples, np.random.default_rng(seed))
    ones = np.ones(len(samples))
    core_of = InteriorCore(surface, interior)
    core_candidates, _ = core_of.voids(interior, container)
    core = core_of.inside(samples)
    margin = core_of.margin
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


def load_packing(path: str | Path) -> tuple[dict[str, np.ndarray], Container]:
    """A packing ``.npz`` and its container; InputError naming the file when it is not one."""
    cloud = export.read_packing(path)
    return cloud, geometry.from_arrays(path, cloud)


def quality_report(
    cloud: dict[str, np.ndarray], container: Container, *, coverage_samples: int = 200_000, seed: int = 0
) -> dict:
    """Node quality of a packing's node set as written (see :func:`node_quality`), under "nodes"."""
    return {
        "packing": str(container.source),
        "n_interior": int(np.count_nonzero(cloud["kind"] == 0)),
        "n_boundary": int(np.count_nonzero(cloud["kind"] == 1)),
        "interior_spacing": interior_spacing(cloud),
        "nodes": node_quality(cloud["points"], container, cloud["kind"], coverage_samples=coverage_samples,
                              seed=seed),
        "seed": seed,
    }
