"""Relaxation between radius changes, and the two ways to jam: ``paper`` and ``fire``.

``paper``
    Li, Zhao & Liu's relaxation (eqs. 2-3): every internal sphere moves, all at once, to the
    mean of the positions at which it would just touch each sphere it overlaps. Eq. 3 as
    printed moves sphere i *towards* j; the intended move, used here, is
    ``R_ij = R_j + (R_i - R_j) (r_i + r_j) / d_ij``. Between shrink steps it relaxes until the
    largest overlap stops falling by more than ``stall_rate`` per iteration, then shrinks by
    eq. 4 with ``beta``.
``fire``
    The relaxation move is a (preconditioned) gradient step of the harmonic overlap energy
    ``E = 1/2 sum_ij max(0, r_i + r_j - d_ij)^2``. FIRE (Bitzek et al. 2006) minimises the same
    energy with inertia and an adaptive time step, so far fewer iterations reach the relaxed
    state. It shrinks by eq. 4 with the larger factor ``fire_beta`` once the forces have
    settled, and bisects the radius once a step has overshot the jamming point.

Both are strategies with ``jam(system, run, s_min) -> (molr, shrink steps)``, and ``settle`` to relax
after a small change of the radii; both
remove spheres trapped between facing walls and plugs (see :class:`OverlapSystem
<packmesh.packing.system.OverlapSystem>`) on the way.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from .fire_loop import (
    CHUNK_REBUILD,
    CHUNK_RELAXED,
    CHUNK_SETTLED,
    ChunkLimits,
    FireArrays,
    FireConstants,
    Lists,
    fire_chunk,
)
from .redistribute import contacts_and_load, redistribute
from .run import Run
from .system import OverlapSystem


class Relaxation(Protocol):
    def jam(self, system: OverlapSystem, run: Run, s_min: float) -> tuple[float, int]:
        """Shrink to the jamming point; give up once the common scale of the radii is below
        ``s_min``. Returns (last molr, radius changes)."""

    def settle(self, system: OverlapSystem, run: Run) -> float:
        """Relax at the current radii (after a small change of them); returns the last molr."""


def paper_relax(system: OverlapSystem, run: Run, max_iter: int, stall: float | None) -> float:
    """Eqs. 2-3 (Jacobi): move each sphere to the mean of its just-touching positions.

    Runs ``max_iter`` iterations, or with ``stall`` until molr falls by less than that
    fraction in one iteration. molr is over the pairs ``molr_scope`` names (every pair, or
    internal pairs only; the moves are the same). Returns the last molr.
    """
    prev = math.inf
    molr = 0.0
    internal = run.p.molr_scope == "internal"
    for _ in range(max_iter):
        system.refresh()
        f, count, molr, _ = system.forces()
        if internal:
            molr = system.molr_internal
        if molr < run.p.molr_tol:
            return molr
        X = system.X
        np.add(X, f / np.maximum(count, 1), out=X)
        run.advance(system, 1, molr)
        if run.exhausted or (stall is not None and molr > prev * (1.0 - stall)):
            break
        prev = molr
    return molr


# trim_scale aims the largest overlap rate this far below molr_tol, so that rounding and the
# boundary pairs (whose rate falls less than an internal pair's for the same cut) do not leave it
# just above.
_TRIM_MARGIN = 0.99
# trim_scale gives up after this many cuts (each removes most of what is left above the aim).
_TRIM_CUTS = 8


def trim_scale(system: OverlapSystem, run: Run, molr: float) -> float:
    """Cut the common scale of the radii just enough that the largest overlap rate falls below
    ``molr_tol``, provided the cuts add up to less than ``fire_bracket``: the jamming scale is
    known only that closely, so the cut state is as near jamming as the bracket's lower end.
    Returns the molr reached, or (with the scale and radii as they were) ``molr`` itself.

    The cut resolves the small overlaps that setting the radii from a size field at the final
    centres opens, without a relaxation: the centres do not move, so the radii still follow the
    field there. An internal pair's rate q becomes ``1 - (1 - q) / f`` when both radii are scaled
    by f, which gives each cut.
    """
    p = run.p
    state = system.state
    start = state.scale
    floor = start * (1.0 - p.fire_bracket)
    aim = _TRIM_MARGIN * p.molr_tol
    reached = molr
    for _ in range(_TRIM_CUTS):
        f = (1.0 - reached) / (1.0 - aim)
        if state.scale * f < floor:
            break
        state.scale_radii(f)
        reached = system.molr(p.molr_scope)
        if reached < p.molr_tol:
            return reached
    state.scale = start
    state.follow_field()
    return molr


class PaperJam:
    """The paper's shrinking: relax until molr stalls, shrink by eq. 4, until molr < molr_tol."""

    def __init__(self, system: OverlapSystem):
        pass

    def settle(self, system: OverlapSystem, run: Run) -> float:
        return paper_relax(system, run, run.p.max_relax_per_shrink, run.p.stall_rate)

    def jam(self, system: OverlapSystem, run: Run, s_min: float) -> tuple[float, int]:
        p = run.p
        shrinks = 0
        molr = math.inf
        while not run.exhausted:
            molr = paper_relax(system, run, p.max_relax_per_shrink, p.stall_rate)
            if molr < p.molr_tol or system.state.scale < s_min:
                break
            if run.remove(system, system.trapped(molr)):
                continue
            plugs = system.plugs(p.molr_tol)
            if plugs is not None:
                # the packing as a whole has unjammed; what holds molr open are plugs
                if not run.remove(system, plugs):
                    break
                continue
            system.state.scale_radii(1.0 - molr * p.beta)
            shrinks += 1
        return molr, shrinks


# No single FIRE move is longer than this fraction of the radius (kept apart from the skin, so
# that the skin only trades rebuilds against pairs).
_FIRE_STEP_CAP = 0.075
# Iterations per compiled FIRE call: the Python work between calls (escape test, wall guard,
# progress) runs this often; the guard's period is a multiple of it.
_FIRE_CHUNK = 10


class FireJam:
    """FIRE minimisation after every radius change, and the bracketing of the jamming radius.

    The velocities are the per-sphere array ``v`` of the system's state; the time step, mixing
    and count of positive steps persist across chunks until :meth:`reset`.
    """

    # DT_MAX is below the stability limit (about 0.5) of the harmonic contact network with
    # unit stiffness and mass.
    CONSTANTS = FireConstants(dt_max=0.45, n_min=5.0, f_inc=1.1, f_dec=0.5, alpha0=0.1, f_alpha=0.99)
    DT_START = 0.1

    def __init__(self, system: OverlapSystem, rng: np.random.Generator | None = None, rounds: int = 0):
        system.state.register("v", np.zeros((3, system.n)))
        self.state = np.zeros(3)  # dt, alpha, positive steps: fire_chunk's state
        # rounds of moves (packmesh.packing.redistribute) left, drawn from rng; spheres moved
        self.rng, self.rounds, self.moved = rng, rounds if rng is not None else 0, 0
        # (n_start,) each sphere's load (sum of overlap rates) at the last jammed state, by input index
        self.pressure = np.zeros(system.state.n_start)
        self.reset(system)

    def _move(self, system: OverlapSystem) -> bool:
        """A round of moves from compressed places into the holes of loose regions, if rounds
        are left; True if a sphere moved."""
        if self.rounds <= 0 or self.rng is None:
            return False
        self.rounds -= 1
        moved = redistribute(system, self.rng, self.pressure[system.state.ids])
        self.moved += moved
        return moved > 0

    def reset(self, system: OverlapSystem) -> None:
        system.state["v"][:] = 0.0
        self.state[:] = (self.DT_START, self.CONSTANTS.alpha0, 0.0)

    def relax(self, system: OverlapSystem, run: Run, max_iter: int, follow: bool = False) -> float:
        """FIRE on the overlap energy until the largest force is small against the largest
        overlap (or molr < molr_tol, or ``max_iter``). Returns the last molr. With ``follow``
        the radii follow the size field (if any) before every chunk, not only at list builds.

        The iterations run in :func:`~packmesh.packing.fire_loop.fire_chunk`, a chunk at a
        time; between chunks the lists are rebuilt if needed and the centres outside the
        container found (they are pushed back along the wall normals during the next chunk).
        """
        p = run.p
        force_tol = p.fire_force_tol * 2.0 * float(system.r.mean())
        left = max_iter
        molr = 0.0
        work = np.empty_like(system.X)
        while left > 0:
            if follow and system.state.field is not None:
                system.state.follow_field()
            # no staleness test here: the chunk measures the displacements itself and returns
            # CHUNK_REBUILD before its first iteration if the lists are stale
            lists = system.lists
            arrays = FireArrays(system.X, system.r, system.state["v"], work, lists.X_ref, system.escaped())
            limits = ChunkLimits(
                steps=min(left, _FIRE_CHUNK - run.iterations % _FIRE_CHUNK), molr_tol=p.molr_tol,
                force_tol=force_tol, cap=_FIRE_STEP_CAP * lists.rmax, reach=lists.reach(system.r),
            )
            pairs = Lists(lists.i, lists.j, lists.bi, lists.bj, lists.cls, lists.wi, lists.wt)
            code, done, molr = fire_chunk(arrays, pairs, system.walls, self.state, self.CONSTANTS, limits)
            left -= done
            if done:
                run.advance(system, done, molr)
            if code in (CHUNK_RELAXED, CHUNK_SETTLED) or run.exhausted:
                return molr
            if code == CHUNK_REBUILD:
                del arrays, pairs  # the old lists and reference centres are not held through the build
                system.refresh(due=True)
        return molr

    def settle(self, system: OverlapSystem, run: Run) -> float:
        """Relax with the radii following the size field chunk by chunk: the state settled is
        then one whose radii are (within a chunk's moves) the field's at its centres. Between
        list builds a sphere moves up to half the skin, over which a steep field changes its
        radius by several overlap tolerances; radii set only at the builds would leave the
        state to be settled again, round after round, from overlaps that large."""
        self.reset(system)
        return self.relax(system, run, run.p.max_relax_per_shrink, follow=True)

    def jam(self, system: OverlapSystem, run: Run, s_min: float) -> tuple[float, int]:
        """Shrink towards the jamming point, minimising with FIRE after every radius change.

        From above, eq. 4 with ``fire_beta``. Once a shrink step has overshot (the minimum has
        molr < molr_tol, or overlaps that large only in plugs), the jamming radius is
        bracketed and bisected (in log; a quarter of the way up from the lower end while the
        upper end is a relaxation that ran into the cap) until the bracket is narrower than
        ``fire_bracket``, so the accepted state (the lower end) sits within the contact
        tolerance of jamming. Plugs left there lose their most loaded sphere, round by round,
        until the overlaps are below molr_tol. An accepted state then gets a round of moves
        (:mod:`~packmesh.packing.redistribute`) while rounds are left and loose regions have
        holes, and jams again from its radius.
        """
        p = run.p
        bracket = _Bracket(p.fire_bracket)
        steps = 0
        self.reset(system)
        while True:
            start = run.iterations
            if not self.moved:
                run.stage = "compressed" if steps == 0 else "from above" if bracket.lo is None else "bisection"
            molr = self.relax(system, run, p.max_relax_per_shrink)
            capped = run.iterations - start >= p.max_relax_per_shrink
            if run.exhausted or system.state.scale < s_min:
                return molr, steps
            if molr >= p.molr_tol and run.remove(system, system.trapped(molr)):
                self.reset(system)
                continue
            plugs = system.plugs(p.molr_tol) if molr >= p.molr_tol else None
            if molr >= p.molr_tol and plugs is None:
                new = bracket.jammed(capped, 1.0 - p.fire_beta * molr)
                if self.rounds > 0:
                    self.pressure[system.state.ids] = contacts_and_load(system)[1]
            else:
                # unjammed, or jammed only in plugs: the packing as a whole is below jamming
                new = bracket.unjammed()
                if new is None:
                    if molr < p.molr_tol and self._move(system):
                        run.stage = "after moves"
                        bracket = _Bracket(p.fire_bracket)
                        self.reset(system)
                        continue
                    if molr < p.molr_tol or not run.remove(system, plugs):
                        return molr, steps
                    self.reset(system)
                    continue
            system.state.scale_radii(new / bracket.scale)
            bracket.scale = new
            steps += 1
            self.reset(system)


class _Bracket:
    """The radius scale and the bracket [lo, hi] of the jamming scale."""

    def __init__(self, width: float):
        self.width = width
        self.scale = 1.0
        self.lo: float | None = None
        self.hi: float | None = None
        self.hi_capped = False

    def jammed(self, capped: bool, shrink: float) -> float:
        """The next scale after a jammed state at the current one (eq. 4's ``shrink`` factor
        while there is no lower end)."""
        self.hi, self.hi_capped = self.scale, capped
        if self.lo is not None and self.hi / self.lo - 1.0 < self.width:
            # the bracket closed on a jammed state: the configuration has moved on from the
            # one that was unjammed at lo, so bracket again from above
            self.lo = None
        return self.scale * shrink if self.lo is None else math.sqrt(self.lo * self.hi)

    def unjammed(self) -> float | None:
        """The next scale after an unjammed state at the current one, or None once the
        bracket is closed (the current state is accepted)."""
        lo = self.lo = self.scale
        hi = self.hi
        if hi is None or hi / lo - 1.0 < self.width:
            return None
        # an upper end whose relaxation ran into the cap (the first one, at the pre-expansion's
        # pressure, always does) was still far from settled, and jamming is much nearer the
        # lower end: a quarter of the bracket (in log) instead of half avoids the long
        # relaxation of a state compressed a whole percent
        return lo * (hi / lo) ** 0.25 if self.hi_capped else math.sqrt(lo * hi)


STRATEGIES: dict[str, type] = {"fire": FireJam, "paper": PaperJam}
