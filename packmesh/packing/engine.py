"""The packing engine: pre-expansion, then relaxation alternating with shrinking, to jamming."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np

from . import threads
from .neighbours import wrap
from .params import PackingParameters, growth_factor
from .relax import STRATEGIES, FireJam, Relaxation, paper_relax, trim_scale
from .run import Progress, Run, WallGuard
from .state import Field, SphereState, relative_sizes
from .system import OverlapSystem, make_walls

# A run whose radii shrink below this fraction of the pre-expansion radius has failed: some
# overlap cannot be resolved, typically a sphere squeezed between walls closer than about
# four radii. A jammed packing ends near 0.93 of that radius; the run stops and reports
# itself unconverged. (The radius is the common scale of the radii.)
_GIVE_UP = 0.75
# With a size field, pre-expansion stops once the density at the radii that follow the field
# is within this fraction (in scale) of phi0.
_PHI0_SCALE_TOL = 1.0e-3
# With a size field, the radii are set from the field at the final centres and relaxed again,
# at most this many times, until the state is converged at radii that follow the field.
_FIELD_ROUNDS = 20


@dataclasses.dataclass
class EngineResult:
    """Output of :func:`relax_and_shrink`."""

    #: (n, 3) internal centres, in input order (less those removed)
    positions: np.ndarray
    #: (n,) internal radii, ``scale * target``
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
    removed: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    #: (iteration, molr, density) every 50 iterations
    history: list[tuple[int, float, float]] = dataclasses.field(default_factory=list)
    #: seconds per phase
    phase_seconds: dict[str, float] = dataclasses.field(default_factory=dict)
    #: spheres moved from compressed places into holes between jamming rounds
    moved: int = 0
    #: the final common scale s of the radii
    scale: float = 0.0
    #: (n,) the final relative sizes ``shape * field(x)`` (ones for equal spheres)
    target: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    #: the shrinking's iterations per stage of a "fire" jam (:data:`~packmesh.packing.run.STAGES`)
    stage_iterations: dict[str, int] = dataclasses.field(default_factory=dict)


def _phi0_scale(phi0: float, region_volume: float, r: np.ndarray) -> float:
    """The factor on the radii r (n,) at which they fill ``region_volume`` at phi0."""
    return (3.0 * phi0 * region_volume / (4.0 * math.pi * float(np.sum(r**3)))) ** (1.0 / 3.0)


def pre_expand(system: OverlapSystem, run: Run, region_volume: float) -> float:
    """Grow the common scale of the radii by eq. 1, relaxing after each step, until the
    density over ``region_volume`` reaches phi0. Returns the scale at phi0.

    Both methods pre-expand with the paper's relaxation: its moves are bounded by the
    overlaps, whereas inertia under the large overlaps right after a growth step squeezes
    spheres through the wall. With a size field the radii change as the spheres move, so the
    scale at phi0 is found again after each step.
    """
    p = run.p
    state = system.state
    s0 = state.scale
    # the cap is the factor on the scale at which the density reaches phi0 exactly
    scale_target = _phi0_scale(p.phi0, region_volume, system.r)
    scale = 1.0
    run.phase = "pre-expansion"
    k = 0
    while scale < scale_target and not run.exhausted:
        g = min(growth_factor(k, p.growth), scale_target / scale)
        scale *= g
        state.scale_radii(g)
        k += 1
        paper_relax(system, run, p.relax_per_expansion, None)
        if state.field is not None:
            again = scale * _phi0_scale(p.phi0, region_volume, system.r)
            scale_target = again if again > scale * (1.0 + _PHI0_SCALE_TOL) else scale
    return s0 * scale_target


def finish(system: OverlapSystem, run: Run, guard: WallGuard | None, strategy: Relaxation, molr: float) -> float:
    """The final state: escaped spheres put back, and with a size field the radii set from
    the field at the final centres (relaxed again, and shrunk by ``fire_bracket`` where that
    does not resolve the overlaps, until converged or ``_FIELD_ROUNDS``). Returns its molr."""
    state = system.state
    if guard is None and state.field is None:
        return molr
    for _ in range(_FIELD_ROUNDS):
        if guard is not None:
            guard.check(system, everyone=True)
        state.follow_field()
        system.refresh()
        molr = system.molr(run.p.molr_scope)
        if state.field is None or molr < run.p.molr_tol or run.exhausted:
            break
        molr = trim_scale(system, run, molr)
        if molr < run.p.molr_tol:
            break
        if strategy.settle(system, run) >= run.p.molr_tol:
            state.scale_radii(1.0 - run.p.fire_bracket)
    return molr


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
    *,
    shape: np.ndarray | None = None,
    field: Field | None = None,
    box: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
    smooth_wall: np.ndarray | None = None,
) -> EngineResult:
    """Pack internal spheres starting at the (n, 3) points ``x0``.

    Each radius is ``s * shape_i * field(x_i)`` (a missing factor is 1): ``shape`` (n,) fixed
    relative sizes, ``field`` relative sizes at (m, 3) points, re-evaluated as the spheres move
    (at every neighbour list build, every radius change and at the end). The common scale s
    starts at ``initial_radius_factor * final_radius_estimate`` and grows by eq. 1 until the
    density over ``region_volume`` reaches ``phi0``; then the method's strategy shrinks it
    between relaxations until the largest overlap rate (of each pair at its own radii) is below
    ``molr_tol``. With ``inside`` (a vectorised point-in-container test) spheres that cross the
    wall are put back, and with ``boundary_normal`` (m, 3) as well the wall is one-sided.
    """
    p = params
    n = len(x0)
    rel = np.ones(n) if shape is None else relative_sizes(shape, n, "the size shape")
    state = SphereState(x0.copy(), rel, p.initial_radius_factor * final_radius_estimate, field)
    walls = make_walls(boundary_points, boundary_radius, boundary_normal, box, smooth_wall)
    system = OverlapSystem(state, walls, p.skin, inside)
    guard = WallGuard(system) if inside is not None else None
    run = Run(p, region_volume, progress, guard)
    if p.method == "fire" and rng is not None and shape is None and field is None and box is None:
        strategy = FireJam(system, rng, p.jam_rounds)
    else:
        strategy = STRATEGIES[p.method](system)

    t_start = time.perf_counter()
    with threads.running(n, p.threads):
        s_target = pre_expand(system, run, region_volume)
        t_expanded = time.perf_counter()
        run.phase = "shrinking"
        molr, shrinks = strategy.jam(system, run, _GIVE_UP * s_target)
        if run.stage:
            run.stage = "finish"
        molr = finish(system, run, guard, strategy, molr)
    if progress is not None:
        progress(run.phase, run.iterations, molr, system.density(region_volume))
    if system.box is not None:
        wrap(state.X, system.box)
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
        moved=getattr(strategy, "moved", 0),
        stage_iterations=run.stage_iterations,
        scale=state.scale,
        target=state.target[back],
    )
