"""Compiled loops of the ``auto`` size field (:mod:`packmesh.feature_size`): the graded minimum
h(x) = min(cap, min_j (a_j + g |x - c_j|)) over sources bucketed in a uniform grid of cells,
exact (every source that could lower a point's value is visited). Imported where it is used,
so that importing the feature size does not load numba.

Each loop runs in a fixed order, so the same input gives bit-identical output.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

JIT = {"cache": True, "nogil": True, "boundscheck": False}


@nb.njit(**JIT)
def bucket(centres: np.ndarray, sizes: np.ndarray, origin: np.ndarray, cell: float, shape: np.ndarray):
    """The sources (s, 3) with sizes (s,) sorted by cell of a grid (origin (3,), cell side,
    shape (3,) cells): (start (cells + 1,) offsets into order, order (s,) source indices,
    low (cells,) the smallest size in each cell, inf in an empty one)."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    count = np.zeros(nx * ny * nz + 1, dtype=np.int64)
    key = np.empty(len(sizes), dtype=np.int64)
    for j in range(len(sizes)):
        i0 = min(max(int((centres[j, 0] - origin[0]) / cell), 0), nx - 1)
        i1 = min(max(int((centres[j, 1] - origin[1]) / cell), 0), ny - 1)
        i2 = min(max(int((centres[j, 2] - origin[2]) / cell), 0), nz - 1)
        key[j] = (i0 * ny + i1) * nz + i2
        count[key[j] + 1] += 1
    start = np.cumsum(count)
    fill = start[:-1].copy()
    order = np.empty(len(sizes), dtype=np.int64)
    low = np.full(nx * ny * nz, np.inf)
    for j in range(len(sizes)):
        k = key[j]
        order[fill[k]] = j
        fill[k] += 1
        low[k] = min(low[k], sizes[j])
    return start, order, low


@nb.njit(**JIT)
def blocks(centres: np.ndarray, sizes: np.ndarray, start: np.ndarray, order: np.ndarray, origin: np.ndarray,
           cell: float, shape: np.ndarray, split: int, most: int):
    """Each cell's sources (``order``, reordered in place) grouped in blocks of at most ``most``
    sources of one sub-cell (``split`` sub-cells along an axis): (first (cells + 1,) block of
    each cell, bounds (B + 1,) offsets of the blocks into ``order``, box (B, 6) each block's
    bounding box (lower, upper corner), low (B,) its smallest size)."""
    ny, nz = shape[1], shape[2]
    cells = len(start) - 1
    sub = np.empty(len(order), dtype=np.int64)
    for c in range(cells):
        a, b = start[c], start[c + 1]
        lo0 = origin[0] + (c // (ny * nz)) * cell
        lo1 = origin[1] + ((c // nz) % ny) * cell
        lo2 = origin[2] + (c % nz) * cell
        for t in range(a, b):
            j = order[t]
            k0 = min(max(int((centres[j, 0] - lo0) / cell * split), 0), split - 1)
            k1 = min(max(int((centres[j, 1] - lo1) / cell * split), 0), split - 1)
            k2 = min(max(int((centres[j, 2] - lo2) / cell * split), 0), split - 1)
            sub[t] = (k0 * split + k1) * split + k2
        if b - a > 1:
            rank = np.argsort(sub[a:b], kind="mergesort")
            order[a:b] = order[a:b][rank]
            sub[a:b] = sub[a:b][rank]
    first = np.zeros(cells + 1, dtype=np.int64)
    cuts = np.empty(len(order) + 1, dtype=np.int64)
    count = 0
    for c in range(cells):
        first[c] = count
        t = start[c]
        while t < start[c + 1]:
            cuts[count] = t
            count += 1
            u = t + 1
            while u < start[c + 1] and u - t < most and sub[u] == sub[t]:
                u += 1
            t = u
    first[cells] = count
    cuts[count] = len(order)
    bounds = cuts[:count + 1].copy()
    box = np.empty((count, 6))
    low = np.empty(count)
    for q in range(count):
        box[q, :3] = np.inf
        box[q, 3:] = -np.inf
        low[q] = np.inf
        for t in range(bounds[q], bounds[q + 1]):
            j = order[t]
            for d in range(3):
                box[q, d] = min(box[q, d], centres[j, d])
                box[q, 3 + d] = max(box[q, 3 + d], centres[j, d])
            low[q] = min(low[q], sizes[j])
    return first, bounds, box, low


@nb.njit(inline="always", **JIT)
def _gap(x: float, lo: float, hi: float) -> float:
    """The distance from x to the interval [lo, hi]."""
    if x < lo:
        return lo - x
    if x > hi:
        return x - hi
    return 0.0


@nb.njit(**JIT)
def graded_minimum(x: np.ndarray, centres: np.ndarray, sizes: np.ndarray, order: np.ndarray, low: np.ndarray,
                   first: np.ndarray, bounds: np.ndarray, box: np.ndarray, block_low: np.ndarray,
                   origin: np.ndarray, cell: float, shape: np.ndarray, grading: float, cap: float,
                   smallest: float) -> np.ndarray:
    """(m,) h at the points x (m, 3) (see the module docstring).

    The cells are visited in rings of growing Chebyshev index distance k around the point's
    cell; every cell of ring k lies at least (k - 1) cells from the point, so the rings stop
    once ``smallest`` (the smallest size) plus g times that reaches the best value found. A
    cell, and in it a block of sources (:func:`blocks`), is searched only if its smallest size
    plus g times its distance from the point is below the best value.
    """
    nx, ny, nz = shape[0], shape[1], shape[2]
    out = np.empty(len(x))
    for p in range(len(x)):
        px, py, pz = x[p, 0], x[p, 1], x[p, 2]
        best = cap
        # the point's cell, clamped into the grid; outside it, the rings start farther away
        fx, fy, fz = (px - origin[0]) / cell, (py - origin[1]) / cell, (pz - origin[2]) / cell
        c0 = min(max(int(math.floor(fx)), 0), nx - 1)
        c1 = min(max(int(math.floor(fy)), 0), ny - 1)
        c2 = min(max(int(math.floor(fz)), 0), nz - 1)
        outside = math.sqrt(_gap(fx, 0.0, nx) ** 2 + _gap(fy, 0.0, ny) ** 2 + _gap(fz, 0.0, nz) ** 2) * cell
        reach = max(nx, ny, nz)
        for k in range(reach + 1):
            if smallest + grading * max(outside, (k - 1) * cell) >= best:
                break
            for i0 in range(max(c0 - k, 0), min(c0 + k, nx - 1) + 1):
                e0 = abs(i0 - c0) == k
                g0 = _gap(px, origin[0] + i0 * cell, origin[0] + (i0 + 1) * cell)
                for i1 in range(max(c1 - k, 0), min(c1 + k, ny - 1) + 1):
                    e1 = e0 or abs(i1 - c1) == k
                    g1 = _gap(py, origin[1] + i1 * cell, origin[1] + (i1 + 1) * cell)
                    step = 1 if e1 else 2 * k
                    i2 = c2 - k
                    while i2 <= c2 + k:
                        if 0 <= i2 < nz and (step == 1 or k == 0 or abs(i2 - c2) == k):
                            c = (i0 * ny + i1) * nz + i2
                            g2 = _gap(pz, origin[2] + i2 * cell, origin[2] + (i2 + 1) * cell)
                            if low[c] + grading * math.sqrt(g0 * g0 + g1 * g1 + g2 * g2) < best:
                                for q in range(first[c], first[c + 1]):
                                    h0 = _gap(px, box[q, 0], box[q, 3])
                                    h1 = _gap(py, box[q, 1], box[q, 4])
                                    h2 = _gap(pz, box[q, 2], box[q, 5])
                                    if block_low[q] + grading * math.sqrt(h0 * h0 + h1 * h1 + h2 * h2) >= best:
                                        continue
                                    for t in range(bounds[q], bounds[q + 1]):
                                        j = order[t]
                                        dx, dy, dz = px - centres[j, 0], py - centres[j, 1], pz - centres[j, 2]
                                        v = sizes[j] + grading * math.sqrt(dx * dx + dy * dy + dz * dz)
                                        if v < best:
                                            best = v
                        i2 += step
        out[p] = best
    return out


@nb.njit(**JIT)
def _collect(centres: np.ndarray, sizes: np.ndarray, start: np.ndarray, order: np.ndarray, low: np.ndarray,
             origin: np.ndarray, cell: float, shape: np.ndarray, grading: float, smallest: float,
             c: int, bound: float, out: np.ndarray) -> int:
    """The sources that can give a value below ``bound`` somewhere in cell ``c`` (a_j plus g
    times its distance from the cell below it), written into ``out`` (if long enough);
    returns their count."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    c2 = c % nz
    c1 = (c // nz) % ny
    c0 = c // (ny * nz)
    lo0, lo1, lo2 = origin[0] + c0 * cell, origin[1] + c1 * cell, origin[2] + c2 * cell
    found = 0
    for k in range(max(nx, ny, nz) + 1):
        if smallest + grading * max(0.0, (k - 1) * cell) >= bound:
            break
        for i0 in range(max(c0 - k, 0), min(c0 + k, nx - 1) + 1):
            e0 = abs(i0 - c0) == k
            for i1 in range(max(c1 - k, 0), min(c1 + k, ny - 1) + 1):
                step = 1 if (e0 or abs(i1 - c1) == k) else 2 * k
                i2 = c2 - k
                while i2 <= c2 + k:
                    if 0 <= i2 < nz:
                        s = (i0 * ny + i1) * nz + i2
                        if low[s] < bound:
                            for t in range(start[s], start[s + 1]):
                                j = order[t]
                                g0 = _gap(centres[j, 0], lo0, lo0 + cell)
                                g1 = _gap(centres[j, 1], lo1, lo1 + cell)
                                g2 = _gap(centres[j, 2], lo2, lo2 + cell)
                                if sizes[j] + grading * math.sqrt(g0 * g0 + g1 * g1 + g2 * g2) < bound:
                                    if found < len(out):
                                        out[found] = j
                                    found += 1
                    i2 += step
    return found


@nb.njit(**JIT)
def candidate_counts(centres: np.ndarray, sizes: np.ndarray, start: np.ndarray, order: np.ndarray,
                     low: np.ndarray, origin: np.ndarray, cell: float, shape: np.ndarray, grading: float,
                     smallest: float, bound: np.ndarray) -> np.ndarray:
    """(cells + 1,) offsets of the lists of :func:`candidates` (the sources that can give a
    value below ``bound`` (cells,) in each cell)."""
    count = np.zeros(len(bound) + 1, dtype=np.int64)
    scratch = np.empty(0, dtype=np.int64)
    for c in range(len(bound)):
        count[c + 1] = _collect(centres, sizes, start, order, low, origin, cell, shape, grading, smallest,
                                c, bound[c], scratch)
    return np.cumsum(count)


@nb.njit(**JIT)
def candidates(centres: np.ndarray, sizes: np.ndarray, start: np.ndarray, order: np.ndarray, low: np.ndarray,
               origin: np.ndarray, cell: float, shape: np.ndarray, grading: float, smallest: float,
               bound: np.ndarray, offsets: np.ndarray):
    """For every cell of the grid, the sources that can give a value below ``bound`` (cells,)
    in it (at ``offsets``, :func:`candidate_counts`), sorted by a_j + g |c_j - the cell's
    centre|: (sources, keys)."""
    sources = np.empty(offsets[-1], dtype=np.int64)
    keys = np.empty(offsets[-1])
    ny, nz = shape[1], shape[2]
    for c in range(len(bound)):
        a, b = offsets[c], offsets[c + 1]
        if a == b:
            continue
        _collect(centres, sizes, start, order, low, origin, cell, shape, grading, smallest, c, bound[c],
                 sources[a:b])
        m0 = origin[0] + (c // (ny * nz) + 0.5) * cell
        m1 = origin[1] + ((c // nz) % ny + 0.5) * cell
        m2 = origin[2] + (c % nz + 0.5) * cell
        for t in range(a, b):
            j = sources[t]
            d0, d1, d2 = centres[j, 0] - m0, centres[j, 1] - m1, centres[j, 2] - m2
            keys[t] = sizes[j] + grading * math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        rank = np.argsort(keys[a:b], kind="mergesort")
        sources[a:b] = sources[a:b][rank]
        keys[a:b] = keys[a:b][rank]
    return sources, keys


@nb.njit(**JIT)
def listed_minimum(x: np.ndarray, centres: np.ndarray, sizes: np.ndarray, offsets: np.ndarray,
                   sources: np.ndarray, keys: np.ndarray, origin: np.ndarray, cell: float, shape: np.ndarray,
                   grading: float, cap: float, inside: np.ndarray) -> np.ndarray:
    """(m,) h at the points x (m, 3) that lie in the grid, from their cell's sorted sources
    (:func:`candidates`); ``inside`` (m,) is set False for the points outside the grid (their
    value is left undefined). A source of key k lies at least k - g |x - centre| above a's
    value at x, so the scan of a cell's list stops at the first key that cannot lower it."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    out = np.empty(len(x))
    for p in range(len(x)):
        px, py, pz = x[p, 0], x[p, 1], x[p, 2]
        f0, f1, f2 = (px - origin[0]) / cell, (py - origin[1]) / cell, (pz - origin[2]) / cell
        if not (0.0 <= f0 < nx and 0.0 <= f1 < ny and 0.0 <= f2 < nz):
            inside[p] = False
            out[p] = cap
            continue
        i0, i1, i2 = int(f0), int(f1), int(f2)
        c = (i0 * ny + i1) * nz + i2
        d0, d1, d2 = f0 - i0 - 0.5, f1 - i1 - 0.5, f2 - i2 - 0.5
        slack = grading * cell * math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        best = cap
        for t in range(offsets[c], offsets[c + 1]):
            if keys[t] - slack >= best:
                break
            j = sources[t]
            e0, e1, e2 = px - centres[j, 0], py - centres[j, 1], pz - centres[j, 2]
            v = sizes[j] + grading * math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            if v < best:
                best = v
        out[p] = best
    return out
