"""The compiled pair loops: overlap forces of the harmonic contact energy, and the wall.

For the energy ``E = 1/2 sum_ij max(0, r_i + r_j - d_ij)^2`` each overlapping pair adds
``w (x_i - x_j)`` with ``w = overlap / d_ij`` to sphere i (and the opposite to j for internal
pairs); the paper's relaxation (eqs. 2-3) and FIRE both move along these forces. Pairs are
stored once (i < j), so each force is added to both ends and the loops are serial.

The wall is one-sided for a sphere flagged ``escaped`` (its centre is outside the container):
instead of the symmetric push, which would drive it further out, it is pushed back along the
inward normal of each boundary sphere whose tangent plane it is behind, by the touching depth
``r_i + r_b + out`` (:func:`wall_push`, shared by every loop over boundary pairs).

One fused loop per list reads both centres, tests the overlap and adds the force without
temporaries; in NumPy the same work is a dozen gathers and ``np.bincount`` scatters per pair.

In a periodic box (``Walls.box``, the edge lengths) the offset of two internal centres is their
minimum image: each component less the multiple of the edge nearest it. The periodic loops are
separate functions, so that the loops of a container pay nothing for it.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from .neighbours import JIT, PJIT


class Walls(NamedTuple):
    """The fixed boundary spheres as the kernels read them."""

    #: (3, m) centres
    B: np.ndarray
    #: (m,) radii
    rb: np.ndarray
    #: (3, m) outward unit normals, or (3, 0) when the wall is not one-sided
    NB: np.ndarray
    #: (3,) edge lengths of a periodic box [0, L), or (0,) in a container
    box: np.ndarray = np.zeros(0)
    #: (t, 3, 3) the corners of the smooth wall's triangles (:mod:`.smooth_wall`), or (0, 3, 3)
    T: np.ndarray = np.zeros((0, 3, 3))
    #: (t, 7) the bound of each of those triangles (:func:`.smooth_wall.bounding_spheres`)
    S: np.ndarray = np.zeros((0, 7))


@nb.njit(inline="always", **JIT)
def behind(d0: float, d1: float, d2: float, NB: np.ndarray, b: int) -> float:
    """How far the offset (d0, d1, d2) from boundary sphere b lies beyond its tangent plane
    (positive: behind the wall)."""
    return d0 * NB[0, b] + d1 * NB[1, b] + d2 * NB[2, b]


@nb.njit(inline="always", **JIT)
def wall_push(F: np.ndarray, a: int, d0: float, d1: float, d2: float, rs: float, NB: np.ndarray, b: int) -> float:
    """The one-sided wall: if the centre of sphere a, at offset (d0, d1, d2) from boundary
    sphere b, is behind b's tangent plane, add to F[:, a] the push along b's inward normal by
    the touching depth and return that depth; else return 0."""
    out = behind(d0, d1, d2, NB, b)
    if out <= 0.0:
        return 0.0
    ov = rs + out
    F[0, a] -= NB[0, b] * ov
    F[1, a] -= NB[1, b] * ov
    F[2, a] -= NB[2, b] * ov
    return ov


@nb.njit(inline="always", **JIT)
def offset(X: np.ndarray, a: int, b: int) -> tuple[float, float, float]:
    """The offset X[:, a] - X[:, b] of two internal centres."""
    return X[0, a] - X[0, b], X[1, a] - X[1, b], X[2, a] - X[2, b]


@nb.njit(inline="always", **JIT)
def image_offset(X: np.ndarray, a: int, b: int, box: np.ndarray) -> tuple[float, float, float]:
    """The minimum image of the offset X[:, a] - X[:, b] in the periodic box of edges box (3,)."""
    d0, d1, d2 = offset(X, a, b)
    return (d0 - box[0] * np.floor(d0 / box[0] + 0.5), d1 - box[1] * np.floor(d1 / box[1] + 0.5),
            d2 - box[2] * np.floor(d2 / box[2] + 0.5))


@nb.njit(**PJIT)
def pair_distances(X: np.ndarray, r: np.ndarray, i: np.ndarray, j: np.ndarray, box: np.ndarray,
                   d: np.ndarray, rs: np.ndarray) -> None:
    """d (P,): the distances of the internal pairs (i, j) (minimum images in a periodic box of
    edges ``box`` (3,); a container has ``box`` (0,)); rs (P,): their radius sums. One pass with
    no temporaries: the NumPy gathers of the same distances hold five arrays of the pairs at once
    (at a million spheres the largest transient of the run)."""
    periodic = box.shape[0] == 3
    for p in nb.prange(i.shape[0]):
        a, b = i[p], j[p]
        d0, d1, d2 = image_offset(X, a, b, box) if periodic else offset(X, a, b)
        d[p] = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        rs[p] = r[a] + r[b]


@nb.njit(inline="always", **JIT)
def add_pair(F: np.ndarray, a: int, b: int, w: float, d0: float, d1: float, d2: float) -> None:
    """Add w (d0, d1, d2) to F[:, a] and subtract it from F[:, b]."""
    F[0, a] += w * d0
    F[1, a] += w * d1
    F[2, a] += w * d2
    F[0, b] -= w * d0
    F[1, b] -= w * d1
    F[2, b] -= w * d2


@nb.njit(inline="always", **JIT)
def _contact(
    r: np.ndarray, F: np.ndarray, count: np.ndarray, a: int, b: int, d0: float, d1: float, d2: float
) -> tuple[float, float]:
    """The overlap force and contact of pair (a, b) at offset (d0, d1, d2), added to F and
    count; returns (overlap rate, squared overlap), zeros when the pair does not overlap."""
    dd = d0 * d0 + d1 * d1 + d2 * d2
    rs = r[a] + r[b]
    if dd >= rs * rs:
        return 0.0, 0.0
    dist = np.sqrt(dd)
    ov = rs - dist
    add_pair(F, a, b, ov / max(dist, 1e-300), d0, d1, d2)
    count[a] += 1
    count[b] += 1
    return ov / rs, ov * ov


@nb.njit(**JIT)
def internal_forces(
    X: np.ndarray, r: np.ndarray, i: np.ndarray, j: np.ndarray, F: np.ndarray, count: np.ndarray
) -> tuple[float, float]:
    """Add the overlap forces of internal pairs (i[p], j[p]) to F (3, n) and their contacts to
    count (n,). Returns (largest overlap rate, sum of squared overlaps)."""
    molr = 0.0
    e2 = 0.0
    for p in range(i.shape[0]):
        d0, d1, d2 = offset(X, i[p], j[p])
        rate, sq = _contact(r, F, count, i[p], j[p], d0, d1, d2)
        molr = max(molr, rate)
        e2 += sq
    return molr, e2


@nb.njit(**JIT)
def internal_forces_periodic(
    X: np.ndarray, r: np.ndarray, i: np.ndarray, j: np.ndarray, F: np.ndarray, count: np.ndarray, box: np.ndarray
) -> tuple[float, float]:
    """:func:`internal_forces` with minimum-image offsets in the periodic box (3,)."""
    molr = 0.0
    e2 = 0.0
    for p in range(i.shape[0]):
        d0, d1, d2 = image_offset(X, i[p], j[p], box)
        rate, sq = _contact(r, F, count, i[p], j[p], d0, d1, d2)
        molr = max(molr, rate)
        e2 += sq
    return molr, e2


# pairs per block of behind_wall's parallel loop
_PAIR_BLOCK = 4096


@nb.njit(inline="always", **JIT)
def sphere_bounds(i: np.ndarray, c: int, size: int) -> tuple[int, int]:
    """The pairs lo:hi of block c of ``size`` pairs sorted by their first ends i, moved on to
    whole spheres: a sphere whose pairs cross a block's start belongs to the block before, so
    that every sphere's pairs are in one block."""
    m = i.shape[0]
    lo = min(c * size, m)
    hi = min(lo + size, m)
    while 0 < lo < m and i[lo] == i[lo - 1]:
        lo += 1
    while 0 < hi < m and i[hi] == i[hi - 1]:
        hi += 1
    return lo, max(lo, hi)


@nb.njit(**PJIT)
def behind_wall(X: np.ndarray, walls: Walls, i: np.ndarray, j: np.ndarray, flag: np.ndarray) -> int:
    """Mark in flag (n,) the internal spheres whose centre is behind the tangent plane of a
    boundary sphere of their list (pairs (i[p], j[p]), sorted by i); returns how many were
    marked. In parallel by blocks of whole spheres' pairs."""
    B, NB = walls.B, walls.NB
    nblk = (i.shape[0] + _PAIR_BLOCK - 1) // _PAIR_BLOCK
    marked = np.zeros(nblk, dtype=np.int64)
    for c in nb.prange(nblk):
        lo, hi = sphere_bounds(i, c, _PAIR_BLOCK)
        count = 0
        for p in range(lo, hi):
            a = i[p]
            if flag[a]:
                continue
            b = j[p]
            if behind(X[0, a] - B[0, b], X[1, a] - B[1, b], X[2, a] - B[2, b], NB, b) > 0.0:
                flag[a] = True
                count += 1
        marked[c] = count
    return marked.sum()


@nb.njit(**JIT)
def boundary_forces(
    X: np.ndarray, r: np.ndarray, walls: Walls, i: np.ndarray, j: np.ndarray, escaped: np.ndarray,
    F: np.ndarray, count: np.ndarray,
) -> tuple[float, float]:
    """Add the forces of internal-boundary pairs to F and count; returns (molr, sum ov^2).

    A pair overlaps as two spheres do, except that a sphere flagged ``escaped`` gets the
    one-sided push (:func:`wall_push`) from each boundary sphere it is behind.
    """
    molr = 0.0
    e2 = 0.0
    B, rb, NB = walls.B, walls.rb, walls.NB
    one_sided = NB.shape[1] > 0
    for p in range(i.shape[0]):
        a = i[p]
        b = j[p]
        d0 = X[0, a] - B[0, b]
        d1 = X[1, a] - B[1, b]
        d2 = X[2, a] - B[2, b]
        rs = r[a] + rb[b]
        ov = wall_push(F, a, d0, d1, d2, rs, NB, b) if one_sided and escaped[a] else 0.0
        if ov > 0.0:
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


@nb.njit(inline="always", **JIT)
def _pull(r: np.ndarray, F: np.ndarray, a: int, b: int, d0: float, d1: float, d2: float) -> float:
    """Add the overlap force of pair (a, b) at offset (d0, d1, d2) to F, branch-free; returns
    its w = (ra + rb) / d - 1, or 0."""
    dd = max(d0 * d0 + d1 * d1 + d2 * d2, 1e-300)
    w = max((r[a] + r[b]) / np.sqrt(dd) - 1.0, 0.0)
    add_pair(F, a, b, w, d0, d1, d2)
    return w


@nb.njit(**JIT)
def internal_pull(X: np.ndarray, r: np.ndarray, i: np.ndarray, j: np.ndarray, F: np.ndarray) -> float:
    """Add the overlap forces of internal pairs to F (3, n); returns the largest
    w = (ri + rj) / d - 1 (overlap over distance; the overlap rate is w / (1 + w)).

    Branch-free: a pair that does not overlap adds a zero force, which is cheaper than the
    mispredicted branch around it (about half the pairs of a Verlet list overlap)."""
    wmax = 0.0
    for p in range(i.shape[0]):
        d0, d1, d2 = offset(X, i[p], j[p])
        wmax = max(wmax, _pull(r, F, i[p], j[p], d0, d1, d2))
    return wmax


@nb.njit(**JIT)
def internal_pull_periodic(
    X: np.ndarray, r: np.ndarray, i: np.ndarray, j: np.ndarray, F: np.ndarray, box: np.ndarray
) -> float:
    """:func:`internal_pull` with minimum-image offsets in the periodic box (3,)."""
    wmax = 0.0
    for p in range(i.shape[0]):
        d0, d1, d2 = image_offset(X, i[p], j[p], box)
        wmax = max(wmax, _pull(r, F, i[p], j[p], d0, d1, d2))
    return wmax


@nb.njit(**JIT)
def boundary_pull(
    X: np.ndarray, r: np.ndarray, walls: Walls, i: np.ndarray, j: np.ndarray, escaped: np.ndarray, F: np.ndarray,
) -> tuple[float, float]:
    """:func:`boundary_forces` without contact counts, branch-free for spheres that are not
    escaped. Returns (largest w of ordinary pairs, largest overlap rate of escaped pushes)."""
    wmax = molr_out = 0.0
    B, rb, NB = walls.B, walls.rb, walls.NB
    one_sided = NB.shape[1] > 0
    for p in range(i.shape[0]):
        a = i[p]
        b = j[p]
        d0 = X[0, a] - B[0, b]
        d1 = X[1, a] - B[1, b]
        d2 = X[2, a] - B[2, b]
        rs = r[a] + rb[b]
        if one_sided and escaped[a]:
            ov = wall_push(F, a, d0, d1, d2, rs, NB, b)
            if ov > 0.0:
                molr_out = max(molr_out, ov / rs)
                continue
        dd = max(d0 * d0 + d1 * d1 + d2 * d2, 1e-300)
        w = max(rs / np.sqrt(dd) - 1.0, 0.0)
        F[0, a] += w * d0
        F[1, a] += w * d1
        F[2, a] += w * d2
        wmax = max(wmax, w)
    return wmax, molr_out


@nb.njit(inline="always", **JIT)
def _row_term(
    r: np.ndarray, a: int, b: int, d0: float, d1: float, d2: float, f0: float, f1: float, f2: float, wmax: float
) -> tuple[float, float, float, float]:
    """(f0, f1, f2) plus pair (a, b)'s overlap force at offset (d0, d1, d2), branch-free, and
    the larger of wmax and its w = (ra + rb) / d - 1."""
    dd = max(d0 * d0 + d1 * d1 + d2 * d2, 1e-300)
    w = max((r[a] + r[b]) / np.sqrt(dd) - 1.0, 0.0)
    return f0 + w * d0, f1 + w * d1, f2 + w * d2, max(wmax, w)


@nb.njit(inline="always", **JIT)
def row_pull(
    X: np.ndarray, r: np.ndarray, nbr: np.ndarray, lo: int, hi: int, a: int
) -> tuple[float, float, float, float]:
    """Sphere a's overlap force from its internal row nbr[lo:hi] (:class:`~.verlet.Rows`),
    summed in row order, and the row's largest w (as :func:`internal_pull`, whose sums it
    repeats exactly: the row holds the pairs in the pair loop's order, and each pair's term is
    the same up to its sign). Branch-free."""
    f0 = f1 = f2 = wmax = 0.0
    for q in range(lo, hi):
        d0, d1, d2 = offset(X, a, nbr[q])
        f0, f1, f2, wmax = _row_term(r, a, nbr[q], d0, d1, d2, f0, f1, f2, wmax)
    return f0, f1, f2, wmax


@nb.njit(inline="always", **JIT)
def row_pull_periodic(
    X: np.ndarray, r: np.ndarray, nbr: np.ndarray, lo: int, hi: int, a: int, box: np.ndarray
) -> tuple[float, float, float, float]:
    """:func:`row_pull` with minimum-image offsets in the periodic box (3,)."""
    f0 = f1 = f2 = wmax = 0.0
    for q in range(lo, hi):
        d0, d1, d2 = image_offset(X, a, nbr[q], box)
        f0, f1, f2, wmax = _row_term(r, a, nbr[q], d0, d1, d2, f0, f1, f2, wmax)
    return f0, f1, f2, wmax


@nb.njit(inline="always", **JIT)
def sphere_boundary(
    X: np.ndarray, r: np.ndarray, walls: Walls, bj: np.ndarray, lo: int, hi: int, a: int, escaped: np.ndarray,
    f0: float, f1: float, f2: float,
) -> tuple[float, float, float, float, float]:
    """(f0, f1, f2) plus the forces of sphere a's boundary pairs bj[lo:hi], as
    :func:`boundary_pull` adds them; returns the force, the largest w of ordinary pairs and the
    largest overlap rate of escaped pushes."""
    wmax = molr_out = 0.0
    B, rb, NB = walls.B, walls.rb, walls.NB
    pushed = NB.shape[1] > 0 and escaped[a]
    for q in range(lo, hi):
        b = bj[q]
        d0 = X[0, a] - B[0, b]
        d1 = X[1, a] - B[1, b]
        d2 = X[2, a] - B[2, b]
        rs = r[a] + rb[b]
        if pushed:
            out = behind(d0, d1, d2, NB, b)
            if out > 0.0:
                ov = rs + out
                f0 -= NB[0, b] * ov
                f1 -= NB[1, b] * ov
                f2 -= NB[2, b] * ov
                molr_out = max(molr_out, ov / rs)
                continue
        dd = max(d0 * d0 + d1 * d1 + d2 * d2, 1e-300)
        w = max(rs / np.sqrt(dd) - 1.0, 0.0)
        f0 += w * d0
        f1 += w * d1
        f2 += w * d2
        wmax = max(wmax, w)
    return f0, f1, f2, wmax, molr_out
