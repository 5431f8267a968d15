"""Checks that keep a wrong answer from being written: the engine does not start on a part too
thin for the spheres, and a finished packing must have every centre inside the container (by a
second, independent inside test) and a physically possible density."""

from __future__ import annotations

import math

import numpy as np

from .errors import GeometryError, PackingError
from .packing.params import MAX_REMOVED_SHARE

# A sphere of radius rho between two flat walls lined with boundary spheres of radius r_b (at
# overlap 0.5 they sit r_b apart, and the deepest hollow between three lies r_b / sqrt(3) from
# each of them) is clear of both layers only where the walls are at least
# 2 sqrt((rho + r_b)^2 - r_b^2 / 3) apart. Measured on the CAD corpus and the bundled parts, a
# run whose slabs hold spheres of 0.80 r_b or more packs and one that leaves them 0.76 r_b or
# less (slabs of 3.3 r_b) traps them: the check refuses slabs that hold less than 0.78 r_b
# (3.37 r_b thick). The radius and -n it suggests clear the slabs with spheres as large as the
# boundary ones (3.83 r_b): at the suggested counts the refused corpus parts converge.
_SLAB_RADII = 2.0 * math.sqrt(1.78**2 - 1.0 / 3.0)
_FIT_RADII = 2.0 * math.sqrt(4.0 - 1.0 / 3.0)
# Against a smooth wall (no boundary spheres) a sphere needs its diameter between two walls; the
# radius and -n suggested leave it 15 % to spare, as the fit bound of the wall layers does.
_SMOOTH_RADII = 2.0
_SMOOTH_FIT_RADII = 2.3
# The layer of boundary spheres covers the wall to at least this many r_b (at those hollows);
# the spheres are seeded past it, so a slab traps the seeds that land in its gap between the
# two layers.
_LAYER_RADII = math.sqrt(2.0 / 3.0)
# Walls whose outward normals are more than 120 degrees apart face each other: a sphere between
# them is held from both sides. In a wider wedge the walls push it out towards the open side.
_FACING_COS = -0.5
# Wall samples for the thickness estimate, and the densest random packing of equal spheres
# (with a margin for the boundary layer's overlaps).
_THICKNESS_SAMPLES = 5_000
_MAX_DENSITY = 0.75
# Triangles (nearest by centroid) tested for where a thickness ray leaves the container.
_EXIT_CANDIDATES = 16


def _unit_normals(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((T, 3) unit outward normals, (T,) areas) of the (T, 3, 3) triangles."""
    n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    area = 0.5 * np.linalg.norm(n, axis=1)
    return n / np.maximum(2.0 * area, 1e-300)[:, None], area


def _exit_normals(corners: np.ndarray, normals: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K, 3) outward normal of the wall where each segment from the inside point ``a`` (K, 3)
    to the outside point ``b`` (K, 3) crosses it: the first crossing among the triangles nearest
    ``b`` by centroid (Moller-Trumbore), or the nearest triangle's where none of them is hit."""
    from scipy.spatial import cKDTree

    k = min(_EXIT_CANDIDATES, len(corners))
    _, cand = cKDTree(corners.mean(axis=1)).query(b, k=k)
    cand = cand.reshape(len(b), k)
    v0, e1, e2 = corners[cand, 0], corners[cand, 1] - corners[cand, 0], corners[cand, 2] - corners[cand, 0]
    d = (b - a)[:, None, :]
    h = np.cross(d, e2)
    det = np.einsum("kcx,kcx->kc", e1, h)
    inv = 1.0 / np.where(np.abs(det) > 1e-300, det, np.inf)
    s = a[:, None, :] - v0
    u = np.einsum("kcx,kcx->kc", s, h) * inv
    q = np.cross(s, e1)
    v = np.einsum("kcx,kcx->kc", d, q) * inv
    t = np.einsum("kcx,kcx->kc", e2, q) * inv
    hit = (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1) & (det != 0)
    first = np.argmin(np.where(hit, t, np.inf), axis=1)
    chosen = np.where(hit.any(axis=1), cand[np.arange(len(b)), first], cand[:, 0])
    return normals[chosen]


def local_thickness(container, reach: float, rng: np.random.Generator,
                    radius=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Thickness of the container along the inward normal at area-weighted wall samples.

    Returns (thickness (S,), area (S,) each sample stands for, the samples (S, 3), facing (S,)
    bool). A sample's thickness is the distance along the inward normal to the first point
    outside (by the container's inside test), found on a geometric ladder of steps up to
    ``reach`` (times the local ``radius`` at the sample, where given) and refined by bisection;
    samples thicker than that get ``inf``. ``facing``: the wall where the ray leaves faces the
    sample's own (outward normals more than 120 degrees apart; False where thicker than reach).
    """
    wall = container.wall
    normals, area = _unit_normals(wall.corners)
    ok = area > 0
    c, n, area = wall.corners[ok], normals[ok], area[ok]
    k = min(_THICKNESS_SAMPLES, 2 * len(area))
    tri = rng.choice(len(area), size=k, p=area / area.sum())
    a, b = rng.random((2, k))
    flip = a + b > 1.0
    a, b = np.where(flip, 1.0 - a, a), np.where(flip, 1.0 - b, b)
    p = c[tri, 0] + a[:, None] * (c[tri, 1] - c[tri, 0]) + b[:, None] * (c[tri, 2] - c[tri, 0])
    inward = -n[tri]
    scale = np.ones(k) if radius is None else np.asarray(radius(p), dtype=np.float64)
    steps = reach * 2.0 ** -np.arange(10.0, -1.0, -1.0)  # reach / 1024 ... reach
    inward = inward * scale[:, None]  # the ladder in units of the local radius
    ladder = p[:, None, :] + steps[None, :, None] * inward[:, None, :]
    outside = ~container.contains(ladder.reshape(-1, 3)).reshape(k, len(steps))
    first = np.where(outside.any(1), np.argmax(outside, axis=1), len(steps))
    thin = first < len(steps)
    hi = np.where(thin, steps[np.minimum(first, len(steps) - 1)], np.inf)
    lo = np.where(first > 0, steps[np.maximum(first - 1, 0)], 0.0)
    idx = np.flatnonzero(thin)
    for _ in range(5):
        mid = 0.5 * (lo[idx] + hi[idx])
        out = ~container.contains(p[idx] + mid[:, None] * inward[idx])
        hi[idx] = np.where(out, mid, hi[idx])
        lo[idx] = np.where(out, lo[idx], mid)
    facing = np.zeros(k, dtype=bool)
    if len(idx):
        exit_normal = _exit_normals(c, n, p[idx] + lo[idx, None] * inward[idx], p[idx] + hi[idx, None] * inward[idx])
        facing[idx] = np.einsum("kx,kx->k", exit_normal, n[tri[idx]]) < _FACING_COS
    return hi * scale, np.full(k, area.sum() / k), p, facing


def trapped_share(t: np.ndarray, a: np.ndarray, facing: np.ndarray, r_b, volume: float,
                  radii: float = _SLAB_RADII, layer: float = _LAYER_RADII) -> float:
    """Share of the seeding region (the container less the wall layer) that lies in the gaps
    of slabs too thin for the spheres, from :func:`local_thickness`'s samples: each stands for
    ``a`` of wall and the slab of half its thickness ``t`` above it; ``r_b``: the boundary
    radius, one or (S,) at the samples; ``radii``: the slab bound in boundary radii; ``layer``:
    the wall layer's depth in them (0 against a smooth wall). inf where the wall layer fills the
    container."""
    half, depth = 0.5 * t, layer * np.asarray(r_b, dtype=np.float64)
    seeding = volume - float(np.sum(a * np.minimum(half, depth)))
    slab = facing & (t < radii * np.asarray(r_b, dtype=np.float64))
    trapped = float(np.sum(np.where(slab, a * np.maximum(np.where(slab, half, 0.0) - depth, 0.0), 0.0)))
    return trapped / seeding if seeding > 0.0 else math.inf


def check_thickness(container, n: int, radius, rng: np.random.Generator, n_given: bool = True,
                    smooth: bool = False) -> None:
    """Refuse, before packing, a container whose slabs too thin for the spheres (facing walls
    closer than ``_SLAB_RADII`` boundary radii, ``_FIT_RADII`` local ones with a size field)
    would trap more than ``MAX_REMOVED_SHARE`` of the seeded spheres between their wall layers:
    the run frees no more than that share. With ``smooth`` (no wall layers) a slab must hold a
    sphere's diameter (``_SMOOTH_RADII``).
    ``radius``: the boundary spheres' one radius, or their local radius at (m, 3) wall points (a
    size field, which is what lets a thin part pack: each wall sample is held to its own
    radius). The message gives the slabs' thickness and the largest radius (or the factor on the
    local radii) and, where n was given (``n_given``), the smallest n that fit; against the
    wall layers, also whether a smooth wall holds the spheres as they are."""
    local = callable(radius)
    # with a size field the spheres that reach a slab come from around it, up to the grading
    # rate coarser: slabs count up to the fit bound (angle_block.STL under --size auto at -n 2000
    # traps more than the share at an estimated 1.4 % by the equal-sphere bound)
    # (against a smooth wall the bound is the diameter with a size field too: the corpus's graded
    # thin parts that pass it at -n 2000 pack, octagonal_pocket.stl's slabs with less than the fit
    # bound's margin among them)
    bound = _SMOOTH_RADII if smooth else _FIT_RADII if local else _SLAB_RADII
    fit_bound, layer = (_SMOOTH_FIT_RADII, 0.0) if smooth else (_FIT_RADII, _LAYER_RADII)
    t, a, p, facing = local_thickness(container, _FIT_RADII * (1.0 if local else radius), rng,
                                      radius if local else None)
    r_b = np.asarray(radius(p), dtype=np.float64) if local else radius
    share = trapped_share(t, a, facing, r_b, container.volume, bound, layer)
    if share <= MAX_REMOVED_SHARE:
        return
    slab = facing & (t < bound * r_b)
    weight = np.where(slab, a * np.where(slab, t, 0.0), 0.0)
    order = np.argsort(t)
    typical = float(t[order][np.searchsorted(np.cumsum(weight[order]), 0.5 * weight.sum())])
    pct = f"{100 * min(weight.sum() / 2.0 / container.volume, 1.0):.0f} % of the volume"
    where = f"{pct} lies between facing walls about {typical:.3g} apart"
    trapped = (f", where {100 * min(share, 1.0):.0f} % of the spheres would be trapped" if np.isfinite(share)
               else ", and the wall layers fill the container")
    # the largest radii (a factor on them) at which the slabs too thin for them trap no more than
    # half the allowed share (half: the samples' noise stays below the margin, so that the check
    # passes there with any seed)
    def holds(factor: float, radii: float, depth: float) -> bool:
        """Whether the slabs trap at most half the allowed share at ``factor`` times the radii."""
        return trapped_share(t, a, facing, factor * r_b, container.volume, radii, depth) <= 0.5 * MAX_REMOVED_SHARE

    factors = 2.0 ** (-np.arange(1, 241) / 48.0)  # down to 1/32 in steps of 1.5 %
    fits = [f for f in factors if holds(f, fit_bound, layer)]
    fits_n = math.ceil(n / fits[0] ** 3) if fits and n_given else None
    more = f"-n {fits_n} or more" if fits_n else None
    between = "between the smooth walls" if smooth else "between the wall layers"
    smooth_hint = "; --wall smooth (no wall layers) holds these spheres" if not smooth and holds(
        1.0, _SMOOTH_FIT_RADII, 0.0) else ""
    if local:
        need = bound * float(np.median(r_b[slab] if slab.any() else r_b))
        fit = (f"sizes {fits[0]:.2g} times these or less ({more}) would fit" if more else
               f"sizes {fits[0]:.2g} times these or less would fit" if fits else "no smaller sizes fit")
        refusal = GeometryError(
            f"{container.source}: too thin for the local sphere sizes: {where}{trapped} (a sphere needs "
            f"{need:.3g}, {bound:.1f} local radii, {between}); {fit}{smooth_hint}"
        )
        refusal.fits_n = fits_n  # the count named, for thick_enough to choose between two refusals
        raise refusal
    fit = (f"spheres of radius {fits[0] * radius:.3g} or less{f' ({more})' if more else ''} would fit, "
           "or --size auto grades them" if fits else "--size auto grades the spheres to the slabs")
    raise GeometryError(
        f"{container.source}: too thin for spheres of radius {radius:.3g}: {where}{trapped} (a sphere needs "
        f"{bound * radius:.3g}, {bound:.1f} radii, {between}); {fit}{smooth_hint}"
    )


def thick_enough(container, plan, rng: np.random.Generator, replan, smooth: bool = False):
    """``plan`` (a :class:`~packmesh.sizing.SizePlan`) if its slabs hold its spheres
    (:func:`check_thickness`), else ``replan(fallback)``, the plan of its size field's fallback,
    if that one's do (``auto`` at a fixed n, see :func:`packmesh.feature_size.auto_field`); else
    the refusal of the two that names the smaller n that fits. The checks draw from children of
    ``rng``: its own stream is unchanged."""
    try:
        check_thickness(container, plan.n, plan.boundary_radius(), rng.spawn(1)[0], n_given=not plan.n_estimated,
                        smooth=smooth)
        return plan
    except GeometryError as first:
        fallback = getattr(plan.diameter, "fallback", None)
        if fallback is None:
            raise
        other = replan(fallback)
        try:
            check_thickness(container, other.n, other.boundary_radius(), rng.spawn(1)[0], smooth=smooth)
        except GeometryError as second:
            # the refusal that names the smaller count that fits (the floor's where neither names one)
            ours, theirs = getattr(first, "fits_n", None), getattr(second, "fits_n", None)
            raise (second if theirs is not None and (ours is None or theirs < ours) else first) from None
        return other


def _rotation_x(angle: float) -> np.ndarray:
    ca, sa = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])


# Rays of the independent test run about 80 degrees away from those of the container's own.
_SECOND_VIEW = _rotation_x(1.4) @ np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def independent_inside(container, points: np.ndarray) -> np.ndarray:
    """(M,) bool: crossing parity of rays in a second direction, independent of the winding
    number the container's own test counts (they agree for a validated wall off the wall)."""
    from .geometry import _RayLocator, rotate

    locator = _RayLocator(rotate(container.wall.vertices, _SECOND_VIEW), container.wall.triangles, signed=False)
    return locator.winding(rotate(np.asarray(points, float).reshape(-1, 3), _SECOND_VIEW)) % 2 == 1


def check_result(container, centres: np.ndarray, density: float, increase: float = 0.0) -> None:
    """Raise PackingError if a centre is outside the container by either inside test, or the
    packing density is above what the spheres can reach: ``_MAX_DENSITY`` for equal spheres,
    plus ``increase`` for a size distribution (Desmond & Weeks' rise of the random close packing
    density with polydispersity and skewness, :func:`packmesh.sizing.rcp_increase`)."""
    outside = ~container.contains(centres) | ~independent_inside(container, centres)
    if outside.any():
        raise PackingError(
            f"{container.source}: {int(outside.sum())} of {len(centres)} sphere centres ended outside the container; "
            "no output written (the part is probably too thin for this -n: use a larger -n)"
        )
    limit = _MAX_DENSITY + increase
    if not density <= limit:
        what = "equal spheres" if increase == 0.0 else "spheres of this size distribution"
        raise PackingError(
            f"{container.source}: the packing density came out as {density:.3g}, above the {limit:.3g} {what} "
            "can reach (the spheres overlap or escaped the space left by the wall layers); no output written"
        )
