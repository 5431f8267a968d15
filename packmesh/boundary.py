"""Boundary spheres: fixed, overlapping spheres centred on the nodes of a gmsh surface mesh.

The mesh size is chosen so that each boundary sphere overlaps its nearest boundary neighbour
at the target rate ``(ri + rj - dij) / (ri + rj)``; one or two corrective remeshes take the
achieved median to within about 1 % of the target spacing.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from . import gmsh_adapter, worker
from . import surface as surface_mod
from .boundary_nodes import feature_edges as _feature_edges
from .boundary_nodes import independent_set as _priority_independent_set
from .boundary_nodes import nearest_neighbour_distance, surface_samples
from .errors import GeometryError, GmshTimeoutError, InputError
from .geometry import Container

# Median nearest-neighbour distance over mesh size for gmsh's Frontal-Delaunay triangles: the
# first guess; the loop below measures and corrects it.
_NN_PER_SIZE = 0.87
_MAX_REMESH = 3
_SPACING_TOLERANCE = 0.01


@dataclass(frozen=True)
class BoundarySpheres:
    """The wall as spheres.

    points: (m, 3) centres on the wall; radius: (m,); normal: (m, 3) outward unit normals
    (angle-weighted mean of the adjacent triangles, so diagonal on edges and corners);
    surface_tag: (m,) int32 surface entity of each node (the smallest adjacent tag on edges
    and corners); physical_tag: (m,) int32 physical group of that surface, -1 where none;
    triangles: (t, 3) outward-oriented surface triangles on the nodes (empty for sampled STL
    and ``.msh`` walls); mesh_size: the gmsh mesh size of the surface mesh whose nodes these
    are (None for sampled walls); triangle_surface: (t,) int32 surface entity of each
    triangle; method: how the nodes were placed (gmsh's surface mesh, or sampled with the
    reason); sampling_distance: for sampled walls, the exclusion distance the sampler thinned
    the candidates to (no two nodes closer; None for gmsh meshes).
    """

    points: np.ndarray
    radius: np.ndarray
    normal: np.ndarray
    surface_tag: np.ndarray
    physical_tag: np.ndarray
    triangles: np.ndarray
    mesh_size: float | None
    triangle_surface: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int32))
    method: str = "sampled"
    sampling_distance: float | None = None

    def __len__(self) -> int:
        return len(self.points)


# A boundary radius: one number, or the local radius at (m, 3) wall points, (m,) (a graded field).
Radius = float | Callable[[np.ndarray], np.ndarray]


def at(value: Radius, points: np.ndarray) -> np.ndarray:
    """(m,) the radius (or any such size) ``value`` at the (m, 3) points."""
    if callable(value):
        return np.asarray(value(points), dtype=np.float64).reshape(len(points))
    return np.full(len(points), float(value))


def check_overlap(overlap: float) -> None:
    """Raise InputError unless the overlap rate is in (0, 1); the library's entry points
    (:func:`packmesh.pack`, :func:`make_boundary`) call it once, the functions below trust it."""
    if not 0.0 < overlap < 1.0:
        raise InputError(f"overlap rate must be in (0, 1), got {overlap}")


def target_spacing(radius: float, overlap: float) -> float:
    """Centre distance at which two spheres of ``radius`` overlap at rate ``overlap``."""
    return 2.0 * radius * (1.0 - overlap)


def estimate_count(container: Container, radius: Radius, overlap: float) -> int:
    """Boundary sphere count expected for a triangulation with the target spacing (taken at
    the wall triangles' centroids for a local radius)."""
    if not callable(radius):
        d = target_spacing(radius, overlap)
        return int(container.surface_area / (np.sqrt(3.0) / 2.0 * d * d)) + 1
    c = container.wall.corners
    area = 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)
    d = target_spacing(at(radius, c.mean(axis=1)), overlap)
    return int(np.sum(area / (np.sqrt(3.0) / 2.0 * d * d))) + 1


def overlap_statistics(points: np.ndarray, radius: np.ndarray) -> dict[str, float]:
    """min / median / max of each sphere's overlap rate with its nearest neighbour."""
    d, j = cKDTree(points).query(points, k=2)
    rsum = radius + radius[j[:, 1]]
    rate = (rsum - d[:, 1]) / rsum
    return {"min": float(rate.min()), "median": float(np.median(rate)), "max": float(rate.max())}


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(m, 3) angle-weighted unit vertex normals of an oriented triangulation."""
    c = points[triangles]
    n = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    acc = np.zeros_like(points)
    for k in range(3):
        a = c[:, (k + 1) % 3] - c[:, k]
        b = c[:, (k + 2) % 3] - c[:, k]
        cosang = np.einsum("ij,ij->i", a, b) / np.maximum(
            np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300
        )
        w = np.arccos(np.clip(cosang, -1.0, 1.0))
        for dim in range(3):
            acc[:, dim] += np.bincount(triangles[:, k], weights=w * n[:, dim], minlength=len(points))
    return acc / np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-300)


def physical_tags(surface_physical: dict[int, int], surface: np.ndarray) -> np.ndarray:
    """(m,) int32 physical group of each of the (m,) surface tags, -1 where none (looked up once
    per distinct tag)."""
    tags, inverse = np.unique(np.asarray(surface, dtype=np.int64), return_inverse=True)
    table = np.array([surface_physical.get(int(s), -1) for s in tags], dtype=np.int32)
    return table[inverse.reshape(-1)]


def _node_surfaces(n_nodes: int, triangles: np.ndarray, tri_surface: np.ndarray) -> np.ndarray:
    tags = np.full(n_nodes, np.iinfo(np.int32).max, dtype=np.int64)
    np.minimum.at(tags, triangles.ravel(), np.repeat(tri_surface.astype(np.int64), 3))
    return tags.astype(np.int32)


def make_boundary(
    container: Container, radius: Radius, overlap: float = 0.5, rng: np.random.Generator | None = None,
    passing: float = 1.0,
) -> BoundarySpheres:
    """Place spheres of ``radius`` on the container's wall so that neighbours overlap at ``overlap``.

    ``radius``: one radius, or a callable giving the local radius at (m, 3) wall points (the
    spacing then follows it, the overlap rate defined locally); ``passing``: the smallest
    internal radius over the boundary radius (see :func:`check_coverage`).

    The wall is remeshed by gmsh at the size that gives the target spacing: a CAD model
    directly, an STL / ``.msh`` surface after gmsh's reparametrisation (classifySurfaces +
    createGeometry). Where the reparametrisation or its mesh fails or passes the gmsh deadline,
    the surface is sampled directly instead (:func:`sample_surface`, using ``rng``); the
    ``method`` field says which.
    """
    check_overlap(overlap)
    return place_boundary(container, radius, overlap, rng, passing)


def place_boundary(
    container: Container, radius: Radius, overlap: float, rng: np.random.Generator | None = None,
    passing: float = 1.0,
) -> BoundarySpheres:
    """:func:`make_boundary` for an overlap rate already checked (:func:`check_overlap`)."""
    if callable(radius):
        def d(p: np.ndarray) -> np.ndarray:
            return target_spacing(at(radius, p), overlap)
    else:
        d = target_spacing(radius, overlap)
    if not container.discrete:
        return check_coverage(container, _meshed_boundary(container, radius, d, reparametrise=False), d, passing)
    try:
        return check_coverage(container, _meshed_boundary(container, radius, d, reparametrise=True), d, passing)
    except GeometryError as exc:
        # a thinned sample leaves openings up to about 0.2 r_b (a triangulation none): for internal
        # spheres smaller than the boundary ones it is sampled closer, to keep them below r_min
        closer = 0.5 + 0.5 * min(passing, 1.0)
        ds = d if closer == 1.0 else (lambda p: closer * at(d, p)) if callable(d) else closer * d
        rng = rng if rng is not None else np.random.default_rng(0)
        try:
            checked = check_coverage(container, sample_surface(container, radius, ds, rng), ds, passing)
        except GeometryError as again:
            checked = None
            if callable(ds):  # long triangles across the field, sampled at their finest spacing
                spanned = replace(sample_surface(container, radius, ds, rng, spanned=True), method=SPANNED_METHOD)
                with contextlib.suppress(GeometryError):
                    checked = check_coverage(container, spanned, ds, passing)
            if checked is None:
                raise GeometryError(f"{again} (sampled after the gmsh surface mesh failed: {exc})") from exc
        return replace(checked, method=f"{checked.method} ({exc})")


# A wall point this many boundary radii from every boundary centre lies in an opening of the
# sphere layer about a radius wide (at 2 radii an internal sphere passes); a triangulation at the
# target spacing leaves at most about 0.6 radii at overlap 0.5, a thinned sample about 1.2.
_HOLE_RADII = 1.5


def check_coverage(
    container: Container, spheres: BoundarySpheres, spacing: Radius, passing: float = 1.0
) -> BoundarySpheres:
    """``spheres`` if they line the whole wall, checked on wall samples ``spacing`` / 2 apart
    (``spacing``: one distance or the local spacing at (m, 3) points; each sample is held to the
    radius r of its nearest boundary sphere).

    An internal sphere of radius r_min can put its centre on the wall point p only if no
    boundary sphere comes within r_min of it, i.e. if p is farther than r + r_min from every
    boundary centre. So a wall point may be at most r + min(r / 2, r_min - e) from the nearest
    centre, with e the samples' resolution (a bound of how much farther an unsampled point can
    be) and r_min = ``passing`` * r: ``_HOLE_RADII`` radii when the internal spheres are as large
    as the boundary ones. Raises GeometryError where a part of the wall is farther: a hole in
    the sphere wall (a surface patch gmsh's reparametrisation lost, say) that internal spheres
    would fall into.
    """
    r_max = float(np.max(spheres.radius))
    if callable(spacing) or passing < 1.0:
        # finer samples where the smallest internal sphere is much smaller than the boundary ones
        fine = 0.5 if passing >= 1.0 else 0.125
        tri_spacing = fine * np.min(at(spacing, container.wall.corners.reshape(-1, 3)).reshape(-1, 3), axis=1)
        samples = surface_samples(container.wall, tri_spacing)
        gap, j = cKDTree(spheres.points).query(samples.points, distance_upper_bound=3 * r_max)
        r = spheres.radius[np.minimum(j, len(spheres) - 1)]
        resolution = fine * at(spacing, samples.points) / np.sqrt(3.0)
        limit = r * (1.0 + np.minimum(_HOLE_RADII - 1.0, passing - resolution / r))
    else:
        samples = surface_samples(container.wall, spacing / 2.0)
        limit = np.full(len(samples.points), _HOLE_RADII * r_max)
        gap, _ = cKDTree(spheres.points).query(samples.points, distance_upper_bound=2 * limit[0])
    excess = gap / limit
    worst = int(np.argmax(excess))
    if excess[worst] > 1.0:
        shown = f"{gap[worst]:.3g}" if np.isfinite(gap[worst]) else f"over {2 * limit[worst]:.3g}"
        raise GeometryError(
            f"{container.source}: the boundary spheres ({spheres.method}) leave a hole in the wall (a wall point "
            f"{shown} from the nearest boundary node, more than the {limit[worst]:.3g} an internal sphere needs to "
            "pass)"
        )
    return spheres


# gmsh's Frontal-Delaunay can stall on a size it would mesh in a second a hair away (the bundled
# gourd at 0.0392243 runs until stopped, at 0.0392 takes 0.7 s): it gets this many seconds per
# expected triangle, about 100 times what it needs on a loaded machine, and at least the floor
# below, before Delaunay takes over.
_FRONTAL_SECONDS_PER_TRIANGLE = 1.0e-3
_FRONTAL_MIN_SECONDS = 5.0


def frontal_deadline(area: float, size: float, limit: float) -> float:
    """Seconds Frontal-Delaunay gets to mesh ``area`` with triangles of edge ``size``: a quarter
    of ``limit`` at most, and a bound from the expected triangle count below that."""
    triangles = area / (0.25 * np.sqrt(3.0) * size**2)
    return min(0.25 * limit, max(_FRONTAL_MIN_SECONDS, _FRONTAL_SECONDS_PER_TRIANGLE * triangles))


def _surface_mesh(container: Container, size: float | np.ndarray, walls: list[int] | None, reparametrise: bool,
                  phase: str, size_points: np.ndarray | None = None) -> gmsh_adapter.SurfaceMesh:
    """gmsh's surface mesh at ``size``: Frontal-Delaunay within :func:`frontal_deadline`, and
    Delaunay with the whole deadline where Frontal-Delaunay stalls. With ``size_points`` (k, 3),
    ``size`` is (k,), the local size there (gmsh's mesh-size callback interpolates it)."""
    limit = worker.DEFAULT_TIMEOUT if container.gmsh_timeout is None else container.gmsh_timeout
    kwargs = {"trust_script": container.trust_script, "reparametrise": reparametrise, "phase": phase}
    finest = float(np.min(size))
    if size_points is not None:
        kwargs.update(size_min=finest, size_field=(size_points, size))
        size = float(np.max(size))
    frontal = frontal_deadline(container.surface_area, finest, limit)
    try:
        return gmsh_adapter.mesh_surfaces(container.source, size, walls, timeout=frontal, **kwargs)
    except GmshTimeoutError:
        return gmsh_adapter.mesh_surfaces(container.source, size, walls, algorithm="delaunay",
                                          timeout=container.gmsh_timeout, **kwargs)


# Points at which a local size is sent to the gmsh worker: the reference wall's vertices and
# triangle centroids, and a coarse lattice inside the container (the field is only asked for
# inside; a CAD surface lies near the reference wall, not on it).
_SIZE_LATTICE = 4000


def size_points(container: Container) -> np.ndarray:
    """(k, 3) points on and inside the wall at which a local mesh size is given to gmsh."""
    w = container.wall
    return np.concatenate([w.vertices, w.corners.mean(axis=1), container.lattice_points(_SIZE_LATTICE)])


# Mesh nodes whose spacing ratios set the size correction at a size point.
_CORRECTION_NODES = 16


def _local_ratio(nodes: np.ndarray, ratio: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(k,) median of nearest-neighbour distance over target spacing of the mesh nodes nearest
    each size point: gmsh's triangles come out finer than asked where the size grows (about 10 %
    at a growth of 0.18 per unit length), so the size is corrected where it is measured."""
    _, j = cKDTree(nodes).query(points, k=min(_CORRECTION_NODES, len(nodes)))
    return np.median(ratio[j.reshape(len(points), -1)], axis=1)


def _meshed_boundary(container: Container, radius: Radius, d: Radius, reparametrise: bool) -> BoundarySpheres:
    """Boundary spheres on the nodes of gmsh's surface mesh whose median spacing is ``d`` (or
    whose median spacing over the local ``d`` is 1)."""
    walls = None if reparametrise else list(container.wall_surfaces)
    phase = "boundary surface mesh of the reparametrised surface" if reparametrise else "boundary surface mesh"
    where = size_points(container) if callable(d) else None
    size = (d if where is None else at(d, where)) / _NN_PER_SIZE
    for _ in range(_MAX_REMESH):
        mesh = _surface_mesh(container, size, walls, reparametrise, phase, where)
        if len(mesh.nodes) < 4:
            raise GeometryError(f"{container.source}: the {phase} has {len(mesh.nodes)} nodes")
        if where is None:
            median = float(np.median(nearest_neighbour_distance(mesh.nodes)))
            if abs(median / d - 1.0) < _SPACING_TOLERANCE:
                break
            size *= d / median
        else:
            ratio = nearest_neighbour_distance(mesh.nodes) / at(d, mesh.nodes)
            if abs(float(np.median(ratio)) - 1.0) < _SPACING_TOLERANCE:
                break
            size = size / _local_ratio(mesh.nodes, ratio, where)
    # oriented by propagation and nesting like the container's wall, and checked the same way
    clean = surface_mod.validate(mesh.nodes, mesh.triangles, mesh.triangle_surface,
                                 f"{container.source} (boundary mesh)", check_intersections=False)
    mesh = gmsh_adapter.SurfaceMesh(clean.vertices, clean.triangles, clean.surface)
    tris = mesh.triangles
    surface = _node_surfaces(len(mesh.nodes), tris, mesh.triangle_surface)
    physical = physical_tags(container.surface_physical, surface)
    return BoundarySpheres(
        points=mesh.nodes,
        radius=at(radius, mesh.nodes),
        normal=vertex_normals(mesh.nodes, tris),
        surface_tag=surface,
        physical_tag=physical,
        triangles=tris,
        mesh_size=float(np.median(size)),
        triangle_surface=mesh.triangle_surface.astype(np.int32),
        method="gmsh surface mesh of the reparametrised surface" if reparametrise else "gmsh surface mesh",
    )


# Surface sampling: candidates per target-spacing squared of area, and the first guess of
# median spacing over exclusion distance.
_CANDIDATES_PER_AREA = 10.0
# A triangle whose corners' spacing falls below this share of its centroid's spans the field
# (:func:`_face_candidates`; a fine spot inside a triangle but at none of its corners is not
# seen: the field's finest parts lie along thin sections, which reach the triangles' corners).
_SPANNED = 0.8
# The method of a wall sampled again with its spanning triangles at their finest spacing.
SPANNED_METHOD = "sampled, long triangles at their finest spacing"
_NN_PER_EXCLUSION = 1.15


def _face_candidates(
    c: np.ndarray, area: np.ndarray, spacing: Radius, rng: np.random.Generator, spanned: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Random candidate points on the (T, 3, 3) triangles c of areas (T,), about
    ``_CANDIDATES_PER_AREA`` per spacing squared at each triangle's centroid: their triangles
    (m,) and points (m, 3). With ``spanned`` (and a local spacing) a triangle whose corners ask
    for less than ``_SPANNED`` of its centroid's spacing (a long STL triangle across a graded
    field, whose fine end the centroid's spacing leaves bare) is drawn at the finest of them,
    each of its points kept with the probability (finest / local)^2."""
    mid = at(spacing, c.mean(axis=1))
    spans, density = None, mid
    if spanned and callable(spacing):
        finest = np.minimum(mid, np.min([at(spacing, c[:, k]) for k in range(3)], axis=0))
        spans = finest < _SPANNED * mid
        density = np.where(spans, finest, mid)
    m = rng.poisson(area * _CANDIDATES_PER_AREA / density**2)
    f_idx = np.repeat(np.arange(len(area)), m)
    a, b = rng.random((2, len(f_idx)))
    flip = a + b > 1.0
    a, b = np.where(flip, 1.0 - a, a), np.where(flip, 1.0 - b, b)
    f_pts = c[f_idx, 0] + a[:, None] * (c[f_idx, 1] - c[f_idx, 0]) + b[:, None] * (c[f_idx, 2] - c[f_idx, 0])
    if spans is not None and spans.any():
        drawn = np.flatnonzero(spans[f_idx])
        keep = np.ones(len(f_idx), dtype=bool)
        keep[drawn] = rng.random(len(drawn)) < (density[f_idx[drawn]] / at(spacing, f_pts[drawn])) ** 2
        f_idx, f_pts = f_idx[keep], f_pts[keep]
    return f_idx, f_pts


def sample_surface(container: Container, radius: Radius, spacing: Radius, rng: np.random.Generator,
                   spanned: bool = False) -> BoundarySpheres:
    """Boundary spheres sampled on a triangulated wall at the target spacing.

    Corners first, then points along feature edges (dihedral angle above 30 degrees), then
    points on the faces are thinned to a minimum distance, which is rescaled until the
    median nearest-neighbour distance meets ``spacing``. ``radius`` and ``spacing`` are
    numbers or local values at (m, 3) points; with a local spacing each candidate has its own
    exclusion distance, and the median of nearest-neighbour distance over local spacing is 1.
    ``spanned``: triangles across the field sampled at their finest spacing
    (:func:`_face_candidates`), where sampling at their centroids' left a hole.
    """
    wall = container.wall
    v, c = wall.vertices, wall.corners
    fn = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    area = 0.5 * np.linalg.norm(fn, axis=1)
    fn /= np.maximum(2.0 * area[:, None], 1e-300)
    edges, pair = _feature_edges(wall)
    incidence = np.bincount(edges.ravel(), minlength=len(v))
    corners = np.flatnonzero((incidence > 0) & (incidence != 2))
    # candidates on feature edges, every spacing / 8
    length = np.linalg.norm(v[edges[:, 1]] - v[edges[:, 0]], axis=1)
    edge_spacing = np.minimum(at(spacing, v[edges[:, 0]]), at(spacing, v[edges[:, 1]]))
    k = np.maximum(np.ceil(length / (edge_spacing / 8.0)).astype(int), 1)
    e_idx = np.repeat(np.arange(len(edges)), k)
    frac = (np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k) + 0.5) / np.repeat(k, k)
    e_pts = v[edges[e_idx, 0]] + frac[:, None] * (v[edges[e_idx, 1]] - v[edges[e_idx, 0]])
    e_nrm = fn[pair[e_idx, 0]] + fn[pair[e_idx, 1]]
    e_tag = np.minimum(wall.surface[pair[e_idx, 0]], wall.surface[pair[e_idx, 1]])
    f_idx, f_pts = _face_candidates(c, area, spacing, rng, spanned)
    vn = vertex_normals(v, wall.triangles)
    v_tag = _node_surfaces(len(v), wall.triangles, wall.surface)
    pts = np.concatenate([v[corners], e_pts, f_pts])
    nrm = np.concatenate([vn[corners], e_nrm, fn[f_idx]])
    tag = np.concatenate([v_tag[corners], e_tag, wall.surface[f_idx]]).astype(np.int32)
    priority = np.concatenate([np.zeros(len(corners)), 1.0 + rng.random(len(e_pts)), 2.0 + rng.random(len(f_pts))])
    local = at(spacing, pts) if callable(spacing) else None
    delta = (spacing if local is None else local) / _NN_PER_EXCLUSION
    for _ in range(_MAX_REMESH):
        keep = _priority_independent_set(pts, priority, delta)
        nn = nearest_neighbour_distance(pts[keep])
        if local is None:
            median = float(np.median(nn))
            if abs(median / spacing - 1.0) < _SPACING_TOLERANCE:
                break
            delta *= spacing / median
        else:
            ratio = float(np.median(nn / local[keep]))
            if abs(ratio - 1.0) < _SPACING_TOLERANCE:
                break
            delta = delta / ratio
    nrm = nrm[keep] / np.maximum(np.linalg.norm(nrm[keep], axis=1, keepdims=True), 1e-300)
    physical = physical_tags(container.surface_physical, tag[keep])
    return BoundarySpheres(
        points=pts[keep],
        radius=at(radius, pts[keep]),
        normal=nrm,
        surface_tag=tag[keep],
        physical_tag=physical,
        triangles=np.zeros((0, 3), dtype=np.int64),
        mesh_size=None,
        sampling_distance=float(np.median(delta)),
    )
