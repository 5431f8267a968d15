"""Packing against a smooth wall (``pack(..., wall="smooth")``): no boundary spheres; the
internal spheres meet the container's triangulated surface itself (:mod:`packmesh.packing.smooth_wall`).

The reference wall must follow the true surface closely enough: its chord error (how far a
triangle lies from the curved surface it stands for) is estimated from the angles between
neighbouring triangles of one CAD surface, and where it is above ``CHORD_TOLERANCE`` of the
smallest sphere radius near the wall gmsh remeshes the surfaces with more elements per turn of
curvature. A surface mesh (STL, ``.msh``) is its own truth: its chord error is 0.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from . import boundary as boundary_mod
from . import gmsh_adapter, metrics, surface
from .errors import GeometryError, InputError
from .geometry import _CURVATURE_ELEMENTS, _MAX_SIZE_FRACTION, Container, Wall
from .packing.smooth_wall import SmoothWall

__all__ = ["SmoothWall", "bulk_density", "check_wall", "chord_error", "reference_wall", "triangle_chord_errors",
           "wall_measures", "finish"]

WALLS = ("spheres", "smooth")
# The reference wall's chord error may be at most this share of the smallest radius near the wall.
CHORD_TOLERANCE = 0.01
# The radius the tolerance is held to, over the plan's estimate: a bed jams at a little below
# the estimate (eq. 5 at phi 0.64; a bed with its wall layer is looser, so the radii end smaller).
RADIUS_MARGIN = 0.8
# Remeshing rounds at most, the factor on the elements per turn beyond what the error's fall as
# their square asks (gmsh's triangles are not all of the size asked), and the most asked of gmsh.
_REFINE_ROUNDS = 3
_ROOM = 1.15
_MAX_CURVATURE_ELEMENTS = 2000
# The smallest element asked for, over the size at which the most curved part meets the tolerance.
_SIZE_MIN_SHARE = 0.7


def check_wall(wall: str) -> str:
    if wall not in WALLS:
        raise InputError(f"unknown wall '{wall}' (use one of {', '.join(WALLS)})")
    return wall


def no_boundary() -> boundary_mod.BoundarySpheres:
    """The empty wall layer of a smooth-wall packing."""
    return boundary_mod.BoundarySpheres(
        points=np.zeros((0, 3)), radius=np.zeros(0), normal=np.zeros((0, 3)),
        surface_tag=np.zeros(0, np.int32), physical_tag=np.zeros(0, np.int32),
        triangles=np.zeros((0, 3), np.int64), mesh_size=None, method="smooth wall (no boundary spheres)",
    )


def triangle_chord_errors(wall: Wall, curvature: bool = False) -> np.ndarray:
    """(T,) an estimate of how far each triangle of ``wall`` lies from the curved surface it
    stands for (with ``curvature``: each triangle's largest curvature 1 / R instead). Across
    each edge e shared by two triangles of one surface entity the normals turn by theta over
    the distance c between the centroids: a curvature radius R = c / theta
    across e, and a triangle of height h over e spans a chord h of that curve, h^2 / (8 R) from
    it. A triangle's estimate is the largest over its edges; edges between entities are the
    model's own edges, not curvature, and a flat triangle's estimate is 0."""
    V, tri = wall.vertices, wall.triangles
    out = np.zeros(len(tri))
    if len(tri) < 2:
        return out
    c = V[tri]
    nrm = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    area2 = np.linalg.norm(nrm, axis=1)
    nrm /= np.maximum(area2, 1e-300)[:, None]
    centroid = c.mean(1)
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    owner = np.tile(np.arange(len(tri)), 3)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    e, o = edges[order], owner[order]
    same = np.all(e[1:] == e[:-1], axis=1)
    a, b, e = o[:-1][same], o[1:][same], e[:-1][same]
    keep = wall.surface[a] == wall.surface[b]
    a, b, e = a[keep], b[keep], e[keep]
    if len(a) == 0:
        return out
    theta = np.arccos(np.clip(np.einsum("ij,ij->i", nrm[a], nrm[b]), -1.0, 1.0))
    kappa = theta / np.maximum(np.linalg.norm(centroid[a] - centroid[b], axis=1), 1e-300)  # 1 / R
    length = np.maximum(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1), 1e-300)
    for t in (a, b):
        h = area2[t] / length
        np.maximum.at(out, t, kappa if curvature else h * h * kappa / 8.0)
    return out


def chord_error(wall: Wall) -> float:
    """The largest of :func:`triangle_chord_errors` (0 for a wall without curved surfaces)."""
    return float(np.max(triangle_chord_errors(wall), initial=0.0))


def smallest_wall_radius(container: Container, plan) -> float:
    """The smallest internal radius the plan puts at the wall (at its scale)."""
    rb = boundary_mod.at(plan.boundary_radius(), container.wall.vertices)
    return float(plan.passing * rb.min())


def reference_wall(container: Container, radius: float) -> tuple[Container, float, int]:
    """The container with a wall whose chord error is at most ``CHORD_TOLERANCE * radius``:
    the same one if it is already, else gmsh's mesh of the CAD model with more elements per
    turn of curvature (the error falls as their square; the curved surface with the largest
    radius decides), and no element finer than the most curved part needs. Returns (container, chord
    error, elements per turn asked of gmsh, 0 for the wall as loaded). GeometryError if gmsh
    cannot get there."""
    limit = CHORD_TOLERANCE * radius
    error = 0.0 if container.discrete else chord_error(container.wall)
    if error <= limit:
        return container, error, 0
    diag = float(np.linalg.norm(container.bbox[1] - container.bbox[0]))
    # no triangle finer than the most curved part needs (a chord h on radius R is h^2 / (8 R) off),
    # so that a small hole is not meshed as finely per turn as the largest curved surface
    kappa = float(np.max(triangle_chord_errors(container.wall, curvature=True)))
    size_min = max(diag * 1e-5, _SIZE_MIN_SHARE * math.sqrt(8.0 * limit / max(kappa, 1e-300)))
    elements = _CURVATURE_ELEMENTS
    for _ in range(_REFINE_ROUNDS):
        elements = int(min(math.ceil(_ROOM * elements * math.sqrt(error / limit)), _MAX_CURVATURE_ELEMENTS))
        mesh = gmsh_adapter.mesh_surfaces(
            container.source, diag * _MAX_SIZE_FRACTION, list(container.wall_surfaces), curvature=elements,
            size_min=size_min, trust_script=container.trust_script, phase="smooth-wall reference mesh",
            timeout=container.gmsh_timeout,
        )
        clean = surface.validate(mesh.nodes, mesh.triangles, mesh.triangle_surface, str(container.source))
        wall = Wall(clean.vertices, clean.triangles, clean.surface)
        error = chord_error(wall)
        if error <= limit:
            return replace(container, wall=wall), error, elements
        if elements >= _MAX_CURVATURE_ELEMENTS:
            break
    raise GeometryError(
        f"{container.source}: the smooth wall needs a reference mesh within {limit:.3g} of the surface "
        f"(1 % of the sphere radius {radius:.3g}); gmsh's mesh at {elements} elements per turn is {error:.3g} off"
    )


def wall_measures(wall: SmoothWall, x: np.ndarray, r: np.ndarray, contact_tol: float) -> dict[str, np.ndarray]:
    """Per sphere of the (n, 3) centres x, radii r: the distance to the wall (``inf`` beyond
    (1 + contact_tol) r_max), the distinct wall contacts (a gap below ``contact_tol * r``) and
    the wall contact flag."""
    dist, count = wall.contacts(x, r, contact_tol)
    return {"distance": dist, "contacts": count, "flag": count > 0}


def bulk_density(wall: SmoothWall, lattice: metrics.Lattice, x: np.ndarray, r: np.ndarray,
                 diameters: float = 3.0, min_samples: int = 2000) -> tuple[float | None, float]:
    """Solid fraction of the region farther than ``diameters`` mean diameters from the wall
    (exact distances); (None where fewer than ``min_samples`` lattice points are in it, volume)."""
    reach = diameters * 2.0 * float(np.mean(r))
    far = np.isinf(wall.distance(lattice.points, reach, near_only=True))
    volume = float(np.count_nonzero(far) * lattice.weight)
    if np.count_nonzero(far) < min_samples:
        return None, volume
    return float(np.mean(metrics.covered(lattice.points[far], x, r))), volume


def finish(container: Container, plan, params, progress, clock, seed: int, replan):
    """:func:`pack` against the smooth wall: the slabs' thickness checked against the spheres
    (``replan``: the plan of a size field's fallback, :func:`~packmesh.checks.thick_enough`), the
    reference wall refined to its chord tolerance, seeding over the whole container, the engine on
    the wall's triangles, checks and the report (wall contacts counted in the coordination and
    the largest overlap). Returns the :class:`~packmesh.pipeline.Packing`; ``clock`` is the job's
    phase clock."""
    from . import checks, pipeline

    rng = np.random.default_rng(seed)
    plan = checks.thick_enough(container, plan, rng, replan, smooth=True)  # its checks leave rng's stream as it is
    container, chord, elements = reference_wall(container, RADIUS_MARGIN * smallest_wall_radius(container, plan))
    sw = SmoothWall.of(container.wall.vertices, container.wall.triangles)
    clock.lap("surface_mesh")
    walls = no_boundary()
    lattice = metrics.Lattice.inside(container, pipeline.sample_count(plan.n, 0))
    typical = float(np.median(plan.typical_radius(container.wall.vertices)))
    x0 = pipeline.seed_points(container, plan.n, rng, walls, typical, None if plan.diameter is None else plan.g)
    clock.lap("seeding")
    result, shape = pipeline._engine(plan, x0, rng, walls, container.volume, params, progress, container, sw.T)
    clock.lap("", {k: round(v, 4) for k, v in result.phase_seconds.items()})
    x, r = result.positions, result.radius
    at_wall = wall_measures(sw, x, r, params.contact_tol)
    pairs, _ = metrics.contacts(x, r, walls.points, walls.radius, params.contact_tol)
    z = metrics.coordination_numbers(len(x), pairs, np.zeros((0, 2), np.intp)) + at_wall["contacts"]
    solid = metrics.sphere_volume(r)
    bulk, bulk_volume = bulk_density(sw, lattice, x, r)
    wall_rate = float(np.max(np.maximum((r - at_wall["distance"]) / r, 0.0), initial=0.0))
    # no boundary sphere covers any of the lattice: every point of it is free
    members = metrics.members_report(container, lattice, np.ones(len(lattice.points), dtype=bool), x, r, z,
                                     walls.points)
    checks.check_result(container, x, solid / container.volume, plan.phi_increase)
    scale, target = pipeline._targets(plan, result, shape)
    sized = pipeline._size_report(plan, scale, x, r, target, walls) if plan.size_spec or plan.psd_spec else {}
    clock.lap("metrics")
    report = {
        "geometry": str(container.source), "wall": "smooth", "n_internal": len(x), "n_requested": plan.n,
        "n_removed": int(len(result.removed)), "n_boundary": 0, "radius": float(np.mean(r)), **sized,
        "repairs": list(container.repairs), "container_volume": container.volume,
        "volume_method": container.volume_method, "envelope_volume": container.volume,
        "packing_density": solid / container.volume, "packing_density_container": solid / container.volume,
        "packing_density_bulk": bulk, "bulk_volume": bulk_volume, "mean_coordination": float(z.mean()),
        "rattler_fraction": float(np.mean(z < 4)), **members,
        "max_overlap_rate": max(metrics.max_overlap_rate(x, r, walls.points, walls.radius), wall_rate),
        "max_wall_overlap_rate": wall_rate, "wall_contact_fraction": float(np.mean(at_wall["flag"])),
        "wall_triangles": len(container.wall.triangles), "wall_chord_error": chord,
        "wall_chord_error_rate": chord / float(r.min()), "wall_curvature_elements": elements or None,
        "n_outside": int(np.count_nonzero(~container.contains(x))),
        **{k: getattr(result, k) for k in pipeline._ENGINE_ENTRIES},
        "converged": bool(result.converged), "seconds": round(time.perf_counter() - clock.start, 3),
        "phase_seconds": clock.seconds, "seed": seed, "method": params.method, "parameters": params.as_dict(),
        "nodes": {"boundary_nodes": "none (smooth wall)", "n_internal": len(x), "n_boundary": 0, "n_triangles": 0},
    }
    return pipeline.Packing(container, walls, x, r, z, report, target, wall_contact=at_wall["flag"])
