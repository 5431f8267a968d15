"""A packing member by member: the container split into its members, and per member the sphere
count, density, coordination and rattlers; the fill distance of the node set.

A member is a connected part of the container once its thin connections are removed, or a
physical volume where the model has several. The thin connections are found on an
axis-aligned voxel grid of the container: the morphological opening of its volume by a ball
of radius t keeps what a ball of radius t fits in (a column wider than 2 t), the rest (a slab
thinner than 2 t) is left over; the connected parts of both are the members. Leftovers that
hold no ball nearly as large as t (the rounded-off edges and corners of a block) and parts
smaller than ``min_share`` of the container join the member next to them. t is the one of a
few trial radii that gives the most members.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from .spheres import covered

# A leftover of the opening is a member of its own only if it holds a ball of at least this
# fraction of the opening radius: a slab of half-thickness just under t does, the rounded-off
# edges (0.29 t) and corners (0.42 t) of a block do not.
_LEFTOVER_BALL = 0.7
# Leftover voxels less deep than this fraction of the opening radius join no leftover member.
_SHALLOW = 0.5
# Trial opening radii, geometric from two voxels to this fraction of the largest
# inscribed ball.
_TRIALS = 12
_TRIAL_TOP = 0.95
_FULL = np.ones((3, 3, 3), dtype=bool)


def _opening_split(mask: np.ndarray, depth: np.ndarray, t: float, min_voxels: int) -> tuple[np.ndarray, int]:
    """Members of the volume ``mask`` for the opening radius t (in voxels), given ``depth``, the
    distance of each voxel to the outside: a (mask.shape) label volume (0 outside and for voxels
    not yet assigned) and the member count."""
    core = depth > t
    opened = mask & (ndimage.distance_transform_edt(~core) <= t) if core.any() else np.zeros_like(mask)
    labels = np.zeros(mask.shape, dtype=np.int32)
    count = 0
    # the leftover's shallow voxels (the rounded-off edges of what the opening keeps) would join
    # separate leftovers along those edges; they go to the nearest member afterwards
    for part, leftover in ((opened, False), (mask & ~opened & (depth >= _SHALLOW * t), True)):
        lab, k = ndimage.label(part, structure=_FULL)
        if k == 0:
            continue
        size = np.bincount(lab.ravel(), minlength=k + 1)
        deepest = ndimage.maximum(depth, lab, np.arange(1, k + 1)) if leftover else np.full(k, np.inf)
        ok = np.flatnonzero((size[1:] >= min_voxels) & (np.asarray(deepest) >= _LEFTOVER_BALL * t)) + 1
        relabel = np.zeros(k + 1, dtype=np.int32)
        relabel[ok] = np.arange(count + 1, count + 1 + len(ok))
        labels = np.where(relabel[lab] > 0, relabel[lab], labels)
        count += len(ok)
    return labels, count


def split_by_thickness(mask: np.ndarray, min_share: float = 0.02) -> tuple[np.ndarray, float]:
    """Members of the boolean volume ``mask`` (see the module docstring): a label volume (1..k
    inside, 0 outside) and the opening radius in voxels (0 for a single member)."""
    depth = ndimage.distance_transform_edt(np.pad(mask, 1))[1:-1, 1:-1, 1:-1]
    min_voxels = max(1, int(min_share * np.count_nonzero(mask)))
    best, best_t, best_count = mask.astype(np.int32), 0.0, 1
    top = _TRIAL_TOP * float(depth.max())
    if top > 2.0:
        for t in np.geomspace(2.0, top, _TRIALS):
            labels, count = _opening_split(mask, depth, float(t), min_voxels)
            if count > best_count:
                best, best_t, best_count = labels, float(t), count
    if best_count > 1:
        # what joined no member goes to the nearest one
        _, near = ndimage.distance_transform_edt(best == 0, return_indices=True)
        best = np.where(mask, best[tuple(near)], 0)
    return best, best_t


def container_grid(container, voxels: int = 120_000, cell: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned grid of about ``voxels`` cells over the container's bounding box, or of
    cells ``cell`` across where that is coarser: (a, b, c) bool, cell centre inside; and the
    (a, b, c, 3) cell centres."""
    lo, hi = container.bbox
    h = max((float(np.prod(hi - lo)) / voxels) ** (1.0 / 3.0), cell)
    axes = [lo[k] + h * (np.arange(max(1, int(np.ceil((hi[k] - lo[k]) / h)))) + 0.5) for k in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    inside = np.asarray(container.contains(centres.reshape(-1, 3)), dtype=bool).reshape(centres.shape[:3])
    return inside, centres


# Grid cells per sphere diameter at most: a member is at least a couple of diameters across,
# so a finer grid than this resolves nothing the report can use (and at a few hundred spheres
# it costs more than the packing).
_CELLS_PER_DIAMETER = 3.0


def point_members(points: np.ndarray, container, parts=None, voxels: int = 120_000,
                  min_share: float = 0.02, spacing: float = 0.0) -> np.ndarray:
    """(K,) member label (0-based) of each of the (K, 3) points inside the container: by the
    inside tests ``parts`` (one vectorised (k, 3) -> (k,) bool test per physical volume; a
    point in none goes to the first) where given, else by thickness on a grid of about
    ``voxels`` cells, or of cells a third of ``spacing`` (the sphere diameter) across where
    that is coarser (:func:`split_by_thickness`), each point taking its nearest cell's member."""
    if parts:
        label = np.zeros(len(points), dtype=np.intp)
        for k in range(len(parts) - 1, -1, -1):
            label[np.asarray(parts[k](points), dtype=bool)] = k
        return label
    inside, centres = container_grid(container, voxels, spacing / _CELLS_PER_DIAMETER)
    labels, _ = split_by_thickness(inside, min_share)
    if labels.max() <= 1:
        return np.zeros(len(points), dtype=np.intp)
    _, near = cKDTree(centres[inside]).query(points, k=1)
    return labels[inside][near].astype(np.intp) - 1


def fill_distance(points: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """(K,) distance from each of the (K, 3) sample points to the nearest of the (m, 3) nodes;
    its maximum over the points of a region is that region's fill distance h."""
    d, _ = cKDTree(nodes).query(points, k=1)
    return d


def member_table(
    point_label: np.ndarray, sphere_label: np.ndarray, free: np.ndarray, weight: float, points: np.ndarray,
    radius: np.ndarray, coordination: np.ndarray, nodes: np.ndarray, spacing: float,
    h: np.ndarray | None = None,
) -> list[dict]:
    """Per member: spheres, density (b) (sphere volume over the member's envelope volume),
    mean coordination, rattler fraction (fewer than 4 contacts) and fill distance over
    ``spacing``.

    Args:
        point_label: (K,) member of each lattice point (0-based).
        sphere_label: (n,) member of each internal sphere.
        free: (K,) bool, lattice points not covered by a boundary sphere.
        weight: container volume per lattice point.
        points: (K, 3) lattice points.
        radius, coordination: (n,), (n,) the internal spheres.
        nodes: (m, 3) every node (internal and boundary), for the fill distance.
        spacing: the nominal node spacing (the mean internal diameter).
        h: (K,) :func:`fill_distance` of the points to the nodes, where already known.
    """
    k = int(point_label.max()) + 1 if len(point_label) else 0
    if h is None:
        h = fill_distance(points, nodes)
    vol = (4.0 / 3.0) * np.pi * radius**3
    rows = []
    for m in range(k):
        s = sphere_label == m
        env = float(np.count_nonzero(free & (point_label == m)) * weight)
        z = coordination[s]
        rows.append({
            "member": m,
            "n": int(np.count_nonzero(s)),
            "volume": float(np.count_nonzero(point_label == m) * weight),
            "packing_density": float(vol[s].sum() / env) if env > 0 else None,
            "mean_coordination": float(z.mean()) if len(z) else None,
            "rattler_fraction": float(np.mean(z < 4)) if len(z) else None,
            "fill_distance": float(h[point_label == m].max() / spacing) if np.any(point_label == m) else None,
            "centroid": [round(float(c), 4) for c in points[point_label == m].mean(0)],
        })
    return rows


def volume_parts(container) -> list | None:
    """One inside test per selected volume of a multi-volume model (each volume loaded on its
    own from the container's file), or None for a single volume."""
    if len(container.volumes) < 2:
        return None
    from .. import geometry

    return [geometry.load(container.source, volumes=[v], gmsh_timeout=container.gmsh_timeout).contains
            for v in container.volumes]


def _lattice_fill(points: np.ndarray, nodes: np.ndarray, near: np.ndarray, bound: float,
                  label: np.ndarray | None = None) -> np.ndarray:
    """(K,) :func:`fill_distance` of the (K, 3) ``points`` where it can be a maximum: a point of
    ``near`` (K,) bool lies within ``bound`` of a node, so where another point of its region
    (the whole set, or each member of ``label`` (K,)) is farther than ``bound`` it cannot be the
    region's farthest and gets -inf; the others are measured. The maximum over every region is
    :func:`fill_distance`'s, exactly (the distances measured are the same numbers)."""
    h = np.full(len(points), -np.inf)
    far = ~near
    h[far] = fill_distance(points[far], nodes)
    regions = [np.ones(len(points), dtype=bool)] if label is None else [label == m for m in np.unique(label)]
    for region in regions:
        # a margin over the bound: the sphere test and the tree's distance round differently
        if not np.max(h[region], initial=-np.inf) > bound * (1.0 + 1e-9):
            todo = region & near
            h[todo] = fill_distance(points[todo], nodes)
    return h


def members_report(
    container, lattice, free: np.ndarray, centres: np.ndarray, radius: np.ndarray, coordination: np.ndarray,
    boundary_points: np.ndarray, boundary_radius: np.ndarray | None = None,
) -> dict:
    """The report entries of the members (see :func:`member_table`): ``members`` (a list, only
    where there are two or more) and ``fill_distance``, the largest distance from a lattice
    point of the container to the nearest node, over the mean internal diameter.

    Args:
        container: the :class:`~packmesh.geometry.Container`.
        lattice: its sample :class:`~packmesh.metrics.spheres.Lattice`; free: (K,) bool, its
            points not covered by a boundary sphere.
        centres, radius, coordination: (n, 3), (n,), (n,) the internal spheres.
        boundary_points: (m, 3) the boundary nodes.
        boundary_radius: (m,) their spheres' radii, where ``free`` says which points they cover
            (None: ``free`` is not used for the fill distance).
    """
    nodes = np.concatenate([centres, boundary_points])
    spacing = 2.0 * float(np.mean(radius))
    # a lattice point inside a sphere is no farther than its radius from a node: only the
    # points outside every sphere can be the farthest
    near = covered(lattice.points, centres, radius)
    bound = float(np.max(radius))
    if boundary_radius is not None and len(boundary_radius):
        near |= ~free
        bound = max(bound, float(np.max(boundary_radius)))
    label = point_members(np.concatenate([lattice.points, centres]), container, volume_parts(container),
                          spacing=spacing)
    k = len(lattice.points)
    h = _lattice_fill(lattice.points, nodes, near, bound, label[:k] if label.max() > 0 else None)
    out: dict = {"fill_distance": float(h.max() / spacing)}
    if label.max() > 0:
        out["members"] = member_table(label[:k], label[k:], free, lattice.weight, lattice.points, radius,
                                      coordination, nodes, spacing, h)
    return out
