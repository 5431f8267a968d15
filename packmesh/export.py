"""Writers for node clouds and meshes, one per format, behind one registry keyed by kind and suffix.

Every writer goes to a temporary file beside the target that is renamed into place only once
it is complete, so a failed run never leaves a partial output file.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from . import _lazy, files, packing_file
from .errors import InputError, OutputError

# meshio loads on the first write of a format it writes (its import costs a tenth of a second)
meshio = _lazy.Module("meshio")

FIELDS = ("points", "radius", "kind", "normal", "surface_tag", "physical_tag")
# Per-node arrays a cloud may carry besides ``FIELDS``: the target sphere diameter at each node
# (the size field's, or the drawn size's; a boundary node's own sphere diameter), and whether an
# internal sphere touches a smooth wall (1) or not (0).
OPTIONAL_FIELDS = ("target_size", "wall_contact")
# Optional .npz members that carry the container, so that ``packmesh tetra`` and ``packmesh
# quality`` need nothing but the packing file: the reference wall (for inside tests), the
# boundary nodes' surface triangles (indices into ``points``), the volume and the physical names;
# or, for a periodic box, its (3,) edges.
CONTAINER_FIELDS = (
    "wall_vertices", "wall_triangles", "wall_surface", "boundary_triangles", "boundary_triangle_surface",
    "container_volume", "surface_physical", "physical_groups", "physical_names", "periodic_box",
)
# npz members get this fixed timestamp so that the same packing gives the same bytes.
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)

# What a format writes: node clouds (a dict of the ``FIELDS`` arrays) or meshes (meshio.Mesh).
KINDS = {"cloud": "output format", "mesh": "mesh format"}
Writer = Callable[[Path, Any], None]
# One registry of every output format: (kind, suffix) -> writer, like meshio's writer map.
_WRITERS: dict[tuple[str, str], Writer] = {}


def register(kind: str, *suffixes: str) -> Callable[[Writer], Writer]:
    """Register the decorated ``writer(path, data)`` for ``kind`` ("cloud" or "mesh") and the
    file suffixes (lower case, with the dot)."""
    if kind not in KINDS:
        raise ValueError(f"unknown kind of output {kind!r}")

    def deco(fn: Writer) -> Writer:
        for s in suffixes:
            _WRITERS[kind, s] = fn
        return fn

    return deco


def suffixes(kind: str = "cloud") -> list[str]:
    """The suffixes packmesh writes for ``kind``, sorted."""
    return sorted(s for k, s in _WRITERS if k == kind)


def writer_for(path: str | Path, kind: str = "cloud") -> Writer:
    suffix = Path(path).suffix.lower()
    if (kind, suffix) not in _WRITERS:
        raise OutputError(f"{path}: unknown {KINDS[kind]} '{suffix}' (use one of {', '.join(suffixes(kind))})")
    return _WRITERS[kind, suffix]


def check_writable(path: str | Path, kind: str = "cloud") -> None:
    """Fail early, before any work, if ``path`` has no writer or its folder cannot be written."""
    writer_for(path, kind)
    check_folder(path)


def check_folder(path: str | Path) -> None:
    """Fail early if the file ``path`` could not be created."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"{path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise OutputError(f"{path}: folder {parent} is not writable")
    if path.is_dir():
        raise OutputError(f"{path}: is a folder")


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path with the same suffix beside ``path``, renamed onto it on success."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=parent)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({exc.strerror})") from exc
    os.close(fd)
    tmp_path = Path(tmp)
    # mkstemp makes the file private; give it the permissions a plain open() would
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({exc.strerror})") from exc
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write(path: str | Path, data: Any, kind: str = "cloud") -> None:
    """Write a node cloud (a dict of arrays named as in ``FIELDS``) or, with ``kind="mesh"``, a
    ``meshio.Mesh`` to ``path``, the format by suffix, atomically."""
    writer = writer_for(path, kind)
    with atomic_path(path) as tmp:
        writer(tmp, data)


def write_json(path: str | Path, data: dict) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")


@register("cloud", ".npz")
def _write_npz(path: Path, cloud: dict[str, np.ndarray]) -> None:
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in FIELDS + tuple(k for k in OPTIONAL_FIELDS + CONTAINER_FIELDS if k in cloud):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(cloud[name]), allow_pickle=False)
            zf.writestr(zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH), buf.getvalue())


@register("cloud", ".csv")
def _write_csv(path: Path, cloud: dict[str, np.ndarray]) -> None:
    p, nrm = cloud["points"], cloud["normal"]
    cols = [p[:, 0], p[:, 1], p[:, 2], cloud["radius"], cloud["kind"], nrm[:, 0], nrm[:, 1], nrm[:, 2],
            cloud["surface_tag"], cloud["physical_tag"]]
    fmt = ["%.17g"] * 4 + ["%d"] + ["%.17g"] * 3 + ["%d", "%d"]
    header = "x,y,z,radius,kind,nx,ny,nz,surface_tag,physical_tag"
    for name in OPTIONAL_FIELDS:
        if name in cloud:
            cols.append(cloud[name])
            fmt.append("%.17g")
            header += f",{name}"
    np.savetxt(path, np.column_stack(cols), delimiter=",", fmt=fmt, header=header, comments="")


def to_meshio(cloud: dict[str, np.ndarray]) -> meshio.Mesh:
    """The cloud as a meshio point cloud: one vertex cell per node, the arrays as point data."""
    n = len(cloud["points"])
    return meshio.Mesh(
        cloud["points"],
        [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))],
        point_data={
            "radius": cloud["radius"],
            "kind": cloud["kind"].astype(np.int32),
            "normal": cloud["normal"],
            "surface_tag": cloud["surface_tag"],
            "physical_tag": cloud["physical_tag"],
            **{k: cloud[k] for k in OPTIONAL_FIELDS if k in cloud},
        },
    )


@register("mesh", ".vtu")
def _write_vtu(path: Path, mesh: meshio.Mesh) -> None:
    meshio.write(path, mesh, file_format="vtu")


@register("mesh", ".xdmf")
def _write_xdmf(path: Path, mesh: meshio.Mesh) -> None:
    # XML data keeps everything in the one file (no .h5 beside it that the rename would orphan).
    meshio.xdmf.write(path, mesh, data_format="XML")


@register("cloud", ".vtk")
def _write_cloud_vtk(path: Path, cloud: dict[str, np.ndarray]) -> None:
    meshio.write(path, to_meshio(cloud), file_format="vtk", binary=True)


@register("cloud", ".vtu")
def _write_cloud_vtu(path: Path, cloud: dict[str, np.ndarray]) -> None:
    _write_vtu(path, to_meshio(cloud))


@register("cloud", ".xdmf")
def _write_cloud_xdmf(path: Path, cloud: dict[str, np.ndarray]) -> None:
    _write_xdmf(path, to_meshio(cloud))


def read_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Read a packmesh ``.npz`` node cloud back into a dict of arrays (the ``FIELDS``, and the
    ``CONTAINER_FIELDS`` when the file has them)."""
    with np.load(path, allow_pickle=False) as data:
        names = FIELDS + OPTIONAL_FIELDS + CONTAINER_FIELDS
        return packing_file.check({name: data[name] for name in names if name in data.files}, path)


def read_packing(path: str | Path) -> dict[str, np.ndarray]:
    """:func:`read_npz` of a file that must be a packing; InputError naming the file and the
    problem otherwise (wrong suffix, missing, unreadable, or without nodes)."""
    path = Path(path)
    if path.suffix.lower() != ".npz":
        raise InputError(f"{path}: a packing file is a .npz written by packmesh pack")
    files.check_input(path, InputError)
    try:
        cloud = read_npz(path)
    except InputError:
        raise
    except Exception as exc:  # any failure to parse the untrusted bytes (zip, zlib, npy header, size)
        raise InputError(f"{path}: {packing_file.read_error(exc, path)}") from exc
    missing = [k for k in ("points", "kind", "radius") if k not in cloud]
    if missing:
        raise InputError(f"{path}: not a packing file: missing {', '.join(missing)}")
    return cloud
