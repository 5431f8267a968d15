"""packmesh's gmsh calls, as high-level jobs that return plain NumPy arrays.

This module does not import gmsh: every job runs in the gmsh worker process (see
:mod:`packmesh.worker`; the gmsh code itself is :mod:`packmesh.gmsh_jobs`), with a deadline of
``timeout`` seconds (None for the worker's default). Files are checked here, in the calling
process, before gmsh sees them: their kind, and a ``.geo`` script's commands.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import files, geo_script, worker
from .errors import GeometryError, InputError

CAD_SUFFIXES = {".step", ".stp", ".brep", ".iges", ".igs"}
DISCRETE_SUFFIXES = {".stl", ".msh"}
SUPPORTED_SUFFIXES = {".geo"} | CAD_SUFFIXES | DISCRETE_SUFFIXES

@dataclass
class VolumeMesh:
    """A tetrahedral mesh: nodes (N, 3) float64, tets (M, 4) int64 indices into ``nodes``;
    on_wall (N,) bool, the nodes on the surface (None where not known)."""

    nodes: np.ndarray
    tets: np.ndarray
    on_wall: np.ndarray | None = None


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


def _check_file(path: Path) -> None:
    """Refuse, before gmsh sees it, a file gmsh must not read: wrong suffix, not a regular
    readable non-empty file, or a ``.geo`` script with unsafe commands (unless trusted)."""
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise GeometryError(
            f"{path}: unsupported file type '{path.suffix}' (use one of "
            + ", ".join(sorted(SUPPORTED_SUFFIXES))
            + ")"
        )
    files.check_input(path, GeometryError)


def load(
    path: Path, trust_script: bool = False, timeout: float | None = None
) -> tuple[ModelInfo, SurfaceMesh | None]:
    """Read ``path`` in the worker and describe it; for an STL / ``.msh`` surface mesh also
    return its triangles (duplicate nodes merged). The model stays loaded in the worker for
    the meshing calls that follow."""
    path = Path(path)
    _check_file(path)
    if path.suffix.lower() == ".geo":
        geo_script.check(path, trust_script)
    return worker.call("load", {"path": str(path.resolve()), "trust_script": trust_script},
                       where=str(path), phase="reading of the file", timeout=timeout)


# gmsh's 2D algorithms: Frontal-Delaunay (6) gives the most regular triangles; Delaunay (5) is the
# fallback where Frontal-Delaunay stalls (it took minutes on the gourd's revolved spline at some sizes).
SURFACE_ALGORITHMS = {"frontal-delaunay": 6, "delaunay": 5}


def mesh_surfaces(
    path: Path,
    size: float,
    surfaces: list[int] | None = None,
    curvature: int = 0,
    size_min: float | None = None,
    *,
    trust_script: bool = False,
    reparametrise: bool = False,
    algorithm: str = "frontal-delaunay",
    phase: str = "surface mesh",
    timeout: float | None = None,
    size_field: tuple[np.ndarray, np.ndarray] | None = None,
) -> SurfaceMesh:
    """gmsh's surface mesh of the file ``path`` (read with :func:`load` first) at size ``size``,
    the triangles of ``surfaces`` (None: all).

    With ``curvature`` > 0 the size also follows curvature (that many elements per 2 pi),
    bounded below by ``size_min``; otherwise the size is exactly ``size`` everywhere, whatever
    the file asked for. ``reparametrise``: an STL / ``.msh`` surface is first classified into
    patches and reparametrised (gmsh's classifySurfaces + createGeometry), so that it can be
    remeshed; its patches are the surfaces then. ``algorithm`` is one of :data:`SURFACE_ALGORITHMS`.
    ``size_field``: (points (k, 3), sizes (k,)), a varying size interpolated between the points
    (bounded by ``size_min`` and ``size``).
    """
    path = Path(path)
    kwargs = {"path": str(path.resolve()), "size": float(size), "surfaces": surfaces, "curvature": curvature,
              "size_min": size_min, "trust_script": trust_script, "reparametrise": reparametrise,
              "algorithm": SURFACE_ALGORITHMS[algorithm]}
    if size_field is not None:
        kwargs["size_points"] = np.ascontiguousarray(size_field[0], dtype=np.float64)
        kwargs["size_values"] = np.ascontiguousarray(size_field[1], dtype=np.float64)
    return worker.call("mesh_surfaces", kwargs, where=str(path), phase=phase, timeout=timeout)


def mesh_on_nodes(
    points: np.ndarray,
    triangles: np.ndarray,
    triangle_surface: np.ndarray,
    embedded: np.ndarray,
    algorithm: str = "hxt",
    optimize: bool = True,
    *,
    where: str = "packing",
    timeout: float | None = None,
    triangle_body: np.ndarray | None = None,
    embedded_body: np.ndarray | None = None,
) -> tuple[VolumeMesh, VolumeMesh | None]:
    """Tetrahedralise the region bounded by ``triangles`` with exactly the given nodes.

    points: (N, 3); triangles: (T, 3) indices into ``points``, a closed conforming surface;
    triangle_surface: (T,) surface tag of each triangle; embedded: (K,) indices of the interior
    nodes; triangle_body (T,) and embedded_body (K,): the body (from 0) of each triangle and
    node, where the surface is several bodies apart (:func:`packmesh.bodies.bodies`; default one
    body). gmsh meshes the volume of each body's surface loop with its interior nodes embedded
    and a mesh size so large that it refines nothing; with ``optimize`` its tetrahedron optimiser
    then runs (edge and face swaps only). Returns (raw mesh, optimised mesh or None). Raises
    GeometryError if gmsh fails or adds or moves a node.
    """
    kwargs = {"points": np.ascontiguousarray(points, dtype=np.float64),
              "triangles": np.ascontiguousarray(triangles, dtype=np.int64),
              "triangle_surface": np.ascontiguousarray(triangle_surface, dtype=np.int32),
              "embedded": np.ascontiguousarray(embedded, dtype=np.int64), "algorithm": algorithm,
              "optimize": optimize,
              "triangle_body": np.zeros(len(triangles), np.int64) if triangle_body is None
              else np.ascontiguousarray(triangle_body, dtype=np.int64),
              "embedded_body": np.zeros(len(embedded), np.int64) if embedded_body is None
              else np.ascontiguousarray(embedded_body, dtype=np.int64)}
    return worker.call("mesh_on_nodes", kwargs, where=where, phase=f"volume mesh ({algorithm}) on the nodes",
                       timeout=timeout)


def mesh_volume(path: Path, size: float, trust_script: bool = False, timeout: float | None = None) -> VolumeMesh:
    """gmsh's own default 3D mesh of the geometry file ``path`` at uniform size ``size`` (a
    reference for comparisons, not packmesh's mesh).

    Only the nodes used by tetrahedra are kept; ``on_wall`` marks those of surface triangles.
    """
    path = Path(path)
    load(path, trust_script, timeout)
    return worker.call("mesh_volume", {"path": str(path.resolve()), "size": float(size),
                                       "trust_script": trust_script},
                       where=str(path), phase="reference volume mesh", timeout=timeout)


def size_field_nodes(path: Path, trust_script: bool = False,
                     timeout: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The ``.geo`` script ``path``'s own background mesh-size field, measured on gmsh's 3-D mesh
    of it at the file's own sizes: (nodes (N, 3), local size (N,), the mean length of the
    edges at each node). The script is checked as for :func:`load`. InputError if it defines no
    mesh-size field, or sets none as its ``Background Field`` (looked for in the file itself,
    not in the files it includes)."""
    path = Path(path)
    _check_file(path)
    if path.suffix.lower() != ".geo":
        raise InputError(f"--size gmsh: {path} is not a .geo script")
    geo_script.check(path, trust_script)
    tokens = geo_script.tokenize(path.read_text(errors="replace"), str(path))
    if not any(a.text == "Background" and b.text == "Field" for a, b in zip(tokens, tokens[1:])):
        raise InputError(f"--size gmsh: {path} has no mesh-size field (no 'Background Field = ...;' in the file)")
    return worker.call("size_field_nodes", {"path": str(path.resolve()), "trust_script": trust_script},
                       where=str(path), phase="volume mesh at the file's own sizes", timeout=timeout)


def tet_mesh_with_nodes(
    path: Path, count: int, trust_script: bool = False, tolerance: float = 0.05, timeout: float | None = None
) -> VolumeMesh:
    """:func:`mesh_volume` with its size corrected (at most three meshes) until it has
    ``count`` nodes within ``tolerance``."""
    info, _ = load(Path(path), trust_script, timeout)
    volume = float(np.prod(info.bbox[1] - info.bbox[0]))
    size = (volume / count) ** (1.0 / 3.0)  # about one node per size^3 (measured on the cube)
    for _ in range(3):
        mesh = mesh_volume(path, size, trust_script, timeout)
        if abs(len(mesh.nodes) / count - 1.0) < tolerance:
            break
        size *= (len(mesh.nodes) / count) ** (1.0 / 3.0)
    return mesh
