"""The node set a packing exports, apart from the wall the packing needs.

The packing is held by boundary spheres at the paper's overlap (50 %: one radius apart, half the
interior spacing 2 r). Those are the right wall for the packing and the wrong nodes for a mesh or
a meshless method: half the spacing on the wall doubles the mesh ratio h / (2 q). The exported
boundary nodes are made for the interior spacing instead:

- ``interior`` (default): gmsh's own Frontal-Delaunay surface mesh of the container at the
  interior spacing (the reparametrised surface for an STL / ``.msh`` wall, the surface sampler
  where that fails), relaxed on the wall (corners fixed, feature-edge nodes along their edges,
  face nodes over the faces; nodes left at one place merged); then the internal nodes within
  ``_BAND`` spacings of the wall are relaxed against them (boundary nodes fixed, a soft
  repulsion at the interior spacing, every node kept inside), an empty ball wider than
  ``POCKET`` spacings gets a node (and the nodes around it the same relaxation), every internal
  node is relaxed into the packing's voids (:mod:`packmesh.node_relax`: optimal-Delaunay steps,
  then a repulsion just under the spacing), the widest voids are narrowed (their nodes pulled
  toward the voids' centres, the repulsion after each round; undone where the surface carve
  would not close on the result but does on the nodes before), and internal nodes still closer
  than ``MIN_GAP`` spacings to a boundary node are removed. The surface triangles are those of
  the node set's Delaunay tetrahedralisation carved to the container (:mod:`packmesh.carve`),
  the conforming surface ``packmesh tetra`` needs; where that carve does not close, gmsh's
  triangles mended by Delaunay flips on the wall (:mod:`packmesh.surface_flips`).
- ``wall``: the boundary spheres themselves, at the packing's overlap (the paper's node set).
- ``thinned``: the boundary spheres thinned to the interior spacing
  (:func:`packmesh.boundary_nodes.thin_boundary`), corners and feature edges kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from . import boundary as boundary_mod
from . import carve, node_relax
from .boundary import BoundarySpheres
from .boundary_nodes import feature_class, independent_set, surface_samples, thin_boundary
from .errors import GeometryError, InputError
from .geometry import Container, Wall
from .metrics.nodes import InteriorCore, voronoi_candidates
from .surface import close_representatives
from .surface_flips import delaunay_flips, inside_triangles
from .wall_projection import edge_projector, wall_projector

BOUNDARY_NODES = ("interior", "wall", "thinned")
# No exported interior node is closer than this fraction of the interior spacing to a boundary node.
MIN_GAP = 0.6
# An empty ball wider than this fraction of the spacing is a pocket and gets a node (at most
# _POCKET_ROUNDS rounds): 0.95 fills the pockets along edges and corners without a pair
# closer than about 0.9 spacings (0.8 and 0.85 crowd the nodes: measured on the cube).
POCKET = 0.95
_POCKET_ROUNDS = 3
# Internal nodes within this many spacings of a boundary node are relaxed against the new wall.
_BAND = 1.5
# Relaxation: iterations and step (fraction of the overlap removed per step) of the wall layer
# and of the internal band.
_SURFACE_ITERATIONS = 60
_BAND_ITERATIONS = 60
_PROJECT_EVERY = 5
# Every internal node then takes _ODT_ITERATIONS optimal-Delaunay steps of _ODT_OMEGA of the way
# and _SPREAD_ITERATIONS steps of a repulsion of range SPREAD d (see packmesh.node_relax).
# Measured on the cube at 10k nodes (examples/node_quality.py) and 6.8k (examples/fem_vs_gmsh.py):
# without it, whole set / interior h/(2q) 1.050 / 0.910 and P1 L2 0.974x gmsh; ODT alone (3
# steps) 0.886x gmsh but the interior 0.99 (pairs at 0.83 d); a repulsion alone above d (1.05-1.2 d)
# or Lloyd's centroids worsen the interior (0.96-1.03); ODT then the spread at 0.97 d: 0.949 /
# 0.847 and 0.885x (5 steps; 3 steps and 20: 0.960 / 0.870, 0.895x; a spread at 0.98 d: 0.953 / 0.851).
_ODT_ITERATIONS = 5
_ODT_OMEGA = 0.5
# The ODT steps but the last tetrahedralise the nodes anew; the last (median move 0.009 d)
# keeps the tetrahedra of the one before: measured on the cube at 10k nodes (seeds 0-2) and
# the bracket at 5k and 10k, the same mesh ratios and spread within 0.003 as a fresh one.
_ODT_TRIANGULATIONS = 4
SPREAD = 0.97
_SPREAD_ITERATIONS = 30
# Then _VOID_ROUNDS rounds shrink the voids wider than _VOID d (node_relax.shrink_voids): the
# vertices of each such empty ball move _VOID_OMEGA of its excess radius toward its centre (at
# most _VOID_CAP d a round), and _VOID_SPREAD_ITERATIONS steps of the spread follow each round,
# _SPREAD_ITERATIONS the last; every _VOID_TRIANGULATE_EVERY-th round tetrahedralises the nodes
# anew. Measured on the cube (10k nodes), the bracket and the gourd (5k), seed 0: the interior
# h/(2q) 0.848 / 0.879 / 0.871 -> 0.815 / 0.834 / 0.818, the whole set 0.897 / 0.946 / 0.918 ->
# 0.858 / 0.914 / 0.853, the smallest pair as close as before or farther (8 rounds, each
# tetrahedralised: 0.817 / 0.841 / 0.823 at twice the qhull time); a limit of 0.75-0.76 d pulls
# the nodes closer (pairs at 0.91-0.94 d), a full step (omega 1) overshoots on the bracket
# (pairs at 0.89 d), 4-6 rounds leave the interior 0.01-0.02 higher.
_VOID = 0.78
_VOID_OMEGA = 0.5
_VOID_CAP = 0.1
_VOID_ROUNDS = 12
_VOID_TRIANGULATE_EVERY = 3
_VOID_SPREAD_ITERATIONS = 10
# Then a node goes into each void of the interior core (as packmesh quality measures it) still
# wider than "limit" d, the nodes within "around" d of it spread "iterations" steps, for at most
# "rounds" rounds, kept where no void gets wider and no pair closer than "floor" d
# (node_relax.fill_voids). The civil structure at the paper's count: interior h 0.838 -> 0.800 d,
# 10 nodes added in 3 rounds, 2q as before (0.957 d).
_FILL = {"limit": 0.8, "rounds": 6, "around": 3.5, "iterations": 100, "floor": 0.95}
# gmsh's surface mesh is made at this median nearest-neighbour spacing over the interior
# spacing d, and relaxed with a repulsion of range _SURFACE_RANGE d: measured on the cube
# (examples/node_quality.py), 1.02 and 1.05 give the lowest whole-set mesh ratio with a
# nearest-neighbour spread under 3 % (1.0 leaves the feature edges crowded, 1.05 the faces
# spread out unevenly).
_SURFACE_SPACING = 1.02
_SURFACE_RANGE = 1.05
# Then the pairs still closer than _REPAIR_RANGE d are spread by a repulsion of that range alone:
# a range above d moves every node and, run longer, opens voids along the wall; one under d
# moves only the nodes of the closest pairs (on the cube, the bracket and the gourd it raises the
# smallest boundary spacing from 0.83-0.91 d to 0.93-0.96 d and leaves the fill distance as it
# was; 150 steps instead of 80 add 0.007 d).
_REPAIR_RANGE = 0.96
_REPAIR_ITERATIONS = 80
# A wall point farther than this many spacings from every boundary node lies in a hole (the
# packing's own wall check, boundary.check_coverage, allows the same 1.5 of its spacing).
_HOLE = 1.5
# A feature-edge / corner point lies within this fraction of the spacing of its feature.
_FEATURE_TOLERANCE = 0.1
# A surface triangle's centroid lies within this fraction of the spacing of the wall, but for
# a chord across a feature (see _off_wall).
_NEAR_WALL = 0.25
# Boundary nodes closer than this many spacings after their relaxation are one node.
_COINCIDENT = 0.1
# An internal node outside the mended gmsh triangles goes this many spacings inside them.
_INSIDE_CHORDS = 0.1
# The report's ``triangles`` of a node set whose surface triangles are its carved Delaunay faces,
# and (followed by the flips and the reason) of one whose carve did not close.
CARVED = "Delaunay, carved to the container"
GMSH_FLIPPED = "gmsh's surface mesh, Delaunay-flipped on the wall"


@dataclass(frozen=True)
class NodeSet:
    """Exported nodes, internal first then boundary.

    points (N, 3); radius (N,) (internal: the sphere radius, boundary: half their spacing);
    kind (N,) int8 0 internal, 1 boundary; normal (N, 3) outward unit normals (0 inside);
    surface_tag, physical_tag (N,) int32 (-1 inside); triangles (T, 3) int64 the boundary
    nodes' surface triangles as indices into ``points`` (empty where none are known);
    triangle_surface (T,) int32; target_size (N,) each node's target diameter; info: how the
    set was made.
    """

    points: np.ndarray
    radius: np.ndarray
    kind: np.ndarray
    normal: np.ndarray
    surface_tag: np.ndarray
    physical_tag: np.ndarray
    triangles: np.ndarray
    triangle_surface: np.ndarray
    target_size: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def n_internal(self) -> int:
        return int(np.count_nonzero(self.kind == 0))

    def cloud(self) -> dict[str, np.ndarray]:
        """The cloud arrays every writer takes (``export.FIELDS``)."""
        return {
            "points": self.points.astype(np.float64),
            "radius": self.radius.astype(np.float64),
            "kind": self.kind.astype(np.int8),
            "normal": self.normal.astype(np.float64),
            "surface_tag": self.surface_tag.astype(np.int32),
            "physical_tag": self.physical_tag.astype(np.int32),
            "target_size": self.target_size.astype(np.float64),
        }


def check_choice(choice: str) -> None:
    if choice not in BOUNDARY_NODES:
        raise InputError(f"boundary nodes must be one of {', '.join(BOUNDARY_NODES)}, got {choice!r}")


def describe(nodes: NodeSet | None, centres: np.ndarray, walls: BoundarySpheres) -> dict:
    """The report entry of an exported node set (None: the spheres, ``wall``)."""
    if nodes is None:
        return {"boundary_nodes": "wall", "n_internal": len(centres), "n_boundary": len(walls),
                "n_triangles": len(walls.triangles)}
    return {**nodes.info, "n_internal": nodes.n_internal, "n_boundary": int(len(nodes.kind) - nodes.n_internal),
            "n_triangles": len(nodes.triangles)}


def combine(centres: np.ndarray, radius: np.ndarray, walls: BoundarySpheres, info: dict,
            target: np.ndarray | None = None) -> NodeSet:
    """The internal ``centres`` (n, 3) with ``radius`` (n,) and target diameters ``target`` (n,)
    (None: twice the radius) and the boundary nodes ``walls`` (target: their diameter)."""
    n, m = len(centres), len(walls)
    return NodeSet(
        points=np.concatenate([centres, walls.points]).astype(np.float64),
        radius=np.concatenate([radius, walls.radius]).astype(np.float64),
        kind=np.concatenate([np.zeros(n, np.int8), np.ones(m, np.int8)]),
        normal=np.concatenate([np.zeros((n, 3)), walls.normal]).astype(np.float64),
        surface_tag=np.concatenate([np.full(n, -1, np.int32), walls.surface_tag]).astype(np.int32),
        physical_tag=np.concatenate([np.full(n, -1, np.int32), walls.physical_tag]).astype(np.int32),
        triangles=(walls.triangles.astype(np.int64) + n).reshape(-1, 3),
        triangle_surface=walls.triangle_surface.astype(np.int32),
        target_size=np.concatenate([2.0 * radius if target is None else target, 2.0 * walls.radius]).astype(np.float64),
        info=info,
    )


def _merge_coincident(nodes: BoundarySpheres, d: float) -> tuple[BoundarySpheres, int]:
    """``nodes`` with each group of nodes closer than ``_COINCIDENT`` d merged into its first,
    their triangles re-indexed (those left with a repeated node dropped, and both of a pair
    left on the same three nodes, with a node no triangle keeps then: a fin's apex), and how
    many nodes went (merged or apex). Nodes each within that of the next merge as one chain.
    Nodes pushed past the free end of a feature edge (engraved text's) all stop at that end,
    where their repulsion has no direction left to separate them."""
    n = len(nodes)
    representative = close_representatives(nodes.points, _COINCIDENT * d)
    if np.array_equal(representative, np.arange(n)):
        return nodes, 0
    tri, tri_surface = representative[nodes.triangles], nodes.triangle_surface
    proper = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 2] != tri[:, 0])
    tri, tri_surface = tri[proper], tri_surface[proper]
    # a collapse across a triangle's far edge leaves it twice, facing both ways: a fin, not wall
    _, inverse, counts = np.unique(np.sort(tri, axis=1), axis=0, return_inverse=True, return_counts=True)
    single = counts[inverse.reshape(-1)] == 1
    tri, tri_surface = tri[single], tri_surface[single]
    keep = np.unique(representative) if len(nodes.triangles) == 0 else np.unique(tri)  # a fin's apex goes too
    out = _subset(nodes, keep)
    return replace(out, triangles=np.searchsorted(keep, tri), triangle_surface=tri_surface), n - len(keep)


def _subset(walls: BoundarySpheres, keep: np.ndarray) -> BoundarySpheres:
    """The boundary nodes ``keep`` without triangles (they would join removed nodes)."""
    return replace(walls, points=walls.points[keep], radius=walls.radius[keep], normal=walls.normal[keep],
                   surface_tag=walls.surface_tag[keep], physical_tag=walls.physical_tag[keep],
                   triangles=np.zeros((0, 3), np.int64), triangle_surface=np.zeros(0, np.int32))


def export_nodes(
    container: Container, centres: np.ndarray, radius: np.ndarray, walls: BoundarySpheres, choice: str,
    rng: np.random.Generator, target: np.ndarray | None = None,
) -> NodeSet:
    """The node set to export of a packing (internal ``centres`` (n, 3), ``radius`` (n,), their
    target diameters ``target`` (n,) of a sized run (None: equal spheres), its boundary spheres
    ``walls``) for the ``choice`` of :data:`BOUNDARY_NODES`. ``interior`` is made at one spacing
    (the pipeline offers it for equal spheres only); ``thinned`` thins a sized run's boundary
    spheres to each one's own diameter."""
    check_choice(choice)
    if choice == "wall":
        return combine(centres, radius, walls, {"boundary_nodes": "wall", "method": walls.method}, target)
    d = 2.0 * float(np.mean(radius))
    if choice == "thinned":
        spacing = d if target is None else 2.0 * walls.radius
        keep, info = thin_boundary(walls.points, container.wall, spacing, rng)
        return combine(centres, radius, _subset(walls, keep), {"boundary_nodes": "thinned", **info}, target)
    try:
        nodes = surface_nodes(container, d, rng)
    except GeometryError as exc:
        # the boundary spheres lined the whole wall (boundary.check_coverage): a subset of them at d does too
        keep, _ = thin_boundary(walls.points, container.wall, d, rng)
        nodes = replace(_subset(walls, keep), radius=np.full(len(keep), 0.5 * d),
                        method=f"boundary spheres thinned to the spacing ({exc})")
    surface = relax_surface(nodes.points, nodes.normal, nodes.surface_tag, container.wall, d)
    nodes, merged = _merge_coincident(replace(nodes, points=surface, normal=_normals(nodes, surface)), d)
    clearance = node_relax.Clearance(container, d)
    inner, band = relax_band(centres, nodes.points, d, container, clearance=clearance)
    added, tets = 0, None
    for _ in range(_POCKET_ROUNDS):
        shift = node_relax.displacement(rng, d, len(inner) + len(nodes))
        new, tets = pockets(inner, nodes.points, d, container, shift)
        if len(new) == 0:
            break
        tets = None  # of the nodes before these
        added += len(new)
        inner, _ = relax_band(np.concatenate([inner, new]), nodes.points, d, container, new, clearance)
        radius = np.concatenate([radius, np.full(len(new), float(np.mean(radius)))])
    if tets is None:
        shift = node_relax.displacement(rng, d, len(inner) + len(nodes))
    # the last pocket search's tetrahedra are those of the nodes the first ODT step starts from
    inner = node_relax.odt_smooth(inner, nodes.points, container, _ODT_ITERATIONS, _ODT_OMEGA, shift, tets,
                                  clearance, _ODT_TRIANGULATIONS)
    free = np.ones(len(inner), bool)
    inner = node_relax.relax(inner, nodes.points, SPREAD * d, container, free, _SPREAD_ITERATIONS, clearance)
    info = {
        "boundary_nodes": "interior",
        "method": nodes.method,
        "spacing": d,
        "n_boundary": len(nodes),
        "n_relaxed": int(band),
        "n_added_in_pockets": added,
        "n_merged_on_wall": merged,
        "min_gap": MIN_GAP,
    }
    relaxation = f"{_ODT_ITERATIONS} ODT steps of {_ODT_OMEGA}, {_SPREAD_ITERATIONS} of a repulsion at {SPREAD} d"
    if _VOID_ROUNDS:
        narrowed = node_relax.shrink_voids(inner, nodes.points, container, d, _VOID_ROUNDS, _VOID, _VOID_OMEGA,
                                           _VOID_CAP, SPREAD * d, _VOID_SPREAD_ITERATIONS, rng, clearance,
                                           _VOID_TRIANGULATE_EVERY)
        narrowed = node_relax.relax(narrowed, nodes.points, SPREAD * d, container, free, _SPREAD_ITERATIONS,
                                    clearance)
        core = InteriorCore.of(container, np.concatenate([narrowed, nodes.points]), narrowed)
        narrowed, filled = node_relax.fill_voids(narrowed, nodes.points, container, d, core, SPREAD * d, clearance,
                                                 **_FILL)
        out = _finished(narrowed, np.concatenate([radius, np.full(filled, float(np.mean(radius)))]), nodes,
                        container, d, rng, {**info, "n_added_in_voids": filled, "interior_relaxation":
                                            f"{relaxation}, {_VOID_ROUNDS} rounds shrinking the voids wider than "
                                            f"{_VOID} d, nodes added in the core's wider than {_FILL['limit']} d"})
        if out.info["triangles"] == CARVED:
            return out
        # the carve may close on the nodes as the spread left them (a coarse set next to a re-entrant edge
        # can lose the internal node that kept a chord across the edge out of the Delaunay tetrahedra);
        # where it does not either, both sets get gmsh's mended triangles, and the narrowed one is better
        undone = _finished(inner, radius, nodes, container, d, rng, {
            **info, "interior_relaxation": f"{relaxation} (the void rounds undone: {out.info['triangles']})"})
        return undone if undone.info["triangles"] == CARVED else out
    return _finished(inner, radius, nodes, container, d, rng, {**info, "interior_relaxation": relaxation})


def _finished(inner: np.ndarray, radius: np.ndarray, nodes: BoundarySpheres, container: Container, d: float,
              rng: np.random.Generator, info: dict) -> NodeSet:
    """The node set of the relaxed internal nodes ``inner`` (n, 3) with their ``radius`` (n,)
    and the boundary ``nodes``, without the internal nodes closer than ``MIN_GAP`` d to a
    boundary node, with its carved surface triangles (:func:`_retriangulated`)."""
    gap, _ = cKDTree(nodes.points).query(inner)
    keep = gap >= MIN_GAP * d
    out = combine(inner[keep], radius[keep], nodes, {**info, "n_removed_near_wall": int(np.count_nonzero(~keep))})
    return _retriangulated(out, container, d, node_relax.displacement(rng, d, len(out.points)))


def _retriangulated(nodes: NodeSet, container: Container, d: float, shift: np.ndarray | None = None) -> NodeSet:
    """``nodes`` with the surface triangles of their Delaunay tetrahedralisation (of the nodes
    displaced by ``shift`` (N, 3), :func:`packmesh.node_relax.displacement`) carved to the
    container (:func:`packmesh.carve.carved_surface`), each tagged with the surface of the wall
    point nearest its centroid. The relaxation moves the boundary nodes off the shape gmsh's
    triangles were made for (their smallest angle drops from about 39 to 25 degrees on the
    bracket, 26 to 12 on its STL); where the carve does not close, gmsh's triangles stay, mended
    by Delaunay flips on the wall (:func:`packmesh.surface_flips.delaunay_flips`)."""
    try:
        keep, faces = carve.carved_surface_without_exposed(nodes.points, nodes.kind, container,
                                                           str(container.source), d, shift)
        kept = nodes if keep.all() else _without(nodes, keep, {"n_removed_exposed": int(np.count_nonzero(~keep))})
        tags = _check_on_wall(kept, faces, container, d)
    except GeometryError as exc:
        if len(nodes.triangles) == 0:
            return replace(nodes, info={**nodes.info, "triangles": f"none ({exc})"})
        faces, flips = delaunay_flips(nodes.points, nodes.triangles, container.wall, d)
        points, moved = inside_triangles(nodes.points, nodes.kind, faces, _INSIDE_CHORDS * d, d)
        return replace(nodes, points=points, triangles=faces,
                       triangle_surface=face_surfaces(points, faces, container.wall, d),
                       info={**nodes.info, "triangles": f"{GMSH_FLIPPED} ({flips} flips; {exc})",
                             "n_moved_inside_triangles": moved})
    return replace(kept, triangles=faces, triangle_surface=tags, info={**kept.info, "triangles": CARVED})


def _without(nodes: NodeSet, keep: np.ndarray, info: dict) -> NodeSet:
    """``nodes`` with only those where ``keep`` (N,) bool, their triangles re-indexed (none may
    lose a node), and ``info`` added to theirs."""
    index = np.cumsum(keep) - 1
    if np.any(~keep[nodes.triangles]):
        raise ValueError("a dropped node carries surface triangles")
    return replace(nodes, points=nodes.points[keep], radius=nodes.radius[keep], kind=nodes.kind[keep],
                   normal=nodes.normal[keep], surface_tag=nodes.surface_tag[keep],
                   physical_tag=nodes.physical_tag[keep], triangles=index[nodes.triangles],
                   target_size=nodes.target_size[keep], info={**nodes.info, **info})


def _off_wall(points: np.ndarray, faces: np.ndarray, wall: Wall, d: float) -> tuple[np.ndarray, np.ndarray]:
    """(T,) the distance from the centroid of each of the (T, 3) triangles on ``points`` to the
    wall, and (T,) the surface tag of the wall point nearest it. A projector of reach r finds
    the closest wall point of every point within r of the wall; the centroids are first
    projected with a reach of ``_NEAR_WALL`` d (few candidate wall triangles), and those found
    farther again with reach d."""
    centre = points[faces].mean(axis=1)
    near, which = wall_projector(wall, centre, _NEAR_WALL * d)(centre)
    dist = np.linalg.norm(near - centre, axis=1)
    far = np.flatnonzero((which < 0) | ~(dist <= _NEAR_WALL * d))  # -1: no wall triangle that near
    if len(far):
        near, which[far] = wall_projector(wall, centre[far], d)(centre[far])
        dist[far] = np.linalg.norm(near - centre[far], axis=1)
    return dist, wall.surface[which]


def _check_on_wall(nodes: NodeSet, faces: np.ndarray, container: Container, d: float) -> np.ndarray:
    """GeometryError if a carved triangle lies farther off its surface than gmsh's triangles
    on that surface do (a chord across a feature edge, say); 1e-6 d where there are none.
    Returns (T,) int32 the surface tag of each carved triangle (:func:`face_surfaces`)."""
    wall = container.wall
    tags = np.unique(wall.surface)
    limit = np.full(int(tags.max()) + 1, 1e-6 * d)
    if len(nodes.triangles):
        dev, tag = _off_wall(nodes.points, nodes.triangles, wall, d)
        np.maximum.at(limit, tag, dev)
    worst, tag = _off_wall(nodes.points, faces, wall, d)
    if np.any(worst > limit[tag]):
        raise GeometryError(f"a carved surface triangle lies {float(worst.max()):.3g} off the wall")
    return tag.astype(np.int32)


def face_surfaces(points: np.ndarray, faces: np.ndarray, wall: Wall, d: float) -> np.ndarray:
    """(T,) int32 the surface tag of the wall point nearest the centroid of each of the (T, 3)
    triangles on ``points``, whose edges are about ``d`` long."""
    return _off_wall(points, faces, wall, d)[1].astype(np.int32)


def surface_nodes(container: Container, d: float, rng: np.random.Generator) -> BoundarySpheres:
    """Boundary nodes on the container's wall at median spacing ``_SURFACE_SPACING`` d, with
    radius d / 2: gmsh's surface mesh (of the reparametrised surface for an STL / ``.msh``
    wall), or where that fails or leaves a hole the surface sampler (no triangles then). Raises
    GeometryError where a wall point is farther than ``_HOLE`` d from every node (a lost
    surface patch); :func:`export_nodes` then thins the boundary spheres instead."""
    spacing = _SURFACE_SPACING * d
    try:
        return _check_holes(container, boundary_mod._meshed_boundary(
            container, 0.5 * d, spacing, reparametrise=container.discrete), d)
    except GeometryError as exc:
        if not container.discrete:
            raise
        sampled = boundary_mod.sample_surface(container, 0.5 * d, spacing, rng)
        return _check_holes(container, replace(sampled, method=f"sampled ({exc})"), d)


def _check_holes(container: Container, nodes: BoundarySpheres, d: float) -> BoundarySpheres:
    samples = surface_samples(container.wall, 0.25 * d).points
    worst = float(np.max(cKDTree(nodes.points).query(samples)[0]))
    if worst > _HOLE * d:
        raise GeometryError(f"{container.source}: the exported boundary nodes ({nodes.method}) leave a hole in the "
                            f"wall (a wall point {worst:.3g} from the nearest node, more than {_HOLE} spacings)")
    return nodes


def _normals(nodes: BoundarySpheres, points: np.ndarray) -> np.ndarray:
    if len(nodes.triangles):
        return boundary_mod.vertex_normals(points, nodes.triangles)
    return nodes.normal


def relax_band(
    centres: np.ndarray, boundary: np.ndarray, d: float, container: Container, seeds: np.ndarray | None = None,
    clearance: node_relax.Clearance | None = None,
) -> tuple[np.ndarray, int]:
    """The internal ``centres`` (n, 3) with those within ``_BAND`` d of a ``boundary`` node or
    of one of the ``seeds`` (k, 3) relaxed against the fixed boundary nodes and the rest; a
    move that would leave the container is not taken (``clearance``: the container's
    :class:`packmesh.node_relax.Clearance`, None: made here). Returns (new centres, how many
    were free to move)."""
    gap, _ = cKDTree(boundary).query(centres, distance_upper_bound=_BAND * d)
    free = gap < _BAND * d
    if seeds is not None and len(seeds):
        free |= cKDTree(seeds).query(centres, distance_upper_bound=_BAND * d)[0] < _BAND * d
    relaxed = node_relax.relax(centres, boundary, d, container, free, _BAND_ITERATIONS, clearance)
    return relaxed, int(np.count_nonzero(free))


def pockets(inner: np.ndarray, boundary: np.ndarray, d: float, container: Container,
            shift: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(k, 3) new internal nodes at the centres of the empty balls (circumcentres of the
    Delaunay tetrahedra, inside the container) of radius above ``POCKET`` d, at least d apart,
    largest first: the pockets an edge or a corner leaves between the boundary nodes and the
    first internal layer, and the rare hole of the packing that wide; and (T, 4) the Delaunay
    tetrahedra of the ``inner`` then ``boundary`` nodes displaced by ``shift``
    (:func:`packmesh.node_relax.displacement`; None: not displaced)."""
    x = np.concatenate([inner, boundary])
    tets = node_relax.delaunay(x, shift, container.source)
    cc = voronoi_candidates(x, container, shift, tets=tets, min_radius=POCKET * d)
    empty, _ = cKDTree(x).query(cc)
    sel = empty > POCKET * d
    if not sel.any():
        return np.zeros((0, 3)), tets
    keep = independent_set(cc[sel], -empty[sel], d)
    return cc[sel][keep], tets


def relax_surface(points: np.ndarray, normal: np.ndarray, surface: np.ndarray, wall: Wall, d: float) -> np.ndarray:
    """The (m, 3) boundary nodes, outward unit normals ``normal`` (m, 3) and surface tags
    ``surface`` (m,) (a face node stays on its surface), relaxed on the wall
    towards spacing ``d``: corners stay, feature-edge nodes move along the feature edges, face
    nodes in their tangent plane, projected back onto the wall every ``_PROJECT_EVERY`` steps.
    ``_SURFACE_ITERATIONS`` steps of range ``_SURFACE_RANGE`` d even the spacing out, then
    ``_REPAIR_ITERATIONS`` of range ``_REPAIR_RANGE`` d spread the closest pairs."""
    cls = feature_class(points, wall, _FEATURE_TOLERANCE * d)
    f = cls == 2
    project_edge, _ = edge_projector(wall)
    x = points.copy()
    for reach, steps in ((_SURFACE_RANGE, _SURFACE_ITERATIONS), (_REPAIR_RANGE, _REPAIR_ITERATIONS)):
        # a node moves well under half a spacing in each phase
        project_face = wall_projector(wall, x[f], 0.5 * d, surface[f])
        x = _surface_steps(x, normal, cls, project_edge, project_face, reach * d, steps)
    return x


def _surface_steps(x: np.ndarray, normal: np.ndarray, cls: np.ndarray, project_edge, project_face, reach: float,
                   steps: int) -> np.ndarray:
    """``steps`` steps of a repulsion of range ``reach`` on the (m, 3) wall nodes ``x`` of
    :func:`feature_class` ``cls`` (m,), with the projectors of :func:`relax_surface`."""
    moving = cls > 0
    e, f = cls == 1, cls == 2
    force = node_relax.Repulsion(reach)
    for k in range(steps):
        step = node_relax.STEP * force(x, moving)
        step[f] -= np.einsum("ij,ij->i", step[f], normal[f])[:, None] * normal[f]
        x = x + step
        x[e] = project_edge(x[e])
        if k % _PROJECT_EVERY == _PROJECT_EVERY - 1 or k == steps - 1:
            x[f] = project_face(x[f])[0]
    return x
