"""The one module that talks to gmsh.

gmsh's camelCase API stays in here. Everything is wrapped in :func:`session`, so that
``initialize``/``finalize`` always pair, and the rest of packmesh sees plain NumPy arrays.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import gmsh
import numpy as np

from .errors import GeometryError, UnsafeGeometryError

CAD_SUFFIXES = {".step", ".stp", ".brep", ".iges", ".igs"}
DISCRETE_SUFFIXES = {".stl", ".msh"}
SUPPORTED_SUFFIXES = {".geo"} | CAD_SUFFIXES | DISCRETE_SUFFIXES

# gmsh script commands that start other programs; and ``Exit``, which would end the host process.
_SHELL_COMMANDS = ("System", "SystemCall", "NonBlockingSystemCall", "NonBlockingSystem", "OnelabRun")
_SHELL_RE = re.compile(r"\b(" + "|".join(_SHELL_COMMANDS) + r")\b")
_SOLVER_RE = re.compile(r"\bSolver\s*\.\s*(Executable|RemoteLogin)\w*")
_EXIT_RE = re.compile(r"\bExit\b")
_INCLUDE_RE = re.compile(r"\b(Include|Merge|MergeWithBoundingBox)\s*\"([^\"]*)\"")
# A merged file of these kinds is run by gmsh as a ONELAB client.
_EXECUTABLE_SUFFIXES = {".py", ".sh", ".exe", ".bat", ".pro", ""}


@dataclass
class ModelInfo:
    """What a loaded gmsh model contains.

    ``surface_volumes`` maps a surface tag to the volumes it bounds; ``physical_groups`` holds
    ``(dim, tag, name, entity_tags)``; ``occ_volume`` maps a volume tag to its exact
    OpenCASCADE volume where the kernel can tell it.
    """

    volumes: list[int]
    surfaces: list[int]
    surface_volumes: dict[int, tuple[int, ...]]
    physical_groups: list[tuple[int, int, str, tuple[int, ...]]]
    bbox: np.ndarray
    occ_volume: dict[int, float] = field(default_factory=dict)
    discrete: bool = False


@dataclass
class SurfaceMesh:
    """A triangulated surface.

    nodes: (N, 3) float64 coordinates; triangles: (T, 3) int64 indices into ``nodes``;
    triangle_surface: (T,) int32 tag of the surface entity each triangle belongs to.
    """

    nodes: np.ndarray
    triangles: np.ndarray
    triangle_surface: np.ndarray


@contextlib.contextmanager
def session() -> Iterator[None]:
    """A gmsh session that is always finalised, with gmsh's terminal output silenced.

    If the caller already runs gmsh, a fresh model is added and removed instead, so the
    caller's own model survives.
    """
    owner = not gmsh.isInitialized()
    if owner:
        gmsh.initialize(readConfigFiles=False, interruptible=False)
    else:
        previous = gmsh.model.getCurrent()
        before = set(gmsh.model.list())
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("packmesh")
        yield
    finally:
        if owner:
            gmsh.finalize()
        else:
            # gmsh.open may have added a model of its own: remove every model we added
            for name in set(gmsh.model.list()) - before:
                gmsh.model.setCurrent(name)
                gmsh.model.remove()
            gmsh.model.setCurrent(previous)


def _strip_comments(text: str) -> str:
    """Blank out comments and string contents, keeping line numbers and quotes in place."""
    out = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            j = n if j < 0 else j
            out.append(" " * (j - i))
            i = j
        elif text.startswith("/*", i):
            j = text.find("*/", i + 2)
            j = n if j < 0 else j + 2
            out.append(re.sub(r"[^\n]", " ", text[i:j]))
            i = j
        elif c == '"':
            j = i + 1
            while j < n and text[j] != '"' and text[j] != "\n":
                j += 2 if text[j] == "\\" else 1
            out.append('"' + re.sub(r"[^\n]", " ", text[i + 1 : j]) + ('"' if j < n else ""))
            i = j + 1
        else:
            out.append(c)
            i += 1
    return "".join(out)


def check_geo_script(path: Path, allow_shell: bool = False, _seen: set[Path] | None = None) -> None:
    """Refuse a ``.geo`` script (and the files it includes) that would run other programs.

    Raises UnsafeGeometryError naming the file and line. ``allow_shell`` permits shell
    commands; ``Exit`` is refused always, since it would end the calling process.
    """
    seen = _seen if _seen is not None else set()
    path = path.resolve()
    if path in seen:
        return
    seen.add(path)
    try:
        text = path.read_text(errors="replace")
    except OSError as exc:
        raise GeometryError(f"{path}: cannot read ({exc.strerror})") from exc
    code = _strip_comments(text)
    for lineno, (line, raw) in enumerate(zip(code.splitlines(), text.splitlines()), start=1):
        if _EXIT_RE.search(line):
            raise UnsafeGeometryError(f"{path}:{lineno}: 'Exit' would end the program; remove it")
        if not allow_shell:
            m = _SHELL_RE.search(line) or _SOLVER_RE.search(line)
            if m:
                raise UnsafeGeometryError(
                    f"{path}:{lineno}: refusing to run '{m.group(0)}' (the script runs other "
                    "programs); pass --allow-shell to permit it"
                )
        for m in _INCLUDE_RE.finditer(line):
            start = m.start(2)
            name = raw[start : raw.find('"', start)]
            target = (path.parent / name).resolve()
            if target.suffix.lower() == ".geo":
                check_geo_script(target, allow_shell, seen)
            elif target.suffix.lower() in _EXECUTABLE_SUFFIXES and not allow_shell:
                raise UnsafeGeometryError(
                    f"{path}:{lineno}: refusing to merge '{name}', which gmsh would run as a "
                    "program; pass --allow-shell to permit it"
                )


def _last_error(exc: Exception) -> str:
    msg = str(exc).strip() or "gmsh failed"
    return msg.splitlines()[-1]


def load(path: Path, allow_shell: bool = False) -> ModelInfo:
    """Read ``path`` into the current gmsh model and describe it.

    Must be called inside :func:`session`. STL and ``.msh`` surface meshes are loaded as
    discrete surfaces with duplicate nodes merged.
    """
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise GeometryError(
            f"{path}: unsupported file type '{path.suffix}' (use one of "
            + ", ".join(sorted(SUPPORTED_SUFFIXES))
            + ")"
        )
    if not path.is_file():
        raise GeometryError(f"{path}: no such file")
    try:
        with path.open("rb") as fh:
            fh.read(1)
    except OSError as exc:
        raise GeometryError(f"{path}: cannot read ({exc.strerror})") from exc
    if suffix == ".geo":
        check_geo_script(path, allow_shell)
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
    if suffix in CAD_SUFFIXES and not gmsh.model.getEntities(3):
        _sew_volume()
    return describe(discrete=suffix in DISCRETE_SUFFIXES)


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


def current_triangles() -> SurfaceMesh:
    """The triangles the current model already holds (an STL or ``.msh`` surface)."""
    return _collect_triangles([t for _, t in gmsh.model.getEntities(2)])


def _reset_size_controls() -> None:
    """Undo whatever the input file said about mesh sizes, fields, and element kinds."""
    gmsh.model.mesh.clear()
    gmsh.model.mesh.removeConstraints()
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


def mesh_surfaces(
    size: float, surfaces: list[int] | None = None, curvature: int = 0, size_min: float | None = None
) -> SurfaceMesh:
    """Mesh all surfaces with triangles of size ``size`` and return those of ``surfaces``.

    With ``curvature`` > 0 the size also follows curvature (that many elements per 2 pi),
    bounded below by ``size_min``; otherwise the size is exactly ``size`` everywhere,
    whatever the file asked for.
    """
    _reset_size_controls()
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", curvature)
    gmsh.option.setNumber("Mesh.MeshSizeMax", size)
    gmsh.option.setNumber("Mesh.MeshSizeMin", size if size_min is None else size_min)
    try:
        gmsh.model.mesh.generate(2)
    except Exception as exc:
        raise GeometryError(f"surface meshing failed: {_last_error(exc)}") from exc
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
            if etype != 2:  # linear triangles only; anything else was switched off above
                raise GeometryError(f"surface {s}: unexpected element type {etype}")
            t = lookup[enodes.astype(np.int64)].reshape(-1, 3)
            tris.append(t)
            owner.append(np.full(len(t), s, dtype=np.int32))
    if not tris:
        return SurfaceMesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int32))
    triangles = np.concatenate(tris)
    used, inverse = np.unique(triangles, return_inverse=True)
    return SurfaceMesh(coords[used].copy(), inverse.reshape(-1, 3), np.concatenate(owner))


# 3D algorithms tried in turn for a volume mesh on given nodes: HXT (10) is the faster and gives
# better tetrahedra after optimisation, but may insert a Steiner point to recover the boundary,
# where the classic Delaunay (1) often does not.
TET_ALGORITHMS = {"hxt": 10, "delaunay": 1}


@dataclass
class VolumeMesh:
    """A tetrahedral mesh: nodes (N, 3) float64, tets (M, 4) int64 indices into ``nodes``;
    on_wall (N,) bool, the nodes on the surface (None where not known)."""

    nodes: np.ndarray
    tets: np.ndarray
    on_wall: np.ndarray | None = None


def _add_discrete_surfaces(points: np.ndarray, triangles: np.ndarray, triangle_surface: np.ndarray) -> list[int]:
    """Add one discrete surface per tag in ``triangle_surface``; node tag = point index + 1.

    Each boundary node is added once, to the first surface that uses it; elements may refer to
    nodes of other entities, so shared edges need no duplicated nodes.
    """
    tags = sorted(int(s) for s in np.unique(triangle_surface))
    owned = np.zeros(len(points), dtype=bool)
    next_element = 1
    for s in tags:
        gmsh.model.addDiscreteEntity(2, s)
    for s in tags:
        tri = triangles[triangle_surface == s]
        nodes = np.unique(tri)
        new = nodes[~owned[nodes]]
        owned[new] = True
        gmsh.model.mesh.addNodes(2, s, (new + 1).tolist(), points[new].ravel().tolist())
    for s in tags:
        tri = triangles[triangle_surface == s]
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
    gmsh.model.mesh.embed(0, tags, 3, volume)


def mesh_on_nodes(
    points: np.ndarray,
    triangles: np.ndarray,
    triangle_surface: np.ndarray,
    embedded: np.ndarray,
    algorithm: str = "hxt",
) -> VolumeMesh:
    """Tetrahedralise the region bounded by ``triangles`` with exactly the given nodes.

    points: (N, 3); triangles: (T, 3) indices into ``points``, a closed conforming surface;
    triangle_surface: (T,) surface tag of each triangle; embedded: (K,) indices of the interior
    nodes. gmsh meshes the volume of the surface loop with the interior nodes embedded and a
    mesh size so large that it refines nothing, and no optimisation (see
    :func:`optimize_current`). Raises GeometryError if gmsh fails or adds a node of its own.
    Must run inside :func:`session`.
    """
    surfaces = _add_discrete_surfaces(points, triangles, triangle_surface)
    loop = gmsh.model.geo.addSurfaceLoop(surfaces)
    volume = gmsh.model.geo.addVolume([loop])
    gmsh.model.geo.synchronize()
    _embed_points(points, embedded, volume)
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
    return _tets_on(points)


def optimize_current(points: np.ndarray) -> VolumeMesh:
    """Run gmsh's default tetrahedron optimiser on the current volume mesh made by
    :func:`mesh_on_nodes` and return the result, checked to be on the same ``points``."""
    try:
        gmsh.model.mesh.optimize("")
    except Exception as exc:
        raise GeometryError(f"mesh optimisation failed: {_last_error(exc)}") from exc
    return _tets_on(points)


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


def mesh_volume(path: Path, size: float, allow_shell: bool = False) -> VolumeMesh:
    """gmsh's own default 3D mesh of the geometry file ``path`` at uniform size ``size`` (a
    reference for comparisons, not packmesh's mesh).

    Only the nodes used by tetrahedra are kept; ``on_wall`` marks those of surface triangles.
    Must run inside :func:`session`.
    """
    load(path, allow_shell)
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


def tet_mesh_with_nodes(path: Path, count: int, allow_shell: bool = False, tolerance: float = 0.05) -> VolumeMesh:
    """:func:`mesh_volume` with its size corrected (at most three meshes) until it has
    ``count`` nodes within ``tolerance``; opens its own :func:`session`."""
    with session():
        info = load(path, allow_shell)
    volume = float(np.prod(info.bbox[1] - info.bbox[0]))
    size = (volume / count) ** (1.0 / 3.0)  # about one node per size^3 (measured on the cube)
    for _ in range(3):
        with session():
            mesh = mesh_volume(path, size, allow_shell)
        if abs(len(mesh.nodes) / count - 1.0) < tolerance:
            break
        size *= (len(mesh.nodes) / count) ** (1.0 / 3.0)
    return mesh
