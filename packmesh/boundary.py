"""Boundary spheres: fixed, overlapping spheres centred on the nodes of a gmsh surface mesh.

The mesh size is chosen so that each boundary sphere overlaps its nearest boundary neighbour
at the target rate ``(ri + rj - dij) / (ri + rj)``; one or two corrective remeshes take the
achieved median to within about 1 % of the target spacing.
"""

from __future__ import annotations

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


def check_overlap(overlap: float) -> None:
    """Raise InputError unless the overlap rate is in (0, 1); the library's entry points
    (:func:`packmesh.pack`, :func:`make_boundary`) call it once, the functions below trust it."""
    if not 0.0 < overlap < 1.0:
        raise InputError(f"overlap rate must be in (0, 1), got {overlap}")


def target_spacing(radius: float, overlap: float) -> float:
    """Centre distance at which two spheres of ``radius`` overlap at rate ``overlap``."""
    return 2.0 * radius * (1.0 - overlap)


def estimate_count(container: Container, radius: float, overlap: float) -> int:
    """Boundary sphere count expected for a triangulation with the target spacing."""
    d = target_spacing(radius, overlap)
    return int(container.surface_area / (np.sqrt(3.0) / 2.0 * d * d)) + 1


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


def _node_surfaces(n_nodes: int, triangles: np.ndarray, tri_surface: np.ndarray) -> np.ndarray:
    tags = np.full(n_nodes, np.iinfo(np.int32).max, dtype=np.int64)
    np.minimum.at(tags, triangles.ravel(), np.repeat(tri_surface.astype(np.int64), 3))
    return tags.astype(np.int32)


def make_boundary(
    container: Container, radius: float, overlap: float = 0.5, rng: np.random.Generator | None = None
) -> BoundarySpheres:
    """Place spheres of ``radius`` on the container's wall so that neighbours overlap at ``overlap``.

    The wall is remeshed by gmsh at the size that gives the target spacing: a CAD model
    directly, an STL / ``.msh`` surface after gmsh's reparametrisation (classifySurfaces +
    createGeometry). Where the reparametrisation or its mesh fails or passes the gmsh deadline,
    the surface is sampled directly instead (:func:`sample_surface`, using ``rng``); the
    ``method`` field says which.
    """
    check_overlap(overlap)
    return place_boundary(container, radius, overlap, rng)


def place_boundary(
    container: Container, radius: float, overlap: float, rng: np.random.Generator | None = None
) -> BoundarySpheres:
    """:func:`make_boundary` for an overlap rate already checked (:func:`check_overlap`)."""
    d = target_spacing(radius, overlap)
    if not container.discrete:
        return check_coverage(container, _meshed_boundary(container, radius, d, reparametrise=False), d)
    try:
        return check_coverage(container, _meshed_boundary(container, radius, d, reparametrise=True), d)
    except GeometryError as exc:
        sampled = sample_surface(container, radius, d, rng if rng is not None else np.random.default_rng(0))
        return check_coverage(container, replace(sampled, method=f"sampled ({exc})"), d)


# A wall point this many boundary radii from every boundary centre lies in an opening of the
# sphere layer about a radius wide (at 2 radii an internal sphere passes); a triangulation at the
# target spacing leaves at most about 0.6 radii at overlap 0.5, a thinned sample about 1.2.
_HOLE_RADII = 1.5


def check_coverage(container: Container, spheres: BoundarySpheres, spacing: float) -> BoundarySpheres:
    """``spheres`` if they line the whole wall, checked on wall samples ``spacing`` / 2 apart.

    Raises GeometryError where a part of the wall is farther than ``_HOLE_RADII`` radii from
    every boundary centre: a hole in the sphere wall (a surface patch gmsh's reparametrisation
    lost, say) that internal spheres would fall into.
    """
    limit = _HOLE_RADII * float(np.max(spheres.radius))
    samples = surface_samples(container.wall, spacing / 2.0).points
    gap, _ = cKDTree(spheres.points).query(samples, distance_upper_bound=2 * limit)
    worst = float(np.max(gap))
    if worst > limit:
        shown = f"{worst:.3g}" if np.isfinite(worst) else f"over {2 * limit:.3g}"
        raise GeometryError(
            f"{container.source}: the {spheres.method} leaves a hole in the wall (a wall point {shown} from the "
            f"nearest boundary node, more than {_HOLE_RADII} sphere radii, {limit:.3g})"
        )
    return spheres


def _surface_mesh(container: Container, size: float, walls: list[int] | None, reparametrise: bool,
                  phase: str) -> gmsh_adapter.SurfaceMesh:
    """gmsh's surface mesh at ``size``: Frontal-Delaunay, given a quarter of the deadline, and
    Delaunay with the whole deadline where Frontal-Delaunay stalls."""
    limit = worker.DEFAULT_TIMEOUT if container.gmsh_timeout is None else container.gmsh_timeout
    kwargs = {"trust_script": container.trust_script, "reparametrise": reparametrise, "phase": phase}
    try:
        return gmsh_adapter.mesh_surfaces(container.source, size, walls, timeout=0.25 * limit, **kwargs)
    except GmshTimeoutError:
        return gmsh_adapter.mesh_surfaces(container.source, size, walls, algorithm="delaunay",
                                          timeout=container.gmsh_timeout, **kwargs)


def _meshed_boundary(container: Container, radius: float, d: float, reparametrise: bool) -> BoundarySpheres:
    """Boundary spheres on the nodes of gmsh's surface mesh whose median spacing is ``d``."""
    walls = None if reparametrise else list(container.wall_surfaces)
    phase = "boundary surface mesh of the reparametrised surface" if reparametrise else "boundary surface mesh"
    size = d / _NN_PER_SIZE
    for _ in range(_MAX_REMESH):
        mesh = _surface_mesh(container, size, walls, reparametrise, phase)
        if len(mesh.nodes) < 4:
            raise GeometryError(f"{container.source}: the {phase} has {len(mesh.nodes)} nodes")
        median = float(np.median(nearest_neighbour_distance(mesh.nodes)))
        if abs(median / d - 1.0) < _SPACING_TOLERANCE:
            break
        size *= d / median
    # oriented by propagation and nesting like the container's wall, and checked the same way
    clean = surface_mod.validate(mesh.nodes, mesh.triangles, mesh.triangle_surface,
                                 f"{container.source} (boundary mesh)", check_intersections=False)
    mesh = gmsh_adapter.SurfaceMesh(clean.vertices, clean.triangles, clean.surface)
    tris = mesh.triangles
    surface = _node_surfaces(len(mesh.nodes), tris, mesh.triangle_surface)
    physical = np.array([container.surface_physical.get(int(s), -1) for s in surface], dtype=np.int32)
    return BoundarySpheres(
        points=mesh.nodes,
        radius=np.full(len(mesh.nodes), float(radius)),
        normal=vertex_normals(mesh.nodes, tris),
        surface_tag=surface,
        physical_tag=physical,
        triangles=tris,
        mesh_size=float(size),
        triangle_surface=mesh.triangle_surface.astype(np.int32),
        method="gmsh surface mesh of the reparametrised surface" if reparametrise else "gmsh surface mesh",
    )


# Surface sampling: candidates per target-spacing squared of area, and the first guess of
# median spacing over exclusion distance.
_CANDIDATES_PER_AREA = 10.0
_NN_PER_EXCLUSION = 1.15


def sample_surface(container: Container, radius: float, spacing: float, rng: np.random.Generator) -> BoundarySpheres:
    """Boundary spheres sampled on a triangulated wall at the target spacing.

    Corners first, then points along feature edges (dihedral angle above 30 degrees), then
    points on the faces are thinned to a minimum distance, which is rescaled until the
    median nearest-neighbour distance meets ``spacing``.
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
    k = np.maximum(np.ceil(length / (spacing / 8.0)).astype(int), 1)
    e_idx = np.repeat(np.arange(len(edges)), k)
    frac = (np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k) + 0.5) / np.repeat(k, k)
    e_pts = v[edges[e_idx, 0]] + frac[:, None] * (v[edges[e_idx, 1]] - v[edges[e_idx, 0]])
    e_nrm = fn[pair[e_idx, 0]] + fn[pair[e_idx, 1]]
    e_tag = np.minimum(wall.surface[pair[e_idx, 0]], wall.surface[pair[e_idx, 1]])
    # candidates on faces, area-weighted
    m = rng.poisson(area * _CANDIDATES_PER_AREA / spacing**2)
    f_idx = np.repeat(np.arange(len(area)), m)
    a, b = rng.random((2, len(f_idx)))
    flip = a + b > 1.0
    a, b = np.where(flip, 1.0 - a, a), np.where(flip, 1.0 - b, b)
    f_pts = c[f_idx, 0] + a[:, None] * (c[f_idx, 1] - c[f_idx, 0]) + b[:, None] * (c[f_idx, 2] - c[f_idx, 0])
    vn = vertex_normals(v, wall.triangles)
    v_tag = _node_surfaces(len(v), wall.triangles, wall.surface)
    pts = np.concatenate([v[corners], e_pts, f_pts])
    nrm = np.concatenate([vn[corners], e_nrm, fn[f_idx]])
    tag = np.concatenate([v_tag[corners], e_tag, wall.surface[f_idx]]).astype(np.int32)
    priority = np.concatenate([np.zeros(len(corners)), 1.0 + rng.random(len(e_pts)), 2.0 + rng.random(len(f_pts))])
    delta = spacing / _NN_PER_EXCLUSION
    for _ in range(_MAX_REMESH):
        keep = _priority_independent_set(pts, priority, delta)
        median = float(np.median(nearest_neighbour_distance(pts[keep])))
        if abs(median / spacing - 1.0) < _SPACING_TOLERANCE:
            break
        delta *= spacing / median
    nrm = nrm[keep] / np.maximum(np.linalg.norm(nrm[keep], axis=1, keepdims=True), 1e-300)
    physical = np.array([container.surface_physical.get(int(s), -1) for s in tag[keep]], dtype=np.int32)
    return BoundarySpheres(
        points=pts[keep],
        radius=np.full(len(keep), float(radius)),
        normal=nrm,
        surface_tag=tag[keep],
        physical_tag=physical,
        triangles=np.zeros((0, 3), dtype=np.int64),
        mesh_size=None,
        sampling_distance=float(delta),
    )
