"""The closest points of a container's wall to given points, among candidate triangles found
once: what keeps relaxed boundary nodes on the wall and measures how far a triangle or a
tetrahedron lies off it."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .boundary_nodes import feature_edges
from .geometry import Wall


def closest_on_triangles(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(k, 3) the point of each triangle (k, 3, 3) closest to the point p (k, 3)."""
    from . import node_kernels

    return node_kernels.closest_on_triangles(np.ascontiguousarray(p, dtype=np.float64),
                                             np.ascontiguousarray(tri, dtype=np.float64))


def wall_projector(wall: Wall, start: np.ndarray, reach: float, surface: np.ndarray | None = None):
    """A function mapping (m, 3) points, each within ``reach`` of the same row of ``start``
    (m, 3), to (the closest point of the wall (m, 3), the index of its wall triangle (m,)).
    The candidate triangles of each row (those whose bounding ball comes within 2 ``reach``
    of its start) are found once; with ``surface`` (m,) surface tags, a row's candidates are
    those of its own surface where that surface comes near (a reparametrised STL's patch tags
    need not be the wall's)."""
    c = wall.corners
    centroid = c.mean(1)
    size = np.max(np.linalg.norm(c - centroid[:, None], axis=2), axis=1)
    lists = cKDTree(centroid).query_ball_point(start, 2.0 * reach + float(size.max()))
    owner = np.repeat(np.arange(len(start)), [len(x) for x in lists])
    tri = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists] + [np.zeros(0, np.int64)])
    close = np.linalg.norm(centroid[tri] - start[owner], axis=1) < 2.0 * reach + size[tri]
    # nor is a triangle whose plane is farther (a lower bound of its distance)
    normal = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-300)[:, None]
    close &= np.abs(np.einsum("ij,ij->i", start[owner] - c[tri, 0], normal[tri])) < 2.0 * reach
    if surface is not None:  # each point stays on its own surface, where that surface is near it
        same = close & (wall.surface[tri] == surface[owner])
        close &= ~np.isin(owner, owner[same]) | same
    owner, tri = owner[close], tri[close]
    first = np.searchsorted(owner, np.arange(len(start) + 1))
    corners = np.ascontiguousarray(c, dtype=np.float64)

    def project(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        from . import node_kernels

        return node_kernels.project(np.ascontiguousarray(p, dtype=np.float64), first, tri, corners)

    return project


def _closest_on_segments(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0.0, 1.0)
    return a + t[:, None] * ab


def edge_projector(wall: Wall):
    """A function mapping points (k, 3) to the closest point on the wall's feature edges."""
    edges, _ = feature_edges(wall)
    a, b = wall.vertices[edges[:, 0]], wall.vertices[edges[:, 1]]
    mid = cKDTree(0.5 * (a + b))
    half = 0.5 * float(np.max(np.linalg.norm(b - a, axis=1))) if len(edges) else 0.0

    def project(p: np.ndarray) -> np.ndarray:
        if len(p) == 0 or len(edges) == 0:
            return p
        k = min(8, len(edges))
        _, idx = mid.query(p, k=k)
        idx = idx.reshape(len(p), k)
        cand = np.stack([_closest_on_segments(p, a[idx[:, j]], b[idx[:, j]]) for j in range(k)])
        dist = np.linalg.norm(cand - p[None], axis=2)
        return cand[np.argmin(dist, axis=0), np.arange(len(p))]

    return project, half
