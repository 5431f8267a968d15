"""The smooth wall: internal spheres against the container's triangulated surface itself.

No boundary spheres: each internal sphere of radius r whose centre is closer than r to the wall
overlaps it by ``r - d``, d the exact distance from the centre to the nearest point of a
triangle (:func:`closest_point`, the Voronoi regions of the triangle's face, edges and
vertices). The energy is ``1/2 sum (r - d)^2`` over the sphere's distinct contacts, so the
force of a contact is ``(r - d)`` along ``(x - q) / d`` (q the contact point), like a pair of
spheres. Distinct contacts, because a wall is a mesh of triangles:

- a contact in a triangle's face region always counts (two faces of a concave edge or corner
  are two contacts, as they should be);
- a contact on an edge or a vertex counts only if it is the nearest point of every triangle
  that holds it (a point on the edge of a flat or concave part, seen past it, has a nearer
  point next door and is no wall of its own; a convex edge or corner is), and only once
  however many triangles share it.

So a sphere on a flat face split into triangles feels one wall wherever it sits, and the
energy is continuous as it slides across edges.

A centre outside the container (``escaped``, found by the system's inside test) is pushed
towards its nearest wall point by the touching depth ``r + d``, as the one-sided wall of the
boundary spheres does.

The triangles are binned once into a grid (:class:`TriangleGrid`) whose cells hold every
triangle within the cutoff of any point of the cell; at each Verlet list build a sphere looks
only in its own cell, and keeps the triangles within its radius plus its skin. Spheres far
from the wall sit in empty cells, so the build and the force loops stay O(n).

The overlap rate of a wall contact is ``(r - d) / r`` (of the radius; between two spheres it is
of their radius sum).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .neighbours import JIT

_EMPTY = np.zeros(0, dtype=np.int32)
# contact regions of closest_point
FACE, EDGE, VERTEX = 0, 1, 2
# two contact points closer than this (relative to the sphere's radius) are the same point
_SAME_POINT = 1.0e-9
# the grid is rebuilt when the cutoff leaves [_GRID_SHRINK, 1] times the grid's own, with its
# cells _GRID_ROOM times the cutoff (the radii grow by a few per cent at a time)
_GRID_SHRINK = 0.5
_GRID_ROOM = 1.3


def bounding_spheres(T: np.ndarray) -> np.ndarray:
    """(t, 7) the bound of each triangle of T (t, 3, 3) that :func:`_far` reads: the centroid,
    the largest distance from it to a corner (a hair more, against round-off) and the unit
    normal (zero for a degenerate triangle, which leaves the bounding sphere alone)."""
    c = T.mean(1)
    rho = np.sqrt(((T - c[:, None, :]) ** 2).sum(2)).max(1)
    n = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(norm > 0.0, n / np.where(norm > 0.0, norm, 1.0), 0.0)
    pad = 1e-9 * (rho + np.abs(c).max(1))
    return np.ascontiguousarray(np.column_stack([c, rho + pad, n]))


# compiled once and called (numba inlines an inline="always" function at its IR level into every
# caller: this one and sphere_wall, inlined into the FIRE loop, added half a minute to the engine's
# first compile and nothing measurable to its speed)
@nb.njit(**JIT)
def closest_point(T: np.ndarray, t: int, p0: float, p1: float, p2: float) -> tuple[float, float, float, int]:
    """The point of triangle T[t] (corners T[t, c, :]) nearest to (p0, p1, p2), and its region
    (FACE, EDGE or VERTEX), by the Voronoi regions of the corners, edges and face (Ericson,
    Real-Time Collision Detection, 5.1.5); of a triangle without area, its nearest edge point."""
    a0, a1, a2 = T[t, 0, 0], T[t, 0, 1], T[t, 0, 2]
    ab0, ab1, ab2 = T[t, 1, 0] - a0, T[t, 1, 1] - a1, T[t, 1, 2] - a2
    ac0, ac1, ac2 = T[t, 2, 0] - a0, T[t, 2, 1] - a1, T[t, 2, 2] - a2
    ap0, ap1, ap2 = p0 - a0, p1 - a1, p2 - a2
    d1 = ab0 * ap0 + ab1 * ap1 + ab2 * ap2
    d2 = ac0 * ap0 + ac1 * ap1 + ac2 * ap2
    if d1 <= 0.0 and d2 <= 0.0:
        return a0, a1, a2, VERTEX
    bp0, bp1, bp2 = p0 - T[t, 1, 0], p1 - T[t, 1, 1], p2 - T[t, 1, 2]
    d3 = ab0 * bp0 + ab1 * bp1 + ab2 * bp2
    d4 = ac0 * bp0 + ac1 * bp1 + ac2 * bp2
    if d3 >= 0.0 and d4 <= d3:
        return T[t, 1, 0], T[t, 1, 1], T[t, 1, 2], VERTEX
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return a0 + v * ab0, a1 + v * ab1, a2 + v * ab2, EDGE
    cp0, cp1, cp2 = p0 - T[t, 2, 0], p1 - T[t, 2, 1], p2 - T[t, 2, 2]
    d5 = ab0 * cp0 + ab1 * cp1 + ab2 * cp2
    d6 = ac0 * cp0 + ac1 * cp1 + ac2 * cp2
    if d6 >= 0.0 and d5 <= d6:
        return T[t, 2, 0], T[t, 2, 1], T[t, 2, 2], VERTEX
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return a0 + w * ac0, a1 + w * ac1, a2 + w * ac2, EDGE
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        b0, b1, b2 = T[t, 1, 0], T[t, 1, 1], T[t, 1, 2]
        return b0 + w * (T[t, 2, 0] - b0), b1 + w * (T[t, 2, 1] - b1), b2 + w * (T[t, 2, 2] - b2), EDGE
    total = va + vb + vc
    if total <= 0.0:  # a triangle without area: the nearest point of its three edges
        return _nearest_edge_point(T, t, p0, p1, p2)
    s = 1.0 / total
    v = vb * s
    w = vc * s
    return a0 + ab0 * v + ac0 * w, a1 + ab1 * v + ac1 * w, a2 + ab2 * v + ac2 * w, FACE


@nb.njit(**JIT)
def _nearest_edge_point(T: np.ndarray, t: int, p0: float, p1: float, p2: float) -> tuple[float, float, float, int]:
    """The point of the three edges of triangle T[t] nearest to (p0, p1, p2) (the first edge
    of equally near ones), as an EDGE contact."""
    best = np.inf
    q0 = q1 = q2 = 0.0
    for e in range(3):
        a0, a1, a2 = T[t, e, 0], T[t, e, 1], T[t, e, 2]
        u0, u1, u2 = T[t, (e + 1) % 3, 0] - a0, T[t, (e + 1) % 3, 1] - a1, T[t, (e + 1) % 3, 2] - a2
        uu = u0 * u0 + u1 * u1 + u2 * u2
        f = 0.0
        if uu > 0.0:
            f = min(max(((p0 - a0) * u0 + (p1 - a1) * u1 + (p2 - a2) * u2) / uu, 0.0), 1.0)
        x0, x1, x2 = a0 + f * u0, a1 + f * u1, a2 + f * u2
        dd = (x0 - p0) ** 2 + (x1 - p1) ** 2 + (x2 - p2) ** 2
        if dd < best:
            best, q0, q1, q2 = dd, x0, x1, x2
    return q0, q1, q2, EDGE


@nb.njit(inline="always", **JIT)
def _far(S: np.ndarray, t: int, p0: float, p1: float, p2: float, reach: float) -> bool:
    """Whether (p0, p1, p2) is at least ``reach`` from triangle t, by its bound S[t] = (centroid,
    radius, unit normal): at height h over the triangle's plane and s from the centroid along
    it, every point of the triangle is at least sqrt(h^2 + (s - radius)^2) away. A test of a
    few operations that rejects most candidates before :func:`closest_point`."""
    e0, e1, e2 = p0 - S[t, 0], p1 - S[t, 1], p2 - S[t, 2]
    h = e0 * S[t, 4] + e1 * S[t, 5] + e2 * S[t, 6]
    lim = reach * reach - h * h
    if lim <= 0.0:
        return True
    s2 = e0 * e0 + e1 * e1 + e2 * e2 - h * h
    rho = S[t, 3]
    if s2 <= rho * rho:
        return False
    s = np.sqrt(s2) - rho
    return s * s >= lim


@nb.njit(inline="always", **JIT)
def _dist2(T: np.ndarray, t: int, p0: float, p1: float, p2: float) -> float:
    q0, q1, q2, _ = closest_point(T, t, p0, p1, p2)
    return (p0 - q0) ** 2 + (p1 - q1) ** 2 + (p2 - q2) ** 2


@nb.njit(**JIT)
def _counted(T: np.ndarray, S: np.ndarray, wt: np.ndarray, lo: int, hi: int, p: int, p0: float, p1: float,
             p2: float, q0: float, q1: float, q2: float, dq: float, same2: float) -> bool:
    """Whether the edge or vertex contact q of pair p, at distance dq from the centre p0..p2, is
    a distinct contact of its sphere (pairs lo:hi): the nearest point of every triangle that
    holds q (each is within dq, so in the sphere's pairs) is q itself, and of those triangles p
    comes first. Otherwise a neighbour of p comes nearer (q is on a flat or concave part seen
    past its edge: no wall of its own) or counts q already."""
    for o in range(lo, hi):
        if o == p or _far(S, wt[o], p0, p1, p2, dq * (1.0 + 1e-12)):
            continue
        if _dist2(T, wt[o], q0, q1, q2) > same2:
            continue  # triangle o does not hold q
        if _dist2(T, wt[o], p0, p1, p2) < dq * dq * (1.0 - 1e-12) or o < p:
            return False
    return True


# compiled once and called, as closest_point
@nb.njit(**JIT)
def sphere_wall(
    X: np.ndarray, r: np.ndarray, T: np.ndarray, S: np.ndarray, wt: np.ndarray, lo: int, hi: int, a: int,
    escaped: np.ndarray, f0: float, f1: float, f2: float,
) -> tuple[float, float, float, float, float, int]:
    """(f0, f1, f2) plus the wall forces of sphere a's pairs wt[lo:hi] with the triangles
    (:func:`wall_contacts`). Returns the force, the largest overlap rate, the sum of squared
    overlaps and the count of distinct contacts."""
    molr = 0.0
    e2 = 0.0
    contacts = 0
    p0, p1, p2 = X[0, a], X[1, a], X[2, a]
    ra = r[a]
    if escaped.shape[0] > 0 and escaped[a]:
        # outside: back towards the nearest wall point, by the touching depth
        best = np.inf
        b0 = b1 = b2 = 0.0
        for p in range(lo, hi):
            q0, q1, q2, _ = closest_point(T, wt[p], p0, p1, p2)
            dd = (p0 - q0) ** 2 + (p1 - q1) ** 2 + (p2 - q2) ** 2
            if dd < best:
                best, b0, b1, b2 = dd, q0, q1, q2
        if best < np.inf:
            d = np.sqrt(best)
            ov = ra + d
            w = ov / max(d, 1e-300)
            f0 += w * (b0 - p0)
            f1 += w * (b1 - p1)
            f2 += w * (b2 - p2)
            molr = ov / ra
            e2 = ov * ov
            contacts = 1
        return f0, f1, f2, molr, e2, contacts
    reach2 = ra * ra
    same2 = (_SAME_POINT * ra) ** 2
    for p in range(lo, hi):
        if _far(S, wt[p], p0, p1, p2, ra):
            continue
        q0, q1, q2, region = closest_point(T, wt[p], p0, p1, p2)
        g0, g1, g2 = p0 - q0, p1 - q1, p2 - q2
        dd = g0 * g0 + g1 * g1 + g2 * g2
        if dd >= reach2:
            continue
        d = np.sqrt(dd)
        if region != FACE and not _counted(T, S, wt, lo, hi, p, p0, p1, p2, q0, q1, q2, d, same2):
            continue
        ov = ra - d
        w = ov / max(d, 1e-300)
        f0 += w * g0
        f1 += w * g1
        f2 += w * g2
        molr = max(molr, ov / ra)
        e2 += ov * ov
        contacts += 1
    return f0, f1, f2, molr, e2, contacts


@nb.njit(**JIT)
def wall_contacts(
    X: np.ndarray, r: np.ndarray, T: np.ndarray, S: np.ndarray, wi: np.ndarray, wt: np.ndarray,
    escaped: np.ndarray, F: np.ndarray, count: np.ndarray,
) -> tuple[float, float]:
    """Add the wall forces of the sphere-triangle pairs (wi[p], wt[p]) (sorted by sphere) to
    F (3, n), and each sphere's distinct contacts to count (n,) unless count is empty; S (t, 7)
    the triangles' bounding spheres.
    Returns (largest overlap rate (r - d) / r, sum of squared overlaps)."""
    counting = count.shape[0] > 0
    molr = 0.0
    e2 = 0.0
    m = wi.shape[0]
    lo = 0
    while lo < m:
        a = wi[lo]
        hi = lo + 1
        while hi < m and wi[hi] == a:
            hi += 1
        f0, f1, f2, rate, sq, contacts = sphere_wall(X, r, T, S, wt, lo, hi, a, escaped, F[0, a], F[1, a], F[2, a])
        F[0, a] = f0
        F[1, a] = f1
        F[2, a] = f2
        molr = max(molr, rate)
        e2 += sq
        if counting:
            count[a] += contacts
        lo = hi
    return molr, e2


@nb.njit(**JIT)
def nearest_distance(P: np.ndarray, T: np.ndarray, wi: np.ndarray, wt: np.ndarray, out: np.ndarray) -> None:
    """out[a] = the smallest distance from P[:, a] to the triangles of its pairs (wi, wt sorted
    by point); points without a pair are left as they are."""
    for p in range(wi.shape[0]):
        a = wi[p]
        d = np.sqrt(_dist2(T, wt[p], P[0, a], P[1, a], P[2, a]))
        if d < out[a]:
            out[a] = d


@nb.njit(**JIT)
def _grid_cells(P: np.ndarray, lo: np.ndarray, size: float, dims: np.ndarray) -> np.ndarray:
    """(n,) the flat cell of each point of P (3, n), -1 outside the grid."""
    n = P.shape[1]
    out = np.empty(n, dtype=np.int64)
    for a in range(n):
        c = 0
        for k in range(3):
            v = int(np.floor((P[k, a] - lo[k]) / size))
            if v < 0 or v >= dims[k]:
                c = -1
                break
            c = c * dims[k] + v
        out[a] = c
    return out


@nb.njit(**JIT)
def _near_pairs(
    P: np.ndarray, reach: np.ndarray, cell: np.ndarray, start: np.ndarray, tris: np.ndarray, T: np.ndarray,
    S: np.ndarray, fill: bool, out_i: np.ndarray, out_j: np.ndarray,
) -> int:
    """The pairs (point a, triangle t) closer than reach[a], from the triangles of a's cell:
    counted, and written to out_i / out_j when ``fill``. Returns the count."""
    found = 0
    for a in range(P.shape[1]):
        c = cell[a]
        if c < 0:
            continue
        p0, p1, p2 = P[0, a], P[1, a], P[2, a]
        lim = reach[a] * reach[a]
        for s in range(start[c], start[c + 1]):
            t = tris[s]
            if not _far(S, t, p0, p1, p2, reach[a]) and _dist2(T, t, p0, p1, p2) < lim:
                if fill:
                    out_i[found] = a
                    out_j[found] = t
                found += 1
    return found


@nb.njit(**JIT)
def _block_distance(
    P: np.ndarray, upper: float, lo: np.ndarray, size: float, dims: np.ndarray, start: np.ndarray,
    tris: np.ndarray, T: np.ndarray, S: np.ndarray, first: bool, out: np.ndarray,
) -> None:
    """out[a] = the distance from P[:, a] to the nearest triangle of the cells within ``upper``
    of it (grid cells of ``size`` holding the triangles whose bounding box meets them), or
    ``inf`` if that is ``upper`` or more; with ``first`` it stops at the first triangle closer
    than ``upper`` (a test of whether the point is near the wall, not its distance)."""
    span = int(np.ceil(upper / size))
    for a in range(P.shape[1]):
        p0, p1, p2 = P[0, a], P[1, a], P[2, a]
        c0 = int(np.floor((p0 - lo[0]) / size))
        c1 = int(np.floor((p1 - lo[1]) / size))
        c2 = int(np.floor((p2 - lo[2]) / size))
        best = upper
        done = False
        for i in range(max(c0 - span, 0), min(c0 + span + 1, dims[0])):
            for j in range(max(c1 - span, 0), min(c1 + span + 1, dims[1])):
                base = (i * dims[1] + j) * dims[2]
                for k in range(max(c2 - span, 0), min(c2 + span + 1, dims[2])):
                    for s in range(start[base + k], start[base + k + 1]):
                        t = tris[s]
                        if _far(S, t, p0, p1, p2, best):
                            continue
                        d = np.sqrt(_dist2(T, t, p0, p1, p2))
                        if d < best:
                            best = d
                            done = first
                    if done:
                        break
                if done:
                    break
            if done:
                break
        out[a] = best if best < upper else np.inf


class TriangleGrid:
    """The wall triangles binned once into cubic cells of size ``cutoff``: each cell lists the
    triangles whose bounding box, grown by ``grow`` (default the cutoff), meets it; with the
    default, every triangle within the cutoff of a point is in the point's own cell.

    T: (t, 3, 3) the triangles' corners (T[t, c] corner c).
    """

    def __init__(self, T: np.ndarray, cutoff: float, grow: float | None = None):
        self.cutoff = float(cutoff)
        grow = self.cutoff if grow is None else float(grow)
        lo = T.min(axis=(0, 1)) - grow
        hi = T.max(axis=(0, 1)) + grow
        self.lo = lo
        self.dims = np.maximum(np.ceil((hi - lo) / cutoff).astype(np.int64), 1)
        tlo = np.floor((T.min(1) - grow - lo) / cutoff).astype(np.int64)
        thi = np.floor((T.max(1) + grow - lo) / cutoff).astype(np.int64)
        tlo = np.clip(tlo, 0, self.dims - 1)
        thi = np.clip(thi, 0, self.dims - 1)
        span = thi - tlo + 1
        counts = span.prod(1)
        tri = np.repeat(np.arange(len(T)), counts)
        k = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
        sy, sz = span[tri, 1], span[tri, 2]
        cx = tlo[tri, 0] + k // (sy * sz)
        cy = tlo[tri, 1] + (k // sz) % sy
        cz = tlo[tri, 2] + k % sz
        cid = (cx * self.dims[1] + cy) * self.dims[2] + cz
        order = np.argsort(cid, kind="stable")
        self.tris = tri[order].astype(np.int32)
        self.start = np.searchsorted(cid[order], np.arange(int(self.dims.prod()) + 1)).astype(np.int64)

    def pairs(self, T: np.ndarray, S: np.ndarray, P: np.ndarray, reach: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pairs (point, triangle) of the (3, n) points P closer than reach (n,) (each at most
        the grid's cutoff), sorted by point; S (t, 7) the triangles' bounds (:func:`bounding_spheres`)."""
        cell = _grid_cells(P, self.lo, self.cutoff, self.dims)
        m = _near_pairs(P, reach, cell, self.start, self.tris, T, S, False, _EMPTY, _EMPTY)
        i = np.empty(m, dtype=np.int32)
        j = np.empty(m, dtype=np.int32)
        _near_pairs(P, reach, cell, self.start, self.tris, T, S, True, i, j)
        return i, j


class SmoothWall:
    """The container's triangles as the smooth wall: (t, 3, 3) corners and the grid that finds
    the triangles near each sphere, rebuilt only when the cutoff leaves its range."""

    def __init__(self, T: np.ndarray):
        self.T = np.ascontiguousarray(T, dtype=np.float64).reshape(-1, 3, 3)
        self.S = bounding_spheres(self.T)
        self._grid: TriangleGrid | None = None

    @classmethod
    def of(cls, vertices: np.ndarray, triangles: np.ndarray) -> SmoothWall:
        """The wall of (V, 3) vertices and (t, 3) triangles."""
        return cls(np.asarray(vertices, dtype=np.float64)[np.asarray(triangles)])

    def grid(self, cutoff: float) -> TriangleGrid:
        """A grid whose cells serve the cutoff (the last one if it still does)."""
        g = self._grid
        if g is None or not _GRID_SHRINK * g.cutoff <= cutoff <= g.cutoff:
            g = self._grid = TriangleGrid(self.T, _GRID_ROOM * cutoff)
        return g

    def pairs(self, X: np.ndarray, reach: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The (sphere, triangle) pairs of the (3, n) centres X within reach (n,) of a triangle."""
        if X.shape[1] == 0:
            return _EMPTY, _EMPTY
        return self.grid(float(reach.max())).pairs(self.T, self.S, X, reach)

    def distance(self, points: np.ndarray, upper: float, near_only: bool = False) -> np.ndarray:
        """(k,) the exact distance from each of the (k, 3) points to the wall, ``inf`` where it is
        ``upper`` or more; with ``near_only`` some distance below ``upper`` (not the least) where
        the point is nearer than that: a cheap test of which points are far from the wall.
        Uses a grid of its own (cells of about the triangle size, without growth), so that the
        engine's stays as it is."""
        P = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3).T)
        out = np.full(P.shape[1], np.inf)
        if P.shape[1] == 0 or len(self.T) == 0:
            return out
        size = max(float(upper) / 4.0, 2.0 * float(np.median(self.S[:, 3])))
        grid = TriangleGrid(self.T, size, grow=0.0)
        _block_distance(P, float(upper), grid.lo, grid.cutoff, grid.dims, grid.start, grid.tris, self.T, self.S,
                        near_only, out)
        return out

    def contacts(self, x: np.ndarray, r: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
        """For the (n, 3) centres of radii r: (n,) the distance to the wall (``inf`` beyond
        (1 + tol) r_max) and (n,) the count of distinct wall contacts (a gap below tol r,
        overlaps included)."""
        X = np.ascontiguousarray(np.asarray(x, dtype=np.float64).T)
        reach = (1.0 + tol) * np.asarray(r, dtype=np.float64)
        dist = np.full(X.shape[1], np.inf)
        count = np.zeros(X.shape[1], dtype=np.int64)
        if X.shape[1] == 0:
            return dist, count
        grid = TriangleGrid(self.T, float(reach.max()))
        i, j = grid.pairs(self.T, self.S, X, reach)
        nearest_distance(X, self.T, i, j, dist)
        wall_contacts(X, reach, self.T, self.S, i, j, np.zeros(0, dtype=np.bool_), np.zeros((3, X.shape[1])), count)
        return dist, count
