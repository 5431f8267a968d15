"""Compiled inner loops of the packing engine (numba).

Each iteration of the engine visits every pair of its Verlet lists once. In NumPy that is a
dozen gathers and temporaries per pair plus ``np.bincount`` scatters; one fused loop that reads
the two centres, tests the overlap and adds the force to both spheres does the same work in a
single pass without temporaries (4-8x faster per iteration, see ``examples/benchmark.py``).
The loops are serial: pairs are stored once (i < j), so each force is added to both ends.

Arrays follow :class:`packmesh.packing.OverlapSystem`: coordinates as (3, n) rows, pair
indices as int32 arrays.
"""

from __future__ import annotations

import numba as nb
import numpy as np

_JIT = {"cache": True, "nogil": True, "boundscheck": False}


@nb.njit(**_JIT)
def internal_forces(
    X: np.ndarray, r: np.ndarray, i: np.ndarray, j: np.ndarray, F: np.ndarray, count: np.ndarray
) -> tuple[float, float]:
    """Add the overlap forces of internal pairs (i[p], j[p]) to F (3, n) and their contacts to
    count (n,). Returns (largest overlap rate, sum of squared overlaps)."""
    molr = 0.0
    e2 = 0.0
    x0, x1, x2 = X[0], X[1], X[2]
    f0, f1, f2 = F[0], F[1], F[2]
    for p in range(i.shape[0]):
        a = i[p]
        b = j[p]
        d0 = x0[a] - x0[b]
        d1 = x1[a] - x1[b]
        d2 = x2[a] - x2[b]
        dd = d0 * d0 + d1 * d1 + d2 * d2
        rs = r[a] + r[b]
        if dd < rs * rs:
            dist = np.sqrt(dd)
            ov = rs - dist
            w = ov / max(dist, 1e-300)
            f0[a] += w * d0
            f1[a] += w * d1
            f2[a] += w * d2
            f0[b] -= w * d0
            f1[b] -= w * d1
            f2[b] -= w * d2
            count[a] += 1
            count[b] += 1
            molr = max(molr, ov / rs)
            e2 += ov * ov
    return molr, e2


@nb.njit(**_JIT)
def behind_wall(X: np.ndarray, B: np.ndarray, NB: np.ndarray, i: np.ndarray, j: np.ndarray, flag: np.ndarray) -> int:
    """Mark in flag (n,) the internal spheres whose centre is behind the tangent plane of a
    boundary sphere of their list (pairs (i[p], j[p])); returns how many were marked."""
    marked = 0
    for p in range(i.shape[0]):
        a = i[p]
        if flag[a]:
            continue
        b = j[p]
        out = (X[0, a] - B[0, b]) * NB[0, b] + (X[1, a] - B[1, b]) * NB[1, b] + (X[2, a] - B[2, b]) * NB[2, b]
        if out > 0.0:
            flag[a] = True
            marked += 1
    return marked


@nb.njit(**_JIT)
def boundary_forces(
    X: np.ndarray,
    r: np.ndarray,
    B: np.ndarray,
    rb: np.ndarray,
    NB: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    escaped: np.ndarray,
    F: np.ndarray,
    count: np.ndarray,
) -> tuple[float, float]:
    """Add the forces of internal-boundary pairs to F and count; returns (molr, sum ov^2).

    A pair overlaps as two spheres do, except that a sphere flagged ``escaped`` (its centre
    is outside the container) is pushed back along the inward normal of each boundary sphere
    whose tangent plane it is behind, by the touching depth ``ri + rj + out``. NB may have
    zero columns when the wall has no normals (then nothing is escaped).
    """
    molr = 0.0
    e2 = 0.0
    one_sided = NB.shape[1] > 0
    for p in range(i.shape[0]):
        a = i[p]
        b = j[p]
        d0 = X[0, a] - B[0, b]
        d1 = X[1, a] - B[1, b]
        d2 = X[2, a] - B[2, b]
        rs = r[a] + rb[b]
        if one_sided and escaped[a]:
            out = d0 * NB[0, b] + d1 * NB[1, b] + d2 * NB[2, b]
            if out > 0.0:
                ov = rs + out
                F[0, a] -= NB[0, b] * ov
                F[1, a] -= NB[1, b] * ov
                F[2, a] -= NB[2, b] * ov
                count[a] += 1
                molr = max(molr, ov / rs)
                e2 += ov * ov
                continue
        dd = d0 * d0 + d1 * d1 + d2 * d2
        if dd < rs * rs:
            dist = np.sqrt(dd)
            ov = rs - dist
            w = ov / max(dist, 1e-300)
            F[0, a] += w * d0
            F[1, a] += w * d1
            F[2, a] += w * d2
            count[a] += 1
            molr = max(molr, ov / rs)
            e2 += ov * ov
    return molr, e2


@nb.njit(**_JIT)
def _cells(P: np.ndarray, lo: np.ndarray, size: float, dims: np.ndarray) -> np.ndarray:
    """(3, n) cell coordinates of the points P, clamped to the inner cells [1, dims - 2] so
    that the neighbour cells of every point exist. Clamping is safe: a point beyond the
    outer (empty) layer of cells is farther than one cell size from every point of the grid."""
    n = P.shape[1]
    c = np.empty((3, n), dtype=np.int64)
    for k in range(3):
        for a in range(n):
            v = int(np.floor((P[k, a] - lo[k]) / size))
            c[k, a] = min(max(v, 1), dims[k] - 2)
    return c


@nb.njit(**_JIT)
def _sort_cells(c: np.ndarray, dims: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Counting sort of points by cell (x-major, z fastest): (order (m,) int32, start
    (cells + 1,) int64), the points of cell k being order[start[k]:start[k + 1]]."""
    m = c.shape[1]
    cells = dims[0] * dims[1] * dims[2]
    start = np.zeros(cells + 1, dtype=np.int64)
    key = np.empty(m, dtype=np.int64)
    for a in range(m):
        key[a] = (c[0, a] * dims[1] + c[1, a]) * dims[2] + c[2, a]
        start[key[a] + 1] += 1
    for k in range(cells):
        start[k + 1] += start[k]
    fill = start[:-1].copy()
    order = np.empty(m, dtype=np.int32)
    for a in range(m):
        order[fill[key[a]]] = a
        fill[key[a]] += 1
    return order, start


@nb.njit(**_JIT)
def _grid_pairs(
    P: np.ndarray, cell: np.ndarray, Qs: np.ndarray, order: np.ndarray, cell_start: np.ndarray,
    dims: np.ndarray, cutoff2: float, out_i: np.ndarray, out_j: np.ndarray,
) -> int:
    """The pair loop of :meth:`CellGrid.pairs` between other points P and the grid: Qs is the
    grid's points in cell order, so the candidates of a cell range are read contiguously.
    Writes pairs while they fit in out_i / out_j and returns how many there are in all."""
    n = P.shape[1]
    last = out_i.shape[0] - 1
    d1, d2 = dims[1], dims[2]
    found = 0
    for a in range(n):
        pa0, pa1, pa2 = P[0, a], P[1, a], P[2, a]
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                base = ((cell[0, a] + ox) * d1 + (cell[1, a] + oy)) * d2 + cell[2, a]
                for t in range(cell_start[base - 1], cell_start[base + 2]):
                    e0 = pa0 - Qs[0, t]
                    e1 = pa1 - Qs[1, t]
                    e2 = pa2 - Qs[2, t]
                    # branch-free: every candidate is written, and kept by advancing found
                    # (about half are in range, a branch on it would be mispredicted often)
                    slot = min(found, last)
                    out_i[slot] = a
                    out_j[slot] = order[t]
                    found += e0 * e0 + e1 * e1 + e2 * e2 < cutoff2
    return found


@nb.njit(**_JIT)
def _self_pairs(
    Qs: np.ndarray, order: np.ndarray, cell_start: np.ndarray, dims: np.ndarray, cutoff2: float,
    out_i: np.ndarray, out_j: np.ndarray,
) -> int:
    """The pairs within the grid's own points, each once, visited in cell order: each point
    against the rest of its own column (from the next point on) and the 4 columns ahead of
    it, so that both ends of every candidate are read from the sorted copy Qs. Writes
    original indices (order[.]); branch-free like :func:`_grid_pairs`."""
    d1, d2 = dims[1], dims[2]
    last = out_i.shape[0] - 1
    found = 0
    for c in range(dims[0] * d1 * d2):
        for a in range(cell_start[c], cell_start[c + 1]):
            pa0, pa1, pa2 = Qs[0, a], Qs[1, a], Qs[2, a]
            ia = order[a]
            for col in range(5):
                # own column, then (0, +1) and (+1, -1..+1) in (x, y): all later in the order
                ox = 0 if col < 2 else 1
                oy = col if col < 2 else col - 3
                base = c + (ox * d1 + oy) * d2
                first = a + 1 if col == 0 else cell_start[base - 1]
                for t in range(first, cell_start[base + 2]):
                    e0 = pa0 - Qs[0, t]
                    e1 = pa1 - Qs[1, t]
                    e2 = pa2 - Qs[2, t]
                    slot = min(found, last)
                    out_i[slot] = ia
                    out_j[slot] = order[t]
                    found += e0 * e0 + e1 * e1 + e2 * e2 < cutoff2
    return found


@nb.njit(**_JIT)
def _by_first(i: np.ndarray, j: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The pairs (i, j) reordered by i (counting sort, stable), so that the pair loops read
    the first ends in memory order. The grid visits the spheres in the order of their last
    re-sort (:func:`cell_order`) except for those that have changed cells since, so this is
    close to the identity and its writes nearly sequential."""
    start = np.zeros(n + 1, dtype=np.int64)
    for p in range(i.shape[0]):
        start[i[p] + 1] += 1
    for a in range(n):
        start[a + 1] += start[a]
    si = np.empty_like(i)
    sj = np.empty_like(j)
    for p in range(i.shape[0]):
        q = start[i[p]]
        si[q] = i[p]
        sj[q] = j[p]
        start[i[p]] = q + 1
    return si, sj


# The grid never has more cells than this many per point (a coarser cell only adds candidates).
_CELLS_PER_POINT = 8


def _layout(
    Q: np.ndarray, size: float, lo: np.ndarray | None = None, hi: np.ndarray | None = None
) -> tuple[float, np.ndarray, np.ndarray]:
    """The cells of a :class:`CellGrid` of the (3, m) points Q: (edge, lower corner (3,) of
    the first cell, cells per axis (3,)); the edge is at least ``size``."""
    lo = Q.min(axis=1) if lo is None else lo
    hi = Q.max(axis=1) if hi is None else hi
    span = hi - lo
    size = max(size, (float(np.prod(span + size)) / (_CELLS_PER_POINT * max(Q.shape[1], 1))) ** (1.0 / 3.0))
    corner = np.ascontiguousarray(lo - size, dtype=np.float64)
    return size, corner, np.floor((span + 2.0 * size) / size).astype(np.int64) + 2


def cell_order(P: np.ndarray, size: float) -> np.ndarray:
    """(n,) the order of the (3, n) points P in which a :class:`CellGrid` of edge ``size``
    visits them (cells x-major, z fastest; stable within a cell). Points stored in this order
    are read as a few forward streams by the pair loops (each neighbour column and slab is a
    fixed distance ahead in memory), which the hardware prefetches, and a grid built on them
    has the identity as its order."""
    if P.shape[1] == 0:
        return np.zeros(0, dtype=np.int32)
    size, lo, dims = _layout(P, size)
    return _sort_cells(_cells(P, lo, size, dims), dims)[0]


class CellGrid:
    """The (3, m) points Q sorted into cubic cells of edge ``size`` (linked cells as a counting
    sort): built once for points that do not move (the boundary spheres) and asked for the
    pairs within any cutoff up to ``size``. The box is Q's bounding box (or ``lo``-``hi``)
    with one empty layer of cells around it."""

    def __init__(self, Q: np.ndarray, size: float, lo: np.ndarray | None = None, hi: np.ndarray | None = None):
        self.size, self.lo, self.dims = _layout(Q, size, lo, hi)
        self.order, self.start = _sort_cells(_cells(Q, self.lo, self.size, self.dims), self.dims)
        self.Qs = np.ascontiguousarray(Q[:, self.order])

    def pairs(
        self, P: np.ndarray, cutoff: float, expect: int = 0, same: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pairs (i into P, j into Q) closer than ``cutoff`` <= size, ordered by i; with
        ``same`` P is Q and each pair is given once. ``expect`` guesses the count
        (the last build's): one pass fills lists of that size, a second runs only if they
        were too small. Returns int32 arrays."""
        if cutoff > self.size:
            raise ValueError("cutoff larger than the cell size")
        if P.shape[1] == 0 or self.Qs.shape[1] == 0:
            return np.zeros(0, np.int32), np.zeros(0, np.int32)
        cp = None if same else _cells(P, self.lo, self.size, self.dims)
        capacity = int(1.1 * expect) + 1024
        while True:
            out_i = np.empty(capacity, dtype=np.int32)
            out_j = np.empty(capacity, dtype=np.int32)
            if cp is None:
                found = _self_pairs(self.Qs, self.order, self.start, self.dims, cutoff * cutoff, out_i, out_j)
            else:
                found = _grid_pairs(P, cp, self.Qs, self.order, self.start, self.dims, cutoff * cutoff, out_i, out_j)
            if found < capacity:  # the last slot is scratch while the lists overflow
                if cp is None:
                    return _by_first(out_i[:found], out_j[:found], P.shape[1])
                return out_i[:found].copy(), out_j[:found].copy()
            capacity = found + 1

    def covers(self, P: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """(n,) bool: whether each of the (3, n) points P lies inside a sphere centred on a grid
        point, with its ``radius`` (m,) (at most the cell size)."""
        if float(np.max(radius, initial=0.0)) > self.size:
            raise ValueError("radius larger than the cell size")
        out = np.zeros(P.shape[1], dtype=np.bool_)
        if self.Qs.shape[1] and P.shape[1]:
            rs2 = np.ascontiguousarray(np.asarray(radius, dtype=np.float64)[self.order] ** 2)
            _covered(P, _cells(P, self.lo, self.size, self.dims), self.Qs, rs2, self.start, self.dims, out)
        return out


@nb.njit(**_JIT)
def _covered(
    P: np.ndarray, cell: np.ndarray, Qs: np.ndarray, rs2: np.ndarray, cell_start: np.ndarray, dims: np.ndarray,
    out: np.ndarray,
) -> None:
    """out[a] = whether P[:, a] lies inside some sphere (Qs[:, t], sqrt(rs2[t])) of the grid;
    the search of a point stops at its first covering sphere."""
    d1, d2 = dims[1], dims[2]
    for a in range(P.shape[1]):
        pa0, pa1, pa2 = P[0, a], P[1, a], P[2, a]
        hit = False
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                base = ((cell[0, a] + ox) * d1 + (cell[1, a] + oy)) * d2 + cell[2, a]
                for t in range(cell_start[base - 1], cell_start[base + 2]):
                    e0 = pa0 - Qs[0, t]
                    e1 = pa1 - Qs[1, t]
                    e2 = pa2 - Qs[2, t]
                    if e0 * e0 + e1 * e1 + e2 * e2 < rs2[t]:
                        hit = True
                        break
                if hit:
                    break
            if hit:
                break
        out[a] = hit


def grid_pairs(
    P: np.ndarray, Q: np.ndarray | None, cutoff: float, expect: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """All pairs closer than ``cutoff`` between the (3, n) points P and the (3, m) points Q, or
    within P (each pair once) when Q is None: linked cells of size >= ``cutoff``, the
    three cells along z of each of the 9 columns around a point being one contiguous range.
    O(n + m). Returns int32 index arrays (i into P, j into Q or P), ordered by i."""
    if Q is None:
        if P.shape[1] == 0:
            return np.zeros(0, np.int32), np.zeros(0, np.int32)
        return CellGrid(P, cutoff).pairs(P, cutoff, expect, same=True)
    if P.shape[1] == 0 or Q.shape[1] == 0:
        return np.zeros(0, np.int32), np.zeros(0, np.int32)
    lo = np.minimum(P.min(axis=1), Q.min(axis=1))
    hi = np.maximum(P.max(axis=1), Q.max(axis=1))
    return CellGrid(Q, cutoff, lo, hi).pairs(P, cutoff, expect)


@nb.njit(**_JIT)
def internal_pull(X: np.ndarray, r: np.ndarray, i: np.ndarray, j: np.ndarray, F: np.ndarray) -> float:
    """Add the overlap forces of internal pairs to F (3, n); returns the largest
    w = (ri + rj) / d - 1 (overlap over distance; the overlap rate is w / (1 + w)).

    Branch-free: a pair that does not overlap adds a zero force, which is cheaper than the
    mispredicted branch around it (about half the pairs of a Verlet list overlap)."""
    wmax = 0.0
    x0, x1, x2 = X[0], X[1], X[2]
    f0, f1, f2 = F[0], F[1], F[2]
    for p in range(i.shape[0]):
        a = i[p]
        b = j[p]
        d0 = x0[a] - x0[b]
        d1 = x1[a] - x1[b]
        d2 = x2[a] - x2[b]
        dd = max(d0 * d0 + d1 * d1 + d2 * d2, 1e-300)
        w = max((r[a] + r[b]) / np.sqrt(dd) - 1.0, 0.0)
        f0[a] += w * d0
        f1[a] += w * d1
        f2[a] += w * d2
        f0[b] -= w * d0
        f1[b] -= w * d1
        f2[b] -= w * d2
        wmax = max(wmax, w)
    return wmax


@nb.njit(**_JIT)
def boundary_pull(
    X: np.ndarray, r: np.ndarray, B: np.ndarray, rb: np.ndarray, NB: np.ndarray,
    i: np.ndarray, j: np.ndarray, escaped: np.ndarray, F: np.ndarray,
) -> tuple[float, float]:
    """:func:`boundary_forces` without contact counts, branch-free for spheres that are not
    escaped. Returns (largest w of ordinary pairs, largest overlap rate of escaped pushes)."""
    wmax = 0.0
    molr_out = 0.0
    one_sided = NB.shape[1] > 0
    for p in range(i.shape[0]):
        a = i[p]
        b = j[p]
        d0 = X[0, a] - B[0, b]
        d1 = X[1, a] - B[1, b]
        d2 = X[2, a] - B[2, b]
        rs = r[a] + rb[b]
        if one_sided and escaped[a]:
            out = d0 * NB[0, b] + d1 * NB[1, b] + d2 * NB[2, b]
            if out > 0.0:
                ov = rs + out
                F[0, a] -= NB[0, b] * ov
                F[1, a] -= NB[1, b] * ov
                F[2, a] -= NB[2, b] * ov
                molr_out = max(molr_out, ov / rs)
                continue
        dd = max(d0 * d0 + d1 * d1 + d2 * d2, 1e-300)
        w = max(rs / np.sqrt(dd) - 1.0, 0.0)
        F[0, a] += w * d0
        F[1, a] += w * d1
        F[2, a] += w * d2
        wmax = max(wmax, w)
    return wmax, molr_out


@nb.njit(**_JIT)
def _farther(X: np.ndarray, X_ref: np.ndarray, a: int, far1: float, far2: float) -> tuple[float, float]:
    """The two largest squared distances from X_ref, (far1, far2), updated with sphere a's."""
    e0 = X[0, a] - X_ref[0, a]
    e1 = X[1, a] - X_ref[1, a]
    e2 = X[2, a] - X_ref[2, a]
    e = e0 * e0 + e1 * e1 + e2 * e2
    if e > far2:
        return max(far1, e), min(far1, e)
    return far1, far2


# fire_chunk's exit codes
CHUNK_DONE, CHUNK_RELAXED, CHUNK_SETTLED, CHUNK_REBUILD = 0, 1, 2, 3


@nb.njit(**_JIT)
def fire_chunk(
    X: np.ndarray, V: np.ndarray, F: np.ndarray, r: np.ndarray, i: np.ndarray, j: np.ndarray,
    B: np.ndarray, rb: np.ndarray, NB: np.ndarray, bi: np.ndarray, bj: np.ndarray,
    escaped: np.ndarray, X_ref: np.ndarray, reach: float, state: np.ndarray, consts: np.ndarray,
    steps: int, molr_tol: float, force_tol: float, cap: float,
) -> tuple[int, int, float]:
    """Up to ``steps`` FIRE iterations (Bitzek et al. 2006) on the overlap energy, in one call.

    Each iteration: forces F (3, n) of the Verlet lists (i, j) and (bi, bj); stop if the
    largest overlap rate molr < molr_tol (CHUNK_RELAXED) or the largest force is below
    ``force_tol`` times molr (CHUNK_SETTLED); else one FIRE step on X and V (3, n), no move
    longer than ``cap`` in any component. Before each iteration, stop (CHUNK_REBUILD) once
    the two largest distances of centres from where they were at the last list build (X_ref)
    add up to ``reach``: a pair missing from the lists could then overlap. ``state`` =
    [dt, alpha, positive steps] is updated in place; ``consts`` = [dt_max, n_min, f_inc,
    f_dec, alpha0, f_alpha]. ``escaped`` (n,) flags the centres outside the container, fixed
    for the call. Returns (exit code, iterations done, last molr); F (3, n) is work space.
    """
    n = X.shape[1]
    dt_max, n_min, f_inc, f_dec, alpha0, f_alpha = consts[0], consts[1], consts[2], consts[3], consts[4], consts[5]
    dt, alpha, positive = state[0], state[1], state[2]
    molr = 0.0
    done = 0
    code = CHUNK_DONE
    # Two passes over the spheres per iteration besides the pair loops: sums (power, |V|^2,
    # |F|^2, largest force), then the velocity update and move (which also measures the
    # distance from X_ref and clears F for the next forces): at a million spheres the arrays
    # are far larger than the caches and each pass costs about as much as a tenth of the pairs.
    far1 = 0.0  # the two largest squared distances from X_ref
    far2 = 0.0
    for a in range(n):
        far1, far2 = _farther(X, X_ref, a, far1, far2)
        F[0, a] = 0.0
        F[1, a] = 0.0
        F[2, a] = 0.0
    while done < steps:
        if np.sqrt(far1) + np.sqrt(far2) >= reach:
            code = CHUNK_REBUILD
            break
        w = internal_pull(X, r, i, j, F)
        w_b, molr_out = boundary_pull(X, r, B, rb, NB, bi, bj, escaped, F)
        w = max(w, w_b)
        molr = max(w / (1.0 + w), molr_out)
        if molr < molr_tol:
            code = CHUNK_RELAXED
            break
        power = 0.0
        vv = 0.0
        ff = 0.0
        fmax2 = 0.0
        for a in range(n):
            g0, g1, g2 = F[0, a], F[1, a], F[2, a]
            power += g0 * V[0, a] + g1 * V[1, a] + g2 * V[2, a]
            vv += V[0, a] * V[0, a] + V[1, a] * V[1, a] + V[2, a] * V[2, a]
            g = g0 * g0 + g1 * g1 + g2 * g2
            ff += g
            fmax2 = max(fmax2, g)
        if np.sqrt(fmax2) < force_tol * molr:
            code = CHUNK_SETTLED
            break
        if power > 0.0:
            positive += 1.0
            if positive > n_min:
                dt = min(dt * f_inc, dt_max)
                alpha *= f_alpha
        else:
            # uphill: step back half a step, stop, and restart slower
            positive = 0.0
            dt *= f_dec
            alpha = alpha0
            for k in range(3):
                for a in range(n):
                    X[k, a] -= 0.5 * dt * V[k, a]
                    V[k, a] = 0.0
            power = 0.0
            vv = 0.0
        # V + dt F has |.|^2 = vv + 2 dt power + dt^2 ff; FIRE mixes it towards F with alpha
        vn = vv + 2.0 * dt * power + dt * dt * ff
        mix = alpha * np.sqrt(vn / ff) if ff > 0.0 else 0.0
        keep = 1.0 - alpha if ff > 0.0 else 1.0
        # velocity update and move in one pass, with the full step dt; in the rare step whose
        # largest move exceeds the cap, a second pass takes the excess back
        big = 0.0
        far1 = 0.0
        far2 = 0.0
        for a in range(n):
            v0 = keep * (V[0, a] + dt * F[0, a]) + mix * F[0, a]
            v1 = keep * (V[1, a] + dt * F[1, a]) + mix * F[1, a]
            v2 = keep * (V[2, a] + dt * F[2, a]) + mix * F[2, a]
            V[0, a] = v0
            V[1, a] = v1
            V[2, a] = v2
            big = max(big, abs(v0), abs(v1), abs(v2))
            X[0, a] += dt * v0
            X[1, a] += dt * v1
            X[2, a] += dt * v2
            far1, far2 = _farther(X, X_ref, a, far1, far2)
            F[0, a] = 0.0
            F[1, a] = 0.0
            F[2, a] = 0.0
        if big * dt > cap:
            back = dt - cap / big
            far1 = 0.0
            far2 = 0.0
            for a in range(n):
                X[0, a] -= back * V[0, a]
                X[1, a] -= back * V[1, a]
                X[2, a] -= back * V[2, a]
                far1, far2 = _farther(X, X_ref, a, far1, far2)
        done += 1
    state[0], state[1], state[2] = dt, alpha, positive
    return code, done, molr
