"""The sphere sizes of one run: a size field, a size distribution, or both, and the count and
scale they give.

Each internal sphere's radius is ``r_i = s * b_i * g(x_i)`` (the engine's convention, see
:func:`packmesh.packing.relax_and_shrink`): ``g`` is the local radius of the size field (half
its diameter, in model units), ``b_i`` the sphere's own factor from a distribution (its radius
in model units without a field; its diameter over the distribution's median with one), a
missing factor being 1, and ``s`` the common scale. Spheres of mean cube ``E[b^3] g(x)^3`` fill
a region at density phi when there are ``phi * integral dV / (4 pi / 3 E[b^3] g^3)`` of them
(eq. 5 generalised); the integral is estimated on the container's sample lattice. With n the
equation gives s; without n the sizes are absolute (s = 1) and it gives n.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .errors import InputError

# A lattice this dense estimates the integral of g^-3 before the boundary spheres are placed.
_PLAN_SAMPLES = 50_000
# The smallest internal sphere the boundary layer must hold is the distribution's
# _SMALL_QUANTILE by number (or its dmin, if larger); the boundary radius is the median by
# number, at most _BOUNDARY_OVER_SMALL times the smallest: the layer's openings (about
# d / sqrt(3) - r_b = -0.42 r_b for a triangulation at overlap 0.5, up to about 0.2 r_b measured)
# stay below r_min with room, and a wider distribution does not multiply the boundary spheres
# by (median / r_min)^2.
_SMALL_QUANTILE = 1e-4
_BOUNDARY_OVER_SMALL = 4.0
# With n given, the final scale can end up to this much below the plan's (estimated over the
# whole container, before the boundary layer takes its share), and the smallest sphere with it:
# the boundary layer is checked for internal spheres that much smaller.
_SCALE_MARGIN = 0.8
_MAX_COUNT = 1e9


def rcp_increase(psd) -> float:
    """The rise of the random close packing density over equal spheres that Desmond & Weeks'
    fit gives for the distribution ``psd`` (:func:`packmesh.distributions.rcp_density_estimate`;
    never negative)."""
    from .distributions import DESMOND_WEEKS, rcp_density_estimate

    return max(0.0, rcp_density_estimate(psd) - DESMOND_WEEKS["phi_star"])


def quantile(psd, q: float, weight: str = "number") -> float:
    """The diameter below which the share ``q`` (by number or volume) of ``psd`` lies: the
    distribution's cdf inverted by bisection in log d."""
    lo = float(psd.dmin) if np.isfinite(psd.dmin) and psd.dmin > 0 else None
    hi = float(psd.dmax) if np.isfinite(psd.dmax) else None
    median = _bracket_median(psd)
    lo = median / 1e6 if lo is None else lo
    hi = median * 1e6 if hi is None else hi
    a, b = math.log(lo), math.log(hi)
    for _ in range(80):
        m = 0.5 * (a + b)
        if float(np.asarray(psd.cdf(np.array([math.exp(m)]), weight)).reshape(-1)[0]) < q:
            a = m
        else:
            b = m
    return math.exp(0.5 * (a + b))


def _bracket_median(psd) -> float:
    """A rough median for the bisection bracket of a distribution without finite bounds (one
    given from Python may have none)."""
    lo, hi = float(psd.dmin), float(psd.dmax)
    if np.isfinite(lo) and np.isfinite(hi) and lo > 0:
        return math.sqrt(lo * hi)
    return float(psd.moment(3) ** (1.0 / 3.0))


@dataclass(frozen=True)
class SizePlan:
    """What the engine and the boundary need to know of the sizes.

    diameter: the size field ((m, 3) -> (m,) local diameters) or None; psd: the distribution or
    None; n: the number of internal spheres; n_estimated: n came from the sizes; scale: the
    scale s of the plan (for equal spheres their radius, as eq. 5 gives it); mean_cube: E[b^3];
    boundary_factor: the boundary radius over ``s * g``; passing: the smallest internal radius
    over the boundary radius; size_spec, psd_spec: the texts given (for the report);
    phi_increase: the rise of the random close packing density the distribution allows
    (:func:`rcp_increase`); constant: the diameter of a uniform ``size``.
    """

    diameter: Callable[[np.ndarray], np.ndarray] | None
    psd: object | None
    n: int
    n_estimated: bool
    scale: float
    mean_cube: float
    boundary_factor: float
    passing: float
    size_spec: str | None
    psd_spec: str | None
    phi_increase: float = 0.0
    constant: float | None = None

    @property
    def uniform(self) -> bool:
        """Equal spheres: the engine runs without shape or field, exactly as for -n alone."""
        return self.diameter is None and self.psd is None

    def g(self, points: np.ndarray) -> np.ndarray:
        """(m,) the field's local radius at (m, 3) points (1 without a field)."""
        if self.diameter is None:
            return np.ones(len(points))
        return 0.5 * self.diameter(points)

    def typical_radius(self, points: np.ndarray) -> np.ndarray:
        """(m,) the radius of a median sphere at (m, 3) points, at the plan's scale."""
        median = 1.0 if self.psd is None else self.median_factor
        return self.scale * median * self.g(points)

    @property
    def median_factor(self) -> float:
        """b of the number-median sphere of the distribution."""
        return _factor(self.psd, quantile(self.psd, 0.5), self.diameter is not None)

    def boundary_radius(self, scale: float | None = None) -> float | Callable[[np.ndarray], np.ndarray]:
        """The boundary sphere radius: one number, or the local radius at (m, 3) wall points."""
        s = self.scale if scale is None else scale
        if self.diameter is None:
            return s * self.boundary_factor
        return lambda p: s * self.boundary_factor * self.g(p)

    def count(self, inverse_cube_volume: float, phi: float) -> float:
        """Spheres at the plan's scale that fill at density phi a region whose integral of g^-3
        is given."""
        return phi * inverse_cube_volume / (4.0 / 3.0 * math.pi * self.mean_cube * self.scale**3)

    def scale_for(self, n: int, inverse_cube_volume: float, phi: float) -> float:
        """The scale s at which n spheres fill that region at density phi."""
        return self.scale * (self.count(inverse_cube_volume, phi) / n) ** (1.0 / 3.0)


def _factor(psd, d: float, graded: bool) -> float:
    """b of a sphere of diameter d: d / median with a field, else its radius d / 2."""
    return d / quantile(psd, 0.5) if graded else 0.5 * d


def inverse_cube_integral(points: np.ndarray, weight: float, g: Callable[[np.ndarray], np.ndarray],
                          chunk: int = 200_000) -> float:
    """Integral of g^-3 over a region given by its (K, 3) lattice points of volume ``weight`` each."""
    total = 0.0
    for lo in range(0, len(points), chunk):
        total += float(np.sum(g(points[lo : lo + chunk]) ** -3.0))
    return total * weight


def make_plan(container, n: int | None, diameter, psd, phi: float, size_spec: str | None,
              psd_spec: str | None) -> SizePlan:
    """The plan of a run with a size field ``diameter`` (callable or None) and / or a size
    distribution ``psd``: s from n, or n from the sizes (s = 1), over the whole container at phi
    (the pipeline corrects both on the region the boundary spheres leave)."""
    graded = diameter is not None
    if psd is not None:
        b_small = _factor(psd, max(quantile(psd, _SMALL_QUANTILE), float(psd.dmin)), graded)
        b_median = _factor(psd, quantile(psd, 0.5), graded)
        mean_cube = float(psd.moment(3)) / (quantile(psd, 0.5) ** 3 if graded else 8.0)
        boundary = min(b_median, _BOUNDARY_OVER_SMALL * b_small)
        passing = b_small / boundary * (1.0 if n is None else _SCALE_MARGIN)
        increase = rcp_increase(psd)
    else:
        mean_cube, boundary, passing, increase = 1.0, 1.0, 1.0, 0.0
    plan = SizePlan(diameter, psd, 0, n is None, 1.0, mean_cube, boundary, passing, size_spec, psd_spec, increase)
    lattice = container.lattice_points(_PLAN_SAMPLES)
    integral = inverse_cube_integral(lattice, container.volume / max(len(lattice), 1), plan.g)
    if n is None:
        count = plan.count(integral, phi + increase)
        if not math.isfinite(count) or count > _MAX_COUNT:
            raise InputError(f"the sizes are far too small for this container (about {count:.3g} spheres)")
        return _replace(plan, n=max(1, round(count)))
    return _replace(plan, n=n, scale=plan.scale_for(n, integral, phi + increase))


def _replace(plan: SizePlan, **changes) -> SizePlan:
    from dataclasses import replace

    return replace(plan, **changes)


def resolve_field(size, container, n: int | None, phi: float):
    """The size field of ``size`` (None, a number, a spec text, a callable or a
    :class:`packmesh.sizes.SizeField`, resolved by :func:`packmesh.sizes.resolve_size`): (field
    (m, 3) -> (m,) diameters or None, the spec text, the diameter of a constant size or None)."""
    from . import sizes
    from .packing import estimate_radius

    if size is None:
        return None, None, None
    spec = sizes.parse_size(size) if isinstance(size, str) else size
    if getattr(spec, "kind", None) == "auto" and n is None:
        raise InputError("size auto needs n (-n): it refines the uniform spacing the sphere count sets")
    diameter = 2.0 * estimate_radius(container.volume, n, phi) if n is not None else math.nan
    field = sizes.resolve_size(spec, container, diameter, None if n is None else _auto_fitter(container, n, phi))
    if field.kind == "constant":
        return None, field.spec, float(field.constant)
    return field, field.spec, None


def _bisect_log(count, lo: float, hi: float, n: int) -> float:
    """The x in [lo, hi] (by bisection in log x) where the decreasing ``count(x)`` falls to n."""
    a, b = math.log(lo), math.log(hi)
    for _ in range(50):
        mid = 0.5 * (a + b)
        a, b = (mid, b) if count(math.exp(mid)) > n else (a, mid)
    return math.exp(b)


def _auto_fitter(container, n: int, phi: float):
    """``fit`` for ``auto`` (:func:`packmesh.feature_size.auto_field`): (cap, floor, scale) at
    which the field fills the container with n spheres at phi (eq. 5 generalised, on the plan's
    lattice). The cap first, between the uniform ``diameter`` (where the count is at least n)
    and ``top``; where even ``top`` leaves more than n, the floor, raised from the field's finest
    size, and the thin sections' scale s (of min(top, s h)), each meeting n alone."""
    def fit(field, diameter: float, top: float) -> tuple[float, float, float]:
        lattice = container.lattice_points(_PLAN_SAMPLES)
        h = np.concatenate([field(lattice[lo:lo + 200_000]) for lo in range(0, len(lattice), 200_000)])
        weight = container.volume / max(len(lattice), 1)

        def count(cap: float, floor: float = 0.0, scale: float = 1.0) -> float:
            return phi * weight * float(np.sum(np.clip(scale * h, floor, cap) ** -3.0)) / (math.pi / 6.0)

        finest = float(h.min())
        if count(top) <= n:
            return _bisect_log(count, diameter, top, n), finest, 1.0
        return (top, _bisect_log(lambda f: count(top, f), finest, top, n),
                _bisect_log(lambda s: count(top, 0.0, s), 1.0, top / finest, n))
    return fit


def resolve_psd(psd):
    """(the distribution of ``psd`` (None, a spec text or a SizeDistribution), its spec text)."""
    if psd is None:
        return None, None
    if isinstance(psd, str):
        from . import distributions

        psd = distributions.parse_psd(psd)
    for name in ("sample", "moment", "cdf", "dmin", "dmax"):
        if not hasattr(psd, name):
            raise InputError(f"psd must be a distribution spec or a SizeDistribution, got {type(psd).__name__} "
                             f"(no {name})")
    return psd, str(getattr(psd, "spec", type(psd).__name__))


# Random close packing of equal spheres in the bulk, and the share of a sphere radius of the
# region's wall layer (inside the boundary spheres' envelope) that holds no sphere: measured on
# the cube (envelope density 0.569, 0.598 and 0.614 at n = 500, 2000 and 6000 with the fire
# method and seed 0, against a layer of one radius whose volume is 0.46, 0.28 and 0.19 of the
# envelope).
_PHI_BULK = 0.636
_WALL_DEFICIT = 0.2


def count_on_envelope(plan: SizePlan, free: np.ndarray, layer: np.ndarray, weight: float) -> int:
    """n for absolute sizes on the region the boundary spheres leave: its (K, 3) lattice points
    ``free``, of which ``layer`` (K,) bool lie within one local radius of the boundary layer,
    where the spheres pack looser (the region's wall effect)."""
    g = plan.g
    full = inverse_cube_integral(free, weight, g)
    near = inverse_cube_integral(free[layer], weight, g)
    count = plan.count(full - _WALL_DEFICIT * near, _PHI_BULK + plan.phi_increase)
    if not math.isfinite(count) or count > _MAX_COUNT:
        raise InputError(f"the sizes are far too small for this container (about {count:.3g} spheres)")
    return max(1, round(count))
