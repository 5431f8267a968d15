"""``--size auto``: a sphere diameter field from the container's local wall thickness.

Thickness. The wall is sampled (points of a low-discrepancy sequence inside every triangle,
as many as its area and its longest edge need at the sample spacing, none on an edge), and each
sample p with outward normal n gets the largest ball tangent to the wall at p, on the inside,
that holds no sample of a FACING wall (normal within 60 degrees of -n): the shrinking-ball
estimate of the medial ball. A sample q lies inside the ball of radius r centred at p - r n
exactly when r > |p - q|^2 / (2 (p - q).n), so the radius is the smallest such value over the
facing samples, found with k-d tree searches in balls of growing radius. Its diameter t = 2 r
is the local thickness: across a plate of thickness t it is t plus a sampling error of about
s^2 / (3 t) for samples s apart. Only facing walls count so that the walls that meet a face at a
convex edge do not shrink the ball there (the medial axis runs into every convex edge, and an
unfiltered estimate would make every edge of a block look thin). Where a sample's thickness is
below 3 times the local sample spacing, its triangle is sampled again, finer (at most
:data:`REFINE_PASSES` times, and at most :data:`MAX_SAMPLES` samples in all).

Size. With the global diameter D (the uniform spacing at the requested n),

    h(x) = min(D, min_j (a_j + g |x - c_j|)),   a_j = max(t_j / k, D / MAX_RATIO),

where the sources c_j are points on the chord of each thin sample (the sample itself, and a
quarter and half of the thickness inwards), so that h is a_j across the whole thickness, and
|grad h| <= g everywhere (the grading rate, as gmsh's size smoothing bounds the ratio of
neighbouring element sizes).

k. A sphere layer needs its diameter h, and each wall takes half a boundary sphere (radius
h / 2) plus the first interior sphere's radius: interior centres sit about h from a wall, so m
interior layers need t >= (m + 1) h. Two interior layers need t >= 3 h; k = :data:`K_LAYERS` =
4 leaves a third for the grading across the section (h rises from a_j by g times the distance
to the nearest source: under 25 % of a_j across a plate) and for the common scale the engine
applies at a fixed n.

The minimum over the sources is exact and found in compiled loops (:mod:`packmesh.field_kernels`):
the sources are bucketed in cubes of half the cap's side, and each cube keeps the sources that
can matter inside it, sorted by their value at its centre, so that a point scans a short prefix
of its cube's list (where those lists would take too much memory, a point searches the cubes
around it in rings, each cube skipped unless its smallest size could lower the value found).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .errors import InputError
from .geometry import Container, Wall
from .sizes import SizeField

# Spacings across the thinnest section: t >= (layers + 1) h; see the module docstring.
K_LAYERS = 4.0
# Grading rate: the largest |grad h|.
GRADING = 0.3
# The finest size auto gives, as a fraction of the global diameter: 1 / MAX_RATIO (the engine's
# neighbour search is measured up to 10:1).
MAX_RATIO = 10.0
# With a sphere count to meet, the size in thick parts may rise up to this factor over the
# uniform spacing so that the thin sections keep theirs (the common scale of a fixed n would
# otherwise grow them with the rest, back past what their thickness holds).
MAX_CAP_RISE = 2.0
# A sample q counts against the ball at p when n_p . n_q < -FACING_COS (walls within 60 degrees of
# facing each other).
FACING_COS = 0.5
# First sample spacing over D, refinement target (samples across a thickness), passes, and the
# most samples a wall may get (refinement stops before that).
_SPACING = 0.5
_SAMPLES_ACROSS = 3.0
REFINE_PASSES = 3
# A triangle is sampled again only if its wanted spacing is below this fraction of its spacing.
_REFINE_BELOW = 0.75
MAX_SAMPLES = 400_000
# Chord points of a thin sample that carry its size, as fractions of its thickness inwards.
_CHORD = (0.0, 0.25, 0.5)
# Normal directions the samples are grouped by for the facing search (about 15 degrees apart).
_GROUPS = 96
# Facing samples per ball radius kept for the searches after the first, and the samples per
# search.
_CANDIDATES_PER_RADIUS = 4.0
_CHUNK = 20000
# The R2 sequence's steps (1 / g, 1 / g^2 for the plastic number g).
_R2 = (0.7548776662466927, 0.5698402909980532)
# The side of the cells the field's sources are bucketed in, over the cap (a point's value is
# settled within (cap - smallest size) / g, a few cells), and the most cells along an axis.
_CELL_OVER_CAP = 0.5
_MAX_CELLS = 128
# The most entries of the field's per-cell source lists (16 bytes each).
_MAX_LISTED = 8_000_000
# The ring search's blocks: sources of one of _BLOCK_SPLIT^3 sub-cubes of a cell, at most
# _BLOCK_SOURCES each, skipped as a whole where their bounding box is too far to matter.
_BLOCK_SPLIT = 8
_BLOCK_SOURCES = 16


@dataclass(frozen=True)
class WallThickness:
    """Local thickness at wall samples.

    points (m, 3) on the wall; normals (m, 3) outward unit normals; thickness (m,) the
    shrinking-ball diameter, capped at ``limit``; weight (m,) wall area per sample; spacing (m,)
    the sample spacing of each sample's triangle; limit: the largest thickness measured (a
    sample with nothing facing it within that reach gets ``limit``); passes: sampling passes.
    """

    points: np.ndarray
    normals: np.ndarray
    thickness: np.ndarray
    weight: np.ndarray
    spacing: np.ndarray
    limit: float
    passes: int

    def percentiles(self, q=(1, 5, 25, 50)) -> dict[int, float]:
        """Area-weighted percentiles of the (capped) thickness."""
        order = np.argsort(self.thickness)
        cum = np.cumsum(self.weight[order]) / self.weight.sum()
        return {int(p): float(self.thickness[order][min(np.searchsorted(cum, p / 100.0), len(cum) - 1)]) for p in q}


def _triangle_geometry(wall: Wall) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Corners (T, 3, 3), outward unit normals (T, 3), areas (T,) and longest edges (T,)."""
    c = wall.corners
    cross = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    normal = cross / np.maximum(norm, 1e-300)[:, None]
    longest = np.linalg.norm(c[:, [1, 2, 0]] - c, axis=2).max(1)
    return c, normal, 0.5 * norm, longest


def _sample_counts(area: np.ndarray, longest: np.ndarray, spacing: np.ndarray) -> np.ndarray:
    """Samples per triangle for a spacing: enough for its area (one per equilateral triangle of
    side ``spacing``) and for its longest edge (a sliver gets a row along its length)."""
    by_area = np.ceil(area / (0.25 * math.sqrt(3.0) * spacing**2))
    by_length = np.ceil(longest / spacing)
    return np.maximum(np.maximum(by_area, by_length), 1).astype(np.int64)


def _sample(corners, normal, area, count) -> tuple[np.ndarray, ...]:
    """``count`` (T,) points inside each triangle, from the R2 low-discrepancy sequence folded
    onto the triangle (no point on an edge): points (m, 3), normals (m, 3), area weights (m,),
    triangle index (m,)."""
    tri = np.repeat(np.arange(len(corners)), count)
    local = np.arange(len(tri)) - np.repeat(np.cumsum(count) - count, count)
    u = np.modf(0.5 + _R2[0] * local)[0]
    v = np.modf(0.5 + _R2[1] * local)[0]
    fold = u + v > 1.0
    u[fold], v[fold] = 1.0 - u[fold], 1.0 - v[fold]
    # pull the points a little inside, off the edges
    u, v = 1e-3 + (1.0 - 3e-3) * u, 1e-3 + (1.0 - 3e-3) * v
    c = corners[tri]
    points = c[:, 0] + u[:, None] * (c[:, 1] - c[:, 0]) + v[:, None] * (c[:, 2] - c[:, 0])
    return points, normal[tri], (area / count)[tri], tri


def _directions(count: int) -> np.ndarray:
    """(count, 3) unit vectors spread evenly over the sphere (a Fibonacci lattice)."""
    i = np.arange(count) + 0.5
    z = 1.0 - 2.0 * i / count
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    rho = np.sqrt(1.0 - z * z)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def _facing_groups(normals: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Samples grouped by the nearest of :data:`_GROUPS` normal directions, each group with the
    samples that may face one of its members: (members, candidates) index arrays.

    A member with normal n within theta of the group direction u can only face a sample of
    normal m (n . m < -FACING_COS, an angle under 60 degrees from -m) if the angle between u
    and -m is under theta + 60 degrees; those are the candidates, and the exact test follows.
    """
    u = _directions(_GROUPS)
    group = np.argmax(normals @ u.T, axis=1)
    out = []
    for g in np.unique(group):
        members = np.flatnonzero(group == g)
        theta = float(np.arccos(np.clip((normals[members] @ u[g]).min(), -1.0, 1.0)))
        reach = theta + math.acos(FACING_COS)
        if reach >= math.pi:
            candidates = np.arange(len(normals))
        else:
            candidates = np.flatnonzero(-(normals @ u[g]) > math.cos(reach) - 1e-12)
        out.append((members, candidates))
    return out


def _thin_out(points: np.ndarray, cell: float) -> np.ndarray:
    """Indices of one point per occupied cube of side ``cell`` (the first in order)."""
    ijk = np.floor((points - points.min(0)) / cell).astype(np.int64)
    extent = ijk.max(0) + 1
    keys = (ijk[:, 0] * extent[1] + ijk[:, 1]) * extent[2] + ijk[:, 2]
    _, first = np.unique(keys, return_index=True)
    return np.sort(first)


def _shrinking_ball(points: np.ndarray, normals: np.ndarray, limit: float, start: float) -> np.ndarray:
    """(m,) diameter of the largest inside ball tangent at each sample that holds no facing
    sample, capped at ``limit``.

    The balls tangent at p are nested (a larger one holds every sample a smaller one holds), so
    a facing sample q with r(p, q) <= R lies in the ball of radius R: searching balls of
    radius R = ``start``, 2 ``start``, ... up to ``limit`` / 2 and keeping each sample's answer
    as soon as one is found within R keeps the searches small. Each search runs over the
    samples that may face the sample's normal group, thinned to one per cube of side
    R / :data:`_CANDIDATES_PER_RADIUS` (the thickness then comes out at most about
    (R / 4)^2 / (2 R) = R / 32 too large; the first search uses every sample), and over
    chunks of samples, so that the work and memory per search stay bounded on any wall.
    """
    result = np.full(len(points), 0.5 * limit)
    for members, candidates in _facing_groups(normals):
        if len(candidates) == 0:
            continue
        todo = members
        radius = min(float(start), 0.5 * limit)
        first = True
        while len(todo):
            cand = candidates if first else candidates[_thin_out(points[candidates], radius / _CANDIDATES_PER_RADIUS)]
            first = False
            tree = cKDTree(points[cand])
            found_all = np.zeros(len(todo), dtype=bool)
            for lo in range(0, len(todo), _CHUNK):
                chunk = todo[lo:lo + _CHUNK]
                r = _smallest_ball(points, normals, chunk, cand, tree, radius, limit)
                found = r <= radius
                result[chunk[found]] = r[found]
                found_all[lo:lo + _CHUNK] = found
            if radius >= 0.5 * limit:
                break
            todo = todo[~found_all]
            radius = min(2.0 * radius, 0.5 * limit)
    return 2.0 * result


def _smallest_ball(points, normals, chunk, cand, tree, radius, limit) -> np.ndarray:
    """(c,) for the samples ``chunk``: the smallest r(p, q) = |p - q|^2 / (2 (p - q).n) over the
    facing samples q of ``cand`` (in ``tree``) inside the tangent ball of ``radius``; inf if none."""
    p, n = points[chunk], normals[chunk]
    pairs = cKDTree(p - radius * n).sparse_distance_matrix(tree, radius, output_type="ndarray")
    i, j = pairs["i"], cand[pairs["j"]]
    d = p[i] - points[j]
    dn = np.einsum("ij,ij->i", d, n[i])
    ok = (np.einsum("ij,ij->i", n[i], normals[j]) < -FACING_COS) & (dn > 1e-12 * limit)
    r = np.full(len(chunk), np.inf)
    np.minimum.at(r, i[ok], np.einsum("ij,ij->i", d[ok], d[ok]) / (2.0 * dn[ok]))
    return r


def wall_thickness(wall: Wall, limit: float, spacing: float, floor: float = 0.0) -> WallThickness:
    """The local thickness at samples of ``wall`` (see the module docstring).

    Args:
        wall: an outward-oriented closed triangulation.
        limit: the largest thickness of interest; thicker sections report ``limit``.
        spacing: the first sample spacing.
        floor: the finest spacing refinement may use (thinner sections are resolved less well).
    """
    if not (limit > 0 and spacing > 0):
        raise InputError(f"feature size: limit and spacing must be positive, got {limit}, {spacing}")
    corners, normal, area, longest = _triangle_geometry(wall)
    tri_spacing = np.full(len(corners), float(spacing))
    floor = max(float(floor), math.sqrt(float(area.sum()) / MAX_SAMPLES))
    passes = 0
    while True:
        count = _sample_counts(area, longest, tri_spacing)
        points, normals, weight, tri = _sample(corners, normal, area, count)
        thickness = _shrinking_ball(points, normals, limit, start=2.0 * float(tri_spacing.min()))
        passes += 1
        tri_thin = np.full(len(corners), np.inf)
        np.minimum.at(tri_thin, tri, thickness)
        want = np.clip(tri_thin / _SAMPLES_ACROSS, floor, None)
        finer = want < _REFINE_BELOW * tri_spacing
        if passes > REFINE_PASSES or not finer.any():
            break
        trial = tri_spacing.copy()
        trial[finer] = want[finer]
        if int(np.sum(_sample_counts(area, longest, trial))) > MAX_SAMPLES:
            break
        tri_spacing = trial
    return WallThickness(points, normals, thickness, weight, tri_spacing[tri], float(limit), passes)


class _GradedMinimum:
    """h(x) = min(cap, min_j (a_j + g |x - c_j|)) for sources c_j (s, 3) with sizes a_j (s,),
    exact, in compiled loops (:mod:`packmesh.field_kernels`).

    The sources are bucketed in a grid of cubes of side ``cap`` / 2 (at most
    :data:`_MAX_CELLS` along an axis) over the box ``lo``, ``hi`` (3,) and the sources. Each
    cell keeps the sources that can give a value below an upper bound of h over the cell (h at
    its centre plus g times its half diagonal), sorted by their value at the centre; a point
    in the cell scans that list until no further source can lower its value. Points outside
    the grid, and every point where the lists would hold more than :data:`_MAX_LISTED` sources
    in all (their memory), search the cells around them in rings.
    """

    def __init__(self, centres: np.ndarray, sizes: np.ndarray, grading: float, cap: float,
                 lo: np.ndarray | None = None, hi: np.ndarray | None = None):
        from .field_kernels import blocks, bucket, candidate_counts, candidates

        self.g, self.cap = float(grading), float(cap)
        self.centres = np.ascontiguousarray(centres, dtype=np.float64).reshape(-1, 3)
        self.sizes = np.ascontiguousarray(sizes, dtype=np.float64).reshape(-1)
        if len(self.sizes) == 0:
            return
        low = self.centres.min(0) if lo is None else np.minimum(self.centres.min(0), lo)
        high = self.centres.max(0) if hi is None else np.maximum(self.centres.max(0), hi)
        self.cell = max(_CELL_OVER_CAP * self.cap, float((high - low).max()) / _MAX_CELLS)
        self.origin = np.ascontiguousarray(low, dtype=np.float64)
        self.shape = np.floor((high - low) / self.cell).astype(np.int64) + 1
        self.smallest = float(self.sizes.min())
        self.start, self.order, self.low = bucket(self.centres, self.sizes, self.origin, self.cell, self.shape)
        self.blocks = blocks(self.centres, self.sizes, self.start, self.order, self.origin, self.cell, self.shape,
                             _BLOCK_SPLIT, _BLOCK_SOURCES)
        ijk = np.stack(np.meshgrid(*[np.arange(k) for k in self.shape], indexing="ij"), axis=-1).reshape(-1, 3)
        mid = self.origin + (ijk + 0.5) * self.cell
        at_mid = self._rings(np.ascontiguousarray(mid))
        bound = np.minimum(self.cap, at_mid + self.g * self.cell * 0.5 * math.sqrt(3.0))
        grid = (self.centres, self.sizes, self.start, self.order, self.low, self.origin, self.cell, self.shape,
                self.g, self.smallest, bound)
        offsets = candidate_counts(*grid)
        self.lists = None
        if offsets[-1] <= _MAX_LISTED:
            self.lists = (offsets, *candidates(*grid, offsets))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=np.float64).reshape(-1, 3)
        if len(self.sizes) == 0:
            return np.full(len(x), self.cap)
        from .field_kernels import listed_minimum

        if self.lists is None:
            return self._rings(x)
        inside = np.ones(len(x), dtype=bool)
        out = listed_minimum(x, self.centres, self.sizes, *self.lists, self.origin, self.cell, self.shape,
                             self.g, self.cap, inside)
        if not inside.all():
            out[~inside] = self._rings(np.ascontiguousarray(x[~inside]))
        return out

    def _rings(self, x: np.ndarray) -> np.ndarray:
        """(m,) h at the (m, 3) points x by the ring search."""
        from .field_kernels import graded_minimum

        return graded_minimum(x, self.centres, self.sizes, self.order, self.low, *self.blocks, self.origin,
                              self.cell, self.shape, self.g, self.cap, self.smallest)


class _Floored:
    """max(floor, field(x)): a field that stays Lipschitz with the same rate."""

    def __init__(self, field: Callable[[np.ndarray], np.ndarray], floor: float):
        self.field, self.floor = field, float(floor)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return np.maximum(self.field(x), self.floor)


class _Deferred:
    """A field built on its first call (a fallback that is usually never asked for)."""

    def __init__(self, build: Callable[[], Callable[[np.ndarray], np.ndarray]]):
        self.build, self.field = build, None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if self.field is None:
            self.field = self.build()
        return self.field(x)


def auto_field(container: Container, diameter: float, k: float = K_LAYERS, grading: float = GRADING,
               fit: Callable[[Callable[[np.ndarray], np.ndarray], float, float], tuple[float, float, float]]
               | None = None,
               ) -> SizeField:
    """The ``auto`` size field of ``container`` with global diameter ``diameter`` (see the
    module docstring); its ``info`` holds k, g, the thickness percentiles and counts.

    ``fit(field, diameter, top) -> (cap, floor, scale)``: with a sphere count to meet, given the
    field capped at ``top`` = :data:`MAX_CAP_RISE` x ``diameter``, the cap (the size in thick
    parts, between ``diameter`` and ``top``) at which the thin sections keep their sizes; where
    even ``top`` leaves too many spheres, two ways to meet the count with the cap at ``top``: the
    floor (the finest sections coarsen to it) and the scale s (every thin section coarsens
    together, min(top, s h): each keeps its share of the spacings across it, ``t / (k s)``, and
    the graded zones grow at s times the rate). The field floors; with a scale above 1 its
    ``fallback`` is the scaled field, which the thickness check tries where the floored one
    leaves a slab too thin (the floor takes the sizes from the thinnest sections, the scale from
    all of them). Without ``fit`` the cap is ``diameter``, the floor ``diameter`` /
    :data:`MAX_RATIO` and the scale 1."""
    if not (math.isfinite(diameter) and diameter > 0):
        raise InputError(f"--size auto: the global diameter must be positive and finite, got {diameter}")
    if not (k > 0 and grading > 0):
        raise InputError(f"--size auto: k and the grading rate must be positive, got {k}, {grading}")
    floor_size = diameter / MAX_RATIO
    top = diameter * (1.0 if fit is None else MAX_CAP_RISE)
    # thicker than k top never lowers h below top; sections thinner than k D / MAX_RATIO get the floor
    wt = wall_thickness(container.wall, limit=k * top, spacing=_SPACING * diameter,
                        floor=floor_size * k / _SAMPLES_ACROSS)
    a = np.maximum(wt.thickness / k, floor_size)
    thin = np.flatnonzero(a < top)
    centres = np.concatenate([wt.points[thin] - f * wt.thickness[thin, None] * wt.normals[thin] for f in _CHORD])
    sizes = np.tile(a[thin], len(_CHORD))
    box = container.bbox
    field = _GradedMinimum(centres, sizes, grading, top, *box)
    cap, floor, scale = (diameter, floor_size, 1.0) if fit is None else fit(field, diameter, top)
    cap, floor = min(top, max(diameter, float(cap))), min(float(cap), max(floor_size, float(floor)))
    if cap < top:
        field = _GradedMinimum(centres, sizes, grading, cap, *box)
    base = {"k": float(k), "uniform_diameter": float(diameter), "diameter": float(cap),
            "wall_samples": len(wt.points), "sampling_passes": wt.passes, "sources": len(centres),
            "thickness_percentiles": wt.percentiles()}

    def info(floor: float, scale: float) -> dict:
        finest = max(floor, scale * float(a.min())) if len(a) else cap
        return {**base, "grading": float(grading * scale), "min_size": float(min(cap, finest)),
                "thin_scale": float(scale),
                "thin_area_fraction": float(wt.weight[np.maximum(scale * a, floor) < cap].sum() / wt.weight.sum()),
                "floored_samples": int(np.count_nonzero(wt.thickness / k < floor))}

    fallback = None
    if scale > 1.0:
        fallback = SizeField("auto", "auto", None, _Deferred(
            lambda: _GradedMinimum(centres, sizes * scale, grading * scale, top, *box)), info(floor_size, scale))
    if floor > floor_size:
        field = _Floored(field, floor)
    return SizeField("auto", "auto", None, field, info(floor, 1.0), fallback=fallback)
