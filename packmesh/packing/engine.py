"""The packing engine: pre-expansion, then relaxation alternating with shrinking, to jamming."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .params import PackingParameters, growth_factor
from .relax import STRATEGIES, paper_relax
from .run import Progress, Run, WallGuard
from .state import SphereState
from .system import OverlapSystem, make_walls

# A run whose radii shrink below this fraction of the pre-expansion radius has failed: some
# overlap cannot be resolved, typically a sphere squeezed between walls closer than about
# four radii. A jammed packing ends near 0.93 of that radius; the run stops and reports
# itself unconverged.
_GIVE_UP = 0.75


@dataclass
class EngineResult:
    """Output of :func:`relax_and_shrink`."""

    #: (n, 3) internal centres, in input order (less those removed)
    positions: np.ndarray
    #: (n,) internal radii
    radius: np.ndarray
    #: relaxation iterations in all
    iterations: int
    #: iterations per phase ("pre-expansion", "shrinking")
    phase_iterations: dict[str, int]
    #: molr < molr_tol reached
    converged: bool
    #: final largest overlap rate
    molr: float
    #: radius changes after the pre-expansion (eq. 4 steps and bisections)
    shrink_steps: int
    #: times a sphere that crossed the wall was put back
    wall_returns: int = 0
    #: Verlet list builds
    neighbour_rebuilds: int = 0
    #: input indices of the spheres removed as trapped between facing walls or as plugs
    removed: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    #: (iteration, molr, density) every 50 iterations
    history: list[tuple[int, float, float]] = field(default_factory=list)
    #: seconds per phase
    phase_seconds: dict[str, float] = field(default_factory=dict)


def pre_expand(system: OverlapSystem, run: Run, region_volume: float) -> float:
    """Grow the radii by eq. 1, relaxing after each step, until the density over
    ``region_volume`` reaches phi0. Returns the mean radius at phi0 exactly.

    Both methods pre-expand with the paper's relaxation: its moves are bounded by the
    overlaps, whereas inertia under the large overlaps right after a growth step squeezes
    spheres through the wall.
    """
    p = run.p
    r0 = system.r
    # the cap is the common scale at which the density reaches phi0 exactly
    scale_target = (3.0 * p.phi0 * region_volume / (4.0 * math.pi * float(np.sum(r0**3)))) ** (1.0 / 3.0)
    r_target = scale_target * float(r0.mean())
    scale = 1.0
    run.phase = "pre-expansion"
    k = 0
    while scale < scale_target and not run.exhausted:
        g = min(growth_factor(k, p.growth), scale_target / scale)
        scale *= g
        system.state.scale_radii(g)
        k += 1
        paper_relax(system, run, p.relax_per_expansion, None)
    return r_target


def relax_and_shrink(
    x0: np.ndarray,
    boundary_points: np.ndarray,
    boundary_radius: np.ndarray,
    final_radius_estimate: float,
    region_volume: float,
    params: PackingParameters,
    progress: Progress | None = None,
    inside: Callable[[np.ndarray], np.ndarray] | None = None,
    boundary_normal: np.ndarray | None = None,
) -> EngineResult:
    """Pack internal spheres starting at the (n, 3) points ``x0``.

    Radii start at ``initial_radius_factor * final_radius_estimate`` and grow by eq. 1 until
    the density over ``region_volume`` reaches ``phi0``; then the method's strategy shrinks
    them between relaxations until the largest overlap rate is below ``molr_tol``. With
    ``inside`` (a vectorised point-in-container test) spheres that cross the wall are put
    back, and with ``boundary_normal`` (m, 3) as well the wall is one-sided.
    """
    p = params
    n = len(x0)
    state = SphereState(x0.copy(), np.full(n, p.initial_radius_factor * final_radius_estimate))
    system = OverlapSystem(state, make_walls(boundary_points, boundary_radius, boundary_normal), p.skin, inside)
    guard = WallGuard(system) if inside is not None else None
    run = Run(p, region_volume, progress, guard)
    strategy = STRATEGIES[p.method](system)

    t_start = time.perf_counter()
    r_target = pre_expand(system, run, region_volume)
    t_expanded = time.perf_counter()
    run.phase = "shrinking"
    molr, shrinks = strategy.jam(system, run, _GIVE_UP * r_target)
    if guard is not None:
        guard.check(system, everyone=True)
        system.refresh()
        molr = system.forces()[2]
    if progress is not None:
        progress(run.phase, run.iterations, molr, system.density(region_volume))
    back = np.argsort(state.ids)  # the spheres in their input order (less those removed)
    return EngineResult(
        positions=np.ascontiguousarray(state.X.T[back]),
        radius=state.r[back],
        iterations=run.iterations,
        phase_iterations=run.phase_iterations,
        phase_seconds={"pre-expansion": t_expanded - t_start, "shrinking": time.perf_counter() - t_expanded},
        converged=molr < p.molr_tol,
        molr=float(molr),
        shrink_steps=shrinks,
        wall_returns=guard.returns if guard is not None else 0,
        removed=np.setdiff1d(np.arange(n), state.ids),
        neighbour_rebuilds=system.lists.rebuilds,
        history=run.history,
    )
