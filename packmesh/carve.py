"""The surface of a node set that comes without one: the boundary faces of the Delaunay
tetrahedralisation of all its nodes, carved to the container.

A thinned or sampled wall, or a node set from elsewhere, has boundary nodes but no triangles on
them. The Delaunay tetrahedra of all nodes whose centroid lies inside the container, without the
flat slivers of planar walls and the caps of curved ones, bound the node set; their boundary
faces are its surface when they join boundary nodes only, use every one and close up as a
manifold.
"""

from __future__ import annotations

import numpy as np

from . import geometry, node_relax
from .bodies import bodies_of, node_bodies
from .errors import GeometryError
from .tet_quality import (
    FACES,
    REPAIR_ANGLE,
    boundary_faces,
    dihedral_angles,
    exposed_faces,
    longest_edges,
    orient_positive,
    tet_volumes,
)
from .wall_projection import wall_projector

# A Delaunay tetrahedron of a carved node set whose volume is below this fraction of the mean
# is a flat sliver on a planar wall (four co-planar boundary nodes), not part of the volume.
_CARVE_FLAT = 1e-6
# Of four boundary nodes, a tetrahedron of volume below this times its longest edge cubed (a
# regular one has 0.118) lies on the wall: nearly co-planar nodes of a flat face, which qhull
# joins into fans of slivers. Where a fan cut at _CARVE_FLAT leaves the surface pinched along an
# edge, the carve keeps none of them (not always: on a curved wall they are caps).
_WALL_FLAT = 1e-3
# Caps (boundary slivers) exposed by peeling are peeled in turn, at most this many times.
_PEEL_PASSES = 3
# A cap is peeled only where its two inner faces lie off the wall by at most this share of its
# longest edge more than its two boundary faces do (a curved wall's sagitta, not a cut edge).
_PEEL_OFF_WALL = 0.02
# The interior nodes the carve leaves on its surface (ExposedNodes) or within
# _FACE_GAP spacings of it are dropped, at most _EXPOSED_ROUNDS rounds and _EXPOSED_SHARE of
# them. 20mm-xyz-cube.stl at -n 3000 has one on the surface and 30 within 0.3 d beside its
# engraved letters (the apexes of slivers down to 0.02 degrees on the chords across them); in
# the bundled cube, bracket and gourd at -n 3000 no interior node is nearer than 0.66 d.
_EXPOSED_ROUNDS = 3
_EXPOSED_SHARE = 0.02
_FACE_GAP = 0.3


class ExposedNodes(GeometryError):
    """The carve closes on every boundary node but leaves interior nodes on its surface: an
    interior node beside a stretch of wall whose detail is finer than its boundary nodes.
    ``nodes`` (k,): their indices."""

    def __init__(self, message: str, nodes: np.ndarray):
        super().__init__(message)
        self.nodes = nodes


def carved_surface(points: np.ndarray, kind: np.ndarray, container, where: str,
                   shift: np.ndarray | None = None) -> np.ndarray:
    """A closed outward surface triangulation (T, 3) on exactly the boundary nodes of (N, 3)
    ``points`` (``kind`` 1).

    For node sets that come without one (a thinned or sampled wall): the Delaunay tetrahedra of
    all nodes whose centroid lies inside ``container`` and that are not flat, each body of the
    container carved from its own nodes (:func:`packmesh.bodies.node_bodies`); their boundary
    faces are the triangulation. Raises GeometryError unless those faces join boundary nodes
    only, use every one and close up, i.e. unless the boundary nodes sample the wall finely
    enough for the interior nodes that lie next to it. ``shift`` (N, 3): a tiny displacement of
    the nodes for the triangulation only (qhull is faster off coplanar groups).
    """
    tets, inside = _candidates(points, kind, container, where, shift)
    faces = _carved_faces(points, kind, container, where, tets, inside, wall_flat=False)
    unshared = unshared_edges(faces)
    if unshared:
        # carved parts that touch along an edge: gmsh cannot mesh inside such a surface. Where a
        # fan of slivers on a flat face was cut (part of it flatter than _CARVE_FLAT), carving
        # every such sliver away closes it; on a curved wall those are caps, peeled with care.
        try:
            faces = _carved_faces(points, kind, container, where, tets, inside, wall_flat=True)
        except GeometryError:
            faces = None
        if faces is None or unshared_edges(faces):
            raise GeometryError(f"{where}: the boundary faces of the Delaunay mesh carved to the container are not "
                                f"a manifold surface ({unshared} edges not shared by exactly two)")
    return faces


def carved_surface_without_exposed(points: np.ndarray, kind: np.ndarray, container, where: str, spacing: float,
                                   shift: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(N,) bool the nodes of (N, 3) ``points`` kept and the :func:`carved_surface` (T, 3) on
    the kept ones (indices among them): without the interior nodes the carve leaves on its
    surface (:class:`ExposedNodes`) or within ``_FACE_GAP`` ``spacing`` of it, carved again
    round by round, at most ``_EXPOSED_ROUNDS`` rounds and ``_EXPOSED_SHARE`` of the interior
    nodes. Such a node lies beside wall detail finer than the spacing (engraved letters, say):
    the boundary nodes chord across the detail, and the node is left outside the chords'
    tetrahedra, or as the apex of a sliver on a chord. GeometryError as :func:`carved_surface`,
    or once those limits are passed."""
    keep = np.ones(len(points), bool)
    limit = int(_EXPOSED_SHARE * np.count_nonzero(kind == 0))
    for left in range(_EXPOSED_ROUNDS, -1, -1):
        index = np.flatnonzero(keep)
        sub, sub_kind = points[index], kind[index]
        try:
            faces = carved_surface(sub, sub_kind, container, where, None if shift is None else shift[index])
        except ExposedNodes as exc:
            drop = exc.nodes
        else:
            drop = _under_faces(sub, sub_kind, faces, _FACE_GAP * spacing)
            if len(drop) == 0:
                return keep, faces
        if left == 0 or np.count_nonzero(~keep) + len(drop) > limit:
            raise GeometryError(f"{where}: {len(drop)} interior nodes lie on the carved surface or within "
                                f"{_FACE_GAP} spacings of it, after {np.count_nonzero(~keep)} dropped")
        keep[index[drop]] = False
    raise AssertionError("unreachable: the last round returns or raises")


def _under_faces(points: np.ndarray, kind: np.ndarray, faces: np.ndarray, gap: float) -> np.ndarray:
    """(k,) the interior nodes (``kind`` 0) of (N, 3) ``points`` within ``gap`` of the (T, 3)
    surface ``faces``."""
    inner = np.flatnonzero(kind == 0)
    surface = geometry.Wall(points, faces, np.zeros(len(faces), np.int32))
    foot, which = wall_projector(surface, points[inner], gap)(points[inner])
    return inner[(which >= 0) & (np.linalg.norm(foot - points[inner], axis=1) < gap)]


def _candidates(points: np.ndarray, kind: np.ndarray, container, where: str,
                shift: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The positive Delaunay tetrahedra (M, 4) of each body's own nodes (one body: of all nodes)
    and whether each one's centroid lies inside the container, or inside its own body where
    there are several (M,): so that no tetrahedron joins two bodies close together (removed
    from one Delaunay of all nodes, it would leave the nodes beside the gap bare).
    GeometryError for an interior node in no body and for a body of fewer than 4 nodes."""
    body, count = node_bodies(container.wall, points, kind)
    if count == 1:
        tets = orient_positive(points, node_relax.delaunay(points, shift, where).astype(np.int64))
        return tets, container.contains(points[tets].mean(axis=1))
    if np.any(body < 0):
        k = int(np.argmax(body < 0))
        raise GeometryError(f"{where}: interior node {k} at {points[k].tolist()} lies in no body of the container")
    groups, owner = [], []
    for b in range(count):
        part = np.flatnonzero(body == b)
        if len(part) < 4:
            raise GeometryError(f"{where}: body {b} of the container holds {len(part)} nodes, too few for a mesh")
        sub = points[part]
        tets = part[orient_positive(sub, node_relax.delaunay(sub, None if shift is None else shift[part], where)
                                    .astype(np.int64))]
        groups.append(tets)
        owner.append(np.full(len(tets), b))
    tets, owner = np.concatenate(groups), np.concatenate(owner)
    # every body's centroids in one labelling: its shells are found once
    return tets, bodies_of(container.wall.vertices, container.wall.triangles, points[tets].mean(axis=1))[1] == owner


def _carved_faces(points: np.ndarray, kind: np.ndarray, container, where: str, tets: np.ndarray,
                  inside: np.ndarray, wall_flat: bool) -> np.ndarray:
    """The boundary faces (F, 3) of the candidate ``tets`` (M, 4) that are ``inside`` (M,) and
    not flat, caps peeled; ``wall_flat``: without the slivers of four boundary nodes flatter than
    :data:`_WALL_FLAT` either. GeometryError unless the faces join boundary nodes only and use
    every one."""
    vol = tet_volumes(points, tets)
    flat = vol <= _CARVE_FLAT * vol.mean()
    if wall_flat:
        flat |= np.all(kind[tets] == 1, axis=1) & (vol < _WALL_FLAT * longest_edges(points, tets) ** 3)
    faces = boundary_faces(_peel_caps(points, kind, tets[~flat & inside], container.wall))
    bad = int(np.count_nonzero(np.any(kind[faces] != 1, axis=1)))
    missing = int(np.count_nonzero(kind == 1) - len(np.unique(faces[np.all(kind[faces] == 1, axis=1)])))
    if bad or missing:
        message = (f"{where}: the boundary nodes do not close the node set ({bad} boundary faces of the Delaunay "
                   f"mesh carved to the container touch an interior node, {missing} boundary nodes lie on none); "
                   "the wall is sampled too coarsely for its interior nodes")
        if missing:
            raise GeometryError(message)
        raise ExposedNodes(message, np.unique(faces[kind[faces] != 1]))
    return faces


def _peel_caps(points: np.ndarray, kind: np.ndarray, tets: np.ndarray, wall: geometry.Wall) -> np.ndarray:
    """The (M, 4) carved ``tets`` without their caps: tetrahedra of four boundary nodes with two
    faces on the boundary and a dihedral angle below REPAIR_ANGLE, whose other two faces lie no
    farther off the ``wall`` than those two (by :data:`_PEEL_OFF_WALL` of the longest edge).
    Four wall nodes of a curved wall that are nearly co-planar make such a sliver, which the
    boundary keeps (boundary faces are never flipped); without it the boundary is its other two
    faces, on the same four wall nodes (a 2-2 flip of the surface). A thin tetrahedron across a
    feature edge is not a cap: its other faces cut the edge."""
    for _ in range(_PEEL_PASSES):
        cand = np.flatnonzero(np.all(kind[tets] == 1, axis=1))
        if len(cand) == 0:
            break
        cand = cand[dihedral_angles(points, tets[cand]).min(axis=1) < REPAIR_ANGLE]
        exposed = exposed_faces(tets)[cand]
        two = exposed.sum(axis=1) == 2
        cand, exposed = cand[two], exposed[two]
        if len(cand) == 0:
            break
        centre = points[tets[cand][:, FACES]].mean(axis=2)  # (k, 4, 3) face centroids
        edge = longest_edges(points, tets[cand])
        foot, _ = wall_projector(wall, centre.reshape(-1, 3), float(edge.max()))(centre.reshape(-1, 3))
        off = np.linalg.norm(foot - centre.reshape(-1, 3), axis=1).reshape(-1, 4)
        old = np.where(exposed, off, 0.0).max(axis=1)
        new = np.where(exposed, 0.0, off).max(axis=1)
        cand = cand[new <= old + _PEEL_OFF_WALL * edge]
        if len(cand) == 0:
            break
        tets = np.delete(tets, cand, axis=0)
    return tets


def unshared_edges(triangles: np.ndarray) -> int:
    """How many edges of the (T, 3) ``triangles`` are not shared by exactly two of them (0 for a
    closed manifold surface)."""
    edges = np.sort(triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int(np.count_nonzero(counts != 2))
