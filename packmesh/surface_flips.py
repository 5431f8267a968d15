"""Delaunay edge flips of a surface triangulation whose nodes lie on the wall.

The default node export relaxes gmsh's surface nodes along the wall, so gmsh's triangles no
longer fit them: some become needles, and a face node pulled onto a feature edge leaves a
triangle of three nodes on one line. Where the node set's own carved surface does not close,
those triangles are what ``tetra`` meshes inside, and gmsh's volume mesher cannot recover such a
surface without a Steiner point. Lawson's flips mend it without moving a node: an edge whose two
opposite angles sum to more than pi is replaced by the other diagonal of its two triangles, as
long as that diagonal keeps to the wall (no chord across a feature edge) and the two new
triangles face the way the old ones did.
"""

from __future__ import annotations

import numpy as np

from .geometry import Wall
from .wall_projection import wall_projector

# A flip's new edge may lie this much farther off the wall than the edge it replaces, in units
# of its length: the sagitta of a wall curved at a few spacings, not a chord across a crease.
_OFF_WALL = 0.02
# The flips stop after this many rounds (each flips a set of edges that share no triangle).
_ROUNDS = 100
# Two new triangles may bend against each other by up to this angle (degrees), or by as much as
# the old pair did where that is more: a curved wall bends a little at every edge, a crease a lot.
_BEND = 20.0


def _angle(apex: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(k,) the angle at ``apex`` (k, 3) between the directions to ``a`` and ``b`` (k, 3)."""
    u, v = a - apex, b - apex
    return np.arctan2(np.linalg.norm(np.cross(u, v), axis=1), np.einsum("ij,ij->i", u, v))


def _off_wall(points: np.ndarray, wall: Wall, reach: float) -> np.ndarray:
    """(k,) the distance of each (k, 3) point from the wall; inf where it is farther than ``reach``."""
    foot, which = wall_projector(wall, points, reach)(points)
    return np.where(which >= 0, np.linalg.norm(foot - points, axis=1), np.inf)


def _candidates(points: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, ...]:
    """The edges of the (T, 3) outward triangles ``tri`` that break the Delaunay condition: the
    (k,) two triangles t1, t2 of each, its ends a, b (t1 runs a to b) and the opposite corners c
    (of t1) and d (of t2), and how far the opposite angles exceed pi; sorted by that, largest
    first. Edges whose other diagonal is an edge already are left out."""
    n = len(points)
    half = tri[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2).astype(np.int64)
    owner = np.repeat(np.arange(len(tri)), 3)
    opposite = tri[:, [2, 0, 1]].reshape(-1)
    key = half[:, 0] * n + half[:, 1]
    order = np.argsort(key)
    twin_key = half[:, 1] * n + half[:, 0]
    pos = np.minimum(np.searchsorted(key[order], twin_key), len(key) - 1)
    twin = order[pos]
    first = (key[twin] == twin_key) & (half[:, 0] < half[:, 1])
    e = np.flatnonzero(first)
    t = twin[e]
    a, b, c, d = half[e, 0], half[e, 1], opposite[e], opposite[t]
    excess = _angle(points[c], points[a], points[b]) + _angle(points[d], points[a], points[b]) - np.pi
    bad = excess > 1e-9
    e, t, a, b, c, d, excess = e[bad], t[bad], a[bad], b[bad], c[bad], d[bad], excess[bad]
    edges = np.unique(np.minimum(half[:, 0], half[:, 1]) * n + np.maximum(half[:, 0], half[:, 1]))
    exists = np.isin(np.minimum(c, d) * n + np.maximum(c, d), edges)
    keep = ~exists & (c != d)
    rank = np.argsort(-excess[keep], kind="stable")
    return tuple(x[keep][rank] for x in (owner[e], owner[t], a, b, c, d, excess))


def _unit(v: np.ndarray) -> np.ndarray:
    """(k, 3) the rows of ``v`` (k, 3) scaled to unit length; zero rows stay zero."""
    return v / np.maximum(np.linalg.norm(v, axis=1), 1e-300)[:, None]


def _faces_agree(points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(k,) whether the new triangles (a, d, c) and (d, b, c) on the (N, 3) ``points`` (each of
    a, b, c, d (k,) node indices) face the way the old pair (a, b, c), (b, a, d) does, and bend
    against each other by at most ``_BEND`` degrees or as much as the old pair did. A degenerate
    old triangle (three nodes on a line) has no bend: any new bend that faces the right way is
    better."""
    p = points
    o1, o2 = np.cross(p[b] - p[a], p[c] - p[a]), np.cross(p[a] - p[b], p[d] - p[b])
    n1, n2 = np.cross(p[d] - p[a], p[c] - p[a]), np.cross(p[b] - p[d], p[c] - p[d])
    old = o1 + o2
    proper = (np.linalg.norm(o1, axis=1) > 0) & (np.linalg.norm(o2, axis=1) > 0)
    bend_old = np.where(proper, np.einsum("ij,ij->i", _unit(o1), _unit(o2)), -1.0)
    bend_new = np.einsum("ij,ij->i", _unit(n1), _unit(n2))
    facing = (np.einsum("ij,ij->i", n1, old) > 0) & (np.einsum("ij,ij->i", n2, old) > 0)
    return facing & (bend_new >= np.minimum(bend_old, np.cos(np.radians(_BEND))))


def delaunay_flips(points: np.ndarray, triangles: np.ndarray, wall: Wall, spacing: float) -> tuple[np.ndarray, int]:
    """The (T, 3) outward ``triangles`` on the wall nodes ``points`` (N, 3), about ``spacing``
    apart, with Lawson's flips applied until every edge is Delaunay or cannot be flipped; and
    the number of flips. Only flips whose new edge keeps to the wall and whose new triangles
    face outward are made, so no node moves and the surface stays closed and oriented."""
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3).copy()
    flips = 0
    for _ in range(_ROUNDS if len(tri) else 0):
        t1, t2, a, b, c, d, _ = _candidates(points, tri)
        if len(t1) == 0:
            break
        ok = _faces_agree(points, a, b, c, d)
        # both diagonals' midpoints in one projection: inf where no wall triangle is that near, no flip
        new_off, old_off = np.split(_off_wall(0.5 * np.concatenate([points[c] + points[d], points[a] + points[b]]),
                                              wall, 2.0 * spacing), 2)
        ok &= np.isfinite(new_off) & (new_off <= old_off + _OFF_WALL * np.linalg.norm(points[c] - points[d], axis=1))
        used = np.zeros(len(tri), bool)
        made: set[tuple[int, int]] = set()
        chosen = []
        for k in np.flatnonzero(ok):  # largest excess first; no triangle flipped twice in a round
            edge = (int(min(c[k], d[k])), int(max(c[k], d[k])))
            if not used[t1[k]] and not used[t2[k]] and edge not in made:  # nor one new edge made twice
                used[t1[k]] = used[t2[k]] = True
                made.add(edge)
                chosen.append(k)
        if not chosen:
            break
        k = np.asarray(chosen)
        tri[t1[k]] = np.stack([a[k], d[k], c[k]], axis=1)
        tri[t2[k]] = np.stack([d[k], b[k], c[k]], axis=1)
        flips += len(k)
    return tri, flips


def inside_triangles(points: np.ndarray, kind: np.ndarray, faces: np.ndarray, margin: float,
                     reach: float) -> tuple[np.ndarray, int]:
    """The (N, 3) ``points`` with each internal node (``kind`` 0) that lies outside the closed
    outward ``faces`` (T, 3), by less than ``reach``, moved past the nearest point of them, by
    ``margin``, along the direction from the node to that point; and how many moved. The mended
    triangles are chords of the wall: on a convex curve they cut inside it, and an internal node
    close to the wall there can lie between chord and wall, where the volume mesher bounded by
    the chords cannot use it. Moved towards the chord (and, at a convex edge of the chords,
    towards the edge, not along one face's normal), it goes deeper into the container; a second
    pass takes any node still outside."""
    from . import geometry

    internal = np.flatnonzero(kind != 1)
    if len(internal) == 0 or len(faces) == 0:
        return points, 0
    locator = geometry._RayLocator(points, faces, signed=False)
    surface = Wall(points, faces, np.zeros(len(faces), np.int32))
    moved, touched = points.copy(), np.zeros(len(points), dtype=bool)
    for _ in range(2):
        outside = internal[locator.winding(moved[internal]) % 2 == 0]
        if len(outside) == 0:
            break
        p = moved[outside]
        q, which = wall_projector(surface, p, reach)(p)
        near = which >= 0  # a node farther outside than reach stays (the mesh then refuses it)
        moved[outside[near]] = q[near] + margin * _unit(q[near] - p[near])
        touched[outside[near]] = True
    return moved, int(np.count_nonzero(touched))
