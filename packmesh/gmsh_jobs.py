"""The one module that imports gmsh; it runs only in the gmsh worker process (packmesh/worker.py).

gmsh's camelCase API stays in here. Each public job takes and returns plain data (paths,
NumPy arrays, the dataclasses of :mod:`packmesh.gmsh_adapter`), so that the parent process
sees nothing of gmsh. A loaded model stays loaded between jobs on the same file, inside one
:func:`session`; a job on another file, or one that builds its own model, ends that session
and starts a fresh one, so that options a script set never carry over to the next file.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Iterator
from pathlib import Path

import gmsh
import numpy as np

from .errors import GeometryError, InputError
from .gmsh_adapter import CAD_SUFFIXES, DISCRETE_SUFFIXES, ModelInfo, SurfaceMesh, VolumeMesh

# Classification of a discrete surface (STL, .msh) into patches before reparametrisation, as in
# gmsh's tutorial t13: an edge sharper than this dihedral angle (degrees) bounds a patch.
_CLASSIFY_ANGLE_DEG = 40.0
# 3D algorithms for a volume mesh on given nodes: HXT (10) is the faster and gives better
# tetrahedra after optimisation, but may insert a Steiner point to recover the boundary, where
# the classic Delaunay (1) often does not.
TET_ALGORITHMS = {"hxt": 10, "delaunay": 1}

# (path, trust_script, reparametrised, mtime_ns, size, meshed) of the model the open session holds.
_loaded: tuple | None = None
_session: contextlib.ExitStack | None = None


@contextlib.contextmanager
def session() -> Iterator[None]:
    """A gmsh session that is always finalised, with gmsh's messages at warning level.

    The worker's stdout is a log file, never the user's terminal: errors and warnings go
    there, so that a gmsh that dies without raising still leaves its last error behind.
    """
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 1)
        gmsh.option.setNumber("General.Verbosity", 2)
        gmsh.model.add("packmesh")
        yield
    finally:
        gmsh.finalize()


def _new_session() -> None:
    """End the open session, if any, and start a fresh one."""
    global _session, _loaded
    end_session()
    stack = contextlib.ExitStack()
    stack.enter_context(session())
    _session = stack


def end_session() -> None:
    global _session, _loaded
    _loaded = None
    if _session is not None:
        stack, _session = _session, None
        stack.close()


def _key(path: Path, trust_script: bool, reparametrise: bool) -> tuple:
    """What identifies a loaded model; the last item says whether a remesh has used it."""
    st = os.stat(path)
    return (str(path), trust_script, reparametrise, st.st_mtime_ns, st.st_size, False)


def _ensure_loaded(path: Path, trust_script: bool, reparametrise: bool = False) -> None:
    """Have ``path`` loaded in the open session (and, for a surface mesh, reparametrised)."""
    global _loaded
    key = _key(path, trust_script, reparametrise)
    if _loaded == key and _session is not None:
        return
    _new_session()
    _read(path)
    if reparametrise:
        _reparametrise(path)
    _loaded = key


def _last_error(exc: Exception) -> str:
    msg = str(exc).strip() or "gmsh failed"
    return msg.splitlines()[-1]


def _read(path: Path) -> None:
    """Read ``path`` into the current model; STL and ``.msh`` surfaces with duplicate nodes merged."""
    suffix = path.suffix.lower()
    if suffix == ".stl":
        _refuse_non_finite(path, _non_finite_stl_vertices(path))
    gmsh.logger.start()
    try:
        if suffix in DISCRETE_SUFFIXES:
            gmsh.merge(str(path))
            gmsh.model.mesh.removeDuplicateNodes()
        else:
            gmsh.open(str(path))
        errors = [m for m in gmsh.logger.get() if m.startswith("Error")]
    except Exception as exc:  # gmsh raises bare Exception
        raise GeometryError(f"{path}: {_last_error(exc)}") from exc
    finally:
        gmsh.logger.stop()
    if errors:
        raise GeometryError(f"{path}: {errors[-1].removeprefix('Error: ').strip()}")
    if not gmsh.model.getEntities():
        kind = "surface mesh" if suffix in DISCRETE_SUFFIXES else "shape"
        raise GeometryError(f"{path}: gmsh read no {kind} from the file (empty, or not a {suffix} file)")
    if suffix in DISCRETE_SUFFIXES:
        _, coords, _ = gmsh.model.mesh.getNodes()
        _refuse_non_finite(path, int(np.count_nonzero(~np.all(np.isfinite(np.reshape(coords, (-1, 3))), axis=1))))
    if suffix in CAD_SUFFIXES and not gmsh.model.getEntities(3):
        _sew_volume()


# a vertex line of an ASCII STL with a coordinate C's strtod reads as NaN or infinite
_NON_FINITE_VERTEX = re.compile(rb"\s*vertex\b[^\n]*?(?<![0-9A-Za-z_.])[-+]?(?:inf|nan)", re.IGNORECASE)
_STL_RECORD = np.dtype([("normal", "<f4", 3), ("vertex", "<f4", (3, 3)), ("attribute", "<u2")])


def _non_finite_stl_vertices(path: Path) -> int:
    """How many vertices of the STL file ``path`` have a NaN or infinite coordinate: gmsh drops
    their triangles as degenerate, which leaves a hole in the wall or no surface at all."""
    with path.open("rb") as fh:
        head = fh.read(84)
    if len(head) == 84 and path.stat().st_size == 84 + _STL_RECORD.itemsize * int.from_bytes(head[80:], "little"):
        vertices = np.fromfile(path, dtype=_STL_RECORD, offset=84)["vertex"].reshape(-1, 3)
        return int(np.count_nonzero(~np.all(np.isfinite(vertices), axis=1)))
    with path.open("rb") as fh:  # ASCII (text bytes never spell a binary NaN or infinity)
        return sum(1 for line in fh if _NON_FINITE_VERTEX.match(line))


def _refuse_non_finite(path: Path, bad: int) -> None:
    if bad:
        what = "1 vertex" if bad == 1 else f"{bad} vertices"
        raise GeometryError(f"{path}: {what} with NaN or infinite coordinates")


def _sew_volume() -> None:
    """Make a volume of the surfaces of a CAD file that has none (IGES often carries faces only)."""
    surfaces = [t for _, t in gmsh.model.getEntities(2)]
    if not surfaces:
        return
    try:
        # sew the faces into shared edges first, then close the shell into a solid
        gmsh.model.occ.healShapes([], 1e-6, True, True, True, True, True)
        gmsh.model.occ.synchronize()
        if not gmsh.model.getEntities(3):
            loop = gmsh.model.occ.addSurfaceLoop([t for _, t in gmsh.model.getEntities(2)], sewing=True)
            gmsh.model.occ.addVolume([loop])
            gmsh.model.occ.synchronize()
    except Exception:  # not a closed shell: the caller reports "no closed volume"
        gmsh.model.occ.synchronize()


def _reparametrise(path: Path) -> None:
    """Split a discrete surface into patches at sharp edges and give each a parametrisation
    (gmsh's classifySurfaces + createGeometry), so that gmsh can remesh it at any size."""
    try:
        gmsh.model.mesh.classifySurfaces(np.radians(_CLASSIFY_ANGLE_DEG), True, True, np.pi)
        gmsh.model.mesh.createGeometry()
    except Exception as exc:
        raise GeometryError(f"{path}: gmsh could not reparametrise the surface: {_last_error(exc)}") from exc
    if not gmsh.model.getEntities(2):
        raise GeometryError(f"{path}: gmsh could not reparametrise the surface (no patches)")


def describe(discrete: bool = False) -> ModelInfo:
    """Describe the entities of the current model."""
    volumes = [t for _, t in gmsh.model.getEntities(3)]
    surfaces = [t for _, t in gmsh.model.getEntities(2)]
    surface_volumes = {s: tuple(int(v) for v in gmsh.model.getAdjacencies(2, s)[0]) for s in surfaces}
    groups = []
    for dim, tag in gmsh.model.getPhysicalGroups():
        name = gmsh.model.getPhysicalName(dim, tag)
        ents = tuple(int(e) for e in gmsh.model.getEntitiesForPhysicalGroup(dim, tag))
        groups.append((dim, tag, name, ents))
    if gmsh.model.getEntities():
        bbox = np.array(gmsh.model.getBoundingBox(-1, -1), dtype=float).reshape(2, 3)
    else:
        bbox = np.zeros((2, 3))
    occ_volume = {}
    for v in volumes:
        try:
            occ_volume[v] = float(gmsh.model.occ.getMass(3, v))
        except Exception:  # not an OpenCASCADE entity: the caller measures the mesh instead
            occ_volume = {}
            break
    return ModelInfo(volumes, surfaces, surface_volumes, groups, bbox, occ_volume, discrete)


def load(path: str, trust_script: bool = False) -> tuple[ModelInfo, SurfaceMesh | None]:
    """Job: read ``path`` and describe it; for an STL or ``.msh`` surface also its triangles."""
    p = Path(path)
    _ensure_loaded(p, trust_script)
    discrete = p.suffix.lower() in DISCRETE_SUFFIXES
    info = describe(discrete=discrete)
    return info, (_collect_triangles([t for _, t in gmsh.model.getEntities(2)]) if discrete else None)


def _reset_size_controls(clear: bool = True) -> None:
    """Undo whatever the input file said about mesh sizes, fields, and element kinds; with
    ``clear``, also remove the current mesh."""
    if clear:
        gmsh.model.mesh.clear()
    gmsh.model.mesh.removeConstraints()
    gmsh.model.mesh.removeSizeCallback()
    for tag in gmsh.model.mesh.field.list():
        gmsh.model.mesh.field.remove(tag)
    for name, value in (
        ("Mesh.MeshSizeFromPoints", 0),
        ("Mesh.MeshSizeFromParametricPoints", 0),
        ("Mesh.MeshSizeExtendFromBoundary", 0),
        ("Mesh.MeshSizeFactor", 1.0),
        ("Mesh.RecombineAll", 0),
        ("Mesh.ElementOrder", 1),
        ("Mesh.SubdivisionAlgorithm", 0),
        ("Mesh.Algorithm", 6),
        ("Mesh.CompoundClassify", 1),
    ):
        gmsh.option.setNumber(name, value)


# Cells per bounding-box edge of the grid the size callback interpolates on.
_SIZE_GRID = 64


def _set_size_field(points: np.ndarray, values: np.ndarray) -> None:
    """A mesh-size callback from the (k,) ``values`` at the (k, 3) ``points`` (the field arrives
    as numbers, never as code): inverse distance weighting of the nearest four points on a
    regular grid over their bounding box, then trilinear interpolation on that grid in each call
    (gmsh calls it for every candidate point, so it must cost microseconds)."""
    from scipy.spatial import cKDTree

    lo, hi = points.min(axis=0), points.max(axis=0)
    h = max(float(np.max(hi - lo)) / _SIZE_GRID, 1e-300)
    shape = np.maximum(np.ceil((hi - lo) / h).astype(int), 1) + 1
    grid = np.stack(np.meshgrid(*(lo[k] + h * np.arange(shape[k]) for k in range(3)), indexing="ij"), axis=-1)
    d, j = cKDTree(points).query(grid.reshape(-1, 3), k=min(4, len(points)))
    w = 1.0 / np.maximum(d.reshape(len(d), -1), 1e-12 * h) ** 2
    table = (np.sum(w * np.asarray(values, dtype=np.float64)[j.reshape(len(d), -1)], axis=1) / w.sum(axis=1)).tolist()
    (x0, y0, z0), (nx, ny, nz) = lo.tolist(), (int(shape[0]), int(shape[1]), int(shape[2]))

    def size(dim, tag, x, y, z, lc):
        fx, fy, fz = (min(max((x - x0) / h, 0.0), nx - 1.000001), min(max((y - y0) / h, 0.0), ny - 1.000001),
                      min(max((z - z0) / h, 0.0), nz - 1.000001))
        i, k, m = int(fx), int(fy), int(fz)
        fx, fy, fz = fx - i, fy - k, fz - m
        base = (i * ny + k) * nz + m
        out = 0.0
        for di, wx in ((0, 1.0 - fx), (1, fx)):
            for dk, wy in ((0, 1.0 - fy), (1, fy)):
                row = base + di * ny * nz + dk * nz
                out += wx * wy * ((1.0 - fz) * table[row] + fz * table[row + 1])
        return out

    gmsh.model.mesh.setSizeCallback(size)


def mesh_surfaces(path: str, size: float, surfaces: list[int] | None = None, curvature: int = 0,
                  size_min: float | None = None, trust_script: bool = False,
                  reparametrise: bool = False, algorithm: int = 6, size_points: np.ndarray | None = None,
                  size_values: np.ndarray | None = None) -> SurfaceMesh:
    """Job: mesh all surfaces of ``path`` with triangles of size ``size``; return those of ``surfaces``
    (the arguments are those of :func:`packmesh.gmsh_adapter.mesh_surfaces`)."""
    global _loaded
    if reparametrise and _loaded is not None and _loaded[-1]:
        # clearing a reparametrised surface's mesh leaves gmsh remeshing it very slowly (t13_data.stl:
        # minutes instead of seconds), so each remesh starts from the file again
        _loaded = None
    _ensure_loaded(Path(path), trust_script, reparametrise)
    _reset_size_controls(clear=not reparametrise)
    if reparametrise:
        _loaded = (*_loaded[:-1], True)
    gmsh.option.setNumber("Mesh.Algorithm", algorithm)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", curvature)
    gmsh.option.setNumber("Mesh.MeshSizeMax", size)
    gmsh.option.setNumber("Mesh.MeshSizeMin", size if size_min is None else size_min)
    if size_points is not None:
        _set_size_field(size_points, size_values)
    try:
        gmsh.model.mesh.generate(2)
    except Exception as exc:
        raise GeometryError(f"{path}: surface meshing failed: {_last_error(exc)}") from exc
    if surfaces is None:
        surfaces = [t for _, t in gmsh.model.getEntities(2)]
    return _collect_triangles(surfaces)


def _collect_triangles(surfaces: list[int]) -> SurfaceMesh:
    node_tags, coords, _ = gmsh.model.mesh.getNodes()
    coords = coords.reshape(-1, 3)
    lookup = np.full(int(node_tags.max()) + 1 if len(node_tags) else 1, -1, dtype=np.int64)
    lookup[node_tags.astype(np.int64)] = np.arange(len(node_tags))
    tris, owner = [], []
    for s in surfaces:
        types, _, nodes = gmsh.model.mesh.getElements(2, s)
        for etype, enodes in zip(types, nodes):
            if etype == 2:
                t = lookup[enodes.astype(np.int64)].reshape(-1, 3)
            elif etype == 3:  # quadrangles of a structured extrusion (Extrude ... Layers; Recombine)
                q = lookup[enodes.astype(np.int64)].reshape(-1, 4)
                t = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
            else:  # linear triangles and quadrangles only; anything else was switched off above
                raise GeometryError(f"surface {s}: unexpected element type {etype}")
            tris.append(t)
            owner.append(np.full(len(t), s, dtype=np.int32))
    if not tris:
        return SurfaceMesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int32))
    triangles = np.concatenate(tris)
    used, inverse = np.unique(triangles, return_inverse=True)
    return SurfaceMesh(coords[used].copy(), inverse.reshape(-1, 3), np.concatenate(owner))


def _add_discrete_surfaces(points: np.ndarray, triangles: np.ndarray, triangle_surface: np.ndarray) -> list[int]:
    """Add one discrete surface per distinct value of ``triangle_surface``, numbered from 1 in
    sorted order (the returned list); node tag = point index + 1.

    Each boundary node is added once, to the first surface that uses it; elements may refer to
    nodes of other entities, so shared edges need no duplicated nodes.
    """
    values, entity = np.unique(triangle_surface, return_inverse=True)
    tags = list(range(1, len(values) + 1))
    owned = np.zeros(len(points), dtype=bool)
    next_element = 1
    for s in tags:
        gmsh.model.addDiscreteEntity(2, s)
    for s in tags:
        tri = triangles[entity == s - 1]
        nodes = np.unique(tri)
        new = nodes[~owned[nodes]]
        owned[new] = True
        gmsh.model.mesh.addNodes(2, s, (new + 1).tolist(), points[new].ravel().tolist())
    for s in tags:
        tri = triangles[entity == s - 1]
        elements = list(range(next_element, next_element + len(tri)))
        gmsh.model.mesh.addElementsByType(s, 2, elements, (tri + 1).ravel().tolist())
        next_element += len(tri)
    return tags


def _embed_points(points: np.ndarray, embedded: np.ndarray, volume: int) -> None:
    """Embed the nodes ``embedded`` (indices into ``points``) in ``volume`` as fixed points."""
    tags = (embedded + 1).tolist()
    for tag in tags:
        gmsh.model.addDiscreteEntity(0, tag)
        gmsh.model.mesh.addNodes(0, tag, [tag], points[tag - 1].tolist())
    if tags:
        gmsh.model.mesh.embed(0, tags, 3, volume)


def mesh_on_nodes(points: np.ndarray, triangles: np.ndarray, triangle_surface: np.ndarray, embedded: np.ndarray,
                  algorithm: str = "hxt", optimize: bool = True, triangle_body: np.ndarray | None = None,
                  embedded_body: np.ndarray | None = None) -> tuple[VolumeMesh, VolumeMesh | None]:
    """Job: tetrahedralise the region bounded by ``triangles`` with exactly the given nodes (the
    arguments and result are those of :func:`packmesh.gmsh_adapter.mesh_on_nodes`). The first
    mesh is made without optimisation; with ``optimize`` gmsh's default tetrahedron optimiser
    then runs on it. Each body (``triangle_body``, ``embedded_body``) is a volume of its own:
    the discrete surfaces are those of each (surface tag, body) pair."""
    tri_body = np.zeros(len(triangles), np.int64) if triangle_body is None else triangle_body
    node_body = np.zeros(len(embedded), np.int64) if embedded_body is None else embedded_body
    _new_session()
    try:
        pairs, entity = np.unique(np.stack([tri_body, triangle_surface]), axis=1, return_inverse=True)
        surfaces = _add_discrete_surfaces(points, triangles, entity.reshape(-1))
        volumes = []
        for b in np.unique(tri_body):
            loop = gmsh.model.geo.addSurfaceLoop([surfaces[k] for k in np.flatnonzero(pairs[0] == b)])
            volumes.append(gmsh.model.geo.addVolume([loop]))
        gmsh.model.geo.synchronize()
        for b, volume in zip(np.unique(tri_body), volumes):
            _embed_points(points, embedded[node_body == b], volume)
        for name, value in (
            ("Mesh.MeshSizeExtendFromBoundary", 0),
            ("Mesh.MeshSizeFromPoints", 0),
            ("Mesh.MeshSizeFromCurvature", 0),
            ("Mesh.MeshSizeMin", 1e22),
            ("Mesh.MeshSizeMax", 1e22),
            ("Mesh.Algorithm3D", TET_ALGORITHMS[algorithm]),
            ("Mesh.Optimize", 0),
            ("Mesh.OptimizeNetgen", 0),
            ("Mesh.Renumber", 0),  # keep node tag = point index + 1
            ("Mesh.ElementOrder", 1),
        ):
            gmsh.option.setNumber(name, value)
        try:
            gmsh.model.mesh.generate(3)
        except Exception as exc:
            raise GeometryError(f"volume meshing failed: {_last_error(exc)}") from exc
        raw = _tets_on(points)
        if not optimize:
            return raw, None
        try:
            gmsh.model.mesh.optimize("")
        except Exception as exc:
            raise GeometryError(f"mesh optimisation failed: {_last_error(exc)}") from exc
        return raw, _tets_on(points)
    finally:
        end_session()


def _tets_on(points: np.ndarray) -> VolumeMesh:
    """The current model's tetrahedra, after checking that its nodes are exactly ``points``
    (node tag = index + 1): none added, none moved."""
    tags, coords, _ = gmsh.model.mesh.getNodes()
    if len(tags) != len(points) or int(tags.max()) > len(points):
        raise GeometryError(f"gmsh added {len(tags) - len(points)} nodes of its own to recover the boundary")
    order = np.argsort(tags)
    if not np.array_equal(coords.reshape(-1, 3)[order], points):
        raise GeometryError("gmsh moved nodes while meshing the volume")
    types, _, nodes = gmsh.model.mesh.getElements(3)
    if 4 not in list(types):
        raise GeometryError("gmsh made no tetrahedra (is the surface closed?)")
    tets = nodes[list(types).index(4)].astype(np.int64).reshape(-1, 4) - 1
    return VolumeMesh(points, tets)


def mesh_volume(path: str, size: float, trust_script: bool = False) -> VolumeMesh:
    """Job: gmsh's own default 3D mesh of the geometry file ``path`` at uniform size ``size`` (a
    reference for comparisons, not packmesh's mesh).

    Only the nodes used by tetrahedra are kept; ``on_wall`` marks those of surface triangles.
    """
    _ensure_loaded(Path(path), trust_script)
    _reset_size_controls()
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    gmsh.option.setNumber("Mesh.MeshSizeMax", size)
    gmsh.option.setNumber("Mesh.MeshSizeMin", 0.0)
    try:
        gmsh.model.mesh.generate(3)
    except Exception as exc:
        raise GeometryError(f"{path}: volume meshing failed: {_last_error(exc)}") from exc
    tags, coords, _ = gmsh.model.mesh.getNodes()
    lookup = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
    lookup[tags.astype(np.int64)] = np.arange(len(tags))
    _, tet_nodes = gmsh.model.mesh.getElementsByType(4)
    _, tri_nodes = gmsh.model.mesh.getElementsByType(2)
    tets = lookup[tet_nodes.astype(np.int64)].reshape(-1, 4)
    used, inverse = np.unique(tets, return_inverse=True)
    on_wall = np.zeros(len(tags), dtype=bool)
    on_wall[lookup[tri_nodes.astype(np.int64)]] = True
    return VolumeMesh(coords.reshape(-1, 3)[used].copy(), inverse.reshape(-1, 4), on_wall[used])


def size_field_nodes(path: str, trust_script: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Job: gmsh's 3-D mesh of the ``.geo`` file ``path`` at the file's own mesh sizes (its
    fields and options kept), and the local size at each node: the mean length of the edges of
    the tetrahedra at the node. Returns (nodes (N, 3), size (N,)). gmsh's API has no call that
    evaluates a field at given points, so the field is measured on the mesh it makes.
    InputError if the file defines no mesh-size field."""
    p = Path(path)
    _new_session()
    try:
        _read(p)
        if len(gmsh.model.mesh.field.list()) == 0:
            raise InputError(f"--size gmsh: {p} has no mesh-size field")
        try:
            gmsh.model.mesh.generate(3)
        except Exception as exc:
            raise GeometryError(f"{p}: volume meshing at the file's own sizes failed: {_last_error(exc)}") from exc
        tags, coords, _ = gmsh.model.mesh.getNodes()
        _, tet_nodes = gmsh.model.mesh.getElementsByType(4)
        if len(tet_nodes) == 0:
            raise GeometryError(f"{p}: gmsh made no tetrahedra at the file's own sizes")
        lookup = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
        lookup[tags.astype(np.int64)] = np.arange(len(tags))
        tets = lookup[tet_nodes.astype(np.int64)].reshape(-1, 4)
        pairs = tets[:, [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]].reshape(-1, 2)
        edges = np.unique(np.sort(pairs, axis=1), axis=0)
        xyz = coords.reshape(-1, 3)
        length = np.linalg.norm(xyz[edges[:, 0]] - xyz[edges[:, 1]], axis=1)
        total = np.bincount(edges.ravel(), np.repeat(length, 2), minlength=len(xyz))
        count = np.bincount(edges.ravel(), minlength=len(xyz))
        used = count > 0
        return xyz[used].copy(), total[used] / count[used]
    finally:
        end_session()


# The jobs the worker runs, by name.
JOBS = {"load": load, "mesh_surfaces": mesh_surfaces, "mesh_on_nodes": mesh_on_nodes, "mesh_volume": mesh_volume,
        "size_field_nodes": size_field_nodes}
