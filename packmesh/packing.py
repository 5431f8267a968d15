"""The packing engine: pre-expansion, then relaxation alternating with shrinking.

Two ways to relax between shrink steps, both driven by the same overlap kernel:

``paper``
    Li, Zhao & Liu's relaxation (eqs. 2-3): every internal sphere moves, all at once, to the
    mean of the positions at which it would just touch each sphere it overlaps. Eq. 3 as
    printed moves sphere i *towards* j; the intended move, used here, is
    ``R_ij = R_j + (R_i - R_j) (r_i + r_j) / d_ij``. Between shrink steps it relaxes until the
    largest overlap stops falling by more than ``stall_rate`` per iteration.
``fire``
    The relaxation move is a (preconditioned) gradient step of the harmonic overlap energy
    ``E = 1/2 sum_ij max(0, r_i + r_j - d_ij)^2``. FIRE (Bitzek et al. 2006) minimises the same
    energy with inertia and an adaptive time step, so far fewer iterations reach the relaxed
    state. It takes over after the pre-expansion (which uses the paper's relaxation for both
    methods), shrinks by eq. 4 with a larger factor ``fire_beta`` once the forces have
    settled, and bisects the radius once a step has overshot the jamming point.

Neighbour lists are Verlet lists with a skin, rebuilt only when some sphere has moved (or
grown) by more than half the skin; the pair loops are compiled (:mod:`packmesh.kernels`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from . import kernels
from .errors import InputError

METHODS = ("fire", "paper")

Progress = Callable[[str, int, float, float], None]
# A run whose radii shrink below this fraction of the pre-expansion radius has failed: some
# overlap cannot be resolved, typically a sphere squeezed between walls closer than about
# four radii. A jammed packing ends near 0.93 of that radius; the run stops and reports
# itself unconverged.
_GIVE_UP = 0.75


@dataclass(frozen=True)
class PackingParameters:
    """Every constant of the method; the defaults are the paper's where it gives one.

    phi_estimate: phi of eq. 5 for the radius estimate; initial_radius_factor: start radius
    over the eq. 5 radius; growth: numerator of eq. 1; phi0: pre-expansion target density
    (the paper's definition); beta: shrink factor of eq. 4 (``paper``); molr_tol: stop when
    the largest overlap rate is below it; contact_tol: a gap below this fraction of
    ``ri + rj`` is a contact; relax_per_expansion: relaxation iterations after each growth
    step; stall_rate: ``paper`` shrinks once molr falls by less than this fraction per
    iteration; fire_beta: shrink factor of eq. 4 for ``fire``; fire_force_tol: ``fire``
    shrinks once the largest force is below this fraction of the largest overlap;
    fire_bracket: ``fire`` stops bisecting the jamming radius once the bracket's relative
    width is below this (an eighth of the contact tolerance by default);
    max_relax_per_shrink: cap on iterations between shrink steps; max_iterations: cap on
    the whole run; skin: Verlet skin as a fraction of the radius.
    """

    method: str = "fire"
    phi_estimate: float = 0.64
    initial_radius_factor: float = 0.1
    growth: float = 0.2
    phi0: float = 0.68
    beta: float = 0.015
    molr_tol: float = 2.0e-4
    contact_tol: float = 2.0e-3
    relax_per_expansion: int = 20
    stall_rate: float = 1.0e-4
    fire_beta: float = 0.3
    fire_force_tol: float = 0.02
    fire_bracket: float = 2.5e-4
    max_relax_per_shrink: int = 2000
    max_iterations: int = 200_000
    skin: float = 0.5

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"unknown method '{self.method}' (use one of {', '.join(METHODS)})")
        for name in ("phi_estimate", "initial_radius_factor", "growth", "phi0", "beta", "molr_tol",
                     "contact_tol", "stall_rate", "fire_beta", "fire_force_tol",
                     "fire_bracket", "skin"):
            if not getattr(self, name) > 0:
                raise InputError(f"parameter {name} must be positive, got {getattr(self, name)}")
        if min(self.relax_per_expansion, self.max_relax_per_shrink, self.max_iterations) < 1:
            raise InputError("iteration counts must be at least 1")

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class EngineResult:
    """Output of :func:`relax_and_shrink`.

    positions: (n, 3) internal centres; radius: (n,) internal radii; iterations: relaxation
    iterations in all; phase_iterations, phase_seconds: per phase; converged: molr < molr_tol reached;
    molr: final largest overlap rate; shrink_steps: number of eq. 4 steps; wall_returns:
    times a sphere that crossed the wall was put back; neighbour_rebuilds: Verlet list builds;
    removed: start indices of spheres removed as trapped between facing walls.
    """

    positions: np.ndarray
    radius: np.ndarray
    iterations: int
    phase_iterations: dict[str, int]
    converged: bool
    molr: float
    shrink_steps: int
    wall_returns: int = 0
    neighbour_rebuilds: int = 0
    removed: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    history: list[tuple[int, float, float]] = field(default_factory=list)
    phase_seconds: dict[str, float] = field(default_factory=dict)


def estimate_radius(volume: float, n: int, phi: float = 0.64) -> float:
    """Eq. 5: the radius of n equal spheres filling ``volume`` at density phi."""
    if n < 1:
        raise InputError(f"the number of spheres must be at least 1, got {n}")
    return (3.0 * phi * volume / (4.0 * math.pi * n)) ** (1.0 / 3.0)


def growth_factor(k: int, growth: float = 0.2) -> float:
    """Eq. 1: radius multiplier at pre-expansion step k (k = 0, 1, ...)."""
    return 1.0 + growth / math.log10(k + 2)


_NO_NORMALS = np.zeros((3, 0))


class OverlapSystem:
    """Internal spheres against each other and against fixed boundary spheres.

    x: (n, 3) internal centres (moved in place); r: (n,) internal radii;
    b: (m, 3) boundary centres; rb: (m,) boundary radii; nb: (m, 3) outward wall normals
    at the boundary centres, or None.

    With normals and a point-in-container test ``inside`` the wall is one-sided: an internal
    centre that is outside the container (the paper's symmetric push would drive it further
    out) is pushed back along the inward normal of each boundary sphere it is behind, to the
    touching depth. Only centres behind some boundary sphere's tangent plane are tested, so
    the test runs on few points; concave edges, where interior points lie behind tangent
    planes, are handled correctly because the test is exact.
    """

    def __init__(
        self,
        x: np.ndarray,
        r: np.ndarray,
        b: np.ndarray,
        rb: np.ndarray,
        skin: float,
        nb: np.ndarray | None = None,
        inside: Callable[[np.ndarray], np.ndarray] | None = None,
    ):
        # Coordinates are stored as (3, n) rows, the layout of the compiled kernels; the NumPy
        # gathers of the rare checks (trapped, plugs) are also faster on 1-D rows.
        self.X = np.ascontiguousarray(np.asarray(x, dtype=np.float64).T)
        self.r = np.ascontiguousarray(r, dtype=np.float64)
        self.B = np.ascontiguousarray(np.asarray(b, dtype=np.float64).reshape(-1, 3).T)
        self.rb = np.ascontiguousarray(rb, dtype=np.float64)
        self.NB = None if nb is None or inside is None else np.ascontiguousarray(np.asarray(nb, dtype=np.float64).T)
        self.inside = inside
        self.n = self.X.shape[1]
        self.ids = np.arange(self.n)  # original index of each sphere still in the system
        self.n_start = self.n
        self.skin_fraction = skin
        self.rebuilds = 0
        self.i = self.j = self.bi = self.bj = np.zeros(0, dtype=np.int32)
        self._bgrid: kernels.CellGrid | None = None
        self._build()

    @property
    def x(self) -> np.ndarray:
        """(n, 3) view of the internal centres."""
        return self.X.T

    def _cutoff(self) -> float:
        """The internal pairs' list cutoff: two radii and the skin, from the largest radius."""
        return (2.0 + self.skin_fraction) * float(self.r.max())

    def _build(self) -> None:
        rmax = float(self.r.max())
        self.rmax = rmax
        self.skin = self.skin_fraction * rmax
        self.i, self.j = kernels.grid_pairs(self.X, None, self._cutoff(), len(self.i))
        if self.B.shape[1]:
            cutoff = rmax + float(self.rb.max()) + self.skin
            # the boundary spheres never move: their cells are sorted once, and again only
            # when the cutoff has outgrown the cells (pre-expansion) or shrunk well below them
            if self._bgrid is None or not 0.8 * self._bgrid.size <= cutoff <= self._bgrid.size:
                self._bgrid = kernels.CellGrid(self.B, cutoff)
            self.bi, self.bj = self._bgrid.pairs(self.X, cutoff, len(self.bi))
        else:
            self.bi = self.bj = np.zeros(0, dtype=np.int32)
        self.X_ref = self.X.copy()
        self.r_ref = self.r.copy()
        self.rebuilds += 1

    def slack(self) -> float:
        """How far two spheres may still move, together, before a pair missing from the lists
        could overlap: the skin less twice the largest growth since the last build."""
        return self.skin - 2.0 * max(float(np.max(self.r - self.r_ref)), 0.0)

    def stale(self) -> bool:
        """Whether the two spheres that moved farthest since the last build have used up the
        slack (the lists must be rebuilt)."""
        if self.n == 0:
            return False
        d = self.X - self.X_ref
        moved = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        far = np.partition(moved, self.n - 2)[-2:] if self.n > 1 else moved
        return float(far.sum()) >= self.slack()

    def refresh(self) -> None:
        """Rebuild the neighbour lists if they are stale."""
        if self.stale():
            self._build()

    def sort(self) -> np.ndarray:
        """Reorder the spheres into the cell order of the next list build's grid
        (:func:`packmesh.kernels.cell_order`), so that neighbours in space stay at fixed
        distances in memory as the packing rearranges; returns the (n,) order applied (new
        position k holds old sphere order[k]). The lists need a rebuild."""
        order = kernels.cell_order(self.X, self._cutoff())
        self.X = np.ascontiguousarray(self.X[:, order])
        self.r = self.r[order]
        self.ids = self.ids[order]
        return order

    def _boundary_geometry(self) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
        """Internal-boundary pairs of the Verlet list: offsets i - j (3 x (Q,)), squared
        distances (Q,) and radius sums (Q,)."""
        X, B, i, j = self.X, self.B, self.bi, self.bj
        dx = [np.take(X[k], i) - np.take(B[k], j) for k in range(3)]
        d2 = dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]
        return dx, d2, np.take(self.r, i) + np.take(self.rb, j)

    def behind(self) -> np.ndarray:
        """Indices of the spheres whose centre is behind the tangent plane of a boundary sphere
        of their list: the only ones that can be outside the container (a centre outside is
        pushed out of its boundary spheres only to touching, so it stays in their lists)."""
        if self.NB is None or len(self.bi) == 0:
            return np.zeros(0, dtype=np.intp)
        flag = np.zeros(self.n, dtype=np.bool_)
        if not kernels.behind_wall(self.X, self.B, self.NB, self.bi, self.bj, flag):
            return np.zeros(0, dtype=np.intp)
        return np.flatnonzero(flag)

    def outside(self) -> np.ndarray:
        """Indices of the spheres whose centre is outside the container."""
        cand = self.behind()
        return cand[~self.inside(self.X[:, cand].T)] if len(cand) else cand

    def _escaped(self) -> np.ndarray:
        """(n,) bool: spheres whose centre is outside the container."""
        flag = np.zeros(self.n, dtype=np.bool_)
        flag[self.outside()] = True
        return flag

    def trapped(self, molr: float) -> np.ndarray:
        """Spheres squeezed between facing walls that hold the largest overlap open.

        A sphere whose overlapping boundary neighbours have opposing normals (their mean
        normal is shorter than 0.5: facing walls, not a corner) and whose boundary overlap
        rate is at least half of ``molr`` sits in a part of the container thinner than two
        boundary radii plus its diameter; no relaxation or shrink step short of collapsing
        the whole packing frees it. Returns their indices.
        """
        if self.NB is None or len(self.bi) == 0:
            return np.zeros(0, dtype=np.intp)
        i, j = self.bi, self.bj
        _, d2, rs = self._boundary_geometry()
        a = np.flatnonzero(d2 < rs * rs)
        if len(a) == 0:
            return np.zeros(0, dtype=np.intp)
        ia, ja = i[a], j[a]
        rate = (rs[a] - np.sqrt(d2[a])) / rs[a]
        n = self.n
        count = np.bincount(ia, minlength=n)
        mean = np.stack([np.bincount(ia, np.take(self.NB[k], ja), n) for k in range(3)]) / np.maximum(count, 1)
        worst = np.zeros(n)
        np.maximum.at(worst, ia, rate)
        facing = (count >= 2) & (np.sqrt((mean * mean).sum(0)) < 0.5)
        return np.flatnonzero(facing & (worst >= 0.5 * molr))

    def plugs(self, molr_tol: float) -> np.ndarray | None:
        """Spheres that keep overlaps of molr_tol or more open after the packing around them
        has come apart: one per cluster, the most loaded; None while the packing is jammed.

        A cluster of spheres held together by overlaps is a plug when it does not span the
        packing (fewer than ``_PLUG_SHARE`` of the spheres) yet holds an overlap of molr_tol
        or more: spheres wedged in a narrow part of the container (a column a few diameters
        wide) whose bumpy wall of boundary spheres holds them like friction, so that the part
        jams at a smaller radius than the rest. A jammed packing is one cluster spanning
        nearly every sphere. Returns the indices of the plugs' most loaded spheres (empty if
        nothing overlaps by molr_tol), or None if a spanning cluster holds such an overlap.
        """
        n = self.n
        X, i, j = self.X, self.i, self.j
        d = np.sqrt(sum((np.take(X[k], i) - np.take(X[k], j)) ** 2 for k in range(3)))
        rs = np.take(self.r, i) + np.take(self.r, j)
        a = np.flatnonzero(d < rs)
        _, bd2, brs = self._boundary_geometry()
        b = np.flatnonzero(bd2 < brs * brs)
        rate_i = (rs[a] - d[a]) / rs[a]
        rate_b = (brs[b] - np.sqrt(bd2[b])) / brs[b]
        load = np.bincount(i[a], rate_i, n) + np.bincount(j[a], rate_i, n) + np.bincount(self.bi[b], rate_b, n)
        hot = np.zeros(n, dtype=bool)
        hot[i[a][rate_i >= molr_tol]] = hot[j[a][rate_i >= molr_tol]] = True
        hot[self.bi[b][rate_b >= molr_tol]] = True
        if not hot.any():
            return np.zeros(0, dtype=np.intp)
        graph = coo_matrix((np.ones(len(a)), (i[a], j[a])), shape=(n, n))
        _, label = connected_components(graph, directed=False)
        size = np.bincount(label)
        clusters = np.unique(label[hot])
        if size[clusters].max() >= _PLUG_SHARE * n:
            return None
        cand = np.flatnonzero(np.isin(label, clusters))
        order = np.lexsort((-load[cand], label[cand]))
        first = np.r_[True, np.diff(label[cand][order]) != 0]
        return cand[order][first]

    def drop(self, idx: np.ndarray) -> np.ndarray:
        """Remove the spheres ``idx``; returns the (n_old,) mask of those kept."""
        keep = np.ones(self.n, dtype=bool)
        keep[idx] = False
        self.X = np.ascontiguousarray(self.X[:, keep])
        self.r = self.r[keep].copy()
        self.ids = self.ids[keep]
        self.n = int(keep.sum())
        self._build()
        return keep

    def forces(self) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Overlap forces F (3, n) = -grad E, contact counts (n,), molr and energy E."""
        n = self.n
        force = np.zeros((3, n))
        count = np.zeros(n, dtype=np.int64)
        molr, e2 = kernels.internal_forces(self.X, self.r, self.i, self.j, force, count)
        if len(self.bi):
            nb = self.NB if self.NB is not None else _NO_NORMALS
            molr_b, e2_b = kernels.boundary_forces(
                self.X, self.r, self.B, self.rb, nb, self.bi, self.bj, self._escaped(), force, count
            )
            molr, e2 = max(molr, molr_b), e2 + e2_b
        return force, count, float(molr), 0.5 * float(e2)

    def density(self, region_volume: float) -> float:
        return float((4.0 / 3.0) * math.pi * np.sum(self.r**3) / region_volume)


class _WallGuard:
    """Puts back any sphere whose centre crossed the wall.

    Under the high pressure of pre-expansion a sphere can be squeezed between boundary
    spheres; once its centre is past their centres they push it further out. Every
    ``every`` iterations the spheres next to the wall are tested with ``inside`` and an
    escaped one returns to its last position known to be inside, at rest.
    """

    def __init__(self, inside: Callable[[np.ndarray], np.ndarray], x: np.ndarray, every: int = 20):
        self.inside = inside
        self.safe = x.copy()  # (3, n), like OverlapSystem.X
        self.every = every
        self.returns = 0

    def check(self, system: OverlapSystem, velocities: np.ndarray | None, everyone: bool = False) -> None:
        """Put back the escaped spheres; every other position becomes the new safe one. Only
        the spheres behind the wall (:meth:`OverlapSystem.behind`) are tested, or
        ``everyone``."""
        if everyone:
            cand = np.arange(system.n)
            out = cand[~self.inside(system.x)]
        else:
            out = system.outside()
        if len(out):
            system.X[:, out] = self.safe[:, out]
            if velocities is not None:
                velocities[:, out] = 0.0
            self.returns += len(out)
        self.safe[:] = system.X


class _Run:
    """Iteration bookkeeping shared by the phases: counts, caps, progress reports, wall guard."""

    def __init__(
        self,
        params: PackingParameters,
        region_volume: float,
        progress: Progress | None,
        guard: _WallGuard | None = None,
    ):
        self.guard = guard
        self.fire: _Fire | None = None
        self.p = params
        self.region_volume = region_volume
        self.progress = progress
        self.iterations = 0
        self.phase_iterations: dict[str, int] = {}
        self.history: list[tuple[int, float, float]] = []
        self.phase = ""

    def tick(self, system: OverlapSystem, molr: float) -> None:
        self.advance(system, 1, molr)

    def advance(self, system: OverlapSystem, steps: int, molr: float) -> None:
        """Count ``steps`` iterations that ended with ``molr``: the wall guard runs and the
        history and progress are recorded whenever the count passes a multiple of their
        periods."""
        before = self.iterations
        self.iterations += steps
        self.phase_iterations[self.phase] = self.phase_iterations.get(self.phase, 0) + steps
        if self.guard is not None and self.iterations // self.guard.every > before // self.guard.every:
            self.guard.check(system, self.velocities)
        if self.iterations // 50 > before // 50:
            dens = system.density(self.region_volume)
            self.history.append((self.iterations, molr, dens))
            if self.progress is not None:
                self.progress(self.phase, self.iterations, molr, dens)

    @property
    def velocities(self) -> np.ndarray | None:
        """(3, n) FIRE velocities, or None for the paper's relaxation."""
        return self.fire.v if self.fire is not None else None

    @property
    def exhausted(self) -> bool:
        return self.iterations >= self.p.max_iterations


# A cluster of overlapping spheres with less than this share of all does not span the packing;
# if it still holds an overlap above tolerance it is a plug (OverlapSystem.plugs).
_PLUG_SHARE = 0.5
# At most this share of the spheres is removed as trapped or as plugs; beyond it the container
# is too thin for the sphere size as a whole, and the run is left to report itself unconverged.
_MAX_REMOVED_SHARE = 0.02


def _remove(system: OverlapSystem, run: _Run, idx: np.ndarray | None) -> bool:
    """Remove the spheres ``idx`` unless none are given or more than ``_MAX_REMOVED_SHARE``
    of the start count would be gone; True if removed."""
    n0 = system.n_start
    if idx is None or len(idx) == 0 or n0 - system.n + len(idx) > _MAX_REMOVED_SHARE * n0:
        return False
    _carry(run, system.drop(idx))
    return True


def _carry(run: _Run, index: np.ndarray) -> None:
    """Apply a selection or reordering of the spheres to the run's per-sphere state."""
    if run.fire is not None:
        run.fire.v = np.ascontiguousarray(run.fire.v[:, index])
    if run.guard is not None:
        run.guard.safe = np.ascontiguousarray(run.guard.safe[:, index])


# Every this many list builds the spheres are first re-sorted in cell order (OverlapSystem.sort):
# the seeds' order decays as the packing rearranges (on a million-sphere state of a real run,
# re-sorting made the FIRE iteration 6 % faster, measured with the z-order curve used before the
# cell order); the sort costs a tenth of a build.
_SORT_EVERY = 4


def _refresh(system: OverlapSystem, run: _Run, due: bool = False) -> None:
    """Rebuild the lists if they are stale (or ``due``), re-sorting the spheres now and then."""
    if not (due or system.stale()):
        return
    if system.rebuilds % _SORT_EVERY == 0:
        _carry(run, system.sort())
    system._build()


def _paper_relax(system: OverlapSystem, run: _Run, max_iter: int, stall: float | None) -> float:
    """Eqs. 2-3 (Jacobi): move each sphere to the mean of its just-touching positions.

    Runs ``max_iter`` iterations, or with ``stall`` until molr falls by less than that
    fraction in one iteration. Returns the last molr.
    """
    prev = math.inf
    molr = 0.0
    for _ in range(max_iter):
        _refresh(system, run)
        f, count, molr, _ = system.forces()
        if molr < run.p.molr_tol:
            return molr
        system.X += f / np.maximum(count, 1)
        run.tick(system, molr)
        if run.exhausted or (stall is not None and molr > prev * (1.0 - stall)):
            break
        prev = molr
    return molr


# No single FIRE move is longer than this fraction of the radius (a quarter of the default
# Verlet skin of 0.3 r, where it was first set; kept apart from the skin so that the skin only
# trades rebuilds against pairs).
_FIRE_STEP_CAP = 0.075


class _Fire:
    """FIRE minimiser state (velocities, time step, mixing) that persists across shrink steps."""

    # Below the stability limit (about 0.5) of the harmonic contact network with unit
    # stiffness and mass; against 0.3, 15 % fewer iterations at equal density and
    # coordination on the 10k cube (two seeds).
    DT_MAX = 0.45
    DT_START = 0.1
    N_MIN = 5
    F_INC, F_DEC, ALPHA0, F_ALPHA = 1.1, 0.5, 0.1, 0.99
    CONSTS = np.array([DT_MAX, N_MIN, F_INC, F_DEC, ALPHA0, F_ALPHA])

    def __init__(self, n: int):
        self.v = np.zeros((3, n))
        self.state = np.zeros(3)  # dt, alpha, positive steps: kernels.fire_chunk's state
        self.reset()

    def reset(self) -> None:
        self.v[:] = 0.0
        self.state[:] = (self.DT_START, self.ALPHA0, 0.0)


# Iterations per compiled FIRE call: the Python work between calls (escape test, wall guard,
# progress) runs this often; the guard's period is a multiple of it.
_FIRE_CHUNK = 10


def _fire_relax(system: OverlapSystem, run: _Run, fire: _Fire, max_iter: int) -> float:
    """FIRE on the overlap energy until the largest force is small against the largest
    overlap (or molr < molr_tol, or ``max_iter``). Returns the last molr.

    The iterations run in :func:`packmesh.kernels.fire_chunk`, a chunk at a time; between
    chunks the lists are rebuilt if needed and the centres outside the container found
    (they are pushed back along the wall normals during the next chunk).
    """
    p = run.p
    force_tol = p.fire_force_tol * 2.0 * float(system.r.mean())
    nb = system.NB if system.NB is not None else _NO_NORMALS
    left = max_iter
    molr = 0.0
    work = np.empty_like(system.X)
    while left > 0:
        # no staleness test here: the chunk measures the displacements itself and returns
        # CHUNK_REBUILD before its first iteration if the lists are stale
        escaped = system._escaped()
        steps = min(left, _FIRE_CHUNK - run.iterations % _FIRE_CHUNK)
        code, done, molr = kernels.fire_chunk(
            system.X, fire.v, work, system.r, system.i, system.j, system.B, system.rb, nb,
            system.bi, system.bj, escaped, system.X_ref, system.slack(), fire.state, _Fire.CONSTS,
            steps, p.molr_tol, force_tol, _FIRE_STEP_CAP * system.rmax,
        )
        left -= done
        if done:
            run.advance(system, done, molr)
        if code in (kernels.CHUNK_RELAXED, kernels.CHUNK_SETTLED) or run.exhausted:
            return molr
        if code == kernels.CHUNK_REBUILD:
            _refresh(system, run, due=True)
    return molr


def _fire_jam(system: OverlapSystem, run: _Run, fire: _Fire, r_min: float) -> tuple[float, int]:
    """Shrink towards the jamming point, minimising with FIRE after every radius change.

    From above, eq. 4 with ``fire_beta``. Once a shrink step has overshot (the minimum has
    molr < molr_tol, or overlaps that large only in plugs, see OverlapSystem.plugs), the
    jamming radius is bracketed and the radius is bisected (in log; a quarter of the way up
    from the lower end while the upper end is a relaxation that ran into the cap) until the
    bracket is narrower than ``fire_bracket``, so the accepted state (the lower end) sits
    within the contact tolerance of jamming. Plugs left there lose their most loaded sphere, round by round, until the
    overlaps are below molr_tol.
    Gives up (unconverged) if the mean radius falls below ``r_min``.
    Returns (molr, radius changes).
    """
    p = run.p
    scale, lo, hi = 1.0, None, None
    hi_capped = False
    steps = 0
    fire.reset()
    while True:
        start = run.iterations
        molr = _fire_relax(system, run, fire, p.max_relax_per_shrink)
        capped = run.iterations - start >= p.max_relax_per_shrink
        if run.exhausted or system.r.mean() < r_min:
            return molr, steps
        if molr >= p.molr_tol and _remove(system, run, system.trapped(molr)):
            fire.reset()
            continue
        plugs = system.plugs(p.molr_tol) if molr >= p.molr_tol else None
        if molr >= p.molr_tol and plugs is None:
            hi, hi_capped = scale, capped
            if lo is not None and hi / lo - 1.0 < p.fire_bracket:
                # the bracket closed on a jammed state: the configuration has moved on from
                # the one that was unjammed at lo, so bracket again from above
                lo = None
            new = scale * (1.0 - p.fire_beta * molr) if lo is None else math.sqrt(lo * hi)
        else:
            # unjammed, or jammed only in plugs: the packing as a whole is below jamming
            lo = scale
            if hi is None or hi / lo - 1.0 < p.fire_bracket:
                if molr < p.molr_tol:
                    return molr, steps
                if not _remove(system, run, plugs):
                    return molr, steps
                fire.reset()
                continue
            # an upper end whose relaxation ran into the cap (the first one, at the
            # pre-expansion's pressure, always does) was still far from settled, and jamming is
            # much nearer the lower end: a quarter of the bracket (in log) instead of half
            # avoids the long relaxation of a state compressed a whole percent
            new = lo * (hi / lo) ** 0.25 if hi_capped else math.sqrt(lo * hi)
        system.r *= new / scale
        scale = new
        steps += 1
        fire.reset()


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

    Radii start at ``initial_radius_factor * final_radius_estimate``, grow by eq. 1 until the
    density over ``region_volume`` reaches ``phi0``, then shrink by eq. 4 between
    relaxations until the largest overlap rate is below ``molr_tol``. With ``inside`` (a
    vectorised point-in-container test) spheres that cross the wall are put back, and with
    ``boundary_normal`` (m, 3) as well the wall is one-sided (see :class:`OverlapSystem`).
    """
    p = params
    n = len(x0)
    r0 = np.full(n, p.initial_radius_factor * final_radius_estimate)
    system = OverlapSystem(x0.copy(), r0, boundary_points, boundary_radius, p.skin, boundary_normal, inside)
    guard = _WallGuard(inside, system.X) if inside is not None else None
    run = _Run(p, region_volume, progress, guard)
    fire = _Fire(n) if p.method == "fire" else None
    run.fire = fire

    # Pre-expansion: the cap is the common scale at which the density reaches phi0 exactly.
    scale_target = (3.0 * p.phi0 * region_volume / (4.0 * math.pi * float(np.sum(r0**3)))) ** (1.0 / 3.0)
    r_target = scale_target * float(r0.mean())
    scale = 1.0
    t_phase = time.perf_counter()
    run.phase = "pre-expansion"
    k = 0
    while scale < scale_target and not run.exhausted:
        g = min(growth_factor(k, p.growth), scale_target / scale)
        scale *= g
        system.r *= g
        k += 1
        # Both methods pre-expand with the paper's relaxation: its moves are bounded by the
        # overlaps, whereas inertia under the large overlaps right after a growth step
        # squeezes spheres through the wall.
        _paper_relax(system, run, p.relax_per_expansion, None)

    # Shrinking: relax, measure molr, shrink by eq. 4, until molr < molr_tol.
    t_expanded = time.perf_counter()
    run.phase = "shrinking"
    shrinks = 0
    molr = math.inf
    if fire is None:
        while not run.exhausted:
            molr = _paper_relax(system, run, p.max_relax_per_shrink, p.stall_rate)
            if molr < p.molr_tol or system.r.mean() < _GIVE_UP * r_target:
                break
            if _remove(system, run, system.trapped(molr)):
                continue
            plugs = system.plugs(p.molr_tol)
            if plugs is not None:
                # the packing as a whole has unjammed; what holds molr open are plugs
                if not _remove(system, run, plugs):
                    break
                continue
            system.r *= 1.0 - molr * p.beta
            shrinks += 1
    else:
        molr, shrinks = _fire_jam(system, run, fire, _GIVE_UP * r_target)
    if guard is not None:
        guard.check(system, run.velocities, everyone=True)
        system.refresh()
        molr = system.forces()[2]
    converged = molr < p.molr_tol
    if progress is not None:
        progress(run.phase, run.iterations, molr, system.density(region_volume))
    back = np.argsort(system.ids)  # the spheres in their input order (less those removed)
    return EngineResult(
        positions=np.ascontiguousarray(system.x[back]),
        radius=system.r[back],
        iterations=run.iterations,
        phase_iterations=run.phase_iterations,
        phase_seconds={"pre-expansion": t_expanded - t_phase, "shrinking": time.perf_counter() - t_expanded},
        converged=converged,
        molr=float(molr),
        shrink_steps=shrinks,
        wall_returns=guard.returns if guard is not None else 0,
        removed=np.setdiff1d(np.arange(n), system.ids),
        neighbour_rebuilds=system.rebuilds,
        history=run.history,
    )
