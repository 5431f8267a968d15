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
def _grid_pairs(
    P: np.ndarray, cell: np.ndarray, Q: np.ndarray, cell_start: np.ndarray, order: np.ndarray,
    dims: np.ndarray, cutoff2: float, same: bool, out_i: np.ndarray, out_j: np.ndarray,
) -> int:
    """The pair loop of :func:`grid_pairs`: writes pairs while they fit in out_i / out_j and
    returns how many there are in all."""
    n = P.shape[1]
    capacity = out_i.shape[0]
    d1, d2 = dims[1], dims[2]
    found = 0
    for a in range(n):
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                # within one set, half of the columns suffice: the other half finds the pair
                # from b's side; in a's own column the index order decides
                if same and (ox < 0 or (ox == 0 and oy < 0)):
                    continue
                own = same and ox == 0 and oy == 0
                base = ((cell[0, a] + ox) * d1 + (cell[1, a] + oy)) * d2 + cell[2, a]
                for t in range(cell_start[base - 1], cell_start[base + 2]):
                    b = order[t]
                    if own and b <= a:
                        continue
                    e0 = P[0, a] - Q[0, b]
                    e1 = P[1, a] - Q[1, b]
                    e2 = P[2, a] - Q[2, b]
                    if e0 * e0 + e1 * e1 + e2 * e2 < cutoff2:
                        if found < capacity:
                            out_i[found] = a
                            out_j[found] = b
                        found += 1
    return found


# The grid never has more cells than this many per point (a coarser cell only adds candidates).
_CELLS_PER_POINT = 8


def grid_pairs(
    P: np.ndarray, Q: np.ndarray | None, cutoff: float, expect: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """All pairs closer than ``cutoff`` between the (3, n) points P and the (3, m) points Q, or
    within P (each pair once) when Q is None: linked cells of size >= ``cutoff``, the
    three cells along z of each of the 9 columns around a point being one contiguous range.
    O(n + m). ``expect`` is a guess of the pair count (the last build's); one pass fills lists
    of that size, a second runs only if they were too small. Returns int32 index arrays
    (i into P, j into Q or P), ordered by i."""
    same = Q is None
    Q = P if Q is None else Q
    n = P.shape[1]
    if n == 0 or Q.shape[1] == 0:
        return np.zeros(0, np.int32), np.zeros(0, np.int32)
    lo = np.minimum(P.min(axis=1), Q.min(axis=1))
    span = np.maximum(P.max(axis=1), Q.max(axis=1)) - lo
    size = max(cutoff, (float(np.prod(span + cutoff)) / (_CELLS_PER_POINT * (n + Q.shape[1]))) ** (1.0 / 3.0))
    # one empty layer of cells on every side, so that neighbour cells never wrap around
    lo = lo - size
    dims = np.floor((span + 2.0 * size) / size).astype(np.int64) + 2
    cq = np.floor((Q - lo[:, None]) / size).astype(np.int64)
    keys = (cq[0] * dims[1] + cq[1]) * dims[2] + cq[2]
    order = np.argsort(keys, kind="stable").astype(np.int32)
    cell_start = np.zeros(int(np.prod(dims)) + 1, dtype=np.int64)
    cell_start[1:] = np.cumsum(np.bincount(keys, minlength=int(np.prod(dims))))
    cp = cq if same else np.floor((P - lo[:, None]) / size).astype(np.int64)
    capacity = int(1.1 * expect) + 1024
    while True:
        out_i = np.empty(capacity, dtype=np.int32)
        out_j = np.empty(capacity, dtype=np.int32)
        found = _grid_pairs(P, cp, Q, cell_start, order, dims, cutoff * cutoff, same, out_i, out_j)
        if found <= capacity:
            return out_i[:found].copy(), out_j[:found].copy()
        capacity = found


@nb.njit(**_JIT)
def fire_power(F: np.ndarray, V: np.ndarray) -> float:
    """The power F . V of a FIRE step."""
    p = 0.0
    for k in range(3):
        for a in range(F.shape[1]):
            p += F[k, a] * V[k, a]
    return p


@nb.njit(**_JIT)
def fire_move(X: np.ndarray, V: np.ndarray, F: np.ndarray, dt: float, alpha: float, cap: float) -> None:
    """One FIRE update in place: V += dt F, mixed towards F by alpha (Bitzek et al. 2006), then
    X += dt V with the largest component of the move limited to ``cap``."""
    vv = 0.0
    ff = 0.0
    for k in range(3):
        for a in range(F.shape[1]):
            V[k, a] += dt * F[k, a]
            vv += V[k, a] * V[k, a]
            ff += F[k, a] * F[k, a]
    mix = alpha * np.sqrt(vv / ff) if ff > 0.0 else 0.0
    keep = 1.0 - alpha if ff > 0.0 else 1.0
    big = 0.0
    for k in range(3):
        for a in range(F.shape[1]):
            V[k, a] = keep * V[k, a] + mix * F[k, a]
            big = max(big, abs(dt * V[k, a]))
    scale = dt * min(1.0, cap / big) if big > 0.0 else dt
    for k in range(3):
        for a in range(F.shape[1]):
            X[k, a] += scale * V[k, a]
