"""The bodies of a closed surface: its outer shells, each with the cavities it encloses, and
which body each node of a node set lies in.

gmsh meshes each body as a volume of its own (one volume bounded by shells that lie apart has
no single surface loop), and a carve of the Delaunay tetrahedra of all nodes keeps no
tetrahedron that joins two bodies (two bodies close together would otherwise touch along a
wedge of it, which is no manifold surface).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from . import geometry
from .errors import GeometryError

# The body label of a point outside every outer shell, and of one inside a cavity.
OUTSIDE = -1
IN_CAVITY = -2


def _shells(points: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The shells (vertex-connected parts) of the (T, 3) ``triangles`` on (N, 3) ``points``: the
    shell of each triangle (T,) and each shell's signed volume (S,)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from .surface import shell_volumes

    edges = triangles[:, [0, 1, 1, 2]].reshape(-1, 2)
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(len(points), len(points)))
    _, vertex_shell = connected_components(graph, directed=False)
    _, shell = np.unique(vertex_shell[triangles[:, 0]], return_inverse=True)
    return shell, shell_volumes(points, triangles, shell)


def _innermost(points: np.ndarray, triangles: np.ndarray, shell: np.ndarray, volume: np.ndarray,
               queries: np.ndarray, own: np.ndarray) -> np.ndarray:
    """(Q,) the innermost shell around each of the (Q, 3) ``queries`` (-1: none), a query never
    inside its ``own`` shell (Q,) (-1: none; a shell's own vertex lies on it)."""
    owner = np.full(len(queries), -1, dtype=np.int64)
    for b in np.argsort(-np.abs(volume)):  # innermost last, so it wins
        tri = triangles[shell == b]
        corners = points[tri.ravel()]
        # only points in the shell's bounding box can be inside it (a file of many small bodies)
        near = np.flatnonzero(np.all((queries >= corners.min(axis=0)) & (queries <= corners.max(axis=0)), axis=1))
        near = near[own[near] != b]
        if len(near) == 0:
            continue
        inside = geometry._RayLocator(points, tri, signed=False).winding(queries[near]) % 2 == 1
        owner[near[inside]] = b
    return owner


def bodies_of(points: np.ndarray, triangles: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which body each of the (T, 3) outward ``triangles`` on (N, 3) ``points`` and each of the
    (Q, 3) ``queries`` belongs to: ((T,), (Q,)) body numbers from 0, :data:`OUTSIDE` for a query
    outside every outer shell and :data:`IN_CAVITY` for one inside a cavity (of a surface of one
    shell, every query is in body 0: the callers test the container's inside themselves).

    A body is one outer shell (a vertex-connected part of the surface enclosing positive volume)
    with the cavities (shells of negative volume) that it encloses most tightly; a point belongs
    to the innermost outer shell around it. GeometryError for a cavity in no outer shell."""
    shell, volume = _shells(points, triangles)
    if len(volume) == 1:
        return np.zeros(len(triangles), np.int64), np.zeros(len(queries), np.int64)
    by_shell = np.argsort(shell, kind="stable")
    first_vertex = triangles[by_shell[np.searchsorted(shell[by_shell], np.arange(len(volume)))], 0]
    own = np.concatenate([np.full(len(queries), -1), np.arange(len(volume))])
    owner = _innermost(points, triangles, shell, volume, np.concatenate([queries, points[first_vertex]]), own)
    point_owner, shell_owner = owner[: len(queries)], owner[len(queries):]
    outer = np.flatnonzero(volume > 0.0)
    shell_owner[outer] = outer
    if np.any(shell_owner < 0) or np.any(volume[shell_owner] < 0.0):
        raise GeometryError("a cavity of the boundary triangles (a shell of negative volume) lies in no outer shell")
    _, body = np.unique(outer, return_inverse=True)
    index = np.full(len(volume) + 1, IN_CAVITY, dtype=np.int64)  # the shells left: cavities
    index[-1] = OUTSIDE  # point_owner -1: in no shell
    index[outer] = body
    return index[shell_owner[shell]], index[point_owner]


def bodies(points: np.ndarray, triangles: np.ndarray, interior: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which body (:func:`bodies_of`) each of the (T, 3) outward ``triangles`` and each
    ``interior`` node (K,) of the (N, 3) ``points`` belongs to: ((T,), (K,)) body numbers from 0.
    gmsh meshes each body as a volume of its own: one volume bounded by shells that lie apart has
    no single surface loop. GeometryError for an interior node outside every outer shell or
    inside a cavity, and for a cavity in no outer shell."""
    triangle_body, node_body = bodies_of(points, triangles, points[interior])
    if np.any(node_body < 0):
        first = int(np.argmax(node_body < 0))
        k = int(interior[first])
        where = "outside every shell" if node_body[first] == OUTSIDE else "in a cavity"
        raise GeometryError(f"interior node {k} at {points[k].tolist()} lies {where} of the boundary triangles")
    return triangle_body, node_body


def node_bodies(wall: geometry.Wall, points: np.ndarray, kind: np.ndarray) -> tuple[np.ndarray, int]:
    """((N,), B): the body of the closed ``wall`` (:func:`bodies_of`) that each of the (N, 3)
    ``points`` lies in, and the wall's number of bodies B. A boundary node (``kind`` 1) lies in
    that of its nearest wall triangle, an interior node in the innermost outer shell around it
    (:data:`OUTSIDE` or :data:`IN_CAVITY` where in none; with one body, every node is in body 0)."""
    from .wall_projection import wall_projector

    interior = np.flatnonzero(kind != 1)
    triangle_body, interior_body = bodies_of(wall.vertices, wall.triangles, points[interior])
    label = np.zeros(len(points), dtype=np.int64)
    label[interior] = interior_body
    count = int(triangle_body.max(initial=0)) + 1
    if count == 1:
        return label, 1
    on = np.flatnonzero(kind == 1)
    which = np.full(len(on), -1, dtype=np.int64)
    if len(on) > 1:
        # boundary nodes lie on the wall within its sagitta, far less than their spacing
        reach = float(np.median(cKDTree(points[on]).query(points[on], k=2)[0][:, 1]))
        _, which = wall_projector(wall, points[on], reach)(points[on])
    lost = which < 0
    if lost.any():  # farther off the wall than that: a triangle of the nearest wall vertex that has one
        used = np.unique(wall.triangles)
        _, nearest = cKDTree(wall.vertices[used]).query(points[on[lost]])
        first = np.zeros(len(wall.vertices), dtype=np.int64)
        for k in range(3):
            first[wall.triangles[:, k]] = np.arange(len(wall.triangles))
        which[lost] = first[used[nearest]]
    label[on] = triangle_body[which]
    return label, count
