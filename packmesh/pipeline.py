"""The whole job: geometry -> boundary spheres -> packing -> metrics -> a :class:`Packing`."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path

import numpy as np

from . import boundary as boundary_mod
from . import checks, export, geometry, metrics, node_export, sizing, smooth, worker
from .boundary import BoundarySpheres
from .errors import GeometryError, InputError, ResourceError
from .geometry import Container
from .packing import PackingParameters, estimate_radius, relax_and_shrink
from .packing import threads as packing_threads
from .packing.neighbours import cell_order
from .sizing import SizePlan

# Bytes per sphere at peak (positions, forces, velocities, neighbour lists and their
# temporaries) and per lattice sample point, measured on the unit cube, with headroom.
_BYTES_PER_INTERNAL = 2500
_BYTES_PER_BOUNDARY = 600
_BYTES_PER_SAMPLE = 250
_BYTES_BASE = 300 * 2**20
# Lattice sample points for the envelope and bulk volumes: per sphere, and bounds. The error of
# the envelope volume is about sqrt(layer share / samples) (a thin layer hit at random), 0.05 %
# at a million samples whatever n, so more only costs memory (about 250 bytes each).
_SAMPLES_PER_SPHERE = 20
_SAMPLES_MIN, _SAMPLES_MAX = 200_000, 1_000_000


@dataclass(frozen=True)
class Packing:
    """A finished packing.

    centres: (n, 3) internal sphere centres; radius: (n,) their radii; boundary: the fixed
    wall spheres; report: every number of the run (see README, "Reported numbers");
    contacts_per_sphere: (n,) coordination of each internal sphere; target_size: (n,) each
    internal sphere's target diameter (twice its radius where the size field was met; None: the
    radius says it); nodes: the exported node set (:mod:`packmesh.node_export`; None: the spheres
    themselves, ``boundary_nodes="wall"``).
    """

    container: Container
    boundary: BoundarySpheres
    centres: np.ndarray
    radius: np.ndarray
    contacts_per_sphere: np.ndarray
    report: dict = field(default_factory=dict)
    target_size: np.ndarray | None = None
    nodes: node_export.NodeSet | None = None
    #: (n,) bool, internal spheres touching a smooth wall (None: the wall is boundary spheres)
    wall_contact: np.ndarray | None = None

    def cloud(self) -> dict[str, np.ndarray]:
        """All exported nodes, internal first then boundary, as the arrays every writer takes; a
        boundary sphere's ``target_size`` is its diameter."""
        if self.nodes is not None:
            return self.nodes.cloud()
        n, m = len(self.centres), len(self.boundary)
        contact = {} if self.wall_contact is None else {
            "wall_contact": np.concatenate([self.wall_contact, np.zeros(m, bool)]).astype(np.int8)}
        return {
            **contact,
            "points": np.concatenate([self.centres, self.boundary.points]).astype(np.float64),
            "radius": np.concatenate([self.radius, self.boundary.radius]).astype(np.float64),
            "kind": np.concatenate([np.zeros(n, np.int8), np.ones(m, np.int8)]),
            "normal": np.concatenate([np.zeros((n, 3)), self.boundary.normal]).astype(np.float64),
            "surface_tag": np.concatenate([np.full(n, -1, np.int32), self.boundary.surface_tag]).astype(np.int32),
            "physical_tag": np.concatenate([np.full(n, -1, np.int32), self.boundary.physical_tag]).astype(np.int32),
            "target_size": np.concatenate([2.0 * self.radius if self.target_size is None else self.target_size,
                                           2.0 * self.boundary.radius]).astype(np.float64),
        }

    def container_arrays(self) -> dict[str, np.ndarray]:
        """The container as arrays (``export.CONTAINER_FIELDS``), for a self-contained ``.npz``.

        boundary_triangles: (t, 3) the boundary nodes' surface triangles as indices into the
        cloud's ``points`` (empty for sampled STL / ``.msh`` walls); surface_physical: (k, 2)
        surface tag -> physical tag; physical_groups: (g, 2) dim, tag; physical_names: (g,) str.
        """
        c, n = self.container, len(self.centres)
        groups = c.physical_groups
        sp = sorted(c.surface_physical.items())
        nodes = self.nodes
        return {
            "wall_vertices": c.wall.vertices.astype(np.float64),
            "wall_triangles": c.wall.triangles.astype(np.int64),
            "wall_surface": c.wall.surface.astype(np.int32),
            "boundary_triangles": (self.boundary.triangles.astype(np.int64) + n).reshape(-1, 3) if nodes is None
            else nodes.triangles,
            "boundary_triangle_surface": (self.boundary if nodes is None else nodes).triangle_surface.astype(np.int32),
            "container_volume": np.array([c.volume], dtype=np.float64),
            "surface_physical": np.array(sp, dtype=np.int32).reshape(-1, 2),
            "physical_groups": np.array([(g[0], g[1]) for g in groups], dtype=np.int32).reshape(-1, 2),
            "physical_names": np.array([g[2] for g in groups], dtype=np.str_),
        }

    def write(self, path: str | Path) -> None:
        """Write the node cloud; the format follows the suffix (.vtu .vtk .xdmf .npz .csv).
        A ``.npz`` also carries the container (see :meth:`container_arrays`)."""
        cloud = self.cloud()
        if str(path).lower().endswith(".npz"):
            cloud.update(self.container_arrays())
        export.write(path, cloud)


def available_memory() -> int:
    """Bytes of memory available now (MemAvailable), or total physical memory as a fallback."""
    return worker.available_memory() or os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def sample_count(n: int, n_boundary: int) -> int:
    return int(min(max(_SAMPLES_PER_SPHERE * (n + n_boundary), _SAMPLES_MIN), _SAMPLES_MAX))


def memory_estimate(n: int, n_boundary: int) -> int:
    """Peak bytes a run with n internal and n_boundary boundary spheres needs."""
    return (
        _BYTES_BASE
        + _BYTES_PER_INTERNAL * n
        + _BYTES_PER_BOUNDARY * n_boundary
        + _BYTES_PER_SAMPLE * sample_count(n, n_boundary)
    )


def check_memory(n: int, n_boundary: int, where: str) -> None:
    need, have = memory_estimate(n, n_boundary), available_memory()
    if need > 0.9 * have:
        raise ResourceError(
            f"{where}: {n} internal and about {n_boundary} boundary spheres need about "
            f"{need / 2**30:.1f} GiB of memory, but only {have / 2**30:.1f} GiB is available"
        )


def seed_points(
    container: Container, n: int, rng: np.random.Generator, walls: BoundarySpheres, radius: float,
    g: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """(n, 3) start points in the part of the container not covered by the boundary spheres
    (the paper's hatched region), in cell order; with ``g`` (the local radius at (m, 3) points)
    of density proportional to g^-3, the local number of spheres the field asks for.

    A start inside the boundary layer, e.g. in the pocket of a convex corner, is held there by
    the boundary spheres around it and never frees itself. The cell order (cells of two
    ``radius``) puts neighbours in space near each other in memory, so the engine's pair loops
    stay in cache.
    """
    def exclude(p: np.ndarray) -> np.ndarray:
        return metrics.covered(p, walls.points, walls.radius)

    if g is None:
        x0 = container.sample(n, rng, exclude=exclude)
    else:
        x0 = _graded_sample(container, n, rng, exclude, g)
    return x0[cell_order(np.ascontiguousarray(x0.T), 2.0 * radius)]


def _graded_sample(container: Container, n: int, rng: np.random.Generator, exclude, g) -> np.ndarray:
    """(n, 3) points of density proportional to g^-3: uniform candidates, each kept with
    probability (g_min / g)^3 (g_min over the first candidates; a smaller g is kept for sure)."""
    out, have = [], 0
    g_min = None
    while have < n:
        p = container.sample(max(4 * (n - have), 1000), rng, exclude=exclude)
        gp = g(p)
        g_min = float(gp.min()) if g_min is None else g_min
        p = p[rng.random(len(p)) < (g_min / gp) ** 3]
        out.append(p)
        have += len(p)
    return np.concatenate(out)[:n]


class _Clock:
    """Seconds per phase of a job: :meth:`lap` closes the phase ``name`` (none for "")."""

    def __init__(self) -> None:
        self.start = self.t = time.perf_counter()
        self.seconds: dict[str, float] = {}

    def lap(self, name: str, given: dict[str, float] | None = None) -> None:
        now = time.perf_counter()
        if name:
            self.seconds[name] = round(now - self.t, 4)
        self.seconds.update(given or {})
        self.t = now


# EngineResult fields that the report carries as they are
_ENGINE_ENTRIES = ("iterations", "phase_iterations", "stage_iterations", "shrink_steps", "wall_returns",
                   "neighbour_rebuilds", "moved")


def envelope(
    container: Container, walls: BoundarySpheres, n: int, radius: float
) -> tuple[metrics.Lattice, np.ndarray, float]:
    """The sample lattice of the container, the (s,) mask of its points not covered by the
    boundary spheres (of ``radius``; the region the n internal spheres fill) and that region's
    volume; GeometryError if they cover it all."""
    lattice = metrics.Lattice.inside(container, sample_count(n, len(walls)))
    free = ~metrics.covered(lattice.points, walls.points, walls.radius)
    v_env = float(np.count_nonzero(free) * lattice.weight)  # as metrics.envelope_volume; the mask serves the count
    if v_env < 1e-4 * container.volume:
        raise GeometryError(
            f"{container.source}: the boundary spheres (radius {radius:.3g}) fill the whole container, which is "
            "thinner than two of them; use a larger n"
        )
    return lattice, free, v_env


def _measure(
    container: Container, walls: BoundarySpheres, lattice: metrics.Lattice, v_env: float,
    x: np.ndarray, r: np.ndarray, contact_tol: float,
) -> tuple[np.ndarray, dict]:
    """The (n,) coordination of the packing (x (n, 3), r (n,)) and its report entries: volumes,
    densities, coordination, rattlers, largest overlap."""
    pairs, bpairs = metrics.contacts(x, r, walls.points, walls.radius, contact_tol)
    z = metrics.coordination_numbers(len(x), pairs, bpairs)
    solid = metrics.sphere_volume(r)
    bulk, bulk_volume = metrics.bulk_density(lattice, x, r, walls.points)
    return z, {
        "container_volume": container.volume,
        "volume_method": container.volume_method,
        "envelope_volume": v_env,
        "packing_density": solid / v_env,
        "packing_density_container": solid / container.volume,
        "packing_density_bulk": bulk,
        "bulk_volume": bulk_volume,
        "mean_coordination": float(z.mean()),
        "rattler_fraction": float(np.mean(z < 4)),
        "max_overlap_rate": metrics.max_overlap_rate(x, r, walls.points, walls.radius),
    }


def resolve_count(container: Container, n: int | None, radius: float | None, phi: float) -> tuple[int, float]:
    """The sphere count and eq. 5 radius from either ``n`` or a target ``radius``."""
    if (n is None) == (radius is None):
        raise InputError("give exactly one of n (number of spheres) or radius")
    if radius is not None:
        if not radius > 0:
            raise InputError(f"radius must be positive, got {radius}")
        ball = 4.0 / 3.0 * math.pi * radius**3
        count = phi * container.volume / ball if ball > 0 else math.inf
        if not math.isfinite(count) or count > 1e15:
            raise InputError(f"radius {radius} is far too small for this container (about {count:.3g} spheres)")
        n = max(1, round(count))
    if n is None or n < 1:
        raise InputError(f"the number of spheres must be at least 1, got {n}")
    return int(n), estimate_radius(container.volume, int(n), phi)


def _container(source: str | Path | Container, volumes: list[int] | None, physical: list[str] | None,
               trust_script: bool, gmsh_timeout: float | None) -> Container:
    """The container ``source`` names (loaded from its file), with ``gmsh_timeout`` when given."""
    container = source if isinstance(source, Container) else geometry.load(
        source, volumes, physical, trust_script, gmsh_timeout)
    if gmsh_timeout is not None and container.gmsh_timeout != gmsh_timeout:
        container = replace(container, gmsh_timeout=gmsh_timeout)
    return container


def plan_sizes(container: Container, n: int | None, radius: float | None, size, psd, phi: float) -> SizePlan:
    """The sizes of a run: equal spheres from ``n`` or ``radius`` (eq. 5), or a size field
    and / or distribution (:mod:`packmesh.sizing`); :func:`pack` has refused ``radius`` with
    ``size`` or ``psd`` before any work."""
    diameter, size_spec, constant = sizing.resolve_field(size, container, n, phi)
    dist, psd_spec = sizing.resolve_psd(psd)
    if diameter is None and dist is None:
        estimated = n is None and constant is not None
        count, r_est = resolve_count(container, n, 0.5 * constant if estimated else radius, phi)
        return SizePlan(None, None, count, estimated, 0.5 * constant if estimated else r_est, 1.0, 1.0, 1.0,
                        size_spec, None, constant=constant)
    return sizing.make_plan(container, n, diameter, dist, phi, size_spec, psd_spec)


def _refine_count(plan: SizePlan, lattice: metrics.Lattice, free: np.ndarray, walls: BoundarySpheres) -> SizePlan:
    """A plan whose estimated n is counted on the region the boundary spheres leave (the
    lattice points ``free``; n given or the legacy radius path: unchanged)."""
    if not plan.n_estimated:
        return plan
    reach = walls.radius + plan.typical_radius(walls.points)
    layer = metrics.covered(lattice.points[free], walls.points, reach)
    return replace(plan, n=sizing.count_on_envelope(plan, lattice.points[free], layer, lattice.weight))


def _engine(plan: SizePlan, x0: np.ndarray, rng: np.random.Generator, walls: BoundarySpheres, v_env: float,
            params: PackingParameters, progress, container: Container, smooth_wall: np.ndarray | None = None):
    """The engine on the plan: shape (drawn from the distribution with ``rng``) and field as
    they apply; equal spheres exactly as without sizes. Returns (result, shape or None)."""
    extra: dict = {}
    shape = None
    if plan.psd is not None:
        d = np.asarray(plan.psd.sample(len(x0), rng), dtype=np.float64)
        shape = d / sizing.quantile(plan.psd, 0.5) if plan.diameter is not None else 0.5 * d
        extra["shape"] = shape
    if plan.diameter is not None:
        extra["field"] = plan.g
    result = relax_and_shrink(x0, walls.points, walls.radius, plan.scale, v_env, params, progress,
                              container.contains, walls.normal, rng=rng, smooth_wall=smooth_wall, **extra)
    return result, shape


def _targets(plan: SizePlan, result, shape: np.ndarray | None) -> tuple[float | None, np.ndarray | None]:
    """(the final scale, (n,) target diameters) of a sized run; (None, None) for equal spheres."""
    if plan.uniform:
        if plan.constant is None:
            return None, None
        return float(np.mean(result.radius)) / (0.5 * plan.constant), None
    scale = float(result.scale)
    return scale, 2.0 * scale * np.asarray(result.target, dtype=np.float64)


def _size_report(plan: SizePlan, scale: float | None, x: np.ndarray, r: np.ndarray, target, walls) -> dict:
    """The report's size entries: specs, scale, estimated n, grading and distribution numbers."""
    rep = {
        "size_spec": plan.size_spec,
        "psd_spec": plan.psd_spec,
        "scale": scale,
        "n_estimated": plan.n if plan.n_estimated else None,
        "size_field": getattr(plan.diameter, "info", None) or None,  # what built the field (auto)
    }
    if plan.diameter is not None and target is not None:
        rep["grading"] = metrics.grading_report(x, target, r)
    if plan.psd is not None and scale is not None:
        graded = plan.diameter is not None
        achieved = r / (scale * plan.g(x)) if graded else 2.0 * r / scale  # xi with a field, else d
        rep["distribution"] = metrics.distribution_report(plan.psd, achieved, graded)
    return rep


def pack(
    geometry_source: str | Path | Container | None = None,
    n: int | None = None,
    *,
    radius: float | None = None,
    size=None,
    psd=None,
    periodic=None,
    overlap: float = 0.5,
    seed: int = 0,
    method: str | None = None,
    volumes: list[int] | None = None,
    physical: list[str] | None = None,
    trust_script: bool = False,
    gmsh_timeout: float | None = None,
    params: PackingParameters | None = None,
    progress: Callable[[str, int, float, float], None] | None = None,
    boundary_nodes: str | None = None,
    wall: str = "spheres",
    threads: int | None = None,
) -> Packing:
    """Fill a container with n randomly close-packed spheres (or spheres of ``radius``, or of
    the sizes ``size`` and ``psd`` give).

    ``geometry_source`` is a file path (any format :func:`packmesh.geometry.load` reads) or a loaded
    :class:`~packmesh.geometry.Container`. ``size``: the local sphere diameter, a number, a spec text
    (see :func:`packmesh.sizes.parse_size`), a callable (m, 3) -> (m,) or a SizeField; ``psd``: a size distribution,
    a spec text or a SizeDistribution. With n the sizes give the shape and n the scale; without n they are absolute
    and n is estimated (the report carries it and the final scale). With both, a sphere's diameter is
    ``s * xi * size(x)``, xi drawn from ``psd`` over its median. Every random choice flows from one
    ``numpy.random.Generator`` seeded with ``seed``. ``method`` ("fire" or "paper") overrides ``params.method`` when
    given. ``progress(phase, iteration, molr, density)`` is called now and then during long phases. ``trust_script``
    skips the ``.geo`` safety check; each gmsh call may take ``gmsh_timeout`` seconds (None:
    :data:`packmesh.worker.DEFAULT_TIMEOUT`). ``boundary_nodes``: the written node set's boundary nodes, see
    :func:`_node_choice` (the packing and its report's sphere numbers are the same whatever the choice).
    ``threads``: the most threads the engine uses (:func:`packmesh.packing.threads.maximum`).

    ``periodic`` (three edge lengths, or "LX,LY,LZ") packs the periodic box [0, L) instead of a
    container (:func:`packmesh.periodic.pack_box`; give no geometry, size, volumes or physical
    groups) and returns a :class:`~packmesh.periodic.PeriodicPacking`.

    ``wall``: "spheres" (the paper's boundary spheres) or "smooth" (no boundary spheres: each
    centre keeps its radius from the container's surface itself, see :mod:`packmesh.smooth`).
    """
    smooth.check_wall(wall)
    if wall == "smooth" and boundary_nodes is not None:
        raise InputError("a smooth wall has no boundary spheres or boundary nodes: give no boundary_nodes with it")
    if periodic is not None:
        if wall != "spheres":
            raise InputError("a periodic box has no wall: give no wall with periodic")
        return _pack_periodic(geometry_source, n, radius, size, psd, periodic, seed, method, volumes, physical,
                              packing_threads.within(params, threads), progress)
    if geometry_source is None:
        raise InputError("give a geometry file (or a periodic box)")
    clock = _Clock()
    params = packing_threads.within(params, threads)  # a bad thread count is refused ahead of any work
    if method is not None:
        params = replace(params, method=method)
    boundary_mod.check_overlap(overlap)  # before any work
    if boundary_nodes is not None:
        node_export.check_choice(boundary_nodes)
    if radius is not None and (size is not None or psd is not None):
        raise InputError("give radius or size / psd, not both: each sets the sphere size")
    clock.lap("")
    container = _container(geometry_source, volumes, physical, trust_script, gmsh_timeout)
    plan = plan_sizes(container, n, radius, size, psd, params.phi_estimate)
    boundary_nodes = _node_choice(boundary_nodes, plan)
    check_memory(plan.n, boundary_mod.estimate_count(container, plan.boundary_radius(), overlap),
                 str(container.source))
    clock.lap("geometry")
    replan = partial(plan_sizes, container, plan.n, None, psd=psd, phi=params.phi_estimate)  # of a fallback field
    if wall == "smooth":
        return smooth.finish(container, plan, params, progress, clock, seed, replan)
    if progress:
        progress("surface mesh", 0, math.nan, math.nan)
    rng = np.random.default_rng(seed)
    plan = checks.thick_enough(container, plan, rng, replan)
    walls = boundary_mod.place_boundary(container, plan.boundary_radius(), overlap, rng, plan.passing)
    clock.lap("surface_mesh")
    return _finish(container, plan, walls, rng, params, progress, clock, seed, overlap, boundary_nodes)


def _node_choice(choice: str | None, plan: SizePlan) -> str:
    """The boundary nodes to export (one of :data:`packmesh.node_export.BOUNDARY_NODES`): by
    default ``interior`` (made at the interior spacing) for equal spheres and ``wall`` (the
    boundary spheres, which follow the field or distribution) for a sized run. ``interior`` is
    made at one spacing, so a sized run refuses it; ``thinned`` thins to each node's size."""
    if choice is None:
        return "interior" if plan.uniform else "wall"
    if choice == "interior" and not plan.uniform:
        raise InputError("boundary nodes 'interior' are made at one spacing; with a size field or a distribution "
                         "give 'wall' (the boundary spheres, which follow the sizes) or 'thinned'")
    return choice


def _pack_periodic(geometry_source, n, radius, size, psd, periodic, seed, method, volumes, physical, params,
                   progress):
    """:func:`pack` of a periodic box, after refusing what only a container has."""
    from . import periodic as periodic_mod

    given = [what for what, v in (("a geometry", geometry_source), ("a size field", size), ("volumes", volumes),
                                  ("physical groups", physical)) if v is not None]
    if given:
        raise InputError(f"a periodic box takes no {given[0]}: it is the whole domain (give n, radius or psd)")
    return periodic_mod.pack_box(periodic, n, radius=radius, psd=psd, seed=seed, method=method, params=params,
                                 progress=progress)


def _finish(container: Container, plan: SizePlan, walls: BoundarySpheres, rng: np.random.Generator,
            params: PackingParameters, progress, clock: _Clock, seed: int, overlap: float,
            boundary_nodes: str) -> Packing:
    """:func:`pack` from the boundary spheres on: seeding, the engine, checks and the report."""
    lattice, free, v_env = envelope(container, walls, plan.n, float(np.median(walls.radius)))
    plan = _refine_count(plan, lattice, free, walls)
    typical = float(np.median(plan.typical_radius(walls.points)))
    x0 = seed_points(container, plan.n, rng, walls, typical, None if plan.diameter is None else plan.g)
    clock.lap("seeding")
    result, shape = _engine(plan, x0, rng, walls, v_env, params, progress, container)
    clock.lap("", {k: round(v, 4) for k, v in result.phase_seconds.items()})
    x, r = result.positions, result.radius
    z, measured = _measure(container, walls, lattice, v_env, x, r, params.contact_tol)
    measured.update(metrics.members_report(container, lattice, free, x, r, z, walls.points, walls.radius))
    checks.check_result(container, x, measured["packing_density"], plan.phi_increase)
    scale, target = _targets(plan, result, shape)
    sized = _size_report(plan, scale, x, r, target, walls) if plan.size_spec or plan.psd_spec else {}
    clock.lap("metrics")
    nodes = None if boundary_nodes == "wall" else node_export.export_nodes(
        container, x, r, walls, boundary_nodes, rng, target)
    clock.lap("node_export")
    report = {
        "geometry": str(container.source),
        "n_internal": len(x),
        "n_requested": plan.n,
        "n_removed": int(len(result.removed)),
        "n_boundary": len(walls),
        "radius": float(np.mean(r)),
        "boundary_radius": float(np.median(walls.radius)) if plan.size_spec or plan.psd_spec else plan.scale,
        **sized,
        "repairs": list(container.repairs),
        **measured,
        "boundary_overlap_rate": boundary_mod.overlap_statistics(walls.points, walls.radius),
        "boundary_mesh_size": walls.mesh_size,
        "boundary_sampling_distance": walls.sampling_distance,
        "boundary_method": walls.method,
        "n_outside": int(np.count_nonzero(~container.contains(x))),
        **{k: getattr(result, k) for k in _ENGINE_ENTRIES},
        "converged": bool(result.converged),
        "seconds": round(time.perf_counter() - clock.start, 3),
        "phase_seconds": clock.seconds,
        "seed": seed,
        "method": params.method,
        "overlap": overlap,
        "parameters": params.as_dict(),
        "nodes": node_export.describe(nodes, x, walls),
    }
    return Packing(container, walls, x, r, z, report, target, nodes)

