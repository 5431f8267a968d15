"""Relaxation of an exported node set: a soft short-range repulsion between nodes.

The packing's spheres are jammed: each touches its neighbours at exactly the spacing d and
leaves the voids of a random close packing between them, which sets the interior mesh ratio
h / (2 q) near 0.92 and leaves the Delaunay tetrahedra of the nodes uneven. A few steps of
optimal Delaunay triangulation smoothing (each internal node part of the way to the volume-
weighted mean of the circumcentres of its Delaunay tetrahedra: Chen & Xu, "Optimal Delaunay
triangulations", J. Comput. Math. 2004; Alliez et al., "Variational tetrahedral meshing",
SIGGRAPH 2005) move nodes into the voids; they also bring a few pairs closer, which a short
repulsion just under d then spreads again. ODT moves every node by the mean of its voids, so
the widest voids, which set the fill distance h, stay nearly as wide: :func:`shrink_voids` pulls
the nodes around those alone toward their centres, a few rounds, the repulsion after each; where
a void of the interior core is still wider than the fill distance asked for (a thin member, whose
nodes already sit at the repulsion's range), :func:`fill_voids` puts a node in it. The spheres
themselves are left as packed; only the written nodes move.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay, QhullError, cKDTree

from .boundary_nodes import surface_samples
from .errors import GeometryError
from .geometry import Container
from .metrics.nodes import voronoi_candidates

# Fraction of a pair's overlap (range - distance) each node of the pair takes per step.
STEP = 0.3
# Displacement of the nodes, in spacings, for their Delaunay tetrahedra (see displacement).
JITTER = 1e-6
# A neighbour list holds the pairs within (1 + _SKIN) times the range, and is rebuilt once a
# node has moved half the skin since it was built.
_SKIN = 0.3
# The wall's sample spacing for the clearance bound, and the bound's cap, in spacings.
_CLEARANCE_SAMPLES = 0.5
_CLEARANCE_CAP = 2.0
# fill_voids keeps its nodes unless the whole set's fill distance grows by more than this many
# spacings (the spread moves nodes that bound voids along the wall: the bracket at -n 3000 would
# gain 0.056 d; the two-storey tower at -n 5000 0.0001 d).
_FILL_SLACK = 0.01


def displacement(rng: np.random.Generator, spacing: float, count: int) -> np.ndarray:
    """(count, 3) a displacement of :data:`JITTER` ``spacing`` (standard normal) of the nodes,
    for their Delaunay tetrahedra only: boundary nodes on a planar wall are coplanar and
    cocircular, which makes qhull 2 to 2.5 times slower at 44k nodes, and the displacement only
    chooses among the equally valid triangulations of such groups."""
    return JITTER * spacing * rng.standard_normal((count, 3))


def delaunay(points: np.ndarray, shift: np.ndarray | None, where: object) -> np.ndarray:
    """(T, 4) the Delaunay tetrahedra of the (N, 3) ``points`` displaced by ``shift`` (N, 3)
    (None: not displaced); GeometryError naming ``where`` when qhull finds none."""
    try:
        return Delaunay(points if shift is None else points + shift).simplices
    except QhullError as exc:
        raise GeometryError(f"{where}: no Delaunay tetrahedralisation of the nodes ({exc})") from None


class Clearance:
    """A lower bound of the distance from points to the container's wall: the distance to the
    nearest of the wall's samples (about half ``spacing`` apart) less their covering radius,
    capped at :data:`_CLEARANCE_CAP` ``spacing``. A point inside that moves less than its
    clearance stays inside, so the winding test is needed only near the wall."""

    def __init__(self, container: Container, spacing: float):
        samples = surface_samples(container.wall, _CLEARANCE_SAMPLES * spacing)
        self.container = container
        self._tree = cKDTree(np.unique(samples.points, axis=0))
        self._slack = samples.resolution
        self._cap = _CLEARANCE_CAP * spacing

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(n,) the bound for the (n, 3) ``points``."""
        if len(points) == 0:
            return np.zeros(0)
        dist, _ = self._tree.query(points, distance_upper_bound=self._cap + self._slack)
        return np.minimum(dist - self._slack, self._cap)

    def move(self, x: np.ndarray, which: np.ndarray, trial: np.ndarray, budget: np.ndarray) -> None:
        """Move the inside nodes ``x[which]`` (x (n, 3), which (k,)) to ``trial`` (k, 3) where
        that stays inside, in place; ``budget`` (n,) a lower bound of each node's distance to
        the wall, lowered by each move. A move shorter than its node's budget stays inside."""
        length = np.linalg.norm(trial - x[which], axis=1)
        ok = length < budget[which]
        unsure = np.flatnonzero(~ok)
        ok[unsure] = self.container.contains(trial[unsure])
        x[which[ok]] = trial[ok]
        budget[which[ok]] -= length[ok]

    def inside_cells(self, points: np.ndarray, tets: np.ndarray, clear: np.ndarray) -> np.ndarray:
        """(T,) bool: whether the centroid of each of the (T, 4) tetrahedra on ``points`` lies
        inside, the first n of the points being inside with wall distances above ``clear``
        (n,): a centroid c lies inside where one of those vertices v has a clearance above
        2 |c - v| (the segment from v to c cannot reach the wall); the winding test decides
        the rest."""
        centroid = points[tets].mean(axis=1)
        clear = np.concatenate([clear, np.full(len(points) - len(clear), -np.inf)])
        sure = np.zeros(len(tets), bool)
        for k in range(4):
            v = tets[:, k]
            sure |= clear[v] > 2.0 * np.linalg.norm(centroid - points[v], axis=1)
        unsure = np.flatnonzero(~sure)
        sure[unsure] = self.container.contains(centroid[unsure])
        return sure


class Repulsion:
    """The pair forces of :func:`repulsion` of range ``reach``, from a neighbour list of the
    pairs within (1 + :data:`_SKIN`) ``reach`` that is rebuilt once a node has moved half the
    skin since it was built (so it holds every pair within ``reach``)."""

    def __init__(self, reach: float):
        self.reach = reach
        self._skin = _SKIN * reach
        self._built: np.ndarray | None = None
        self._moving: np.ndarray | None = None
        self._pairs = np.zeros((0, 2), np.int64)

    def _stale(self, points: np.ndarray, moving: np.ndarray) -> bool:
        if self._built is None or self._built.shape != points.shape or not np.array_equal(moving, self._moving):
            return True
        moved = points - self._built
        return float(np.max(np.einsum("ij,ij->i", moved, moved))) > (0.5 * self._skin) ** 2

    def __call__(self, points: np.ndarray, moving: np.ndarray) -> np.ndarray:
        """(N, 3) the force on each of the (N, 3) ``points`` that is ``moving`` (bool (N,)), zero
        for the others."""
        if self._stale(points, moving):
            pairs = cKDTree(points).query_pairs(self.reach + self._skin, output_type="ndarray")
            self._pairs = pairs[moving[pairs[:, 0]] | moving[pairs[:, 1]]]
            self._built, self._moving = points.copy(), moving.copy()
        return _pair_forces(points, self._pairs, self.reach, moving)


def _pair_forces(points: np.ndarray, pairs: np.ndarray, reach: float, moving: np.ndarray) -> np.ndarray:
    """(N, 3) half the overlap (reach - dist) of each of the (P, 2) ``pairs`` closer than
    ``reach`` along its direction, summed per point, zero for the points not ``moving``."""
    from . import node_kernels

    out = node_kernels.pair_forces(np.ascontiguousarray(points, dtype=np.float64), pairs, float(reach))
    out[~moving] = 0.0
    return out


def repulsion(points: np.ndarray, reach: float, moving: np.ndarray) -> np.ndarray:
    """(N, 3) sum over neighbours closer than ``reach`` of half the overlap (reach - dist)
    along the pair direction, for the points ``moving`` (bool (N,)); zero for the others."""
    return Repulsion(reach)(points, moving)


def relax(
    centres: np.ndarray, fixed: np.ndarray, reach: float, container: Container, free: np.ndarray, iterations: int,
    clearance: Clearance | None = None,
) -> np.ndarray:
    """The (n, 3) ``centres`` after ``iterations`` steps of :func:`repulsion` of range ``reach``
    against each other and the ``fixed`` (m, 3) nodes, only the ``free`` (n,) ones moving; a
    step that would take a node out of the container is not taken (it stays). ``clearance``:
    the container's :class:`Clearance` (None: made here at the spacing ``reach``)."""
    n = len(centres)
    clearance = clearance or Clearance(container, reach)
    moving = np.concatenate([free, np.zeros(len(fixed), bool)])
    x = np.concatenate([centres, fixed])
    force = Repulsion(reach)
    budget = np.zeros(n)
    budget[free] = clearance(centres[free])
    for _ in range(iterations):
        step = STEP * force(x, moving)[:n]
        moved = np.flatnonzero(np.any(step != 0.0, axis=1))
        clearance.move(x, moved, x[moved] + step[moved], budget)
    return x[:n]


def circumcentres(points: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) circumcentres and (T,) volumes of the (T, 4) tetrahedra on (N, 3) ``points``
    (a flat tetrahedron's centre is not finite)."""
    a = points[tets[:, 0]]
    b, c, e = (points[tets[:, k]] - a for k in (1, 2, 3))
    bb, cc, ee = (np.einsum("ij,ij->i", v, v) for v in (b, c, e))
    six_vol = np.einsum("ij,ij->i", b, np.cross(c, e))
    num = bb[:, None] * np.cross(c, e) + cc[:, None] * np.cross(e, b) + ee[:, None] * np.cross(b, c)
    with np.errstate(divide="ignore", invalid="ignore"):
        return a + num / (2.0 * six_vol)[:, None], np.abs(six_vol) / 6.0


def odt_smooth(
    centres: np.ndarray, fixed: np.ndarray, container: Container, iterations: int, omega: float,
    shift: np.ndarray | None = None, tets: np.ndarray | None = None, clearance: Clearance | None = None,
    triangulations: int | None = None,
) -> np.ndarray:
    """The (n, 3) ``centres`` after ``iterations`` ODT steps against the ``fixed`` (m, 3)
    nodes: each moves the fraction ``omega`` of the way to the volume-weighted mean of the
    circumcentres of its Delaunay tetrahedra (those whose centroid lies inside the container);
    a step that would take a node out of the container is not taken.

    shift: (n + m, 3) the nodes' :func:`displacement` for their tetrahedra (None: none);
    circumcentres and volumes are those of the nodes themselves. tets: (T, 4) the Delaunay
    tetrahedra of the nodes as given (displaced by ``shift``), for the first step.
    clearance: the container's :class:`Clearance` (None: made here). triangulations: the
    first this many steps tetrahedralise the nodes anew, the later ones keep the last
    tetrahedra (and their choice of cells inside); None: every step."""
    n = len(centres)
    x = centres.copy()
    if n == 0 or iterations == 0:
        return x
    if clearance is None:
        clearance = Clearance(container, float(np.median(cKDTree(centres).query(centres, k=2)[0][:, 1]))
                              if n > 1 else 1.0)
    budget = clearance(x)
    cells = tets
    for k in range(iterations):
        p = np.concatenate([x, fixed])
        if triangulations is None or k < triangulations or cells is None:
            if k > 0 or cells is None:
                cells = delaunay(p, shift, container.source)
            cells = cells[clearance.inside_cells(p, cells, budget)]
        cc, vol = circumcentres(p, cells)
        flat = ~np.all(np.isfinite(cc), axis=1) | (vol <= 0.0)  # no centre: no pull
        cc[flat], vol[flat] = 0.0, 0.0
        idx = cells.ravel()
        den = np.bincount(idx, np.repeat(vol, 4), len(p))[:n]
        num = np.stack([np.bincount(idx, np.repeat(vol * cc[:, d], 4), len(p))[:n] for d in range(3)], axis=1)
        has = np.flatnonzero(den > 0)
        clearance.move(x, has, x[has] + omega * (num[has] / den[has, None] - x[has]), budget)
    return x


def _void_pull(points: np.ndarray, tets: np.ndarray, n: int, limit: float, omega: float, cap: float,
               clear: np.ndarray, container: Container) -> np.ndarray:
    """(n, 3) the move of each of the first n of the (N, 3) ``points`` toward the centres of the
    empty balls wider than ``limit`` (circumcentres of the (T, 4) Delaunay ``tets`` inside the
    container) it bounds: ``omega`` times the excess radius per ball, summed, at most ``cap``
    long. ``clear`` (n,): the nodes' clearances; a centre lies inside where one of its vertices
    has a clearance above the ball's radius, else by the container's test."""
    cc, _ = circumcentres(points, tets)
    radius = np.linalg.norm(cc - points[tets[:, 0]], axis=1)
    wide = np.flatnonzero(np.isfinite(radius) & (radius > limit))
    tets, cc, radius = tets[wide], cc[wide], radius[wide]
    clear = np.concatenate([clear, np.full(len(points) - n, -np.inf)])
    sure = np.any(clear[tets] > radius[:, None], axis=1)
    unsure = np.flatnonzero(~sure)
    sure[unsure] = container.contains(cc[unsure])
    tets, cc, excess = tets[sure], cc[sure], omega * (radius[sure] - limit)
    move = np.zeros((len(points), 3))
    for k in range(4):
        v = tets[:, k]
        towards = cc - points[v]
        towards *= (excess / np.linalg.norm(towards, axis=1))[:, None]
        for d in range(3):
            move[:, d] += np.bincount(v, towards[:, d], len(points))
    move = move[:n]
    length = np.linalg.norm(move, axis=1)
    long = length > cap
    move[long] *= (cap / length[long])[:, None]
    return move


def shrink_voids(
    centres: np.ndarray, fixed: np.ndarray, container: Container, spacing: float, rounds: int, limit: float,
    omega: float, cap: float, reach: float, iterations: int, rng: np.random.Generator,
    clearance: Clearance | None = None, every: int = 1,
) -> np.ndarray:
    """The (n, 3) ``centres`` after ``rounds`` rounds that shrink the widest voids against the
    ``fixed`` (m, 3) nodes: every internal vertex of a Delaunay tetrahedron whose empty ball
    (circumsphere, centre inside the container) is wider than ``limit`` ``spacing`` moves
    toward the ball's centre by ``omega`` times the excess (summed over its balls, at most
    ``cap`` ``spacing`` a round), then ``iterations`` steps of :func:`relax` at range ``reach``
    spread the nodes the moves brought closer. The largest void of a relaxed packing sets the
    fill distance h; the ODT steps reach voids on average, these the widest ones alone. Moves
    that would leave the container are not taken. Every ``every``-th round (the first
    included) tetrahedralises the nodes anew, displaced by a :func:`displacement` drawn from
    ``rng``; the rounds between keep those tetrahedra and measure their balls on the nodes as
    they are (the moves are under a tenth of the spacing)."""
    n = len(centres)
    x = centres.copy()
    if n == 0:
        return x
    clearance = clearance or Clearance(container, spacing)
    free = np.ones(n, bool)
    for r in range(rounds):
        p = np.concatenate([x, fixed])
        if r % every == 0:
            tets = delaunay(p, displacement(rng, spacing, len(p)), container.source)
        budget = clearance(x)
        move = _void_pull(p, tets, n, limit * spacing, omega, cap * spacing, budget, container)
        moved = np.flatnonzero(np.any(move != 0.0, axis=1))
        if len(moved) == 0:
            break
        clearance.move(x, moved, x[moved] + move[moved], budget)
        x = relax(x, fixed, reach, container, free, iterations, clearance)
    return x


def fill_voids(
    centres: np.ndarray, fixed: np.ndarray, container: Container, spacing: float, core, reach: float,
    clearance: Clearance | None = None, *, limit: float, rounds: int, around: float, iterations: int, floor: float,
) -> tuple[np.ndarray, int]:
    """The (n + k, 3) ``centres`` with k nodes added so that no void of the interior ``core``
    (:class:`packmesh.metrics.nodes.InteriorCore`) is wider than ``limit`` ``spacing``, and k.
    A round puts a node at the centre of each such empty ball, the widest first and one per
    void (a centre within half a spacing of a chosen one is the same void), then spreads the
    centres within ``around`` spacings of the new nodes by ``iterations`` steps of
    :func:`relax` at range ``reach`` (which can open a void beside, for the next round). The
    void rounds narrow the widest voids by pulling their nodes in, which a region whose nodes
    already sit at the spread's range undoes; a node more fills it. The ``centres`` as given and
    0 unless, within ``rounds`` rounds, the core's voids all get that narrow, no centre comes
    closer to another or to a ``fixed`` (m, 3) node than in the given set (or than ``floor`` spacings, or
    for the fixed nodes than they come to each other, where that is less: the whole set's
    separation stays) and no point of the container (its Voronoi vertices and wall
    samples, against the fixed nodes as well) gets farther from every node (by more than
    :data:`_FILL_SLACK` spacings: the spread moves the nodes near the wall too)."""
    x = centres
    clearance = clearance or Clearance(container, spacing)
    for done in range(rounds + 1):
        where, radius = core.voids(x, container, limit * spacing)
        if len(where) == 0:
            break
        if done == rounds:
            return centres, 0
        chosen: list[int] = []
        for k in np.argsort(-radius, kind="stable"):
            if all(np.linalg.norm(where[k] - where[c]) > 0.5 * spacing for c in chosen):
                chosen.append(int(k))
        new = where[chosen]
        x = np.concatenate([x, new])
        free = np.zeros(len(x), bool)
        free[np.unique(np.concatenate(cKDTree(x).query_ball_point(new, around * spacing)))] = True
        x = relax(x, fixed, reach, container, free, iterations, clearance)
    if len(x) == len(centres):
        return x, 0
    before, after = (_spread(c, fixed, container, core) for c in (centres, x))
    least = floor * spacing
    # against the fixed nodes: as close as they come to each other, where that is closer still
    among = float(cKDTree(fixed).query(fixed, k=2)[0][:, 1].min()) if len(fixed) > 1 else least
    closer = after[0] < min(before[0], least) or after[1] < min(before[1], least, among)
    if closer or after[2] > before[2] + _FILL_SLACK * spacing:
        return centres, 0
    return x, len(x) - len(centres)


def _spread(centres: np.ndarray, fixed: np.ndarray, container: Container, core) -> tuple[float, float, float]:
    """The closest pair of the (n, 3) ``centres``, the closest of a centre to the ``fixed``
    (m, 3) nodes, and the fill distance of both over the container (the largest distance from
    a Voronoi vertex inside it, or from a wall sample of ``core``, to the nearest node)."""
    points = np.concatenate([centres, fixed])
    candidates = np.concatenate([voronoi_candidates(points, container), core.tree.data])
    return (float(cKDTree(centres).query(centres, k=2)[0][:, 1].min()),
            float(cKDTree(fixed).query(centres)[0].min()) if len(fixed) else np.inf,
            float(cKDTree(points).query(candidates)[0].max()))
