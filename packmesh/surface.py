"""Validation of a triangulated wall before packmesh trusts it: closed, manifold, oriented,
free of self-intersections and overlapping shells.

:func:`validate` takes the raw triangles of an STL / ``.msh`` file or of gmsh's reference mesh
of a CAD model and returns them cleaned and oriented (every shell consistent by propagation
across shared edges, outer shells outward and cavities inward by nesting), with the named
repairs it made. Anything it cannot heal is refused with a :class:`GeometryError` that names
the file and the defect. Pure NumPy / SciPy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .errors import GeometryError

# Vertices closer than this share of the bounding-box diagonal are one vertex.
_MERGE_TOLERANCE = 1e-9
# Relative tolerance of the orientation predicates in the intersection test (of the product
# of the edge lengths involved): only crossings clearer than this count.
_INTERSECT_EPS = 1e-9


@dataclass(frozen=True)
class CleanSurface:
    """A validated wall: vertices (V, 3) float64; triangles (T, 3) int64, counter-clockwise seen
    from outside the container; surface (T,) int32 entity tag of each triangle; shells (T,)
    int64 connected shell of each triangle; repairs: what was changed, one phrase each."""

    vertices: np.ndarray
    triangles: np.ndarray
    surface: np.ndarray
    shells: np.ndarray
    repairs: tuple[str, ...]


def _plural(count: int, word: str) -> str:
    return f"{count} {word}" + ("" if count == 1 else "s")


def close_representatives(vertices: np.ndarray, tol: float) -> np.ndarray:
    """(V,) int64 the lowest index of each vertex's cluster of the (V, 3) ``vertices``: those
    joined by chains of pairs closer than ``tol`` (each vertex its own where none is)."""
    n = len(vertices)
    pairs = cKDTree(vertices).query_pairs(tol, output_type="ndarray") if tol > 0 else np.zeros((0, 2), int)
    if len(pairs) == 0:
        return np.arange(n, dtype=np.int64)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    first = np.full(label.max() + 1, n, dtype=np.int64)
    np.minimum.at(first, label, np.arange(n))
    return first[label]


def merge_close_vertices(vertices: np.ndarray, triangles: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Merge vertices closer than ``tol`` (each cluster to its lowest index).

    Returns (vertices (V', 3), triangles (T, 3) re-indexed, number of vertices removed); unused
    vertices are dropped.
    """
    representative = close_representatives(vertices, tol)
    removed = len(vertices) - len(np.unique(representative))
    used, inverse = np.unique(representative[triangles], return_inverse=True)
    return vertices[used], inverse.reshape(-1, 3).astype(np.int64), int(removed)


def row_keys(rows: np.ndarray, base: int) -> np.ndarray | None:
    """(k,) one int64 per row of the (k, c) non-negative integer ``rows`` (entries below ``base``)
    in the rows' lexicographic order, so that ``np.unique`` of the keys sorts as ``np.unique(rows,
    axis=0)`` does, at the cost of a sort of numbers instead of records; None where base**c does
    not fit in an int64."""
    base = max(int(base), 1)
    if base ** rows.shape[1] >= 2**63:
        return None
    key = np.zeros(len(rows), dtype=np.int64)
    for column in rows.T:
        key = key * base + column
    return key


def _edges(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Directed half-edges of the (T, 3) triangles: (3T, 2) vertex pairs, (3T,) owner triangle,
    (3T,) undirected edge id."""
    half = triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    owner = np.repeat(np.arange(len(triangles)), 3)
    ends = np.sort(half, axis=1)
    key = row_keys(ends, int(triangles.max(initial=0)) + 1)
    _, edge_id = np.unique(ends, axis=0, return_inverse=True) if key is None else np.unique(key, return_inverse=True)
    return half, owner, edge_id.reshape(-1)


def _fan_components(triangles: np.ndarray, half: np.ndarray, owner: np.ndarray, edge_id: np.ndarray,
                    n_vertices: int) -> np.ndarray:
    """(V,) number of separate triangle fans around each vertex of a surface whose edges all have
    two triangles (1 for a manifold vertex)."""
    t = len(triangles)
    # corner k of triangle i is node 3 i + k; an edge joins the corners at its two ends
    order = np.argsort(edge_id, kind="stable")
    a, b = order[0::2], order[1::2]  # the two half-edges of every edge
    ta, tb = owner[a], owner[b]
    rows, cols = [], []
    for end in (0, 1):
        va = half[a, end]
        ka = np.argmax(triangles[ta] == va[:, None], axis=1)
        kb = np.argmax(triangles[tb] == va[:, None], axis=1)
        rows.append(3 * ta + ka)
        cols.append(3 * tb + kb)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(3 * t, 3 * t))
    _, label = connected_components(graph, directed=False)
    vertex = triangles.reshape(-1)
    # one (vertex, fan) pair per distinct fan at each vertex
    pairs = np.stack([vertex, label], axis=1).astype(np.int64)
    base = int(pairs.max(initial=0)) + 1
    key = row_keys(pairs, base)
    fan_vertex = np.unique(pairs, axis=0)[:, 0] if key is None else np.unique(key) // base
    return np.bincount(fan_vertex, minlength=n_vertices)


def _orient_shells(triangles: np.ndarray, half: np.ndarray, owner: np.ndarray, edge_id: np.ndarray,
                   where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Make every connected shell consistently oriented by propagation across shared edges.

    Each triangle gets two states (kept, flipped); an edge whose two triangles run it the same
    way joins opposite states, else equal states. A shell is orientable when a triangle's two
    states fall in different components; the state in the component of the shell's first
    triangle's "kept" state is the orientation. Returns (triangles, shell (T,), flipped (T,) bool).
    """
    t = len(triangles)
    order = np.argsort(edge_id, kind="stable")
    a, b = order[0::2], order[1::2]
    ta, tb = owner[a], owner[b]
    same = half[a, 0] == half[b, 0]  # both run the edge the same way: one of them must flip
    rows = np.concatenate([ta, ta + t])
    cols = np.concatenate([np.where(same, tb + t, tb), np.where(same, tb, tb + t)])
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(2 * t, 2 * t))
    _, state = connected_components(graph, directed=False)
    if np.any(state[:t] == state[t:]):
        raise GeometryError(f"{where}: the surface is not orientable (a one-sided surface such as a Moebius band)")
    shell_graph = coo_matrix((np.ones(len(ta)), (ta, tb)), shape=(t, t))
    _, shell = connected_components(shell_graph, directed=False)
    root = np.full(shell.max() + 1, t, dtype=np.int64)
    np.minimum.at(root, shell, np.arange(t))
    flip = state[:t] != state[root[shell]]
    out = triangles.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out, shell.astype(np.int64), flip


def shell_volumes(vertices: np.ndarray, triangles: np.ndarray, shell: np.ndarray) -> np.ndarray:
    """(S,) signed volume of every shell, summed about the shell's own centroid so that a shell
    far from the origin loses no precision."""
    n_shell = int(shell.max()) + 1 if len(shell) else 0
    c = vertices[triangles]
    centre = np.zeros((n_shell, 3))
    for k in range(3):
        centre[:, k] = np.bincount(shell, weights=c[:, :, k].mean(1), minlength=n_shell)
    centre /= np.maximum(np.bincount(shell, minlength=n_shell), 1)[:, None]
    c = c - centre[shell][:, None, :]
    six = np.einsum("ij,ij->i", c[:, 0], np.cross(c[:, 1], c[:, 2]))
    return np.bincount(shell, weights=six, minlength=n_shell) / 6.0


def _nesting_depth(vertices: np.ndarray, triangles: np.ndarray, shell: np.ndarray, where: str) -> np.ndarray:
    """(S,) how many other shells enclose each shell, by a crossing-parity test of every vertex
    of every shell against each other shell. A shell with some vertices inside another and some
    outside overlaps it: GeometryError."""
    from .geometry import _RayLocator  # geometry imports this module

    n_shell = int(shell.max()) + 1
    depth = np.zeros(n_shell, dtype=np.int64)
    if n_shell == 1:
        return depth
    vertex_shell = np.zeros(len(vertices), dtype=np.int64)
    vertex_shell[triangles.reshape(-1)] = np.repeat(shell, 3)
    for s in range(n_shell):
        inside = _RayLocator(vertices, triangles[shell == s], signed=False).winding(vertices) % 2 == 1
        other = vertex_shell != s
        share = np.bincount(vertex_shell[other], weights=inside[other], minlength=n_shell)
        total = np.bincount(vertex_shell[other], minlength=n_shell)
        mixed = (share > 0) & (share < total)
        if mixed.any():
            raise GeometryError(f"{where}: shells that overlap each other (shell {int(np.argmax(mixed)) + 1} is partly "
                                f"inside shell {s + 1} of {n_shell})")
        depth += (total > 0) & (share == total)
    return depth


def _expand(count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For counts (K,): the owner (sum,) of each of count[k] slots and the slot's rank in it."""
    owner = np.repeat(np.arange(len(count)), count)
    return owner, np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)


def _triangle_cells(c: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Cells of size ``h`` near the triangles c (T, 3, 3): (triangle (C,), cell key (C,)).

    Each triangle is projected along its normal's largest axis and rasterised strip by strip
    (the v range of its part in each u strip); each grid column it meets gets the cells between
    the lowest and highest point of the triangle's plane over the column. A superset of the
    cells the triangle meets, and about area / h^2 + perimeter / h of them, however it lies.
    """
    normal = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    w_axis = np.argmax(np.abs(normal), axis=1)
    uv_axes = np.array([[1, 2], [2, 0], [0, 1]])[w_axis]
    rows = np.arange(len(c))
    uv = np.stack([c[rows[:, None], :, uv_axes[:, k : k + 1]].reshape(-1, 3) for k in range(2)], axis=2)
    w = c[rows[:, None], np.arange(3)[None, :], w_axis[:, None]]
    # strips of the u axis, then in each strip the v range of the triangle's part in it
    ulo = np.floor(uv[:, :, 0].min(1) / h).astype(np.int64)
    tri, off = _expand(np.floor(uv[:, :, 0].max(1) / h).astype(np.int64) - ulo + 1)
    s0 = (ulo[tri] + off) * h
    s1 = s0 + h
    p = uv[tri]
    vmin = np.full(len(tri), np.inf)
    vmax = np.full(len(tri), -np.inf)
    for k in range(3):
        a, b = p[:, k], p[:, (k + 1) % 3]
        du = b[:, 0] - a[:, 0]
        safe = np.where(du == 0.0, 1.0, du)
        t0 = np.where(du == 0.0, 0.0, (s0 - a[:, 0]) / safe)
        t1 = np.where(du == 0.0, 1.0, (s1 - a[:, 0]) / safe)
        lo_t = np.clip(np.minimum(t0, t1), 0.0, 1.0)
        hi_t = np.clip(np.maximum(t0, t1), 0.0, 1.0)
        inside = (np.maximum(a[:, 0], b[:, 0]) >= s0) & (np.minimum(a[:, 0], b[:, 0]) <= s1)
        for tt in (lo_t, hi_t):
            v = a[:, 1] + tt * (b[:, 1] - a[:, 1])
            vmin = np.where(inside, np.minimum(vmin, v), vmin)
            vmax = np.where(inside, np.maximum(vmax, v), vmax)
    ok = vmin <= vmax
    tri, strip, vmin, vmax = tri[ok], (ulo[tri] + off)[ok], vmin[ok], vmax[ok]
    vlo = np.floor(vmin / h).astype(np.int64)
    owner, rank = _expand(np.floor(vmax / h).astype(np.int64) - vlo + 1)
    tri = tri[owner]
    col = np.stack([strip[owner], vlo[owner] + rank], axis=1)
    # the plane's height over the column, clipped to the triangle's own height range
    nt = normal[tri]
    nu = np.take_along_axis(nt, uv_axes[tri, 0:1], 1)[:, 0]
    nv = np.take_along_axis(nt, uv_axes[tri, 1:2], 1)[:, 0]
    nw = np.take_along_axis(nt, w_axis[tri, None], 1)[:, 0]
    flat = np.abs(nw) > 0
    nw = np.where(flat, nw, 1.0)
    u0, v0, w0 = uv[tri, 0, 0], uv[tri, 0, 1], w[tri, 0]
    heights = []
    for du in (0.0, h):
        for dv in (0.0, h):
            cu, cv = col[:, 0] * h + du, col[:, 1] * h + dv
            heights.append(w0 - (nu * (cu - u0) + nv * (cv - v0)) / nw)
    heights = np.stack(heights, axis=1)
    wmin, wmax = w[tri].min(1), w[tri].max(1)
    lo_w = np.where(flat, np.clip(heights.min(1), wmin, wmax), wmin)
    hi_w = np.where(flat, np.clip(heights.max(1), wmin, wmax), wmax)
    klo = np.floor(lo_w / h).astype(np.int64)
    nk = np.floor(hi_w / h).astype(np.int64) - klo + 1
    owner, rank = _expand(nk)
    tri = tri[owner]
    cell = np.zeros((len(owner), 3), dtype=np.int64)
    r = np.arange(len(owner))
    cell[r, uv_axes[tri, 0]] = col[owner, 0]
    cell[r, uv_axes[tri, 1]] = col[owner, 1]
    cell[r, w_axis[tri]] = klo[owner] + rank
    m = (1 << 21) - 1
    key = ((cell[:, 0] & m) << 42) | ((cell[:, 1] & m) << 21) | (cell[:, 2] & m)
    return tri, key


def _candidate_pairs(c: np.ndarray) -> np.ndarray:
    """(P, 2) pairs i < j of the triangles c (T, 3, 3) that share a grid cell (see
    :func:`_triangle_cells`) and whose bounding boxes overlap. The cell is twice the median triangle
    size, so that a cell holds a few triangles and the search is about O(T log T)."""
    t = len(c)
    if t < 2:
        return np.zeros((0, 2), dtype=np.int64)
    c = c - c.reshape(-1, 3).min(0)
    lo, hi = c.min(1), c.max(1)
    span = float(np.max(hi.max(0)))
    h = max(2.0 * float(np.median(np.max(hi - lo, axis=1))), span * 1e-5, 1e-300)
    tri, key = _triangle_cells(c, h)
    order = np.argsort(key, kind="stable")
    key, tri = key[order], tri[order]
    end = np.searchsorted(key, key, side="right")
    after = end - np.arange(len(key)) - 1  # members after this one in its cell
    i, rank = _expand(after)
    j = i + 1 + rank
    a, b = np.minimum(tri[i], tri[j]), np.maximum(tri[i], tri[j])
    pair = np.unique(a[a != b] * t + b[a != b])
    pair = np.stack([pair // t, pair % t], axis=1)
    keep = np.all(lo[pair[:, 0]] <= hi[pair[:, 1]], axis=1) & np.all(lo[pair[:, 1]] <= hi[pair[:, 0]], axis=1)
    return pair[keep]


def _orient3d(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(P,) signed volume (times 6) of tetrahedra (a, b, c, d), all (P, 3)."""
    return np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a))


def _segment_crosses_triangle(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray,
                              eps: np.ndarray) -> np.ndarray:
    """(P,) whether segment pq properly crosses triangle abc (all (P, 3)): its ends clearly on
    either side of the plane and the crossing clearly inside; ``eps`` (P,) is the margin a
    signed volume must clear."""
    sp, sq = _orient3d(a, b, c, p), _orient3d(a, b, c, q)
    straddle = ((sp > eps) & (sq < -eps)) | ((sp < -eps) & (sq > eps))
    e = np.stack([_orient3d(p, q, a, b), _orient3d(p, q, b, c), _orient3d(p, q, c, a)], axis=1)
    inside = np.all(e > eps[:, None], axis=1) | np.all(e < -eps[:, None], axis=1)
    return straddle & inside


def _coplanar_overlap(t1: np.ndarray, t2: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(P,) whether coplanar triangles t1, t2 ((P, 3, 3)) overlap (an edge of one properly
    crosses an edge of the other, or a vertex of one lies clearly inside the other), in the
    projection that drops the normal's largest component."""
    axis = np.argmax(np.abs(normal), axis=1)
    keep = np.array([[1, 2], [0, 2], [0, 1]])[axis]
    rows = np.arange(len(t1))[:, None, None]
    a = t1[rows, np.arange(3)[None, :, None], keep[:, None, :]]
    b = t2[rows, np.arange(3)[None, :, None], keep[:, None, :]]
    scale = np.max(np.abs(np.concatenate([a, b], axis=1) - a.mean(1, keepdims=True)), axis=(1, 2)) ** 2
    eps = _INTERSECT_EPS * scale

    def cross2(o, u, v):
        return (u[:, 0] - o[:, 0]) * (v[:, 1] - o[:, 1]) - (u[:, 1] - o[:, 1]) * (v[:, 0] - o[:, 0])

    def apart(x, y):
        return ((x > eps) & (y < -eps)) | ((x < -eps) & (y > eps))

    hit = np.zeros(len(t1), dtype=bool)
    for i in range(3):
        p, q = a[:, i], a[:, (i + 1) % 3]
        for j in range(3):
            r, s = b[:, j], b[:, (j + 1) % 3]
            hit |= apart(cross2(p, q, r), cross2(p, q, s)) & apart(cross2(r, s, p), cross2(r, s, q))

    def inside(pt, tri):
        s = np.stack([cross2(tri[:, k], tri[:, (k + 1) % 3], pt) for k in range(3)], axis=1)
        return np.all(s > eps[:, None], axis=1) | np.all(s < -eps[:, None], axis=1)

    for k in range(3):
        hit |= inside(a[:, k], b) | inside(b[:, k], a)
    return hit


def intersecting_pairs(vertices: np.ndarray, triangles: np.ndarray, chunk: int = 500_000) -> np.ndarray:
    """(P, 2) pairs of triangles that share no vertex and properly cross each other.

    Touching (a vertex on another triangle, as at the T-junctions and slivers of exported CAD
    meshes) does not count: it changes no inside test. Broad phase: the triangles' bounding boxes on a uniform grid
    (:func:`_candidate_pairs`), about O(T log T); narrow phase: a non-coplanar pair crosses exactly
    when an edge of one crosses the other, a coplanar pair when their projections overlap.
    """
    c = vertices[triangles]
    pairs = _candidate_pairs(c)
    if len(pairs):
        share = np.zeros(len(pairs), dtype=bool)
        for i in range(3):
            for j in range(3):
                share |= triangles[pairs[:, 0], i] == triangles[pairs[:, 1], j]
        pairs = pairs[~share]
    found = []
    normal = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    size = np.max(np.linalg.norm(c - c.mean(1, keepdims=True), axis=2), axis=1)
    for lo in range(0, len(pairs), chunk):
        p = pairs[lo: lo + chunk]
        t1, t2 = c[p[:, 0]], c[p[:, 1]]
        eps = _INTERSECT_EPS * (size[p[:, 0]] + size[p[:, 1]]) ** 3
        hit = np.zeros(len(p), dtype=bool)
        for x, y in ((t1, t2), (t2, t1)):
            for k in range(3):
                hit |= _segment_crosses_triangle(x[:, k], x[:, (k + 1) % 3], y[:, 0], y[:, 1], y[:, 2], eps)
        # coplanar: every vertex of t2 on t1's plane
        n1 = normal[p[:, 0]]
        dist = np.stack([_orient3d(t1[:, 0], t1[:, 1], t1[:, 2], t2[:, k]) for k in range(3)], axis=1)
        flat = np.all(np.abs(dist) <= eps[:, None], axis=1) & ~hit
        if flat.any():
            idx = np.flatnonzero(flat)
            hit[idx] = _coplanar_overlap(t1[idx], t2[idx], n1[idx])
        found.append(p[hit])
    return np.concatenate(found) if found else np.zeros((0, 2), dtype=np.int64)


def _closed_manifold_edges(triangles: np.ndarray, n_vertices: int,
                           where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The half-edges of :func:`_edges` for the (T, 3) ``triangles``; raises GeometryError unless
    every edge has exactly two triangles and the triangles around every vertex form one fan."""
    half, owner, edge_id = _edges(triangles)
    count = np.bincount(edge_id)
    if np.any(count == 1):
        raise GeometryError(f"{where}: the surface is not closed ({_plural(int(np.sum(count == 1)), 'open edge')}), "
                            "so it bounds no volume")
    if np.any(count > 2):
        raise GeometryError(f"{where}: the surface is not manifold ({_plural(int(np.sum(count > 2)), 'edge')} "
                            "shared by more than two triangles)")
    fans = _fan_components(triangles, half, owner, edge_id, n_vertices)
    if np.any(fans > 1):
        raise GeometryError(f"{where}: the surface is not manifold ({_plural(int(np.sum(fans > 1)), 'vertex')} "
                            "where separate parts of the surface touch)".replace("vertexs", "vertices"))
    return half, owner, edge_id


def _refuse_intersections(vertices: np.ndarray, triangles: np.ndarray, shell: np.ndarray, where: str) -> None:
    """Raise GeometryError if two of the (T, 3) ``triangles`` intersect (``shell``: (T,) shell ids)."""
    hits = intersecting_pairs(vertices, triangles)
    if len(hits):
        cross = np.count_nonzero(shell[hits[:, 0]] != shell[hits[:, 1]])
        what = "shells that overlap or intersect each other" if cross else "a surface that intersects itself"
        x = vertices[triangles[hits[0, 0]]].mean(0)
        raise GeometryError(f"{where}: {what} ({_plural(len(hits), 'intersecting triangle pair')}, "
                            f"e.g. near ({x[0]:.4g}, {x[1]:.4g}, {x[2]:.4g}))")


def validate(vertices: np.ndarray, triangles: np.ndarray, surface: np.ndarray | None, where: str,
             check_intersections: bool = True) -> CleanSurface:
    """Check, heal and orient a triangulated wall.

    Args:
        vertices: (V, 3) coordinates.
        triangles: (T, 3) vertex indices.
        surface: (T,) entity tag of each triangle (None: all 0).
        where: the file name, for messages.
        check_intersections: run the self-intersection test (the costliest check).

    Repairs: merging duplicate vertices, removing degenerate (repeated-vertex) and duplicated
    triangles, re-orienting inward triangles, orienting shells by nesting. Refusals
    (GeometryError): no triangles, non-finite coordinates, open or non-manifold edges,
    non-manifold vertices, non-orientable shells, self-intersections or intersecting shells,
    no enclosed volume.
    """
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    surface = np.zeros(len(triangles), np.int32) if surface is None else np.asarray(surface, np.int32).reshape(-1)
    repairs: list[str] = []
    if len(triangles) == 0:
        raise GeometryError(f"{where}: no closed volume (no surface triangles)")
    if np.any(triangles < 0) or np.any(triangles >= len(vertices)):
        raise GeometryError(f"{where}: triangles refer to vertices that do not exist")
    used = np.unique(triangles)
    if not np.all(np.isfinite(vertices[used])):
        bad = int(np.count_nonzero(~np.all(np.isfinite(vertices[used]), axis=1)))
        raise GeometryError(f"{where}: {_plural(bad, 'vertex')} with NaN or infinite coordinates".replace(
            "vertexs", "vertices"))
    vertices, triangles = vertices[used], np.searchsorted(used, triangles)
    lo, hi = vertices.min(0), vertices.max(0)
    diag = float(np.linalg.norm(hi - lo))
    if not diag > 0:
        raise GeometryError(f"{where}: all vertices coincide, so the surface encloses no volume")
    vertices, triangles, merged = merge_close_vertices(vertices, triangles, _MERGE_TOLERANCE * diag)
    if merged:
        repairs.append(f"merged {_plural(merged, 'duplicate vertex')}".replace("vertexs", "vertices"))
    degenerate = (triangles[:, 0] == triangles[:, 1]) | (triangles[:, 1] == triangles[:, 2]) | (
        triangles[:, 2] == triangles[:, 0])
    if degenerate.any():
        triangles, surface = triangles[~degenerate], surface[~degenerate]
        repairs.append(f"removed {_plural(int(degenerate.sum()), 'degenerate triangle')}")
    if len(triangles) == 0:
        raise GeometryError(f"{where}: no closed volume (every triangle is degenerate)")
    corners = np.sort(triangles, axis=1)
    key = row_keys(corners, len(vertices))
    _, first = np.unique(corners, axis=0, return_index=True) if key is None else np.unique(key, return_index=True)
    if len(first) < len(triangles):
        keep = np.sort(first)
        repairs.append(f"removed {_plural(len(triangles) - len(keep), 'duplicated triangle')} "
                       "(a duplicated shell or face)")
        triangles, surface = triangles[keep], surface[keep]
    half, owner, edge_id = _closed_manifold_edges(triangles, len(vertices), where)
    triangles, shell, flipped = _orient_shells(triangles, half, owner, edge_id, where)
    vol = shell_volumes(vertices, triangles, shell)
    if np.any(np.abs(vol) <= 1e-12 * diag**3):
        raise GeometryError(f"{where}: a closed shell encloses no volume (it is flat)")
    depth = _nesting_depth(vertices, triangles, shell, where)
    if check_intersections:
        _refuse_intersections(vertices, triangles, shell, where)
    # outer shells outward (positive volume), cavities inward, islands in cavities outward
    flip_shell = np.sign(vol) != np.where(depth % 2 == 0, 1.0, -1.0)
    flip = flip_shell[shell]
    triangles[flip] = triangles[flip][:, [0, 2, 1]]
    reversed_ = int(np.count_nonzero(flipped ^ flip))
    if reversed_:
        repairs.append(f"re-oriented {_plural(reversed_, 'triangle')} (outer shells outward, cavities inward)")
    if not np.abs(vol).dot(np.where(depth % 2 == 0, 1.0, -1.0)) > 0:
        raise GeometryError(f"{where}: the surface encloses no volume")
    return CleanSurface(vertices, triangles, surface, shell, tuple(repairs))


# Largest relative difference between OpenCASCADE's volume of a solid and the volume its
# reference mesh encloses: the faceting error of curved walls is about 0.3 % (geometry.py).
_VOLUME_AGREEMENT = 0.02


def check_volume_agrees(occ_volume: float, mesh_volume: float, where: str) -> None:
    """Refuse a CAD solid whose meshed wall does not enclose OpenCASCADE's volume (faces that do
    not bound the solid, such as a shell sewn from separate faces with gaps)."""
    if not abs(mesh_volume - occ_volume) <= _VOLUME_AGREEMENT * abs(occ_volume):
        raise GeometryError(f"{where}: the faces do not bound the solid (OpenCASCADE volume {occ_volume:.6g}, "
                            f"volume inside the meshed faces {mesh_volume:.6g})")
