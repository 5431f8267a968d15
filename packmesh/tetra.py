"""Tetrahedral meshes on exactly the nodes of a packing, for finite elements.

The boundary nodes of a CAD container come with their surface triangulation (the gmsh surface
mesh the boundary spheres sit on), a conforming surface mesh on exactly those nodes. gmsh meshes
the volume inside it with the internal nodes embedded and a mesh size too large to refine
anything, so it is conforming by construction and needs no carving; packmesh checks that gmsh
added no node and moved none, then runs gmsh's tetrahedron optimiser (edge and face swaps only:
every node is fixed) against slivers. The boundary faces of the mesh are the surface triangles
themselves, so they lie on the container surface and carry its surface and physical tags.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import meshio
import numpy as np
from scipy.spatial import cKDTree

from . import export, gmsh_adapter
from .errors import GeometryError, GmshTimeoutError, InputError

# Dihedral angles (degrees) below which a tetrahedron is counted as a sliver in the report.
SLIVER_ANGLES = (5.0, 10.0)
# Flips are tried on every tetrahedron with a dihedral angle below this (degrees); a margin over
# the 10 degrees asked for, since a flip is taken only if it raises the smallest angle involved.
REPAIR_ANGLE = 12.0
# Largest ring of tetrahedra around an edge that edge removal tries to replace.
_MAX_RING = 7
# Points closer than this fraction of the bounding-box diagonal count as duplicates.
_DUPLICATE_TOL = 1e-9
# A tetrahedron whose volume is below this fraction of the mean is flat: its Jacobian is
# singular for finite elements (co-planar or co-spherical nodes can give such a tetrahedron).
_FLAT_VOLUME = 1e-10
# Radius-ratio histogram bins.
_RATIO_BINS = np.linspace(0.0, 1.0, 11)
# Six edges (i, j) of a tetrahedron and the two vertices (k, l) off each edge.
_EDGES = ((0, 1, 2, 3), (0, 2, 1, 3), (0, 3, 1, 2), (1, 2, 0, 3), (1, 3, 0, 2), (2, 3, 0, 1))
# Faces of a positively oriented tetrahedron, counter-clockwise seen from outside.
_FACES = ((1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1))
_NEEDS_TRIANGLES = "tetra needs the surface triangulation of the boundary nodes"


@dataclass(frozen=True)
class TetMesh:
    """A tetrahedral mesh on a packing's nodes.

    points: (N, 3) the packing's nodes in its order (internal first); kind: (N,) int8 0/1;
    tets: (M, 4) int64, positively oriented; faces: (F, 3) int64 boundary triangles, outward;
    face_surface, face_physical: (F,) int32 surface tag and physical tag (-1 where none);
    physical_names: {(dim, tag): name}; volume_physical: the physical tag of the tetrahedra.
    """

    points: np.ndarray
    kind: np.ndarray
    tets: np.ndarray
    faces: np.ndarray
    face_surface: np.ndarray
    face_physical: np.ndarray
    physical_names: dict[tuple[int, int], str]
    volume_physical: int
    report: dict = field(default_factory=dict)

    def to_meshio(self) -> meshio.Mesh:
        """Tetrahedra and boundary triangles, with cell data ``gmsh:physical``, ``gmsh:geometrical``
        and ``surface_tag``, point data ``kind``, and the physical names as field data."""
        m = len(self.tets)
        return meshio.Mesh(
            self.points,
            [("tetra", self.tets), ("triangle", self.faces)],
            point_data={"kind": self.kind.astype(np.int32)},
            cell_data={
                "gmsh:physical": [np.full(m, self.volume_physical, np.int32), self.face_physical.astype(np.int32)],
                "gmsh:geometrical": [np.ones(m, np.int32), self.face_surface.astype(np.int32)],
                "surface_tag": [np.full(m, -1, np.int32), self.face_surface.astype(np.int32)],
            },
            field_data={name: np.array([tag, dim]) for (dim, tag), name in self.physical_names.items()},
        )

    def write(self, path: str | Path) -> None:
        """Write the mesh: ``.msh`` (gmsh 4.1), ``.vtu`` or ``.xdmf``; atomically."""
        export.write(path, self.to_meshio(), kind="mesh")


def check_mesh_path(path: str | Path) -> None:
    """Fail early if ``path`` is not a mesh format packmesh writes or cannot be created."""
    export.check_writable(path, kind="mesh")


# gmsh's own format needs the blocks and tags of a tetrahedral mesh (the other mesh formats are
# meshio's, registered in packmesh.export)
@export.register("mesh", ".msh")
def _write_msh(path: Path, mesh: meshio.Mesh) -> None:
    meshio.gmsh.write(path, _msh_ready(mesh), fmt_version="4.1", binary=False)


def _msh_ready(mesh: meshio.Mesh) -> meshio.Mesh:
    """A copy for meshio's gmsh writer, which takes a block's entity and physical tag from its
    first cell: one triangle block per surface, physical tags >= 0 (gmsh has no -1), and each
    node's entity (internal nodes in volume 1, boundary nodes on their smallest surface)."""
    tets, faces = mesh.cells[0].data, mesh.cells[1].data
    phys_vol, phys = mesh.cell_data["gmsh:physical"]
    surface = mesh.cell_data["gmsh:geometrical"][1]
    entity = np.full(len(mesh.points), np.iinfo(np.int32).max, dtype=np.int64)
    np.minimum.at(entity, faces.ravel(), np.repeat(surface.astype(np.int64), 3))
    on_surface = entity < np.iinfo(np.int32).max
    dim_tags = np.column_stack([np.where(on_surface, 2, 3), np.where(on_surface, entity, 1)])
    tags = np.unique(surface)
    blocks = [faces[surface == s] for s in tags]
    return meshio.Mesh(
        mesh.points,
        [("tetra", tets)] + [("triangle", b) for b in blocks],
        point_data={"gmsh:dim_tags": dim_tags},
        cell_data={
            "gmsh:physical": [phys_vol] + [np.full(len(b), max(int(phys[surface == s][0]), 0)) for s, b in
                                           zip(tags, blocks)],
            "gmsh:geometrical": [np.ones(len(tets), np.int32)] + [np.full(len(b), s) for s, b in zip(tags, blocks)],
        },
        field_data=mesh.field_data,
    )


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
    area = sum(0.5 * np.linalg.norm(np.cross(c[:, q] - c[:, p], c[:, r] - c[:, p]), axis=1) for p, q, r in _FACES)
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
        faces = [tuple(sorted((t[a], t[b], t[c]))) for a, b, c in _FACES]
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
        for a, b, c in _FACES:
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


def check_flat(volumes: np.ndarray, tets: np.ndarray, where: str, hint: str = "") -> None:
    """Raise GeometryError if any of the (M, 4) tetrahedra, of signed ``volumes`` (M,), is flat
    (see ``_FLAT_VOLUME``)."""
    vol = np.abs(volumes)
    flat = np.flatnonzero(vol <= _FLAT_VOLUME * vol.mean())
    if len(flat):
        raise GeometryError(f"{where}: {len(flat)} flat tetrahedra (zero volume) in the mesh, e.g. on nodes "
                            f"{tets[flat[0]].tolist()}; a finite-element mesh cannot have them{hint}")


def boundary_faces(tets: np.ndarray) -> np.ndarray:
    """(F, 3) the faces that belong to one tetrahedron only, outward for positive tetrahedra."""
    faces = tets[:, _FACES].reshape(-1, 3)
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return faces[counts[inverse.reshape(-1)] == 1]


def face_tags(faces: np.ndarray, triangles: np.ndarray, triangle_surface: np.ndarray, where: str) -> np.ndarray:
    """(F,) the surface tag of each face, looked up among the (T, 3) surface triangles.

    Raises GeometryError unless the faces are exactly the triangles (a conforming boundary)."""
    key_f = np.sort(faces, axis=1)
    key_t = np.sort(triangles, axis=1)
    both = np.concatenate([key_t, key_f])
    _, inverse = np.unique(both, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    lookup = np.full(inverse.max() + 1, -1, dtype=np.int64)
    lookup[inverse[: len(key_t)]] = np.arange(len(key_t))
    hit = lookup[inverse[len(key_t):]]
    if len(faces) != len(triangles) or np.any(hit < 0):
        raise GeometryError(f"{where}: the mesh boundary ({len(faces)} faces, {int(np.sum(hit < 0))} not on the "
                            f"surface) does not match the {len(triangles)} surface triangles")
    return triangle_surface[hit].astype(np.int32)


def _source_arrays(source) -> tuple[str, dict[str, np.ndarray]]:
    """The node cloud and container arrays of a Packing, an ``.npz`` path, or such a dict."""
    if isinstance(source, dict):
        return "packing", source
    if isinstance(source, str | Path):
        return str(source), export.read_packing(source)
    arrays = source.cloud()
    arrays.update(source.container_arrays())
    return str(source.container.source), arrays


def check_nodes(points: np.ndarray, kind: np.ndarray, triangles: np.ndarray, where: str) -> None:
    """Raise InputError for what would make the mesh wrong: no surface triangulation of the
    boundary nodes, boundary nodes off it, or duplicate points."""
    if len(triangles) == 0:
        raise InputError(f"{where}: {_NEEDS_TRIANGLES}, and this packing has none (its STL / .msh wall was "
                         "sampled, since gmsh could not reparametrise it)")
    on_surface = np.zeros(len(points), dtype=bool)
    on_surface[triangles.ravel()] = True
    if np.any(on_surface != (kind == 1)):
        bad = int(np.count_nonzero(on_surface != (kind == 1)))
        raise InputError(f"{where}: {bad} nodes disagree between kind and the boundary triangles")
    diag = float(np.linalg.norm(points.max(0) - points.min(0)))
    pairs = cKDTree(points).query_pairs(_DUPLICATE_TOL * diag, output_type="ndarray")
    if len(pairs):
        i, j = pairs[0]
        raise InputError(f"{where}: {len(pairs)} pairs of duplicate nodes (e.g. {i} and {j} at "
                         f"{points[i].tolist()}); a mesh cannot use both")
    edges = np.sort(triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    if np.any(counts != 2):
        raise InputError(f"{where}: the boundary triangles are not a closed manifold surface "
                         f"({int(np.count_nonzero(counts != 2))} edges not shared by exactly two)")


def _volume_group(groups: np.ndarray, names: np.ndarray) -> tuple[int, str]:
    """The physical volume of the tetrahedra: the packing's one physical volume if it has
    exactly one, else a new group 'container' (the npz does not say which tet is in which)."""
    vols = [(int(t), str(n)) for (d, t), n in zip(groups, names) if d == 3]
    if len(vols) == 1:
        return vols[0]
    return max([t for t, _ in vols], default=0) + 1, "container"


def mesh_packing(
    source, algorithms: tuple[str, ...] = ("hxt", "delaunay"), optimize: bool = True,
    gmsh_timeout: float | None = None,
) -> TetMesh:
    """Tetrahedralise a packing on exactly its nodes; the report holds volume and quality.

    ``source``: a :class:`~packmesh.pipeline.Packing`, a packing ``.npz`` path, or the dict of its
    arrays. ``algorithms`` are gmsh 3D algorithms tried in turn until one adds no node; each
    gmsh call may take ``gmsh_timeout`` seconds (None: the worker's default). Raises InputError
    for packings without a surface triangulation (sampled STL / .msh walls), and GeometryError
    if no algorithm meshes exactly the nodes or a flat tetrahedron is left.
    """
    where, a = _source_arrays(source)
    t0 = time.perf_counter()
    points = np.asarray(a["points"], dtype=np.float64)
    kind = np.asarray(a["kind"], dtype=np.int8)
    triangles = np.asarray(a.get("boundary_triangles", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    tri_surface = np.asarray(a.get("boundary_triangle_surface", np.zeros(0)), dtype=np.int32)
    check_nodes(points, kind, triangles, where)
    interior = np.flatnonzero(kind == 0)
    failures = []
    for algorithm in algorithms:
        try:
            raw_mesh, optimised_mesh = gmsh_adapter.mesh_on_nodes(
                points, triangles, tri_surface, interior, algorithm, optimize, where=where, timeout=gmsh_timeout
            )
            raw = raw_mesh.tets
            vm = optimised_mesh if optimize else raw_mesh
            break
        except GmshTimeoutError:
            raise
        except GeometryError as exc:
            failures.append(f"{algorithm}: {exc}")
    else:
        raise GeometryError(f"{where}: no tetrahedral mesh on exactly the packing's nodes ({'; '.join(failures)})")
    optimised = quality(points, orient_positive(points, vm.tets)) if optimize else None
    tets, flips = repair_slivers(points, vm.tets, REPAIR_ANGLE) if optimize else (orient_positive(points, vm.tets), 0)
    # gmsh's raw mesh can hold a few (4 of about 4,800 in one 300-sphere cube); optimiser and flips remove them
    volumes = tet_volumes(points, tets)
    check_flat(volumes, tets, where, "" if optimize else " (optimize=True repairs them)")
    faces = boundary_faces(tets)
    face_surface = face_tags(faces, triangles, tri_surface, where)
    sp = {int(s): int(p) for s, p in np.asarray(a.get("surface_physical", np.zeros((0, 2)))).reshape(-1, 2)}
    face_physical = np.array([sp.get(int(s), -1) for s in face_surface], dtype=np.int32)
    groups = np.asarray(a.get("physical_groups", np.zeros((0, 2)))).reshape(-1, 2)
    names = np.asarray(a.get("physical_names", np.zeros(0, np.str_)))
    vol_tag, vol_name = _volume_group(groups, names)
    physical_names = {(int(d), int(t)): str(n) or f"physical{t}" for (d, t), n in zip(groups, names) if d == 2}
    physical_names[(3, vol_tag)] = vol_name
    volume = float(volumes.sum())
    container_volume = float(np.asarray(a.get("container_volume", [np.nan])).reshape(-1)[0])
    used = np.unique(tets)
    final = quality(points, tets)
    worst = dihedral_angles(points, tets).min(axis=1)
    report = {
        "source": where,
        "n_nodes": int(len(points)),
        "n_nodes_used": int(len(used)),
        "n_internal": int(len(interior)),
        "n_boundary": int(len(points) - len(interior)),
        "n_boundary_faces": int(len(faces)),
        "algorithm": algorithm,
        "fallbacks": failures,
        "volume": volume,
        "container_volume": container_volume,
        "volume_error": volume / container_volume - 1.0,
        "before_optimisation": quality(points, orient_positive(points, raw)),
        "after_gmsh_optimiser": optimised,
        "sliver_repair": ("gmsh tetrahedron optimiser, then 2-3 flips and edge removals (pairs of them below "
                          f"10 deg) on tetrahedra below {REPAIR_ANGLE:g} deg; no node moved, added or removed")
        if optimize else "none",
        "flips": flips,
        **final,
        "n_below_10deg_boundary_only": int(np.count_nonzero((worst < 10.0) & np.all(kind[tets] == 1, axis=1))),
        "seconds": round(time.perf_counter() - t0, 3),
    }
    if len(used) != len(points):
        raise GeometryError(f"{where}: {len(points) - len(used)} nodes are in no tetrahedron")
    return TetMesh(points, kind, tets, faces, face_surface, face_physical, physical_names, vol_tag, report)


def tetrahedralize(source, **kwargs) -> meshio.Mesh:
    """A packing's tetrahedral mesh as a ``meshio.Mesh`` (see :func:`mesh_packing`)."""
    return mesh_packing(source, **kwargs).to_meshio()


def to_skfem(source):
    """A ``skfem.MeshTet`` of a packing (Packing, ``.npz`` path, TetMesh), with named boundaries.

    Every physical surface is a boundary under its name, and every surface entity under
    ``surface<tag>``, so ``mesh.boundaries["top"]`` gives the facets for a boundary condition.
    """
    import skfem

    tm = source if isinstance(source, TetMesh) else mesh_packing(source)
    mesh = skfem.MeshTet(np.ascontiguousarray(tm.points.T), np.ascontiguousarray(tm.tets.T))
    facets = mesh.facets.T  # (nf, 3) sorted node triples
    key = np.sort(tm.faces, axis=1)
    both = np.concatenate([np.sort(facets, axis=1), key])
    _, inverse = np.unique(both, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    lookup = np.full(inverse.max() + 1, -1, dtype=np.int64)
    lookup[inverse[: len(facets)]] = np.arange(len(facets))
    facet_of_face = lookup[inverse[len(facets):]]
    boundaries = {f"surface{s}": facet_of_face[tm.face_surface == s] for s in np.unique(tm.face_surface)}
    for (dim, tag), name in tm.physical_names.items():
        if dim == 2:
            boundaries[name] = facet_of_face[tm.face_physical == tag]
    return mesh.with_boundaries(boundaries)
