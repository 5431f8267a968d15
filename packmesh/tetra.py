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

import numpy as np
from scipy.spatial import cKDTree

from . import _lazy, export, geometry, gmsh_adapter
from .bodies import bodies
from .carve import carved_surface, unshared_edges
from .errors import GeometryError, GmshTimeoutError, InputError
from .tet_quality import (
    REPAIR_ANGLE,
    boundary_faces,
    dihedral_angles,
    longest_edges,
    orient_positive,
    quality,
    repair_slivers,
    tet_volumes,
)
from .wall_projection import wall_projector

# meshio loads on the first write of a format it writes (its import costs a tenth of a second)
meshio = _lazy.Module("meshio")

# Points closer than this fraction of the bounding-box diagonal count as duplicates.
_DUPLICATE_TOL = 1e-9
# A tetrahedron whose volume is below this fraction of the mean is flat: its Jacobian is
# singular for finite elements (co-planar or co-spherical nodes can give such a tetrahedron).
_FLAT_VOLUME = 1e-10
_NEEDS_TRIANGLES = "tetra needs the surface triangulation of the boundary nodes"
# A tetrahedron whose centroid lies outside the container by more than this fraction of its
# longest edge e cuts across the wall: a chord e of a wall curved at radius e lies 0.13 e off it.
_OUTSIDE_TOLERANCE = 0.125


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


def check_flat(volumes: np.ndarray, tets: np.ndarray, where: str, hint: str = "") -> None:
    """Raise GeometryError if any of the (M, 4) tetrahedra, of signed ``volumes`` (M,), is flat
    (see ``_FLAT_VOLUME``)."""
    vol = np.abs(volumes)
    flat = np.flatnonzero(vol <= _FLAT_VOLUME * vol.mean())
    if len(flat):
        raise GeometryError(f"{where}: {len(flat)} flat tetrahedra (zero volume) in the mesh, e.g. on nodes "
                            f"{tets[flat[0]].tolist()}; a finite-element mesh cannot have them{hint}")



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


def _carved(source, arrays: dict, points: np.ndarray, kind: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`carved_surface` of a node set without triangles, and the (T,) surface tags."""
    from .node_export import face_surfaces  # node_export builds on this module

    container = source.container if hasattr(source, "container") else geometry.from_arrays(where, arrays)
    triangles = carved_surface(points, kind, container, where)
    spacing = float(np.median(cKDTree(points).query(points, k=2)[0][:, 1]))
    return triangles, face_surfaces(points, triangles, container.wall, spacing)


def check_nodes(points: np.ndarray, kind: np.ndarray, triangles: np.ndarray, where: str) -> None:
    """Raise InputError for what would make the mesh wrong: no surface triangulation of the
    boundary nodes, boundary nodes off it, or duplicate points."""
    if len(triangles) == 0:
        raise InputError(f"{where}: {_NEEDS_TRIANGLES}, and none was given")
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
    unshared = unshared_edges(triangles)
    if unshared:
        raise InputError(f"{where}: the boundary triangles are not a closed manifold surface "
                         f"({unshared} edges not shared by exactly two)")


def outside_tetrahedra(points: np.ndarray, tets: np.ndarray, wall: geometry.Wall) -> tuple[int, float, float]:
    """How the (M, 4) ``tets`` on (N, 3) ``points`` stay inside the closed ``wall``: (the number
    whose centroid lies outside it, the largest such distance from the wall, that distance over
    the tetrahedron's longest edge; 0 where none lies outside)."""
    centroid = points[tets].mean(axis=1)
    # either orientation: a node set from elsewhere may bring its triangles facing inward
    out = np.flatnonzero(geometry._RayLocator(wall.vertices, wall.triangles).winding(centroid) == 0)
    if len(out) == 0:
        return 0, 0.0, 0.0
    edge = longest_edges(points, tets[out])
    # a tetrahedron with a corner on or inside the wall has the wall within an edge of its
    # centroid; one with no wall triangle that near lies wholly outside (an untrusted file)
    foot, which = wall_projector(wall, centroid[out], float(edge.max()))(centroid[out])
    distance = np.where(which >= 0, np.linalg.norm(foot - centroid[out], axis=1), np.inf)
    return int(len(out)), float(distance.max()), float(np.max(distance / edge))


def _wall(source, arrays: dict, points: np.ndarray, triangles: np.ndarray) -> geometry.Wall:
    """The container's wall of a Packing or of arrays that keep it; else (a node set from
    elsewhere) the surface of its boundary triangles."""
    if hasattr(source, "container"):
        return source.container.wall
    if "wall_vertices" in arrays and "wall_triangles" in arrays:
        tri = np.asarray(arrays["wall_triangles"])
        return geometry.Wall(arrays["wall_vertices"], tri, arrays.get("wall_surface", np.zeros(len(tri), np.int32)))
    return geometry.Wall(points, triangles, np.zeros(len(triangles), np.int32))


def _volume_group(groups: np.ndarray, names: np.ndarray) -> tuple[int, str]:
    """The physical volume of the tetrahedra: the packing's one physical volume if it has
    exactly one, else a new group 'container' (the npz does not say which tet is in which)."""
    vols = [(int(t), str(n)) for (d, t), n in zip(groups, names) if d == 3]
    if len(vols) == 1:
        return vols[0]
    return max([t for t, _ in vols], default=0) + 1, "container"


def _gmsh_mesh(points: np.ndarray, triangles: np.ndarray, tri_surface: np.ndarray, interior: np.ndarray,
               algorithms: tuple[str, ...], optimize: bool, where: str,
               timeout: float | None) -> tuple[np.ndarray, object, str, list[str]]:
    """gmsh's mesh on exactly the nodes by the first of ``algorithms`` that makes one, each body
    (:func:`bodies`) a volume: (raw tets (M, 4), the mesh to repair, the algorithm, the failures
    of those tried before it). GeometryError if none does."""
    triangle_body, interior_body = bodies(points, triangles, interior)
    failures = []
    for algorithm in algorithms:
        try:
            raw_mesh, optimised_mesh = gmsh_adapter.mesh_on_nodes(
                points, triangles, tri_surface, interior, algorithm, optimize, where=where, timeout=timeout,
                triangle_body=triangle_body, embedded_body=interior_body
            )
            return raw_mesh.tets, optimised_mesh if optimize else raw_mesh, algorithm, failures
        except GmshTimeoutError:
            raise
        except GeometryError as exc:
            failures.append(f"{algorithm}: {exc}")
    raise GeometryError(f"{where}: no tetrahedral mesh on exactly the packing's nodes ({'; '.join(failures)})")


def _check_inside(points: np.ndarray, tets: np.ndarray, wall: geometry.Wall, where: str) -> tuple[int, float, float]:
    """:func:`outside_tetrahedra`; GeometryError where a tetrahedron cuts across the wall."""
    n_outside, outside, share = outside_tetrahedra(points, tets, wall)
    if share > _OUTSIDE_TOLERANCE:
        how = (f"a centroid {outside:.3g} outside the container, {share:.2f} of its longest edge" if np.isfinite(share)
               else "a centroid farther outside the container than its longest edge")
        raise GeometryError(f"{where}: {n_outside} tetrahedra cut across the wall ({how}): the boundary triangles do "
                            "not follow the container's surface")
    return n_outside, outside, share


def mesh_packing(
    source, algorithms: tuple[str, ...] = ("hxt", "delaunay"), optimize: bool = True,
    gmsh_timeout: float | None = None,
) -> TetMesh:
    """Tetrahedralise a packing on exactly its nodes; the report holds volume and quality.

    ``source``: a :class:`~packmesh.pipeline.Packing`, a packing ``.npz`` path, or its arrays.
    ``algorithms``: gmsh 3D algorithms tried in turn until one adds no node; each gmsh call may
    take ``gmsh_timeout`` seconds. InputError for invalid nodes (kind against triangles,
    duplicates), GeometryError if no algorithm meshes exactly the nodes or a tet is flat.
    Nodes without surface triangles get those of :func:`carved_surface`."""
    where, a = _source_arrays(source)
    t0 = time.perf_counter()
    points = np.asarray(a["points"], dtype=np.float64)
    kind = np.asarray(a["kind"], dtype=np.int8)
    triangles = np.asarray(a.get("boundary_triangles", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    tri_surface = np.asarray(a.get("boundary_triangle_surface", np.zeros(0)), dtype=np.int32)
    if len(triangles) == 0:
        triangles, tri_surface = _carved(source, a, points, kind, where)
    check_nodes(points, kind, triangles, where)
    interior = np.flatnonzero(kind == 0)
    raw, vm, algorithm, failures = _gmsh_mesh(points, triangles, tri_surface, interior, algorithms, optimize, where,
                                              gmsh_timeout)
    optimised = quality(points, orient_positive(points, vm.tets)) if optimize else None
    tets, flips = repair_slivers(points, vm.tets, REPAIR_ANGLE) if optimize else (orient_positive(points, vm.tets), 0)
    # gmsh's raw mesh can hold a few (4 of about 4,800 in one 300-sphere cube); optimiser and flips remove them
    volumes = tet_volumes(points, tets)
    check_flat(volumes, tets, where, "" if optimize else " (optimize=True repairs them)")
    n_outside, outside, outside_share = _check_inside(points, tets, _wall(source, a, points, triangles), where)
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
        "n_outside": n_outside,
        "max_outside": outside,
        "max_outside_per_edge": outside_share,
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
