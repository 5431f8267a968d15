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
# Caps (boundary slivers) exposed by peeling are peeled in turn, at most this many times.
_PEEL_PASSES = 3
# A cap is peeled only where its two inner faces lie off the wall by at most this share of its
# longest edge more than its two boundary faces do (a curved wall's sagitta, not a cut edge).
_PEEL_OFF_WALL = 0.02


def carved_surface(points: np.ndarray, kind: np.ndarray, container, where: str,
                   shift: np.ndarray | None = None) -> np.ndarray:
    """A closed outward surface triangulation (T, 3) on exactly the boundary nodes of (N, 3)
    ``points`` (``kind`` 1).

    For node sets that come without one (a thinned or sampled wall): the Delaunay tetrahedra of
    all nodes whose centroid lies inside ``container`` and that are not flat; their boundary
    faces are the triangulation. Raises GeometryError unless those faces join boundary nodes
    only, use every one and close up, i.e. unless the boundary nodes sample the wall finely
    enough for the interior nodes that lie next to it. ``shift`` (N, 3): a tiny displacement of
    the nodes for the triangulation only (qhull is faster off coplanar groups).
    """
    tets = orient_positive(points, node_relax.delaunay(points, shift, where).astype(np.int64))
    vol = tet_volumes(points, tets)
    centroid = points[tets].mean(axis=1)
    tets = _peel_caps(points, kind, tets[(vol > _CARVE_FLAT * vol.mean()) & container.contains(centroid)],
                      container.wall)
    faces = boundary_faces(tets)
    bad = int(np.count_nonzero(np.any(kind[faces] != 1, axis=1)))
    missing = int(np.count_nonzero(kind == 1) - len(np.unique(faces[np.all(kind[faces] == 1, axis=1)])))
    if bad or missing:
        raise GeometryError(f"{where}: the boundary nodes do not close the node set ({bad} boundary faces of the "
                            f"Delaunay mesh carved to the container touch an interior node, {missing} boundary "
                            "nodes lie on none); the wall is sampled too coarsely for its interior nodes")
    unshared = unshared_edges(faces)
    if unshared:
        # carved parts that touch along an edge: gmsh cannot mesh inside such a surface
        raise GeometryError(f"{where}: the boundary faces of the Delaunay mesh carved to the container are not a "
                            f"manifold surface ({unshared} edges not shared by exactly two)")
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
