"""The fused FIRE loop (Bitzek et al. 2006) on the overlap energy, compiled and parallel.

A chunk of iterations runs in one call (:func:`fire_chunk`); the Python work between chunks
(neighbour list rebuilds when the loop reports them stale, the escape test, the wall guard,
progress and history) runs once per chunk. Per iteration the loop makes two parallel passes over
the spheres: each sphere's force, gathered from its own rows of the Verlet lists
(:class:`~.verlet.Rows`: an internal pair is in the rows of both its spheres; the boundary
pairs and the smooth wall's pairs after them); then, serially, FIRE's sums (power, |V|^2,
|F|^2, largest force); then the velocity update and the move, which also measure how far the
spheres are from where the lists were built. A step whose largest move exceeds the cap is
taken back by a third pass. Each row is branch-free over its pairs (a pair that does not
overlap adds a zero force, cheaper than the mispredicted branch around it).

The results do not depend on the number of threads: a sphere's force is summed by the one
thread that owns it, in row order (no atomics, and nothing is written to another sphere's
entries); the passes run by blocks of :data:`BLOCK` spheres; FIRE's sums over the spheres
are summed serially in sphere order, exactly as the serial loop sums them, so that the packing
of a seed is the serial engine's to the bit (a sum by blocks would round differently, and the
packing's chaotic path would then lead to another packing). Largest values are the same in any
order. Computing each internal pair from both its ends doubles the pair work against a
serial loop over the pairs, which adds each force to both ends; the pair loop's scattered
read-modify-writes cost about as much (see the README's Threads section for the measured cost
on one thread).

The inputs are named tuples, so that a field is read by name and a reordering cannot go
unnoticed; numba resolves the field access at compile time.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from .forces import Walls, row_pull, row_pull_periodic, sphere_boundary
from .neighbours import JIT, PJIT
from .smooth_wall import sphere_wall
from .verlet import Rows, farther, rows_of, used_up

_NO_PAIRS = np.zeros(0, dtype=np.int32)
# spheres per block of the parallel passes (a block's results are largest values, the same however
# the blocks are shared among the threads): small enough to spread a 10k run over many blocks,
# large enough that a block's bookkeeping is nothing against its spheres
BLOCK = 256


class FireArrays(NamedTuple):
    """The per-sphere arrays the loop reads and writes."""

    #: (3, n) centres, moved in place
    X: np.ndarray
    #: (n,) radii
    r: np.ndarray
    #: (3, n) velocities, updated in place
    V: np.ndarray
    #: (3, n) work space for the forces
    F: np.ndarray
    #: (3, n) the centres at the last list build
    X_ref: np.ndarray
    #: (n,) bool, centres outside the container (fixed for the call)
    escaped: np.ndarray


class ChunkLists(NamedTuple):
    """The Verlet lists as the loop reads them: internal pairs (i, j) and internal-boundary
    pairs (bi, bj), int32, the size class of each sphere (n,) int64 (all 0 for equal spheres),
    the sphere-triangle pairs of a smooth wall (wi, wt), int32, sorted by sphere (empty
    otherwise), and each sphere's rows of them."""

    i: np.ndarray
    j: np.ndarray
    bi: np.ndarray
    bj: np.ndarray
    cls: np.ndarray
    wi: np.ndarray
    wt: np.ndarray
    rows: Rows


def Lists(
    i: np.ndarray, j: np.ndarray, bi: np.ndarray, bj: np.ndarray, cls: np.ndarray, wi: np.ndarray = _NO_PAIRS,
    wt: np.ndarray = _NO_PAIRS,
) -> ChunkLists:
    """The lists of the current build (:class:`ChunkLists`), with their rows
    (:func:`~.verlet.rows_of`, made once per build)."""
    return ChunkLists(i, j, bi, bj, cls, wi, wt, rows_of(i, j, bi, wi, cls.shape[0]))


class FireConstants(NamedTuple):
    """FIRE's constants (Bitzek et al. 2006): largest time step, positive steps before the
    step grows, growth and cut of the step, the mixing parameter and its decay."""

    dt_max: float
    n_min: float
    f_inc: float
    f_dec: float
    alpha0: float
    f_alpha: float


class ChunkLimits(NamedTuple):
    """When a chunk stops, and the largest move."""

    #: iterations at most
    steps: int
    #: relaxed once the largest overlap rate is below this
    molr_tol: float
    #: settled once the largest force is below this times the largest overlap rate
    force_tol: float
    #: no move of the largest sphere longer than this in any component (of the others, in
    #: proportion to their radii)
    cap: float
    #: (k, k) the lists are stale once the largest moves since the build of a pair of size
    #: classes (the two largest of one class) add up to this; (k, k + 1) with boundary pairs
    #: of their own skin, its last column the largest move of each class alone
    #: (:meth:`~.verlet.VerletLists.reach`)
    reach: np.ndarray


# fire_chunk's exit codes
CHUNK_DONE, CHUNK_RELAXED, CHUNK_SETTLED, CHUNK_REBUILD = 0, 1, 2, 3
# the rows of _forces_and_sums's per-block results
_W, _OUT, _WALL = range(3)


def blocks(n: int) -> int:
    """The number of blocks of n spheres."""
    return (n + BLOCK - 1) // BLOCK


@nb.njit(inline="always", **JIT)
def _block(c: int, n: int) -> tuple[int, int]:
    """The spheres lo:hi of block c."""
    lo = c * BLOCK
    return lo, min(lo + BLOCK, n)


@nb.njit(inline="always", **JIT)
def _cleared(far_a: np.ndarray, far_b: np.ndarray, c: int) -> tuple[np.ndarray, np.ndarray]:
    """Block c's rows far_a[c], far_b[c] (k,) of the two largest squared distances per class,
    set to zero."""
    f1 = far_a[c]
    f2 = far_b[c]
    f1[:] = 0.0
    f2[:] = 0.0
    return f1, f2


@nb.njit(inline="always", **JIT)
def _top_two(e: float, c: int, far1: np.ndarray, far2: np.ndarray) -> None:
    """far1[c], far2[c]: the two largest values seen, updated with e (the result does not
    depend on the order of the values)."""
    if e > far2[c]:
        far2[c] = min(far1[c], e)
        far1[c] = max(far1[c], e)


@nb.njit(**JIT)
def _merge_far(far_a: np.ndarray, far_b: np.ndarray, far1: np.ndarray, far2: np.ndarray) -> None:
    """far1, far2 (k,): the two largest squared distances of each class over the blocks' own
    (far_a, far_b (blocks, k))."""
    far1[:] = 0.0
    far2[:] = 0.0
    for c in range(far_a.shape[0]):
        for k in range(far_a.shape[1]):
            _top_two(far_a[c, k], k, far1, far2)
            _top_two(far_b[c, k], k, far1, far2)


@nb.njit(**PJIT)
def _distances(s: FireArrays, cls: np.ndarray, far_a: np.ndarray, far_b: np.ndarray, top: np.ndarray) -> None:
    """Per block c: far_a[c], far_b[c] (k,) the two largest squared distances of each class
    from X_ref, and top[c] the largest radius."""
    X, X_ref, r = s.X, s.X_ref, s.r
    n = X.shape[1]
    for c in nb.prange(far_a.shape[0]):
        lo, hi = _block(c, n)
        f1, f2 = _cleared(far_a, far_b, c)
        big = 0.0
        for a in range(lo, hi):
            farther(X, X_ref, a, cls[a], f1, f2)
            big = max(big, r[a])
        top[c] = big


@nb.njit(**PJIT)
def _forces_and_sums(
    s: FireArrays, rows: Rows, bj: np.ndarray, wt: np.ndarray, walls: Walls, part: np.ndarray
) -> None:
    """The forces F of the rows (boundary pairs' second ends bj, wall pairs' triangles wt) and,
    per block c, part[:, c]: the largest w of the sphere pairs and the largest overlap rates of
    escaped pushes and of wall contacts."""
    X, F, r, escaped = s.X, s.F, s.r, s.escaped
    start, nbr, bstart, wstart = rows.start, rows.nbr, rows.bstart, rows.wstart
    n = X.shape[1]
    periodic = walls.box.shape[0] == 3
    smooth = wt.shape[0] > 0
    for c in nb.prange(part.shape[1]):
        lo, hi = _block(c, n)
        bw = bo = bwall = 0.0
        for a in range(lo, hi):
            if periodic:
                f0, f1, f2, w = row_pull_periodic(X, r, nbr, start[a], start[a + 1], a, walls.box)
            else:
                f0, f1, f2, w = row_pull(X, r, nbr, start[a], start[a + 1], a)
            f0, f1, f2, w_b, out = sphere_boundary(X, r, walls, bj, bstart[a], bstart[a + 1], a, escaped,
                                                   f0, f1, f2)
            if smooth:
                f0, f1, f2, rate, _, _ = sphere_wall(X, r, walls.T, walls.S, wt, wstart[a], wstart[a + 1], a,
                                                     escaped, f0, f1, f2)
                bwall = max(bwall, rate)
            F[0, a] = f0
            F[1, a] = f1
            F[2, a] = f2
            bw = max(bw, w, w_b)
            bo = max(bo, out)
        part[_W, c] = bw
        part[_OUT, c] = bo
        part[_WALL, c] = bwall


@nb.njit(**JIT)
def _fire_sums(F: np.ndarray, V: np.ndarray) -> tuple[float, float, float, float]:
    """FIRE's sums F.V, |V|^2, |F|^2 and the largest |F|^2, serially in sphere order: the
    same on any number of threads, and exactly the serial engine's sums, so that a packing is
    the one the serial loop made. (Blocked sums would round differently from it; the packing's
    path is chaotic, so they would give another packing of the same seed.)"""
    power = vv = ff = fmax2 = 0.0
    for a in range(F.shape[1]):
        g0, g1, g2 = F[0, a], F[1, a], F[2, a]
        power += g0 * V[0, a] + g1 * V[1, a] + g2 * V[2, a]
        vv += V[0, a] * V[0, a] + V[1, a] * V[1, a] + V[2, a] * V[2, a]
        g = g0 * g0 + g1 * g1 + g2 * g2
        ff += g
        fmax2 = max(fmax2, g)
    return power, vv, ff, fmax2


@nb.njit(**PJIT)
def _restart(X: np.ndarray, V: np.ndarray, back: float) -> None:
    """FIRE's uphill step: X -= back V, then V = 0."""
    for a in nb.prange(X.shape[1]):
        for k in range(3):
            X[k, a] -= back * V[k, a]
            V[k, a] = 0.0


@nb.njit(**PJIT)
def _move(
    s: FireArrays, cls: np.ndarray, dt: float, keep: float, mix: float, rtop: float, big: np.ndarray,
    far_a: np.ndarray, far_b: np.ndarray,
) -> None:
    """FIRE's velocity update V = keep (V + dt F) + mix F and the move X += dt V in one pass;
    per block c: big[c] the largest velocity component relative to the sphere's radius (in
    units of the largest, rtop), far_a[c], far_b[c] the two largest squared distances of each
    class from X_ref."""
    X, V, F, r, X_ref = s.X, s.V, s.F, s.r, s.X_ref
    n = X.shape[1]
    for c in nb.prange(big.shape[0]):
        lo, hi = _block(c, n)
        f1, f2 = _cleared(far_a, far_b, c)
        bb = 0.0
        for a in range(lo, hi):
            v0 = keep * (V[0, a] + dt * F[0, a]) + mix * F[0, a]
            v1 = keep * (V[1, a] + dt * F[1, a]) + mix * F[1, a]
            v2 = keep * (V[2, a] + dt * F[2, a]) + mix * F[2, a]
            V[0, a] = v0
            V[1, a] = v1
            V[2, a] = v2
            # the move relative to the sphere's radius, in units of the largest (exactly the
            # move itself for equal spheres)
            bb = max(bb, max(abs(v0), abs(v1), abs(v2)) * (rtop / r[a]))
            X[0, a] += dt * v0
            X[1, a] += dt * v1
            X[2, a] += dt * v2
            farther(X, X_ref, a, cls[a], f1, f2)
        big[c] = bb


@nb.njit(**PJIT)
def _take_back(X: np.ndarray, V: np.ndarray, back: float) -> None:
    """X -= back V: the excess of a capped step."""
    for a in nb.prange(X.shape[1]):
        X[0, a] -= back * V[0, a]
        X[1, a] -= back * V[1, a]
        X[2, a] -= back * V[2, a]


@nb.njit(**JIT)
def fire_chunk(
    s: FireArrays, lists: ChunkLists, walls: Walls, state: np.ndarray, consts: FireConstants, limits: ChunkLimits
) -> tuple[int, int, float]:
    """Up to ``limits.steps`` FIRE iterations on the overlap energy, in one call.

    Each iteration: forces F of the Verlet lists (minimum images in a periodic box; the smooth
    wall's contacts where there is one); stop if
    the largest overlap rate molr < molr_tol (CHUNK_RELAXED) or the largest force is below
    ``force_tol`` times molr (CHUNK_SETTLED); else one FIRE step on X and V, no move longer
    than ``cap`` times r_a / r_max in any component. Before each iteration, stop
    (CHUNK_REBUILD) once the largest distances of centres from X_ref of a pair of size classes
    (the two largest of one class) add up to its ``reach``: a pair missing from the lists could
    then overlap.
    ``state`` = [dt, alpha, positive steps] is updated in place. Returns (exit code,
    iterations done, last molr).

    The passes over the spheres run in parallel by blocks (:data:`BLOCK`); FIRE's sums over
    the spheres run serially in sphere order (:func:`_fire_sums`), so the iterations do not
    depend on the number of threads.
    """
    X, V, F, cls = s.X, s.V, s.F, lists.cls
    dt_max, n_min, f_inc, f_dec = consts.dt_max, consts.n_min, consts.f_inc, consts.f_dec
    alpha0, f_alpha = consts.alpha0, consts.f_alpha
    steps, molr_tol, force_tol, cap, reach = limits.steps, limits.molr_tol, limits.force_tol, limits.cap, limits.reach
    nblk = (X.shape[1] + BLOCK - 1) // BLOCK
    k = reach.shape[0]
    part = np.zeros((3, nblk))
    big_part = np.zeros(nblk)
    far_a = np.zeros((nblk, k))  # per block and size class, the two largest squared distances from X_ref
    far_b = np.zeros((nblk, k))
    far1 = np.zeros(k)
    far2 = np.zeros(k)
    dt, alpha, positive = state[0], state[1], state[2]
    molr = 0.0
    done = 0
    code = CHUNK_DONE
    _distances(s, cls, far_a, far_b, big_part)
    _merge_far(far_a, far_b, far1, far2)
    rtop = 0.0  # the largest radius: the cap holds for it, and for each sphere in proportion
    for c in range(nblk):
        rtop = max(rtop, big_part[c])
    while done < steps:
        if used_up(far1, far2, reach):
            code = CHUNK_REBUILD
            break
        _forces_and_sums(s, lists.rows, lists.bj, lists.wt, walls, part)
        w = molr_out = molr_wall = 0.0
        for c in range(nblk):
            w = max(w, part[_W, c])
            molr_out = max(molr_out, part[_OUT, c])
            molr_wall = max(molr_wall, part[_WALL, c])
        molr = max(max(w / (1.0 + w), molr_out), molr_wall)
        if molr < molr_tol:
            code = CHUNK_RELAXED
            break
        power, vv, ff, fmax2 = _fire_sums(F, V)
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
            _restart(X, V, 0.5 * dt)
            power = 0.0
            vv = 0.0
        # V + dt F has |.|^2 = vv + 2 dt power + dt^2 ff; FIRE mixes it towards F with alpha
        vn = vv + 2.0 * dt * power + dt * dt * ff
        mix = alpha * np.sqrt(vn / ff) if ff > 0.0 else 0.0
        keep = 1.0 - alpha if ff > 0.0 else 1.0
        # velocity update and move in one pass, with the full step dt; in the rare step whose
        # largest move exceeds the cap, a second pass takes the excess back
        _move(s, cls, dt, keep, mix, rtop, big_part, far_a, far_b)
        big = 0.0
        for c in range(nblk):
            big = max(big, big_part[c])
        if big * dt > cap:
            _take_back(X, V, dt - cap / big)
            _distances(s, cls, far_a, far_b, big_part)
        _merge_far(far_a, far_b, far1, far2)
        done += 1
    state[0], state[1], state[2] = dt, alpha, positive
    return code, done, molr
