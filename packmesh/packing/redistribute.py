"""Moves between jamming rounds: spheres taken out of the most compressed places and put into
the holes of loose regions, keeping n.

A container of several members (columns and slabs) is seeded uniformly at random, so each
member starts with its share of the spheres give or take the binomial spread, about 1-3 % for
a member of a thousand spheres. Relaxation hardly moves spheres from one member to another
through the junctions, so a member that starts a percent short stays below its own jamming
point when the rest of the packing jams: its spheres rattle (few contacts) at a density only a
percent or two below the jammed members'. A round takes the accepted state, finds the holes of
the loose regions (probe points far from every centre whose nearest spheres have few contacts)
and the most loaded spheres of the jammed regions (the largest sum of overlap rates in the last
jammed state), moves the latter into the former, and the strategy jams again from the current
radius. Every random choice (the probe points) comes from the run's Generator.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from . import smooth_wall
from .system import OverlapSystem

# Contacts: a gap below this fraction of the radius sum (the report's contact tolerance).
_CONTACT_TOL = 2.0e-3
# A sphere with fewer contacts is a rattler; a probe point with at least _LOOSE_SHARE rattlers
# among its nearest _NEAR spheres lies in a loose region.
_RATTLER_Z = 4
_NEAR = 8
_LOOSE_SHARE = 0.375
# A hole is a probe point at least this many radii from every centre (the largest distances in
# a jammed random packing are about 1.6 radii; a loose region's holes reach 2-2.5) and clear of
# the boundary spheres by this many radii.
_HOLE = 1.2
_WALL_CLEARANCE = 0.8
# Probe points per sphere, and at most this share of the spheres moved per round; a round with
# fewer holes than _MIN_SHARE of the spheres (and than 3) moves none: jamming again costs about
# as much as the first jamming did, and a hole or two is the noise of a jammed packing.
_PROBES_PER_SPHERE = 8
_MOVE_SHARE = 0.005
_MIN_SHARE = 0.001
# Rounds stop once fewer than this share of the spheres rattle.
_RATTLER_TARGET = 0.04


def contacts_and_load(system: OverlapSystem) -> tuple[np.ndarray, np.ndarray]:
    """(n,) contacts of each internal sphere (internal and boundary neighbours with a gap
    below _CONTACT_TOL of the radius sum, and the smooth wall's distinct contacts with a gap
    below _CONTACT_TOL of its radius) and (n,) its load, the sum of its overlap rates (the
    wall's (r - d) / r included)."""
    n, r = system.n, system.r
    lists = system.lists
    d, rs = system.pair_distances(lists.i, lists.j)
    touch = d < rs * (1.0 + _CONTACT_TOL)
    over = np.maximum(rs - d, 0.0) / rs
    z = np.bincount(lists.i[touch], minlength=n) + np.bincount(lists.j[touch], minlength=n)
    load = np.bincount(lists.i, over, n) + np.bincount(lists.j, over, n)
    if len(lists.bi):
        B = system.walls.B
        bd = np.sqrt(sum((np.take(system.X[k], lists.bi) - np.take(B[k], lists.bj)) ** 2 for k in range(3)))
        brs = np.take(r, lists.bi) + np.take(system.walls.rb, lists.bj)
        z = z + np.bincount(lists.bi[bd < brs * (1.0 + _CONTACT_TOL)], minlength=n)
        load = load + np.bincount(lists.bi, np.maximum(brs - bd, 0.0) / brs, n)
    if system.smooth:
        # the lists' sphere-triangle pairs reach past r (1 + _CONTACT_TOL), as the internal pairs do
        count = np.zeros(n, dtype=np.int64)
        smooth_wall.wall_contacts(system.X, (1.0 + _CONTACT_TOL) * r, system.walls.T, system.walls.S, lists.wi,
                                  lists.wt, np.zeros(0, dtype=np.bool_), np.zeros((3, n)), count)
        z = z + count
        load = load + np.maximum((r - system.wall_distance()) / r, 0.0)
    return z, load


def _spread(points: np.ndarray, order: np.ndarray, exclusion: float, limit: int) -> np.ndarray:
    """Indices into ``points`` (k, 3), taken in ``order``, none within ``exclusion`` of one
    taken before, at most ``limit``."""
    taken: list[int] = []
    tree = cKDTree(points)
    blocked = np.zeros(len(points), dtype=bool)
    for a in order:
        if blocked[a]:
            continue
        taken.append(int(a))
        if len(taken) >= limit:
            break
        blocked[tree.query_ball_point(points[a], exclusion)] = True
    return np.asarray(taken, dtype=np.intp)


def _probes(system: OverlapSystem, rng: np.random.Generator) -> np.ndarray:
    """(k, 3) points drawn uniformly in the spheres' bounding box, inside the container and
    clear of the boundary spheres by _WALL_CLEARANCE radii (of a smooth wall by one radius:
    a sphere put there touches it at most)."""
    X = system.X.T
    lo, hi = X.min(0), X.max(0)
    p = rng.uniform(lo, hi, size=(_PROBES_PER_SPHERE * system.n, 3))
    if system.inside is not None:
        p = p[np.asarray(system.inside(p), dtype=bool)]
    rb = system.walls.rb
    if len(rb):
        reach = float(rb.max()) + _WALL_CLEARANCE * float(system.r.mean())
        d, _ = cKDTree(system.walls.B.T).query(p, k=1, distance_upper_bound=reach)
        p = p[np.isinf(d)]
    if system.smooth:
        p = p[np.isinf(system.lists.smooth.distance(p, float(system.r.mean()), near_only=True))]
    return p


def redistribute(system: OverlapSystem, rng: np.random.Generator, pressure: np.ndarray | None = None) -> int:
    """One round of moves (see the module docstring) on the state of ``system``; returns how
    many spheres moved (0 once fewer than _RATTLER_TARGET of them rattle, or where no hole or
    no donor is found). The donors are the spheres of largest ``pressure`` (n,) (their load
    in the last jammed state, the more compressed side of the jamming point), else of the
    largest load now."""
    n = system.n
    if n < 2 * _NEAR:
        return 0
    z, load = contacts_and_load(system)
    rattler = z < _RATTLER_Z
    if rattler.mean() < _RATTLER_TARGET:
        return 0
    r = float(system.r.mean())
    X = np.ascontiguousarray(system.X.T)
    probes = _probes(system, rng)
    if len(probes) == 0:
        return 0
    dist, near = cKDTree(X).query(probes, k=_NEAR)
    hole = (dist[:, 0] >= _HOLE * r) & (rattler[near].mean(1) >= _LOOSE_SHARE)
    if not hole.any():
        return 0
    limit = max(1, math.ceil(_MOVE_SHARE * n))
    cand = probes[hole]
    holes = cand[_spread(cand, np.argsort(-dist[hole, 0], kind="stable"), 4.0 * r, limit)]
    if len(holes) < max(3, _MIN_SHARE * n):
        return 0
    # donors: loaded spheres of the jammed regions, apart from each other and from the holes
    far, _ = cKDTree(holes).query(X, k=1)
    ok = np.flatnonzero(~rattler & (far > 6.0 * r))
    if len(ok) == 0:
        return 0
    if pressure is not None and np.any(pressure[ok] > 0):
        load = pressure
    donors = ok[_spread(X[ok], np.argsort(-load[ok], kind="stable"), 4.0 * r, len(holes))]
    m = len(donors)
    system.X[:, donors] = holes[:m].T
    velocities = system.state.get("v")
    if velocities is not None:
        velocities[:, donors] = 0.0
    safe = system.state.get("safe")
    if safe is not None:
        safe[:, donors] = holes[:m].T
    system.build()
    return m
