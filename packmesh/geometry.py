"""The container: a closed, outward-oriented triangulated wall, its volume, and an inside test.

The wall comes from gmsh (a fine reference mesh of a CAD model, or the triangles of an STL /
``.msh`` file) and is checked, healed and oriented by :mod:`packmesh.surface`. The inside test
casts a ray along +z from every query point and sums the signed crossings (the winding
number), with a tie rule that makes shared edges count exactly once, so it is exact for
points off the wall and handles non-convex shapes, cavities and several volumes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numba as nb
import numpy as np

from . import gmsh_adapter, surface, worker
from .errors import GeometryError, GmshTimeoutError, InputError
from .packing.neighbours import JIT

# Reference-mesh resolution: elements per 2*pi of curvature, and the coarsest size as a
# fraction of the bounding-box diagonal. 48 per turn keeps the faceting error of curved walls
# (relative volume error ~ (2 pi / 48)^2 / 6 on a cylinder) near 0.3 %.
_CURVATURE_ELEMENTS = 48
_MAX_SIZE_FRACTION = 1.0 / 40.0
# The uniform reference size where curvature sizing does not finish within this share of the
# gmsh deadline: a chord error of a cylinder of radius R meshed at size h is about h^2 / (8 R).
_FALLBACK_SIZE_FRACTION = 1.0 / 100.0
_CURVATURE_SHARE = 0.25


@dataclass(frozen=True)
class Wall:
    """An outward-oriented closed triangulation.

    vertices: (V, 3) float64; triangles: (T, 3) int64, counter-clockwise seen from outside;
    surface: (T,) int32 surface entity tag of each triangle.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    surface: np.ndarray

    @property
    def corners(self) -> np.ndarray:
        """(T, 3, 3) the triangle corner coordinates."""
        return self.vertices[self.triangles]

    def area(self) -> float:
        c = self.corners
        return float(0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1).sum())

    def enclosed_volume(self) -> float:
        """Volume enclosed by the oriented wall (divergence theorem about the centroid of the
        vertices, so that a wall far from the origin loses no precision)."""
        c = self.corners - self.vertices.mean(0)
        return float(np.einsum("ij,ij->i", c[:, 0], np.cross(c[:, 1], c[:, 2])).sum() / 6.0)


@dataclass(frozen=True)
class Container:
    """A region to pack, as loaded from a geometry file.

    ``volume`` is the exact OpenCASCADE volume where the kernel reports one, else the
    volume enclosed by the reference wall (``volume_method`` says which). ``wall_surfaces``
    are the surface tags that bound the selected volumes; ``surface_physical`` maps a
    surface tag to its physical group tag.
    """

    source: Path
    wall: Wall
    volume: float
    volume_method: str
    volumes: tuple[int, ...]
    wall_surfaces: tuple[int, ...]
    surface_physical: dict[int, int]
    physical_groups: list[tuple[int, int, str, tuple[int, ...]]]
    discrete: bool
    trust_script: bool = False
    gmsh_timeout: float | None = None
    repairs: tuple[str, ...] = ()

    @property
    def bbox(self) -> np.ndarray:
        """(2, 3) lower and upper corner of the wall's bounding box."""
        return np.stack([self.wall.vertices.min(0), self.wall.vertices.max(0)])

    @property
    def surface_area(self) -> float:
        return self.wall.area()

    @cached_property
    def _locator(self) -> _RayLocator:
        return _RayLocator(self.wall.vertices, self.wall.triangles)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(M,) bool: whether each of the (M, 3) points lies inside the container."""
        return self._locator.winding(np.asarray(points, dtype=float).reshape(-1, 3)) > 0

    def lattice_points(self, count: int) -> np.ndarray:
        """(K, 3) the points inside of a regular lattice with ``count`` points per bounding-box
        volume, in a generic orientation so that it never lines up with the walls of a
        human-made model."""
        h = (float(np.prod(self.bbox[1] - self.bbox[0])) / max(count, 1)) ** (1.0 / 3.0)
        return self._locator.lattice_inside(h, _LATTICE_SHIFT)

    def sample(
        self, n: int, rng: np.random.Generator, exclude: Callable[[np.ndarray], np.ndarray] | None = None
    ) -> np.ndarray:
        """(n, 3) points drawn uniformly inside the container (rejection from its bounding box).

        ``exclude`` ((k, 3) points -> (k,) bool) rejects points too, e.g. those covered by the
        boundary spheres (the paper's hatched region is then what is sampled).
        """
        lo, hi = self.bbox
        fill = self.volume / float(np.prod(hi - lo))
        if exclude is not None:
            fill *= 0.5  # a first guess of the share left; the loop tops up what is missing
        out: list[np.ndarray] = []
        have = 0
        while have < n:
            batch = int(1.2 * (n - have) / max(fill, 1e-3)) + 64
            p = rng.uniform(lo, hi, size=(batch, 3))
            p = p[self.contains(p)]
            if exclude is not None:
                p = p[~exclude(p)]
            out.append(p)
            have += len(p)
        return np.concatenate(out)[:n]


# Golden-ratio offsets of the sample lattice within its cell.
_LATTICE_SHIFT = np.array([0.618034, 0.381966, 0.236068])


def _generic_rotation() -> np.ndarray:
    """A fixed rotation with irrational angles: rays along its z axis almost never pass exactly
    through the vertices or edges of human-made models (pole vertices, axis-aligned grids),
    where floating-point edge tests could disagree."""
    a, b, c = 0.5 * (np.sqrt(5.0) - 1.0), np.sqrt(2.0) - 1.0, np.pi / 7.0
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    ry = np.array([[np.cos(c), 0, np.sin(c)], [0, 1, 0], [-np.sin(c), 0, np.cos(c)]])
    return rz @ rx @ ry


_ROTATION = _generic_rotation()


def rotate(points: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """(M, 3) the (M, 3) ``points`` turned by the (3, 3) ``rotation`` (``points @ rotation.T``),
    summed in plain loops: BLAS's threads cost more than the product itself at three columns."""
    return np.einsum("ij,kj->ik", points, rotation)


@nb.njit(**JIT)
def _winding_numbers(p, start, count, cell_tris, ea, eb, ec, etie, esign, sign, weight, pa, pb, pc):
    """(P,) int32 sum of the crossing weights above each of the (P, 3) rotated points ``p``, given
    each point's candidate range (``start``, ``count``) in ``cell_tris``: the arithmetic of
    :meth:`_RayLocator._crossings` one candidate at a time, without its (pairs,) temporaries."""
    out = np.zeros(len(p), dtype=np.int32)
    for i in range(len(p)):
        x, y, z = p[i, 0], p[i, 1], p[i, 2]
        total = 0.0
        for j in range(start[i], start[i] + count[i]):
            t = cell_tris[j]
            hit = True
            for k in range(3):
                val = ea[t, k] * x + eb[t, k] * y + ec[t, k]
                if val == 0.0:
                    val = etie[t, k]
                if not val * esign[t, k] * sign[t] > 0:
                    hit = False
                    break
            if hit and pa[t] * x + pb[t] * y + pc[t] > z:
                total += weight[t]
        out[i] = np.int32(total)
    return out


@nb.njit(**JIT)
def _column_inside(first, key, weight, z_key):
    """(C, Z) bool: whether the weight of a column's crossings above each lattice height is
    positive (an inside point). Column c's crossings are ``first[c]:first[c + 1]`` of ``key`` and
    ``weight``; a point's key is its column plus ``z_key`` (Z,), on the crossings' scale."""
    out = np.zeros((len(first) - 1, len(z_key)), dtype=np.bool_)
    for c in range(len(first) - 1):
        for m in range(len(z_key)):
            point = c + z_key[m]
            total = 0.0
            for i in range(first[c], first[c + 1]):
                if key[i] > point:
                    total += weight[i]
            out[c, m] = total > 0.5
    return out


class _RayLocator:
    """Counts signed crossings of rays with a triangulation, vectorised over points.

    Rays run along the z axis of a fixed generic rotation. Triangles are binned on a uniform
    grid of the rotated xy plane by their bounding boxes; each point is tested only against
    the triangles of its cell.
    """

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, signed: bool = True):
        vertices = rotate(vertices, _ROTATION)
        c = vertices[triangles]
        area2 = (c[:, 1, 0] - c[:, 0, 0]) * (c[:, 2, 1] - c[:, 0, 1]) - (c[:, 1, 1] - c[:, 0, 1]) * (
            c[:, 2, 0] - c[:, 0, 0]
        )
        keep = area2 != 0.0  # vertical triangles cannot be crossed by a vertical ray
        self.v = vertices
        self.t = triangles[keep]
        self.sign = np.sign(area2[keep]).astype(np.int8)
        # what a crossing adds: its orientation for the winding number, 1 for parity
        self.weight = self.sign.astype(float) if signed else np.ones(len(self.sign))
        lo = c[keep, :, :2].min(1)
        hi = c[keep, :, :2].max(1)
        xy_lo = vertices[:, :2].min(0)
        xy_hi = vertices[:, :2].max(0)
        span = np.maximum(xy_hi - xy_lo, 1e-300)
        ncell = max(1, int(np.sqrt(max(len(self.t), 1) / 2.0)))
        self.origin = xy_lo
        self.cell = span / ncell
        self.ncell = ncell
        ilo = self._cell_index(lo)
        ihi = self._cell_index(hi)
        nx = ihi[:, 0] - ilo[:, 0] + 1
        ny = ihi[:, 1] - ilo[:, 1] + 1
        counts = nx * ny
        tri = np.repeat(np.arange(len(self.t)), counts)
        offset = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        cx = ilo[tri, 0] + offset % nx[tri]
        cy = ilo[tri, 1] + offset // nx[tri]
        cell_id = cx * ncell + cy
        order = np.argsort(cell_id, kind="stable")
        self.cell_tris = tri[order]
        self.cell_start = np.searchsorted(cell_id[order], np.arange(ncell * ncell + 1))
        # Edge functions val = a x + b y + c, computed from each edge's lower-index vertex so
        # that the two triangles sharing an edge get bit-identical values (negated when the
        # triangle runs the edge the other way); on an edge the canonical direction decides.
        t = self.t
        self.ea = np.empty((len(t), 3))
        self.eb = np.empty((len(t), 3))
        self.ec = np.empty((len(t), 3))
        self.etie = np.empty((len(t), 3))
        self.esign = np.empty((len(t), 3))
        for k, (a, b) in enumerate(((0, 1), (1, 2), (2, 0))):
            ia, ib = t[:, a], t[:, b]
            swap = ia > ib
            u = vertices[np.where(swap, ib, ia)]
            w = vertices[np.where(swap, ia, ib)]
            dx, dy = w[:, 0] - u[:, 0], w[:, 1] - u[:, 1]
            self.ea[:, k], self.eb[:, k] = -dy, dx
            self.ec[:, k] = dy * u[:, 0] - dx * u[:, 1]
            self.etie[:, k] = np.where((dx > 0) | ((dx == 0) & (dy > 0)), 1.0, -1.0) * np.finfo(float).tiny
            self.esign[:, k] = np.where(swap, -1.0, 1.0)
        # the plane of each triangle, z = pa x + pb y + pc
        c3 = vertices[t]
        nrm = np.cross(c3[:, 1] - c3[:, 0], c3[:, 2] - c3[:, 0])
        self.pa = -nrm[:, 0] / nrm[:, 2]
        self.pb = -nrm[:, 1] / nrm[:, 2]
        self.pc = c3[:, 0, 2] - self.pa * c3[:, 0, 0] - self.pb * c3[:, 0, 1]

    def _cell_index(self, xy: np.ndarray) -> np.ndarray:
        return np.clip(((xy - self.origin) / self.cell).astype(np.int64), 0, self.ncell - 1)

    def winding(self, points: np.ndarray) -> np.ndarray:
        """(M,) int32 winding number of every point of the (M, 3) array."""
        out = np.zeros(len(points), dtype=np.int32)
        points = rotate(points, _ROTATION)
        xy = points[:, :2]
        inside_box = np.all((xy >= self.origin) & (xy <= self.origin + self.cell * self.ncell), axis=1)
        idx = np.flatnonzero(inside_box)
        if len(idx) == 0 or len(self.t) == 0:
            return out
        ci = self._cell_index(xy[idx])
        cid = ci[:, 0] * self.ncell + ci[:, 1]
        start = self.cell_start[cid]
        out[idx] = _winding_numbers(
            np.ascontiguousarray(points[idx]), start, self.cell_start[cid + 1] - start, self.cell_tris,
            self.ea, self.eb, self.ec, self.etie, self.esign, self.sign, self.weight, self.pa, self.pb, self.pc)
        return out

    def _crossings(self, xy: np.ndarray, start: np.ndarray, count: np.ndarray) -> tuple[np.ndarray, ...]:
        """Where the vertical lines through the (P, 2) rotated points ``xy`` cross the wall:
        (line index, crossing height, weight), given each line's candidate range in the grid."""
        total = int(count.sum())
        pi = np.repeat(np.arange(len(xy)), count)
        offset = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
        ti = self.cell_tris[np.repeat(start, count) + offset]
        px, py = xy[pi, 0], xy[pi, 1]
        sign = self.sign[ti]
        hit = np.ones(total, dtype=bool)
        for k in range(3):
            val = self.ea[ti, k] * px + self.eb[ti, k] * py + self.ec[ti, k]
            val = np.where(val == 0.0, self.etie[ti, k], val) * self.esign[ti, k]
            hit &= val * sign > 0
        k = np.flatnonzero(hit)
        tk = ti[k]
        zc = self.pa[tk] * px[k] + self.pb[tk] * py[k] + self.pc[tk]
        return pi[k], zc, self.weight[tk]

    def lattice_inside(self, h: float, shift: np.ndarray) -> np.ndarray:
        """(K, 3) points of a regular lattice of spacing ``h`` (offset by ``shift`` cells) in
        the rotated frame that lie inside, in original coordinates.

        One ray per lattice column instead of one per point: the column's wall crossings are
        found once, and each point's winding number is the weight of the crossings above it.
        """
        lo, hi = self.v.min(0), self.v.max(0)
        axes = [lo[k] + h * (np.arange(int((hi[k] - lo[k]) / h) + 1) + shift[k]) for k in range(3)]
        axes = [a[a < hi[k]] for k, a in enumerate(axes)]
        gx, gy = np.meshgrid(axes[0], axes[1], indexing="ij")
        xy = np.column_stack([gx.ravel(), gy.ravel()])
        if len(self.t) == 0 or len(xy) == 0 or len(axes[2]) == 0:
            return np.zeros((0, 3))
        cid = self._cell_index(xy)
        cid = cid[:, 0] * self.ncell + cid[:, 1]
        start = self.cell_start[cid]
        col, zc, w = self._crossings(xy, start, self.cell_start[cid + 1] - start)
        # the crossings and the points of a column under one float key, column + height share
        z0, zspan = lo[2] - h, (hi[2] - lo[2]) + 2.0 * h
        key = col + 0.5 * (zc - z0) / zspan
        order = np.argsort(col, kind="stable")
        first = np.concatenate([[0], np.cumsum(np.bincount(col, minlength=len(xy)))])
        keep = _column_inside(first, key[order], w[order], 0.5 * (axes[2] - z0) / zspan).reshape(-1)
        nz = len(axes[2])
        at = np.flatnonzero(keep)
        pts = np.column_stack([xy[at // nz], axes[2][at % nz]])
        return rotate(pts, _ROTATION.T)

def _select_volumes(info: gmsh_adapter.ModelInfo, volumes, physical, where: str) -> tuple[int, ...]:
    if not info.volumes:
        raise GeometryError(f"{where}: no closed volume in the model (is it 2D only?)")
    chosen: set[int] = set()
    for v in volumes or ():
        if int(v) not in info.volumes:
            raise InputError(f"{where}: no volume with tag {v} (volumes: {sorted(info.volumes)})")
        chosen.add(int(v))
    for ph in physical or ():
        matches = [g for g in info.physical_groups if g[0] == 3 and (str(g[1]) == str(ph) or g[2] == str(ph))]
        if not matches:
            names = [g[2] or str(g[1]) for g in info.physical_groups if g[0] == 3]
            raise InputError(f"{where}: no physical volume '{ph}' (physical volumes: {names or 'none'})")
        for g in matches:
            chosen.update(g[3])
    return tuple(sorted(chosen or info.volumes))


def _surface_physical(info: gmsh_adapter.ModelInfo) -> dict[int, int]:
    mapping: dict[int, int] = {}
    for dim, tag, _, ents in sorted(info.physical_groups):
        if dim == 2:
            for s in ents:
                mapping.setdefault(int(s), int(tag))
    return mapping


def wall_surfaces(info: gmsh_adapter.ModelInfo, selected: tuple[int, ...]) -> list[int]:
    """Surfaces that bound exactly one selected volume: faces shared by two selected volumes are not walls."""
    sel = set(selected)
    return [s for s, vols in info.surface_volumes.items() if sum(v in sel for v in vols) == 1]


def _reference_mesh(
    path: Path, diag: float, walls: list[int], trust_script: bool, timeout: float | None
) -> tuple[gmsh_adapter.SurfaceMesh, list[str]]:
    """The reference wall: gmsh's surface mesh with the size following curvature, and the notes
    to report. gmsh's curvature sizing can loop forever on some built-in-kernel models (its
    tutorials t2 and t5); given a quarter of the deadline, it falls back to a uniform mesh at
    ``_FALLBACK_SIZE_FRACTION`` of the diagonal, said in the notes."""
    limit = worker.DEFAULT_TIMEOUT if timeout is None else timeout
    try:
        return gmsh_adapter.mesh_surfaces(
            path, diag * _MAX_SIZE_FRACTION, walls, curvature=_CURVATURE_ELEMENTS, size_min=diag * 1e-4,
            trust_script=trust_script, phase="reference surface mesh", timeout=_CURVATURE_SHARE * limit,
        ), []
    except GmshTimeoutError:
        size = diag * _FALLBACK_SIZE_FRACTION
        mesh = gmsh_adapter.mesh_surfaces(path, size, walls, trust_script=trust_script,
                                          phase="uniform reference surface mesh", timeout=timeout)
        return mesh, [f"reference wall meshed at the uniform size {size:.3g} (gmsh's curvature sizing did not "
                      f"finish within {_CURVATURE_SHARE * limit:.3g} s)"]


def load(
    path: str | Path,
    volumes: list[int] | None = None,
    physical: list[str] | None = None,
    trust_script: bool = False,
    gmsh_timeout: float | None = None,
) -> Container:
    """Load a geometry file as a :class:`Container`.

    Accepts ``.geo`` (built-in or OpenCASCADE), ``.step``/``.stp``, ``.brep``,
    ``.iges``/``.igs``, ``.stl`` and ``.msh``. ``volumes`` (tags) and ``physical`` (physical
    volume tags or names) select part of a multi-volume model; by default the container is
    the union of all volumes. ``trust_script`` skips the ``.geo`` safety check; every gmsh call
    may take ``gmsh_timeout`` seconds (None: the worker's default). Raises GeometryError /
    InputError with the file named.
    """
    path = Path(path)
    repairs: list[str] = []
    info, mesh = gmsh_adapter.load(path, trust_script, gmsh_timeout)
    if info.discrete:
        if volumes or physical:
            raise InputError(f"{path}: --volume/--physical need a CAD model; a surface mesh has one region")
        selected: tuple[int, ...] = ()
        walls = sorted(set(mesh.triangle_surface.tolist()))
        groups: list = []
    else:
        selected = _select_volumes(info, volumes, physical, str(path))
        walls = wall_surfaces(info, selected)
        diag = float(np.linalg.norm(info.bbox[1] - info.bbox[0]))
        mesh, note = _reference_mesh(path, diag, walls, trust_script, gmsh_timeout)
        repairs.extend(note)
        groups = info.physical_groups
    clean = surface.validate(mesh.nodes, mesh.triangles, mesh.triangle_surface, str(path))
    wall = Wall(clean.vertices, clean.triangles, clean.surface)
    occ = [info.occ_volume.get(v) for v in selected]
    if selected and all(x is not None for x in occ):
        volume, method = float(sum(occ)), "opencascade"
        surface.check_volume_agrees(volume, wall.enclosed_volume(), str(path))
    else:
        volume, method = wall.enclosed_volume(), "surface mesh"
    if not volume > 0:
        raise GeometryError(f"{path}: the surface encloses no volume")
    return Container(
        source=path,
        wall=wall,
        volume=volume,
        volume_method=method,
        volumes=selected,
        wall_surfaces=tuple(walls),
        surface_physical=_surface_physical(info),
        physical_groups=groups,
        discrete=info.discrete,
        trust_script=trust_script,
        gmsh_timeout=gmsh_timeout,
        repairs=tuple(repairs) + clean.repairs,
    )


def from_arrays(source: str | Path, arrays: dict[str, np.ndarray]) -> Container:
    """Rebuild a :class:`Container` from the ``CONTAINER_FIELDS`` of a packing ``.npz``.

    Enough for inside tests, the volume and physical tags; the CAD model itself is not kept.
    """
    missing = [k for k in ("wall_vertices", "wall_triangles", "wall_surface", "container_volume") if k not in arrays]
    if missing:
        raise InputError(f"{source}: no container data in this file (written by an older packmesh?): "
                         f"missing {', '.join(missing)}")
    wall = Wall(arrays["wall_vertices"], arrays["wall_triangles"], arrays["wall_surface"])
    sp = arrays.get("surface_physical", np.zeros((0, 2), np.int32))
    groups = arrays.get("physical_groups", np.zeros((0, 2), np.int32))
    names = arrays.get("physical_names", np.zeros(0, np.str_))
    return Container(
        source=Path(source),
        wall=wall,
        volume=float(np.asarray(arrays["container_volume"]).reshape(-1)[0]),
        volume_method="packing file",
        volumes=(),
        wall_surfaces=tuple(sorted(set(wall.surface.tolist()))),
        surface_physical={int(a): int(b) for a, b in sp},
        physical_groups=[(int(d), int(t), str(nm), ()) for (d, t), nm in zip(groups, names)],
        discrete=True,
    )
