"""Internal spheres against each other and against the fixed boundary spheres.

With outward normals at the boundary centres and a point-in-container test the wall is
one-sided: a centre outside the container (the paper's symmetric push would drive it further
out) is pushed back along the inward normal of each boundary sphere it is behind, to the
touching depth. Only centres behind some boundary sphere's tangent plane are tested, so the
test runs on few points; concave edges, where interior points lie behind tangent planes, are
handled correctly because the test is exact.

In a periodic box (``walls.box``) there are no boundary spheres: the pair offsets are minimum
images, and the centres are wrapped into the box at every list build.

With a smooth wall (``walls.T``, :mod:`.smooth_wall`) there are no boundary spheres either: the
spheres meet the container's triangles themselves, and the candidates for the inside test are
the spheres whose centre is closer to the wall than their diameter.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from . import forces, smooth_wall
from .forces import Walls
from .neighbours import cell_order, wrap
from .state import SphereState
from .verlet import VerletLists

# A cluster of overlapping spheres with less than this share of all (by volume) does not span
# the packing; if it still holds an overlap above tolerance it is a plug (OverlapSystem.plugs).
_PLUG_SHARE = 0.5
# Every this many list builds the spheres are first re-sorted in cell order: the seeds' order
# decays as the packing rearranges (on a million-sphere state, re-sorting makes the FIRE
# iteration about 6 % faster); the sort costs a tenth of a build.
_SORT_EVERY = 4
_EMPTY = np.zeros(0, dtype=np.intp)
# With a smooth wall, the centres closer to it than this many radii are tested for being outside:
# a FIRE chunk moves a sphere at most 0.75 of its radius (its step cap times the chunk length),
# and the paper's relaxation by its overlaps, far less than its radius.
_NEAR_WALL = 0.9


def make_walls(b: np.ndarray, rb: np.ndarray, nb: np.ndarray | None, box: np.ndarray | None = None,
               smooth: np.ndarray | None = None) -> Walls:
    """The (m, 3) boundary centres, (m,) radii and (m, 3) outward normals (or None) as the
    kernels read them, the (3,) edges of a periodic box (or None), and the (t, 3, 3) corners
    of a smooth wall's triangles (or None)."""
    B = np.ascontiguousarray(np.asarray(b, dtype=np.float64).reshape(-1, 3).T)
    NB = np.zeros((3, 0)) if nb is None else np.ascontiguousarray(np.asarray(nb, dtype=np.float64).T)
    L = np.zeros(0) if box is None else np.ascontiguousarray(box, dtype=np.float64).reshape(3)
    T = np.zeros((0, 3, 3)) if smooth is None else np.asarray(smooth, dtype=np.float64).reshape(-1, 3, 3)
    if len(T):
        # in the cell order of their centroids, so that the triangles near a sphere are near in memory
        T = T[cell_order(np.ascontiguousarray(T.mean(1).T), float(np.ptp(T.reshape(-1, 3), axis=0).max()) / 64.0)]
    T = np.ascontiguousarray(T)
    return Walls(B, np.ascontiguousarray(rb, dtype=np.float64), NB, L, T, smooth_wall.bounding_spheres(T))


class OverlapSystem:
    """The spheres of a run (``state``), the wall (``walls``) and their Verlet lists.

    inside: a vectorised point-in-container test of (k, 3) points, or None; without it (or
    without normals) the wall is symmetric and no sphere counts as escaped.
    """

    def __init__(
        self,
        state: SphereState,
        walls: Walls,
        skin: float,
        inside: Callable[[np.ndarray], np.ndarray] | None = None,
    ):
        self.state = state
        self.inside = inside
        self.walls = walls if inside is not None else walls._replace(NB=np.zeros((3, 0)))
        self.lists = VerletLists(skin, self.box)
        if self.smooth:
            self.lists.smooth = smooth_wall.SmoothWall(walls.T)
        self.build()

    @classmethod
    def of(
        cls,
        x: np.ndarray,
        r: np.ndarray,
        b: np.ndarray,
        rb: np.ndarray,
        skin: float,
        nb: np.ndarray | None = None,
        inside: Callable[[np.ndarray], np.ndarray] | None = None,
        box: np.ndarray | None = None,
    ) -> OverlapSystem:
        """The system of (n, 3) centres x with radii r against (m, 3) boundary centres b with
        radii rb and outward normals nb (or None), in the periodic box of edges ``box`` (3,) if given."""
        return cls(SphereState(x, r), make_walls(b, rb, nb, box), skin, inside)

    @property
    def n(self) -> int:
        return self.state.n

    @property
    def X(self) -> np.ndarray:
        return self.state.X

    @property
    def r(self) -> np.ndarray:
        return self.state.r

    @property
    def box(self) -> np.ndarray | None:
        """(3,) the edges of the periodic box, or None in a container."""
        return self.walls.box if len(self.walls.box) == 3 else None

    def pair_distances(self, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The distances (P,) of internal pairs (i, j), minimum images in a periodic box, and
        their radius sums (P,)."""
        d, rs = np.empty(len(i)), np.empty(len(i))
        forces.pair_distances(self.X, self.r, i, j, self.walls.box, d, rs)
        return d, rs

    @property
    def one_sided(self) -> bool:
        return self.walls.NB.shape[1] > 0

    @property
    def smooth(self) -> bool:
        """Whether the wall is the container's triangles themselves (:mod:`.smooth_wall`)."""
        return self.walls.T.shape[0] > 0

    def wall_distance(self) -> np.ndarray:
        """(n,) each centre's distance to the smooth wall over its list's triangles (``inf`` for
        a sphere with none: farther than its radius plus skin)."""
        d = np.full(self.n, np.inf)
        smooth_wall.nearest_distance(self.X, self.walls.T, self.lists.wi, self.lists.wt, d)
        return d

    def build(self) -> None:
        """Rebuild the neighbour lists, the radii first following the size field (if any) to
        the current centres."""
        if self.box is not None:
            wrap(self.X, self.box)
        if self.state.field is not None:
            self.state.follow_field()
        self.lists.build(self.X, self.r, self.walls.B, self.walls.rb)

    def refresh(self, due: bool = False) -> None:
        """Rebuild the lists if they are stale (or ``due``), re-sorting the spheres into the
        grid's cell order every ``_SORT_EVERY`` builds, so that neighbours in space stay at
        fixed distances in memory as the packing rearranges."""
        if not (due or self.lists.stale(self.X, self.r)):
            return
        if self.lists.rebuilds % _SORT_EVERY == 0:
            self.state.permute(cell_order(self.X, self.lists.order_size(self.r)))
        self.build()

    def remove(self, idx: np.ndarray) -> None:
        """Remove the spheres ``idx`` and rebuild the lists."""
        self.state.remove(idx)
        self.build()

    def _boundary_geometry(self) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
        """Internal-boundary pairs of the lists: offsets i - j (3 x (Q,)), squared distances
        (Q,) and radius sums (Q,)."""
        X, B, i, j = self.X, self.walls.B, self.lists.bi, self.lists.bj
        dx = [np.take(X[k], i) - np.take(B[k], j) for k in range(3)]
        d2 = dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]
        return dx, d2, np.take(self.r, i) + np.take(self.walls.rb, j)

    def behind(self) -> np.ndarray:
        """Indices of the spheres whose centre is behind the tangent plane of a boundary sphere
        of their list: the only ones that can be outside the container (a centre outside is
        pushed out of its boundary spheres only to touching, so it stays in their lists). With a
        smooth wall: the spheres closer to it than ``_NEAR_WALL`` radii (a centre outside crossed
        the wall since the last test, and no move between two tests is that long)."""
        if self.smooth:
            return np.flatnonzero(self.wall_distance() < _NEAR_WALL * self.r) if self.inside is not None else _EMPTY
        if not self.one_sided or len(self.lists.bi) == 0:
            return _EMPTY
        flag = np.zeros(self.n, dtype=np.bool_)
        if not forces.behind_wall(self.X, self.walls, self.lists.bi, self.lists.bj, flag):
            return _EMPTY
        return np.flatnonzero(flag)

    def outside(self) -> np.ndarray:
        """Indices of the spheres whose centre is outside the container."""
        cand = self.behind()
        return cand[~self.inside(self.X[:, cand].T)] if len(cand) else cand

    def escaped(self) -> np.ndarray:
        """(n,) bool: spheres whose centre is outside the container."""
        flag = np.zeros(self.n, dtype=np.bool_)
        flag[self.outside()] = True
        return flag

    def trapped(self, molr: float) -> np.ndarray:
        """Spheres squeezed between facing walls that hold the largest overlap open.

        A sphere whose overlapping boundary neighbours have opposing normals (their mean
        normal is shorter than 0.5: facing walls, not a corner) and whose boundary overlap
        rate is at least half of ``molr`` sits in a part of the container thinner than two
        boundary radii plus its diameter; no relaxation or shrink step short of collapsing
        the whole packing frees it. Returns their indices. With a smooth wall, the same for a
        sphere with two or more wall contacts whose forces nearly cancel.
        """
        if self.smooth:
            return self._trapped_smooth(molr)
        if not self.one_sided or len(self.lists.bi) == 0:
            return _EMPTY
        i, j = self.lists.bi, self.lists.bj
        _, d2, rs = self._boundary_geometry()
        a = np.flatnonzero(d2 < rs * rs)
        if len(a) == 0:
            return _EMPTY
        ia, ja = i[a], j[a]
        rate = (rs[a] - np.sqrt(d2[a])) / rs[a]
        n = self.n
        count = np.bincount(ia, minlength=n)
        NB = self.walls.NB
        mean = np.stack([np.bincount(ia, np.take(NB[k], ja), n) for k in range(3)]) / np.maximum(count, 1)
        worst = np.zeros(n)
        np.maximum.at(worst, ia, rate)
        facing = (count >= 2) & (np.sqrt((mean * mean).sum(0)) < 0.5)
        return np.flatnonzero(facing & (worst >= 0.5 * molr))

    def _wall_load(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The smooth wall's forces (3, n), contact counts (n,) and largest overlap rate per
        sphere (n,), (r - d) / r for the nearest triangle (0 off the wall)."""
        F = np.zeros((3, self.n))
        count = np.zeros(self.n, dtype=np.int64)
        lists = self.lists
        walls = self.walls
        smooth_wall.wall_contacts(self.X, self.r, walls.T, walls.S, lists.wi, lists.wt, self.escaped(), F, count)
        rate = np.maximum((self.r - self.wall_distance()) / self.r, 0.0)
        return F, count, rate

    def _trapped_smooth(self, molr: float) -> np.ndarray:
        F, count, rate = self._wall_load()
        net = np.sqrt((F * F).sum(0))
        facing = (count >= 2) & (net < 0.5 * rate * self.r)
        return np.flatnonzero(facing & (rate >= 0.5 * molr))

    def plugs(self, molr_tol: float) -> np.ndarray | None:
        """Spheres that keep overlaps of molr_tol or more open after the packing around them
        has come apart: one per cluster, the most loaded; None while the packing is jammed.

        A cluster of spheres held together by overlaps is a plug when it does not span the
        packing (less than ``_PLUG_SHARE`` of the spheres' volume) yet holds an overlap of
        molr_tol or more: spheres wedged in a narrow part of the container (a column a few
        diameters wide) whose bumpy wall of boundary spheres holds them like friction, so that
        the part jams at a smaller radius than the rest. A jammed packing is one cluster
        spanning nearly every sphere, or with spheres of different sizes nearly every large
        one: the small spheres in the cages of large ones are rattlers, often more than half of
        them by number, so the share is by volume (for equal spheres, by number). Returns the
        indices of the plugs' most loaded spheres (empty if nothing overlaps by molr_tol), or
        None if a spanning cluster holds such an overlap.
        """
        n = self.n
        i, j = self.lists.i, self.lists.j
        d, rs = self.pair_distances(i, j)
        a = np.flatnonzero(d < rs)
        _, bd2, brs = self._boundary_geometry()
        b = np.flatnonzero(bd2 < brs * brs)
        rate_i = (rs[a] - d[a]) / rs[a]
        rate_b = (brs[b] - np.sqrt(bd2[b])) / brs[b]
        bi = self.lists.bi
        load = np.bincount(i[a], rate_i, n) + np.bincount(j[a], rate_i, n) + np.bincount(bi[b], rate_b, n)
        hot = np.zeros(n, dtype=bool)
        hot[i[a][rate_i >= molr_tol]] = hot[j[a][rate_i >= molr_tol]] = True
        hot[bi[b][rate_b >= molr_tol]] = True
        if self.smooth:
            rate_w = self._wall_load()[2]
            load += rate_w
            hot |= rate_w >= molr_tol
        if not hot.any():
            return _EMPTY
        graph = coo_matrix((np.ones(len(a)), (i[a], j[a])), shape=(n, n))
        _, label = connected_components(graph, directed=False)
        r = self.r
        equal = float(r.max()) == float(r.min())
        size = np.bincount(label) if equal else np.bincount(label, r**3)
        clusters = np.unique(label[hot])
        if size[clusters].max() >= _PLUG_SHARE * (n if equal else float(size.sum())):
            return None
        cand = np.flatnonzero(np.isin(label, clusters))
        order = np.lexsort((-load[cand], label[cand]))
        first = np.r_[True, np.diff(label[cand][order]) != 0]
        return cand[order][first]

    def molr(self, scope: str = "all") -> float:
        """The largest overlap rate of a fresh force evaluation: over all pairs, or over the
        internal pairs only with ``scope`` "internal" (``PackingParameters.molr_scope``)."""
        rate = self.forces()[2]
        return self.molr_internal if scope == "internal" else rate

    def forces(self) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Overlap forces F (3, n) = -grad E, contact counts (n,), molr and energy E."""
        n = self.n
        force = np.zeros((3, n))
        count = np.zeros(n, dtype=np.int64)
        lists = self.lists
        if self.box is None:
            molr, e2 = forces.internal_forces(self.X, self.r, lists.i, lists.j, force, count)
        else:
            molr, e2 = forces.internal_forces_periodic(self.X, self.r, lists.i, lists.j, force, count, self.box)
        self.molr_internal = float(molr)  # of internal pairs only (the "internal" reading of molr)
        if len(lists.bi):
            molr_b, e2_b = forces.boundary_forces(
                self.X, self.r, self.walls, lists.bi, lists.bj, self.escaped(), force, count
            )
            molr, e2 = max(molr, molr_b), e2 + e2_b
        if len(lists.wi):
            molr_w, e2_w = smooth_wall.wall_contacts(
                self.X, self.r, self.walls.T, self.walls.S, lists.wi, lists.wt, self.escaped(), force, count
            )
            molr, e2 = max(molr, molr_w), e2 + e2_w
        return force, count, float(molr), 0.5 * float(e2)

    def density(self, region_volume: float) -> float:
        return float((4.0 / 3.0) * math.pi * np.sum(self.r**3) / region_volume)
