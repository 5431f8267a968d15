"""Quality of tetrahedra and sliver repair by flips.

Signed volumes, dihedral angles and radius ratios of a tetrahedral mesh, the report
:func:`quality` gives, and :func:`repair_slivers`: edge removal and 2-3 / 3-2 flips that raise
the smallest dihedral angle of the tetrahedra around a sliver without moving any node.
"""

from __future__ import annotations

import numpy as np

# Dihedral angles (degrees) below which a tetrahedron is counted as a sliver in the report.
SLIVER_ANGLES = (5.0, 10.0)
# Flips are tried on every tetrahedron with a dihedral angle below this (degrees); a margin over
# the 10 degrees asked for, since a flip is taken only if it raises the smallest angle involved.
REPAIR_ANGLE = 12.0
# Largest ring of tetrahedra around an edge that edge removal tries to replace.
_MAX_RING = 7
# Radius-ratio histogram bins.
_RATIO_BINS = np.linspace(0.0, 1.0, 11)
# Six edges (i, j) of a tetrahedron and the two vertices (k, l) off each edge.
_EDGES = ((0, 1, 2, 3), (0, 2, 1, 3), (0, 3, 1, 2), (1, 2, 0, 3), (1, 3, 0, 2), (2, 3, 0, 1))
# Faces of a positively oriented tetrahedron, counter-clockwise seen from outside (face k
# opposite corner k).
FACES = ((1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1))


def tet_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(M,) signed volumes of the (M, 4) tetrahedra on the (N, 3) points."""
    c = points[tets]
    return np.einsum("ij,ij->i", c[:, 1] - c[:, 0], np.cross(c[:, 2] - c[:, 0], c[:, 3] - c[:, 0])) / 6.0


def orient_positive(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(M, 4) the tetrahedra with two vertices swapped where the volume was negative."""
    out = tets.copy()
    neg = tet_volumes(points, tets) < 0
    out[neg] = out[neg][:, [1, 0, 2, 3]]
    return out


def dihedral_angles(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(M, 6) the dihedral angles in degrees at the six edges of each tetrahedron."""
    c = points[tets]
    out = np.empty((len(tets), 6))
    for col, (i, j, k, m) in enumerate(_EDGES):
        e = c[:, j] - c[:, i]
        e /= np.linalg.norm(e, axis=1, keepdims=True)
        # the two faces through the edge, projected onto the plane normal to it
        a = c[:, k] - c[:, i]
        b = c[:, m] - c[:, i]
        a -= np.einsum("ij,ij->i", a, e)[:, None] * e
        b -= np.einsum("ij,ij->i", b, e)[:, None] * e
        cos = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        out[:, col] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return out


def radius_ratio(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(M,) 3 r_in / R_circ of each tetrahedron: 1 for the regular one, 0 for a flat one."""
    c = points[tets]
    a, b, d = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0], c[:, 3] - c[:, 0]
    six_v = np.abs(np.einsum("ij,ij->i", a, np.cross(b, d)))
    area = sum(0.5 * np.linalg.norm(np.cross(c[:, q] - c[:, p], c[:, r] - c[:, p]), axis=1) for p, q, r in FACES)
    r_in = 0.5 * six_v / area  # 3 V / A
    num = (np.einsum("ij,ij->i", a, a)[:, None] * np.cross(b, d) + np.einsum("ij,ij->i", b, b)[:, None]
           * np.cross(d, a) + np.einsum("ij,ij->i", d, d)[:, None] * np.cross(a, b))
    with np.errstate(divide="ignore", invalid="ignore"):
        r_circ = np.linalg.norm(num, axis=1) / (2.0 * six_v)
        # clipped: a near-regular tetrahedron may round to just above 1
        return np.clip(np.nan_to_num(3.0 * r_in / r_circ, nan=0.0, posinf=0.0), 0.0, 1.0)


def quality(points: np.ndarray, tets: np.ndarray) -> dict:
    """Dihedral angles (min, mean, slivers below 5 and 10 degrees) and radius-ratio statistics."""
    dihedral = dihedral_angles(points, tets)
    worst = dihedral.min(axis=1)
    rho = radius_ratio(points, tets)
    hist, _ = np.histogram(rho, bins=_RATIO_BINS)
    return {
        "n_tetrahedra": int(len(tets)),
        "min_dihedral": float(worst.min()),
        "mean_dihedral": float(dihedral.mean()),
        **{f"n_below_{a:g}deg": int(np.count_nonzero(worst < a)) for a in SLIVER_ANGLES},
        "radius_ratio_min": float(rho.min()),
        "radius_ratio_quartiles": [float(q) for q in np.quantile(rho, [0.25, 0.5, 0.75])],
        "radius_ratio_histogram": {"edges": [round(float(e), 2) for e in _RATIO_BINS], "counts": hist.tolist()},
    }


def _ring_cycle(pairs: list[tuple[int, ...]]) -> list[int] | None:
    """The vertices around an edge in cyclic order, from the (other two vertices) of each
    tetrahedron on it; None unless they close into one cycle (an interior edge)."""
    if len(pairs) < 3:
        return None
    nxt: dict[int, list[int]] = {}
    for a, b in pairs:
        nxt.setdefault(a, []).append(b)
        nxt.setdefault(b, []).append(a)
    if len(nxt) != len(pairs) or any(len(v) != 2 for v in nxt.values()):
        return None
    start = pairs[0][0]
    cycle, prev = [start], None
    while True:
        a, b = nxt[cycle[-1]]
        step = b if a == prev else a
        if step == start:
            break
        prev = cycle[-1]
        cycle.append(step)
    return cycle if len(cycle) == len(pairs) else None


class _LocalMesh:
    """The tetrahedra around some vertices, with face and edge maps, for local flips.

    tets: id -> (4,) vertex tuple (None once replaced); faces / edges: sorted vertex tuple -> set of ids.
    """

    def __init__(self, tets: np.ndarray, ids: np.ndarray):
        self.tets: dict[int, tuple[int, ...] | None] = {}
        self.faces: dict[tuple[int, ...], set[int]] = {}
        self.edges: dict[tuple[int, ...], set[int]] = {}
        self.next_id = len(tets)
        for i in ids.tolist():
            self._add(int(i), tuple(int(v) for v in tets[i]))

    def _keys(self, t: tuple[int, ...]):
        faces = [tuple(sorted((t[a], t[b], t[c]))) for a, b, c in FACES]
        edges = [tuple(sorted((t[i], t[j]))) for i, j, _, _ in _EDGES]
        return faces, edges

    def _add(self, i: int, t: tuple[int, ...]) -> None:
        self.tets[i] = t
        faces, edges = self._keys(t)
        for f in faces:
            self.faces.setdefault(f, set()).add(i)
        for e in edges:
            self.edges.setdefault(e, set()).add(i)

    def replace(self, old: list[int], new: list[tuple[int, ...]]) -> list[int]:
        for i in old:
            faces, edges = self._keys(self.tets[i])
            for f in faces:
                self.faces[f].discard(i)
            for e in edges:
                self.edges[e].discard(i)
            self.tets[i] = None
        ids = []
        for t in new:
            self._add(self.next_id, t)
            ids.append(self.next_id)
            self.next_id += 1
        return ids

    def undo(self, old: list[int], old_tets: list[tuple[int, ...]], new: list[int]) -> None:
        """Take back :meth:`replace`; the ids it handed out are handed out again next time."""
        for i in new:
            faces, edges = self._keys(self.tets.pop(i))
            for f in faces:
                self.faces[f].discard(i)
            for e in edges:
                self.edges[e].discard(i)
        for i, t in zip(old, old_tets):
            self._add(i, t)
        self.next_id = min(new) if new else self.next_id

    def candidates(self, i: int) -> list[tuple[list[int], list[tuple[int, ...]]]]:
        """The 2-3 flips over the four faces and the edge removals (3-2, 4-4, 5-6, ...) of the six
        edges of tet ``i``: (tets removed, tets added), before any validity check."""
        t = self.tets[i]
        out = []
        for a, b, c in FACES:
            face = tuple(sorted((t[a], t[b], t[c])))
            other = self.faces[face] - {i}
            if len(other) == 1:  # an interior face
                j = other.pop()
                d = next(v for v in t if v not in face)
                e = next(v for v in self.tets[j] if v not in face)
                p, q, r = face
                out.append(([i, j], [(p, q, d, e), (q, r, d, e), (r, p, d, e)]))
        for u, v, _, _ in _EDGES:
            edge = tuple(sorted((t[u], t[v])))
            ring = list(self.edges[edge])
            cycle = _ring_cycle([tuple(w for w in self.tets[k] if w not in edge) for k in ring])
            if cycle is None or len(cycle) > _MAX_RING:
                continue
            # edge removal: the ring polygon triangulated as a fan from each of its vertices
            k = len(cycle)
            for apex in range(k if k > 3 else 1):
                tris = [(cycle[apex], cycle[(apex + m) % k], cycle[(apex + m + 1) % k]) for m in range(1, k - 1)]
                # (a, t) and (b, t reversed): one orientation for all when the removal is valid
                out.append((ring, [tet for p, q, r in tris for tet in ((edge[0], p, q, r), (edge[1], p, r, q))]))
        return out


def _valid_flip(points: np.ndarray, old: np.ndarray, new: np.ndarray) -> bool:
    """Whether the (k, 4) tetrahedra ``new`` fill exactly the ``old`` ones: all of one orientation
    (as :meth:`_LocalMesh.candidates` builds them when the flip is possible), none flat, and the
    same total volume."""
    vol_old = np.abs(tet_volumes(points, old)).sum()
    vol_new = tet_volumes(points, new) * np.sign(tet_volumes(points, new[:1]))
    return bool(vol_new.min() > 1e-12 * vol_old and abs(vol_new.sum() - vol_old) <= 1e-9 * vol_old)


def _worst_angle(points: np.ndarray, tets: list[tuple[int, ...]]) -> float:
    return float(dihedral_angles(points, np.array(tets, dtype=np.int64)).min())


def _best_flip(local: _LocalMesh, points: np.ndarray, i: int, floor: float):
    """(smallest angle after, [(old ids, new tets)]) of the flip of tet ``i`` that most raises
    the smallest angle of the tetrahedra it touches above ``floor``, or None."""
    best = None
    for old, new in local.candidates(i):
        old_tets = [local.tets[k] for k in old]
        if not _valid_flip(points, np.array(old_tets), np.array(new)):
            continue
        new_min = _worst_angle(points, new)
        if new_min > max(_worst_angle(points, old_tets), floor) and (best is None or new_min > best[0]):
            best = (new_min, [(old, new)])
    return best


def _best_pair(local: _LocalMesh, points: np.ndarray, i: int, floor: float):
    """Like :func:`_best_flip` for two flips in a row: any valid flip of tet ``i``, then the
    best flip of one of the tetrahedra it made, judged on everything the two touch."""
    best = None
    for old, new in local.candidates(i):
        old_tets = [local.tets[k] for k in old]
        if not _valid_flip(points, np.array(old_tets), np.array(new)):
            continue
        made = local.replace(old, new)
        for j in made:
            for old2, new2 in local.candidates(j):
                before2 = [local.tets[k] for k in old2]
                if not _valid_flip(points, np.array(before2), np.array(new2)):
                    continue
                touched = old_tets + [local.tets[k] for k in old2 if k not in made]
                result = [local.tets[k] for k in made if k not in old2] + list(new2)
                result_min = _worst_angle(points, result)
                if result_min > max(_worst_angle(points, touched), floor) and (best is None or result_min > best[0]):
                    best = (result_min, [(old, new), (old2, new2)])
        local.undo(old, old_tets, made)
    return best


def repair_slivers(points: np.ndarray, tets: np.ndarray, threshold: float = 10.0,
                   pair_below: float = 10.0, max_passes: int = 10) -> tuple[np.ndarray, int]:
    """Raise the smallest dihedral angles by flips; no node is moved, added or removed.

    Every tetrahedron with a dihedral angle below ``threshold`` degrees tries the 2-3 flips of
    its faces and the edge removals of its edges (3-2, 4-4, 5-6 ...: the ring of tetrahedra
    around the edge replaced by two per triangle of a fan triangulation of the ring) and takes
    the one that most raises the smallest angle of the tetrahedra involved, if it raises it;
    where no single flip does and the angle is below ``pair_below``, the best pair of flips (the
    second on a tetrahedron the first made). A
    flip is valid when the new tetrahedra fill exactly the old ones (equal total volume, none
    flat). Boundary faces are never flipped (they belong to one tetrahedron) and edge removal
    needs a closed ring (an interior edge). Returns the (M', 4) positively oriented tetrahedra
    and the number of flips.
    """
    tets = orient_positive(points, tets)
    flips = 0
    for _ in range(max_passes):
        worst = dihedral_angles(points, tets).min(axis=1)
        bad = np.flatnonzero(worst < threshold)
        if len(bad) == 0:
            break
        near = np.flatnonzero(np.isin(tets, tets[bad]).any(axis=1))
        local = _LocalMesh(tets, near)
        done = 0
        for i in bad[np.argsort(worst[bad])].tolist():
            if local.tets.get(i) is None:
                continue
            # a single flip if one helps, else, below ``pair_below``, a pair: one that may not help on
            # its own opens another (ten times dearer, so kept for the real slivers)
            best = _best_flip(local, points, i, worst[i])
            if best is None and worst[i] < pair_below:
                best = _best_pair(local, points, i, worst[i])
            if best is not None:
                for old, new in best[1]:
                    local.replace(old, new)
                    done += 1
        if done == 0:
            break
        flips += done
        keep = np.ones(len(tets), dtype=bool)
        removed = [i for i, t in local.tets.items() if t is None and i < len(tets)]
        keep[removed] = False
        added = [t for i, t in local.tets.items() if t is not None and i >= len(tets)]
        tets = orient_positive(points, np.concatenate([tets[keep], np.array(added, dtype=np.int64).reshape(-1, 4)]))
    return tets, flips


def exposed_faces(tets: np.ndarray) -> np.ndarray:
    """(M, 4) whether each face of the (M, 4) ``tets`` (face k opposite corner k) belongs to no
    other of them."""
    key = np.sort(tets[:, FACES].reshape(-1, 3), axis=1).astype(np.int64)
    n = int(key.max()) + 1 if len(key) else 1
    if n < 2**21:  # one int64 per face: a 1-D unique is many times faster than rows
        key = (key[:, 0] * n + key[:, 1]) * n + key[:, 2]
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return (counts[inverse.reshape(-1)] == 1).reshape(-1, 4)


def boundary_faces(tets: np.ndarray) -> np.ndarray:
    """(F, 3) the faces that belong to one tetrahedron only, outward for positive tetrahedra."""
    return tets[:, FACES].reshape(-1, 3)[exposed_faces(tets).reshape(-1)]


def longest_edges(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(M,) the longest edge of each of the (M, 4) ``tets`` on the (N, 3) ``points``."""
    c = points[tets]
    return np.max([np.linalg.norm(c[:, j] - c[:, i], axis=1) for i, j, _, _ in _EDGES], axis=0)
