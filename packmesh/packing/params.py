"""The constants of the packing method, and its two closed-form equations (1 and 5)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import InputError
from .threads import requested

METHODS = ("fire", "paper")
# What "paper" reads as the largest overlap rate molr that drives shrinking and convergence:
# over internal-internal and internal-boundary pairs ("all"), or over internal pairs only
# ("internal", the paper's "maximum overlap rate of internal spheres" read literally; the
# boundary overlaps are then left to relaxation alone).
MOLR_SCOPES = ("all", "internal")
# At most this share of the spheres is removed as trapped or as plugs; beyond it the container
# is too thin for the sphere size as a whole, and the run is left to report itself unconverged.
# (The thickness check refuses, before packing, a container whose thin slabs would trap more.)
MAX_REMOVED_SHARE = 0.02


@dataclass(frozen=True)
class PackingParameters:
    """Every constant of the method; the defaults are the paper's where it gives one.

    Validated once, on construction; :func:`dataclasses.replace` gives a changed copy.
    """

    #: relaxation between shrink steps: "fire" or "paper" (see :mod:`packmesh.packing.relax`)
    method: str = "fire"
    #: "paper": the pairs whose largest overlap rate is molr, "all" or "internal" (MOLR_SCOPES)
    molr_scope: str = "all"
    #: phi of eq. 5 for the radius estimate (used by the job, before the engine starts)
    phi_estimate: float = 0.64
    #: start radius over the eq. 5 radius
    initial_radius_factor: float = 0.1
    #: numerator of eq. 1 (pre-expansion growth)
    growth: float = 0.2
    #: pre-expansion target density (the paper's definition)
    phi0: float = 0.68
    #: shrink factor of eq. 4 for "paper"
    beta: float = 0.015
    #: converged once the largest overlap rate (molr) is below this
    molr_tol: float = 2.0e-4
    #: a gap below this fraction of ``ri + rj`` is a contact (used by the job's metrics)
    contact_tol: float = 2.0e-3
    #: relaxation iterations after each growth step
    relax_per_expansion: int = 20
    #: "paper" shrinks once molr falls by less than this fraction per iteration
    stall_rate: float = 1.0e-4
    #: shrink factor of eq. 4 for "fire"
    fire_beta: float = 0.3
    #: "fire" shrinks once the largest force is below this fraction of the largest overlap
    fire_force_tol: float = 0.02
    #: "fire" stops bisecting the jamming radius once the bracket's relative width is below this
    fire_bracket: float = 2.5e-4
    #: cap on the iterations between shrink steps
    max_relax_per_shrink: int = 2000
    #: cap on the iterations of the whole run
    max_iterations: int = 200_000
    #: Verlet skin as a fraction of the largest radius
    skin: float = 0.5
    #: "fire" with equal spheres in a container: rounds of moves from compressed places into the
    #: holes of loose regions, each followed by jamming again (0: none)
    jam_rounds: int = 20
    #: the most threads the engine's compiled loops use (None: ``$PACKMESH_THREADS``, else every
    #: core; see :mod:`packmesh.packing.threads`); the results are the same for any count
    threads: int | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"unknown method '{self.method}' (use one of {', '.join(METHODS)})")
        if self.molr_scope not in MOLR_SCOPES:
            raise InputError(f"unknown molr reading '{self.molr_scope}' (use one of {', '.join(MOLR_SCOPES)})")
        if self.molr_scope != "all" and self.method != "paper":
            raise InputError(f"--molr {self.molr_scope} is a reading of the paper's method: use it with --method paper")
        for name in ("phi_estimate", "initial_radius_factor", "growth", "phi0", "beta", "molr_tol",
                     "contact_tol", "stall_rate", "fire_beta", "fire_force_tol",
                     "fire_bracket", "skin"):
            if not getattr(self, name) > 0:
                raise InputError(f"parameter {name} must be positive, got {getattr(self, name)}")
        if min(self.relax_per_expansion, self.max_relax_per_shrink, self.max_iterations) < 1:
            raise InputError("iteration counts must be at least 1")
        if self.threads is not None:
            requested(self.threads)
        if self.jam_rounds < 0:
            raise InputError(f"jam_rounds must be at least 0, got {self.jam_rounds}")

    def as_dict(self) -> dict:
        return asdict(self)


def estimate_radius(volume: float, n: int, phi: float = 0.64) -> float:
    """Eq. 5: the radius of n equal spheres filling ``volume`` at density phi."""
    if n < 1:
        raise InputError(f"the number of spheres must be at least 1, got {n}")
    return (3.0 * phi * volume / (4.0 * math.pi * n)) ** (1.0 / 3.0)


def estimate_scale(volume: float, target: np.ndarray, phi: float = 0.64) -> float:
    """Eq. 5 generalised: the common scale s at which spheres of radii ``s * target`` (n,)
    fill ``volume`` at density phi (``s^3 * sum(target^3) * 4 pi / 3 = phi * volume``)."""
    t = np.asarray(target, dtype=np.float64)
    if t.size < 1 or not np.all(np.isfinite(t) & (t > 0)):
        raise InputError("the relative sizes must be at least one positive, finite value each")
    return (3.0 * phi * volume / (4.0 * math.pi * float(np.sum(t**3)))) ** (1.0 / 3.0)


def growth_factor(k: int, growth: float = 0.2) -> float:
    """Eq. 1: radius multiplier at pre-expansion step k (k = 0, 1, ...)."""
    return 1.0 + growth / math.log10(k + 2)
