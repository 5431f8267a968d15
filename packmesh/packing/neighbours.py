"""Neighbours: a linked-cell grid and the cell order of the spheres.

The grid sorts points into cubic cells by a counting sort (x-major, z fastest), so that the
three cells along z of each of the 9 columns around a point are one contiguous range; the pair
searches are O(n + m). Spheres stored in the grid's cell order (:func:`cell_order`) are read as
a few forward streams by every pair loop. The Verlet lists built on the grid are in
:mod:`.verlet`.

In a periodic box the grid also holds the images of the points near the faces
(:func:`ghosts`), so the same searches find the pairs across the faces
(:func:`periodic_pairs`).

Coordinates are (3, n) float64 rows; pair indices are int32 arrays.
"""

from __future__ import annotations

import os

# OpenMP's threads (numba's default threading layer) sleep between the parallel passes instead of
# spinning first, unless the environment says otherwise: on a machine whose cores are busy with
# other work, spinning threads take the core from the thread that runs the iteration's serial
# part (a 10k-sphere iteration on 2 threads took 9x as long as on 1; sleeping, as long). Read
# when the threads start, at the first parallel pass.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba as nb  # noqa: E402
import numpy as np  # noqa: E402

JIT = {"cache": True, "nogil": True, "boundscheck": False}
# the parallel loops (numba prange, on the threads of :mod:`.threads`)
PJIT = {**JIT, "parallel": True}


@nb.njit(**JIT)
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


@nb.njit(**JIT)
def _sort_cells(c: np.ndarray, dims: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Counting sort of points by cell (x-major, z fastest): (order (m,) int32, start
    (cells + 1,) int32), the points of cell k being order[start[k]:start[k + 1]]."""
    m = c.shape[1]
    cells = dims[0] * dims[1] * dims[2]
    start = np.zeros(cells + 1, dtype=np.int32)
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


@nb.njit(inline="always", **JIT)
def _dist2(p0: float, p1: float, p2: float, Qs: np.ndarray, t: int) -> float:
    """Squared distance from (p0, p1, p2) to the grid point Qs[:, t]."""
    e0 = p0 - Qs[0, t]
    e1 = p1 - Qs[1, t]
    e2 = p2 - Qs[2, t]
    return e0 * e0 + e1 * e1 + e2 * e2


@nb.njit(inline="always", **JIT)
def _column(cell: np.ndarray, a: int, ox: int, oy: int, cell_start: np.ndarray, d1: int, d2: int) -> tuple[int, int]:
    """The range, in cell order, of the three cells along z of the column at offset (ox, oy)
    from point a's cell (d1, d2: the grid's cells along y and z)."""
    base = ((cell[0, a] + ox) * d1 + (cell[1, a] + oy)) * d2 + cell[2, a]
    return cell_start[base - 1], cell_start[base + 2]


# points per block of the parallel pair searches (each block writes its own part of the lists)
_SEARCH_BLOCK = 2048


@nb.njit(**PJIT)
def _grid_pairs(
    P: np.ndarray, cell: np.ndarray, Qs: np.ndarray, order: np.ndarray, cell_start: np.ndarray,
    dims: np.ndarray, cutoff2: float, out_i: np.ndarray, out_j: np.ndarray, found: np.ndarray,
) -> None:
    """The pair loop of :meth:`CellGrid.pairs` between other points P and the grid: Qs is the
    grid's points in cell order, so the candidates of a cell range are read contiguously. In
    parallel by blocks of :data:`_SEARCH_BLOCK` points: block c writes its pairs to its part
    c of out_i / out_j (of equal parts) while they fit, and its count in all to found[c]."""
    cap = out_i.shape[0] // found.shape[0]
    d1, d2 = dims[1], dims[2]
    for c in nb.prange(found.shape[0]):
        base = c * cap
        last = cap - 1
        f = 0
        for a in range(c * _SEARCH_BLOCK, min((c + 1) * _SEARCH_BLOCK, P.shape[1])):
            pa0, pa1, pa2 = P[0, a], P[1, a], P[2, a]
            for ox in range(-1, 2):
                for oy in range(-1, 2):
                    lo, hi = _column(cell, a, ox, oy, cell_start, d1, d2)
                    for t in range(lo, hi):
                        slot = base + min(f, last)
                        out_i[slot] = a
                        out_j[slot] = order[t]
                        f += _dist2(pa0, pa1, pa2, Qs, t) < cutoff2
        found[c] = f


@nb.njit(**PJIT)
def _self_pairs(
    Qs: np.ndarray, order: np.ndarray, cell_start: np.ndarray, dims: np.ndarray, cutoff2: float,
    bounds: np.ndarray, out_i: np.ndarray, out_j: np.ndarray, found: np.ndarray,
) -> None:
    """The pairs within the grid's own points, each once, visited in cell order: each point
    against the rest of its own column (from the next point on) and the 4 columns ahead of
    it, so that both ends of every candidate are read from the sorted copy Qs. Writes
    original indices (order[.]); in parallel by blocks of cells bounds[c]:bounds[c + 1],
    written as :func:`_grid_pairs` writes its blocks. Branch-free: every candidate is written
    (to the part's last slot, scratch, once it is full) and kept by advancing the count when
    it is in range (about half the candidates are, so a branch on it would be mispredicted)."""
    d1, d2 = dims[1], dims[2]
    cap = out_i.shape[0] // found.shape[0]
    for blk in nb.prange(found.shape[0]):
        base = blk * cap
        last = cap - 1
        f = 0
        for c in range(bounds[blk], bounds[blk + 1]):
            for a in range(cell_start[c], cell_start[c + 1]):
                pa0, pa1, pa2 = Qs[0, a], Qs[1, a], Qs[2, a]
                ia = order[a]
                for col in range(5):
                    # own column, then (0, +1) and (+1, -1..+1) in (x, y): all later in the order
                    ox = 0 if col < 2 else 1
                    oy = col if col < 2 else col - 3
                    at = c + (ox * d1 + oy) * d2
                    first = a + 1 if col == 0 else cell_start[at - 1]
                    for t in range(first, cell_start[at + 2]):
                        e0 = pa0 - Qs[0, t]
                        e1 = pa1 - Qs[1, t]
                        e2 = pa2 - Qs[2, t]
                        slot = base + min(f, last)
                        out_i[slot] = ia
                        out_j[slot] = order[t]
                        f += e0 * e0 + e1 * e1 + e2 * e2 < cutoff2
        found[blk] = f


@nb.njit(**PJIT)
def _joined(out_i: np.ndarray, out_j: np.ndarray, found: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The blocks' pairs (found[c] in part c of out_i / out_j) one after the other, in block
    order."""
    cap = out_i.shape[0] // found.shape[0]
    at = np.zeros(found.shape[0] + 1, dtype=np.int64)
    for c in range(found.shape[0]):
        at[c + 1] = at[c] + found[c]
    i = np.empty(at[-1], dtype=np.int32)
    j = np.empty(at[-1], dtype=np.int32)
    for c in nb.prange(found.shape[0]):
        for q in range(found[c]):
            i[at[c] + q] = out_i[c * cap + q]
            j[at[c] + q] = out_j[c * cap + q]
    return i, j


@nb.njit(**JIT)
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


# The grid never has more cells than this many per point, of the grid's or of the points it is
# asked about, whichever are more (a coarser cell only adds candidates). Per the points asked
# about: the points of a surface (the boundary spheres) fill few of their bounding box's cells,
# and at as many cells as they are points the cells grow to several cutoffs, with the candidates
# of each query as their cube.
_CELLS_PER_POINT = 8


def _layout(
    Q: np.ndarray, size: float, lo: np.ndarray | None = None, hi: np.ndarray | None = None, points: int = 0
) -> tuple[float, np.ndarray, np.ndarray]:
    """The cells of a :class:`CellGrid` of the (3, m) points Q: (edge, lower corner (3,) of
    the first cell, cells per axis (3,)); the edge is at least ``size``, and coarser only where
    the cells would be more than ``_CELLS_PER_POINT`` per point (of m, or of ``points`` if more)."""
    lo = Q.min(axis=1) if lo is None else lo
    hi = Q.max(axis=1) if hi is None else hi
    span = hi - lo
    count = max(Q.shape[1], points, 1)
    size = max(size, (float(np.prod(span + size)) / (_CELLS_PER_POINT * count)) ** (1.0 / 3.0))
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

    def __init__(self, Q: np.ndarray, size: float, lo: np.ndarray | None = None, hi: np.ndarray | None = None,
                 points: int = 0, most: int = 0):
        self.size, self.lo, self.dims = _layout(Q, size, lo, hi, points)
        self.order, self.start = _sort_cells(_cells(Q, self.lo, self.size, self.dims), self.dims)
        self.Qs = np.ascontiguousarray(Q[:, self.order])
        # the most pairs one block of the last search found (``most``: that of the grid this one
        # replaces): a grid kept across searches (the boundary spheres') sizes each block's part
        # by it, since its pairs crowd into the blocks of spheres near the wall, and the mean per
        # block would overflow there
        self.most = most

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
        blocks = -(-P.shape[1] // _SEARCH_BLOCK)
        if cp is None:
            # the self search's blocks: runs of cells of about _SEARCH_BLOCK points each (needles of
            # the starts' own dtype, so that the search makes no int64 copy of them)
            needles = np.arange(blocks + 1, dtype=self.start.dtype) * _SEARCH_BLOCK
            bounds = np.searchsorted(self.start, needles).astype(np.int64)
            bounds[-1] = len(self.start) - 1
        # each block's part of the lists (blocks differ)
        part = max(int(1.3 * expect / blocks), int(1.1 * self.most)) + 1024
        found = np.zeros(blocks, dtype=np.int64)
        while True:
            out_i = np.empty(part * blocks, dtype=np.int32)
            out_j = np.empty(part * blocks, dtype=np.int32)
            if cp is None:
                _self_pairs(self.Qs, self.order, self.start, self.dims, cutoff * cutoff, bounds, out_i, out_j, found)
            else:
                _grid_pairs(P, cp, self.Qs, self.order, self.start, self.dims, cutoff * cutoff, out_i, out_j, found)
            if found.max() < part:  # each part's last slot is scratch while it overflows
                self.most = int(found.max())
                i, j = _joined(out_i, out_j, found)
                del out_i, out_j  # a part per block: freed before the sort makes its copy
                return _by_first(i, j, P.shape[1]) if cp is None else (i, j)
            part = int(found.max()) + 1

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


@nb.njit(**JIT)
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
    return CellGrid(Q, cutoff, lo, hi, P.shape[1]).pairs(P, cutoff, expect)


def wrap(X: np.ndarray, box: np.ndarray) -> None:
    """Wrap the (3, n) points X in place into the periodic box [0, L) of edges box (3,)."""
    for k in range(3):
        row = X[k]
        row -= box[k] * np.floor(row / box[k])
        row[row >= box[k]] = 0.0  # x - L floor(x / L) rounds to L for x just below 0


def ghosts(Q: np.ndarray, box: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """The (3, m) points Q of the periodic box [0, L) (edges box (3,)) and their images within
    ``reach`` (< L / 2) of the box: ((3, m') points, the first m being Q, and (m',) int32 the
    index in Q of each). The images of the faces, edges and corners come from one shift per
    axis in turn, so each image is made once."""
    if not reach < 0.5 * float(np.min(box)):
        raise ValueError("the periodic images reach farther than half the box")
    P = Q
    src = np.arange(Q.shape[1], dtype=np.int32)
    for k in range(3):
        lo = np.flatnonzero(P[k] < reach)
        hi = np.flatnonzero(P[k] >= box[k] - reach)
        up, down = P[:, lo].copy(), P[:, hi].copy()
        up[k] += box[k]
        down[k] -= box[k]
        P = np.concatenate([P, up, down], axis=1)
        src = np.concatenate([src, src[lo], src[hi]])
    return np.ascontiguousarray(P), src


def periodic_pairs(
    P: np.ndarray, Q: np.ndarray | None, cutoff: float, box: np.ndarray, expect: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`grid_pairs` in the periodic box [0, L) (edges box (3,)): the pairs of the (3, n)
    points P and the (3, m) points Q (or within P, each pair once, when Q is None) whose
    minimum-image distance is below ``cutoff`` (< L / 2), all in the box.

    Returns (i into P, index q into the images of Q, (m',) the index in Q of each image, and
    the (3, m') images), ordered by i: the grid holds Q and its images near the faces (:func:`ghosts`), and P is
    asked against it, so each pair is found through the one image of Q nearest P. Within P,
    the pair (a, b) is found from a (through b's image) and from b; only the one from its
    smaller index is kept.
    """
    same = Q is None
    Q = P if same else Q
    images, src = ghosts(Q, box, cutoff)
    if P.shape[1] == 0 or Q.shape[1] == 0:
        return np.zeros(0, np.int32), np.zeros(0, np.int32), src, images
    i, q = CellGrid(images, cutoff).pairs(P, cutoff, 2 * expect if same else expect)
    if same:
        keep = i < src[q]
        i, q = i[keep], q[keep]
    return i, q, src, images
