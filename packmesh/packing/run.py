"""Bookkeeping shared by the phases of a run: iteration counts and caps, progress, the wall
guard, and the removal of spheres that cannot be freed."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .params import MAX_REMOVED_SHARE, PackingParameters
from .system import OverlapSystem

Progress = Callable[[str, int, float, float], None]


class WallGuard:
    """Puts back any sphere whose centre crossed the wall.

    Under the high pressure of pre-expansion a sphere can be squeezed between boundary
    spheres; once its centre is past their centres they push it further out. Every
    ``every`` iterations the spheres next to the wall are tested with the system's inside
    test, and an escaped one returns to its last position known to be inside, at rest (its
    velocity, where the state has one, is zeroed). The safe positions are the per-sphere
    array ``safe`` of the system's state.
    """

    def __init__(self, system: OverlapSystem, every: int = 20):
        self.every = every
        self.returns = 0
        system.state.register("safe", system.X.copy())

    def check(self, system: OverlapSystem, everyone: bool = False) -> None:
        """Put back the escaped spheres; every other position becomes the new safe one. Only
        the spheres behind the wall (:meth:`OverlapSystem.behind`) are tested, or
        ``everyone``."""
        state = system.state
        if everyone:
            cand = np.arange(system.n)
            out = cand[~system.inside(system.X.T)]
        else:
            out = system.outside()
        safe = state["safe"]
        if len(out):
            system.X[:, out] = safe[:, out]
            velocities = state.get("v")
            if velocities is not None:
                velocities[:, out] = 0.0
            self.returns += len(out)
        safe[:] = system.X


# The stages of a "fire" jam whose iterations the report counts apart: the first relaxation,
# at the pre-expansion's end; the shrink steps from above; the bisection of the jamming radius
# once a step has overshot; everything after the first round of moves (the relaxation of the
# moved spheres and the jams that follow); the finish (a size field's radii set at the final
# centres and settled).
STAGES = ("compressed", "from above", "bisection", "after moves", "finish")


class Run:
    """Iteration counts per phase, the cap on the whole run, the history and progress
    reports, and the wall guard (run every ``guard.every`` iterations)."""

    def __init__(
        self,
        params: PackingParameters,
        region_volume: float,
        progress: Progress | None,
        guard: WallGuard | None = None,
    ):
        self.guard = guard
        self.p = params
        self.region_volume = region_volume
        self.progress = progress
        self.iterations = 0
        self.phase_iterations: dict[str, int] = {}
        #: iterations per stage of the jamming (see :data:`STAGES`), where the strategy names them
        self.stage_iterations: dict[str, int] = {}
        self.stage = ""
        self.history: list[tuple[int, float, float]] = []
        self.phase = ""

    def advance(self, system: OverlapSystem, steps: int, molr: float) -> None:
        """Count ``steps`` iterations that ended with ``molr``: the wall guard runs and the
        history and progress are recorded whenever the count passes a multiple of their
        periods."""
        before = self.iterations
        self.iterations += steps
        self.phase_iterations[self.phase] = self.phase_iterations.get(self.phase, 0) + steps
        if self.stage:
            self.stage_iterations[self.stage] = self.stage_iterations.get(self.stage, 0) + steps
        if self.guard is not None and self.iterations // self.guard.every > before // self.guard.every:
            self.guard.check(system)
        if self.iterations // 50 > before // 50:
            dens = system.density(self.region_volume)
            self.history.append((self.iterations, molr, dens))
            if self.progress is not None:
                self.progress(self.phase, self.iterations, molr, dens)

    @property
    def exhausted(self) -> bool:
        return self.iterations >= self.p.max_iterations

    def remove(self, system: OverlapSystem, idx: np.ndarray | None) -> bool:
        """Remove the spheres ``idx`` unless none are given or more than ``MAX_REMOVED_SHARE``
        of the start count would be gone; True if removed."""
        n0 = system.state.n_start
        if idx is None or len(idx) == 0 or n0 - system.n + len(idx) > MAX_REMOVED_SHARE * n0:
            return False
        system.remove(idx)
        return True
