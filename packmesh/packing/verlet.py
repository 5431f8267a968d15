"""Verlet lists of spheres of one size or of many, and when they are stale.

Equal spheres (radii within a factor 2) use one cell grid with the cutoff of two largest radii
plus the skin. Spheres of different sizes are split into size classes by powers of 2 of the
radius (class 0 holds the largest, ``r > r_max / 2``): each pair of classes (A, B) has its own
cell grid with the cutoff ``R_A + R_B + skin_AB`` (R: a class's largest radius, skin_AB the
skin of the class of larger spheres, ``skin * max(R_A, R_B)``), and only the pairs within their
own radii plus that skin are kept. (With the smaller class's skin the lists hold fewer pairs,
but spheres of every size move about as far in absolute terms, so the large spheres use up a
small skin quickly: on a 10:1 distribution, 1.7 times the builds and a slower run.) A grid of
one class's radius would make small spheres look at (r_max / r_min)^3 candidates; with classes
each sphere sees O(1) candidates per class, so the search stays O(n) at any size ratio.
Internal-boundary pairs are classed the same way (the boundary radii may vary along the wall),
with the internal class's skin.

A class pair's lists stay valid while the two spheres of the pair of classes that moved
farthest since the build (the largest move in A plus the largest in B, or the two largest in A)
are within its skin less the largest radius growth in each class (:meth:`VerletLists.reach`).
Boundary spheres never move, so a boundary pair of varying boundary radii has half its internal
class's skin and stays valid while that class's farthest sphere is within it (each end of an
internal pair has about as much room); against equal boundary spheres a boundary pair has the
class's skin and is covered by the class's own pair, and so is a sphere-triangle pair of a
smooth wall (:mod:`.smooth_wall`). One class is exactly the equal-size search.

In a periodic box the pairs are those of the minimum image (:func:`~.neighbours.periodic_pairs`);
the displacements since the build are measured on the unwrapped centres (the system wraps
them into the box at each build, before the reference positions are taken).
"""

from __future__ import annotations

import weakref
from typing import NamedTuple

import numba as nb
import numpy as np

from .neighbours import JIT, CellGrid, _by_first, grid_pairs, periodic_pairs

# Classes beyond this many (a size ratio of 2^16) are merged into the last.
_MAX_CLASSES = 16
# Radii within this factor of each other are one class (below 2, so that no rounding of the
# logarithm can put the smallest in a second class).
_ONE_CLASS = 1.999
# A boundary pair has one moving end, an internal pair two sharing the skin: built with this
# share of its internal class's skin, a boundary pair has the room of each end of an internal
# pair, and the lists hold far fewer of them (boundary spheres only where the boundary radii
# vary; equal spheres against equal boundary spheres keep the full skin).
_WALL_SKIN_SHARE = 0.5
_EMPTY = np.zeros(0, dtype=np.int32)


class Rows(NamedTuple):
    """Each sphere's rows of the Verlet lists, as the parallel loops read them: sphere a's
    internal neighbours are ``nbr[start[a]:start[a + 1]]`` (both ends of every internal pair,
    in the order of the pairs), its boundary pairs ``bstart[a]:bstart[a + 1]`` of the boundary
    lists and its smooth-wall pairs ``wstart[a]:wstart[a + 1]`` of the wall lists (both sorted
    by sphere)."""

    start: np.ndarray
    nbr: np.ndarray
    bstart: np.ndarray
    wstart: np.ndarray


@nb.njit(**JIT)
def _both_rows(i: np.ndarray, j: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The internal rows of the pairs (i, j): (start (n + 1,) int64, nbr (2 P,) int32), each
    pair in the rows of both its spheres, each row in the order of the pairs (a sphere's force
    gathered along its row adds the pairs in the order of the serial pair loop)."""
    start = np.zeros(n + 1, dtype=np.int64)
    for p in range(i.shape[0]):
        start[i[p] + 1] += 1
        start[j[p] + 1] += 1
    for a in range(n):
        start[a + 1] += start[a]
    fill = start[:-1].copy()
    nbr = np.empty(2 * i.shape[0], dtype=np.int32)
    for p in range(i.shape[0]):
        a = i[p]
        b = j[p]
        nbr[fill[a]] = b
        fill[a] += 1
        nbr[fill[b]] = a
        fill[b] += 1
    return start, nbr


@nb.njit(**JIT)
def _row_starts(first: np.ndarray, n: int) -> np.ndarray:
    """(n + 1,) int64: the rows of pairs sorted by their first ends ``first``, sphere a's
    being ``start[a]:start[a + 1]``; ValueError if they are not sorted."""
    start = np.zeros(n + 1, dtype=np.int64)
    for p in range(first.shape[0]):
        if p > 0 and first[p] < first[p - 1]:
            raise ValueError("pairs not sorted by sphere")
        start[first[p] + 1] += 1
    for a in range(n):
        start[a + 1] += start[a]
    return start


# rows_of keeps the rows of this many recent lists (a run alternates between few)
_ROWS_KEPT = 4
_rows_kept: list[tuple[tuple[weakref.ref, ...], int, Rows]] = []


def release_rows() -> None:
    """Drop the kept rows of lists whose arrays no longer live."""
    _rows_kept[:] = [e for e in _rows_kept if all(ref() is not None for ref in e[0])]


def rows_of(i: np.ndarray, j: np.ndarray, bi: np.ndarray, wi: np.ndarray, n: int) -> Rows:
    """The :class:`Rows` of the lists of n spheres with internal pairs (i, j), boundary pairs
    whose first ends are bi and smooth-wall pairs whose spheres are wi. The lists' arrays are
    new at every build and never changed in place, so the rows of the same arrays (by identity)
    are made once, and kept while those arrays live and are among the last few asked for."""
    key = (i, j, bi, wi)
    release_rows()
    for refs, m, rows in _rows_kept:
        if m == n and all(ref() is a for ref, a in zip(refs, key)):
            return rows
    start, nbr = _both_rows(i, j, n)
    rows = Rows(start, nbr, _row_starts(bi, n), _row_starts(wi, n))
    _rows_kept.insert(0, (tuple(weakref.ref(a) for a in key), n, rows))
    del _rows_kept[_ROWS_KEPT:]
    return rows


def size_classes(r: np.ndarray) -> tuple[np.ndarray, int]:
    """(n,) class of each radius (0 for the largest, by powers of 2 below ``r.max()``, empty
    classes skipped) and the number of classes."""
    if len(r) == 0:
        return np.zeros(0, dtype=np.int64), 1
    if float(r.max()) < _ONE_CLASS * float(r.min()):  # one class, without the logarithms and the sort
        return np.zeros(len(r), dtype=np.int64), 1
    c = np.minimum(np.floor(np.log2(float(r.max()) / r)).astype(np.int64), _MAX_CLASSES - 1)
    c = np.maximum(c, 0)
    present, c = np.unique(c, return_inverse=True)
    return c.astype(np.int64), len(present)


@nb.njit(**JIT)
def _within_reach(
    P: np.ndarray, Q: np.ndarray, rp: np.ndarray, rq: np.ndarray, i: np.ndarray, j: np.ndarray, skin: float,
    ip: np.ndarray, jq: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The pairs (i into P, j into Q) closer than their own radii plus ``skin``, as indices
    ip[i], jq[j] (the classes' members in the whole set)."""
    keep = np.empty(i.shape[0], dtype=np.bool_)
    for p in range(i.shape[0]):
        a = i[p]
        b = j[p]
        e0 = P[0, a] - Q[0, b]
        e1 = P[1, a] - Q[1, b]
        e2 = P[2, a] - Q[2, b]
        rs = rp[a] + rq[b] + skin
        keep[p] = e0 * e0 + e1 * e1 + e2 * e2 < rs * rs
    m = np.count_nonzero(keep)
    oi = np.empty(m, dtype=np.int32)
    oj = np.empty(m, dtype=np.int32)
    q = 0
    for p in range(i.shape[0]):
        if keep[p]:
            oi[q] = ip[i[p]]
            oj[q] = jq[j[p]]
            q += 1
    return oi, oj


@nb.njit(inline="always", **JIT)
def farther(X: np.ndarray, X_ref: np.ndarray, a: int, c: int, far1: np.ndarray, far2: np.ndarray) -> None:
    """The two largest squared distances from X_ref of size class c, far1[c] and far2[c],
    updated with sphere a's."""
    e0 = X[0, a] - X_ref[0, a]
    e1 = X[1, a] - X_ref[1, a]
    e2 = X[2, a] - X_ref[2, a]
    e = e0 * e0 + e1 * e1 + e2 * e2
    if e > far2[c]:
        far2[c] = min(far1[c], e)
        far1[c] = max(far1[c], e)


@nb.njit(**JIT)
def class_motion(
    X: np.ndarray, X_ref: np.ndarray, r: np.ndarray, r_ref: np.ndarray, cls: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per class (k,): the largest and second largest squared distance of a centre from X_ref,
    and the largest radius growth since r_ref (at least 0)."""
    far1 = np.zeros(k)
    far2 = np.zeros(k)
    grow = np.zeros(k)
    for a in range(X.shape[1]):
        c = cls[a]
        farther(X, X_ref, a, c, far1, far2)
        grow[c] = max(grow[c], r[a] - r_ref[a])
    return far1, far2, grow


@nb.njit(**JIT)
def used_up(far1: np.ndarray, far2: np.ndarray, reach: np.ndarray) -> bool:
    """Whether some pair of classes (A, B) has moved as far as its reach (k, k): the largest
    moves (squared, per class: far1, far2) of A and of B, or the two largest of A, added; or,
    with a last column (reach (k, k + 1)), the largest move of a class alone as far as that
    column's entry (its boundary pairs' reach)."""
    k = far1.shape[0]
    wall = reach.shape[1] > k
    for a in range(k):
        if wall and np.sqrt(far1[a]) >= reach[a, k]:
            return True
        for b in range(a, k):
            other = far2[a] if a == b else far1[b]
            if np.sqrt(far1[a]) + np.sqrt(other) >= reach[a, b]:
                return True
    return False


def _box_filter(P: np.ndarray, Q: np.ndarray, cutoff: float) -> np.ndarray:
    """Indices of the points P within ``cutoff`` of the bounding box of Q (only they can have
    a pair with Q)."""
    lo = Q.min(axis=1)[:, None] - cutoff
    hi = Q.max(axis=1)[:, None] + cutoff
    return np.flatnonzero(np.all((P > lo) & (P < hi), axis=0)).astype(np.int32)


class _Classes:
    """The members (int32 indices), largest radius and points of each size class."""

    def __init__(self, X: np.ndarray, r: np.ndarray, cls: np.ndarray, k: int):
        self.members = [np.flatnonzero(cls == c).astype(np.int32) for c in range(k)]
        self.R = np.array([float(r[m].max()) for m in self.members])
        self.P = [np.ascontiguousarray(X[:, m]) for m in self.members]
        self.r = [np.ascontiguousarray(r[m]) for m in self.members]


def _periodic_class_pair(C: _Classes, a: int, b: int, s: float, cutoff: float,
                         box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The minimum-image pairs of classes a <= b within their own radii plus ``s``, as indices
    into the whole set: the distances are those to the images of class b (:func:`periodic_pairs`)."""
    i, q, src, images = periodic_pairs(C.P[a], None if a == b else C.P[b], cutoff, box)
    return _within_reach(C.P[a], images, C.r[a], C.r[b][src], i, q, s, C.members[a], C.members[b][src])


def _class_pairs(C: _Classes, skin: float, expect: dict[tuple[int, int], int],
                 box: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Internal pairs of every pair of classes within their own radii plus the pair's skin,
    ordered by the first index (of the minimum image in the periodic box ``box``, if given).
    ``expect`` holds the candidates each pair of classes found at the last build, the guess
    that sizes the grid search's lists (:meth:`CellGrid.pairs`), and is updated."""
    out_i, out_j = [], []
    k = len(C.members)
    for a in range(k):
        for b in range(a, k):
            s = skin * max(C.R[a], C.R[b])
            cutoff = C.R[a] + C.R[b] + s
            if box is not None:
                oi, oj = _periodic_class_pair(C, a, b, s, cutoff, box)
                out_i.append(oi)
                out_j.append(oj)
                continue
            if a == b:
                i, j = grid_pairs(C.P[a], None, cutoff, expect.get((a, b), 0))
                ip = C.members[a]
            else:
                near = _box_filter(C.P[a], C.P[b], cutoff)
                if len(near) == 0:
                    continue
                i, j = grid_pairs(np.ascontiguousarray(C.P[a][:, near]), C.P[b], cutoff, expect.get((a, b), 0))
                i = near[i]
                ip = C.members[a]
            expect[a, b] = len(i)
            oi, oj = _within_reach(C.P[a], C.P[b], C.r[a], C.r[b], i, j, s, ip, C.members[b])
            out_i.append(oi)
            out_j.append(oj)
    i, j = np.concatenate(out_i), np.concatenate(out_j)
    n = sum(len(m) for m in C.members)
    return _by_first(i, j, n) if len(i) else (_EMPTY, _EMPTY)


class _Wall:
    """The boundary spheres split into size classes, with a cell grid per pair of an internal
    and a boundary class, kept while the cutoff fits its cells."""

    def __init__(self, B: np.ndarray, rb: np.ndarray):
        cls, k = size_classes(rb)
        self.C = _Classes(B, rb, cls, k)
        self.grids: dict[tuple[int, int], CellGrid] = {}
        # the candidates each pair of classes found at the last build (the lists' first size)
        self.expect: dict[tuple[int, int], int] = {}

    def pairs(self, C: _Classes, skins: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Internal-boundary pairs within their own radii plus the internal class's wall skin
        (skins (k,), a length per internal class)."""
        W = self.C
        out_i, out_j = [], []
        for a in range(len(C.members)):
            s = float(skins[a])
            for w in range(len(W.members)):
                cutoff = C.R[a] + W.R[w] + s
                near = _box_filter(C.P[a], W.P[w], cutoff)
                if len(near) == 0:
                    continue
                grid = self.grids.get((a, w))
                if grid is None or not 0.8 * grid.size <= cutoff <= grid.size:
                    grid = self.grids[a, w] = CellGrid(W.P[w], cutoff, points=len(C.members[a]),
                                                       most=grid.most if grid else 0)
                i, j = grid.pairs(np.ascontiguousarray(C.P[a][:, near]), cutoff, self.expect.get((a, w), 0))
                self.expect[a, w] = len(i)
                oi, oj = _within_reach(C.P[a], W.P[w], C.r[a], W.r[w], near[i], j, s, C.members[a], W.members[w])
                out_i.append(oi)
                out_j.append(oj)
        if not out_i:
            return _EMPTY, _EMPTY
        return _by_first(np.concatenate(out_i), np.concatenate(out_j), X.shape[1])


class VerletLists:
    """The internal pairs and internal-boundary pairs that can overlap before the next build.

    ``skin`` is a fraction of the largest radius (of each size class); ``skin_length`` is that
    length for the largest radius at the last build, ``cls`` (n,) the size class of each sphere
    at the last build and ``k`` the number of classes. The lists stay valid while no pair of
    classes has used up its reach (:meth:`reach`). Boundary spheres of different radii are
    paired within ``wall_skin`` (k,), ``_WALL_SKIN_SHARE`` of each internal class's skin, valid
    while the class's largest move is within it (the last column of :meth:`reach`); otherwise
    ``wall_skin`` is None and a boundary pair has its internal class's skin, covered by the
    class's own pair.
    """

    def __init__(self, skin: float, box: np.ndarray | None = None):
        self.skin = skin
        #: (3,) edges of the periodic box, or None in a container
        self.box = box
        self.skin_length = 0.0
        self.rmax = 0.0
        self.i = self.j = self.bi = self.bj = _EMPTY
        self.X_ref = np.zeros((3, 0))
        self.r_ref = np.zeros(0)
        self.cls = np.zeros(0, dtype=np.int64)
        self.k = 1
        self.class_skin = np.zeros((1, 1))
        self.wall_skin: np.ndarray | None = None
        self.rebuilds = 0
        self._bgrid: CellGrid | None = None
        self._wall: _Wall | None = None
        # with size classes: the candidates of each pair of classes at the last build
        self._expect: dict[tuple[int, int], int] = {}
        #: the smooth wall (:class:`~.smooth_wall.SmoothWall`) whose sphere-triangle pairs
        #: (wi, wt) each build finds, or None
        self.smooth = None
        self.wi = self.wt = _EMPTY

    def cutoff(self, r: np.ndarray) -> float:
        """The equal-size internal cutoff: two largest radii and the skin."""
        return (2.0 + self.skin) * float(r.max())

    def order_size(self, r: np.ndarray) -> float:
        """The cell size of the spheres' memory order (:func:`~.neighbours.cell_order`): the
        cutoff of equal spheres, or with size classes that of the median sphere."""
        return self.cutoff(r) if self.k == 1 else (2.0 + self.skin) * float(np.median(r))

    def build(self, X: np.ndarray, r: np.ndarray, B: np.ndarray, rb: np.ndarray) -> None:
        """Find the pairs of the (3, n) centres X with radii r, and against the fixed (3, m)
        boundary centres B with radii rb."""
        rmax = float(r.max())
        self.rmax = rmax
        self.skin_length = self.skin * rmax
        self.cls, self.k = size_classes(r)
        expect, expect_b = len(self.i), len(self.bi)
        # the old lists and their rows go before the new ones are made (at the peak of a run's
        # memory both would be held, about 16 bytes per pair)
        self.i = self.j = self.bi = self.bj = self.wi = self.wt = _EMPTY
        release_rows()
        if self.k == 1:
            if self.box is None:
                self.i, self.j = grid_pairs(X, None, self.cutoff(r), expect)
            else:
                i, q, src, _ = periodic_pairs(X, None, self.cutoff(r), self.box, expect)
                self.i, self.j = i, src[q]
            self.class_skin = np.full((1, 1), self.skin_length)
        else:
            C = _Classes(X, r, self.cls, self.k)
            self.i, self.j = _class_pairs(C, self.skin, self._expect, self.box)
            self.class_skin = self.skin * np.maximum.outer(C.R, C.R)
        self.wall_skin = None
        if B.shape[1] == 0:
            self.bi = self.bj = _EMPTY
        elif self.k == 1 and float(rb.max()) == float(rb.min()):
            cutoff = rmax + float(rb.max()) + self.skin_length
            # the boundary spheres never move: their cells are sorted once, and again only
            # when the cutoff has outgrown the cells (pre-expansion) or shrunk well below them
            if self._bgrid is None or not 0.8 * self._bgrid.size <= cutoff <= self._bgrid.size:
                self._bgrid = CellGrid(B, cutoff, points=X.shape[1], most=self._bgrid.most if self._bgrid else 0)
            self.bi, self.bj = self._bgrid.pairs(X, cutoff, expect_b)
        else:
            if self._wall is None:
                self._wall = _Wall(B, rb)
            if self.k == 1:
                C = _Classes(X, r, self.cls, self.k)
            self.wall_skin = _WALL_SKIN_SHARE * self.skin * C.R
            self.bi, self.bj = self._wall.pairs(C, self.wall_skin, X)
        if self.smooth is not None:
            self.wi, self.wt = self.smooth.pairs(X, r + self._sphere_skin(r))
        if self.X_ref.shape == X.shape:  # in place: no second copy of the centres at the build
            np.copyto(self.X_ref, X)
            np.copyto(self.r_ref, r)
        else:
            self.X_ref = X.copy()
            self.r_ref = r.copy()
        self.rebuilds += 1

    def _sphere_skin(self, r: np.ndarray) -> np.ndarray:
        """(n,) each sphere's skin: its size class's, as for a boundary pair (so that the class's
        own reach covers its wall pairs too)."""
        if self.k == 1:
            return np.full(len(r), self.skin_length)
        top = np.zeros(self.k)
        np.maximum.at(top, self.cls, r)
        return self.skin * top[self.cls]

    def reach(self, r: np.ndarray) -> np.ndarray:
        """(k, k): how far the spheres of each pair of classes may still move, together,
        before a pair missing from the lists could overlap: the pair's skin less the largest
        growth of the radii r since the build in each class. With a ``wall_skin``, (k, k + 1):
        the last column is how far each class's farthest sphere may move before a boundary
        pair missing from the lists could overlap, its wall skin less its growth."""
        if self.k == 1 and self.wall_skin is None:
            return np.full((1, 1), self.slack(r))
        return self._reach(class_motion(self.X_ref, self.X_ref, r, self.r_ref, self.cls, self.k)[2])

    def _reach(self, grow: np.ndarray) -> np.ndarray:
        """:meth:`reach` from the largest radius growth (k,) of each class."""
        pairs = self.class_skin - grow[:, None] - grow[None, :]
        if self.wall_skin is None:
            return pairs
        return np.hstack([pairs, (self.wall_skin - grow)[:, None]])

    def slack(self, r: np.ndarray) -> float:
        """The smallest reach: with one class, the skin less twice the largest growth."""
        if self.k == 1 and self.wall_skin is None:
            return self.skin_length - 2.0 * max(float(np.max(r - self.r_ref)), 0.0)
        return float(self.reach(r).min())

    def stale(self, X: np.ndarray, r: np.ndarray) -> bool:
        """Whether some pair of classes has used up its reach (the lists must be rebuilt)."""
        n = X.shape[1]
        if n == 0:
            return False
        if self.k == 1 and self.wall_skin is None:
            d = X - self.X_ref
            moved = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            far = np.partition(moved, n - 2)[-2:] if n > 1 else moved
            return float(far.sum()) >= self.slack(r)
        far1, far2, grow = class_motion(X, self.X_ref, r, self.r_ref, self.cls, self.k)
        return used_up(far1, far2, self._reach(grow))
