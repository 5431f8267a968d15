"""Delaunay flips of a surface triangulation on the wall: what they mend, what they never do."""

import numpy as np
import pytest
from conftest import box_surface

import packmesh
from packmesh import carve, surface_flips
from packmesh.geometry import Wall
from packmesh.surface_flips import _angle, delaunay_flips

PLANE = Wall(np.array([[-5.0, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]]), np.array([[0, 1, 2], [0, 2, 3]]),
             np.zeros(2, np.int32))


def _areas(points, tri):
    return 0.5 * np.cross(points[tri[:, 1]] - points[tri[:, 0]], points[tri[:, 2]] - points[tri[:, 0]])


def test_a_triangle_of_three_nodes_on_a_line_is_flipped_away():
    """A node pulled onto the edge of its neighbour leaves a triangle of zero area; flipping that
    edge gives two proper triangles in its place, facing the same way, covering the same area."""
    a, b, c, d, e = [0.0, 0, 0], [2.0, 0, 0], [1.0, 0, 0], [1.0, 1, 0], [1.0, -1, 0]
    points = np.array([a, b, c, d, e])
    tri = np.array([[0, 2, 1], [0, 1, 3], [2, 0, 4], [1, 2, 4]])
    out, flips = delaunay_flips(points, tri, PLANE, 1.0)
    normal = _areas(points, out)
    assert flips == 1
    assert np.all(normal[:, 2] > 0.1)  # none flat, all facing +z
    assert normal[:, 2].sum() == np.sum(_areas(points, tri)[:, 2])
    assert {2, 3} in [set(t) & {2, 3} for t in out.tolist()]  # the new edge c-d


def _opposite_angles(points, tri):
    """(E,) the sum of the two angles opposite each edge shared by two triangles."""
    half = tri[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    opposite = tri[:, [2, 0, 1]].reshape(-1)
    key = {tuple(h): k for k, h in enumerate(half.tolist())}
    sums = []
    for k, (i, j) in enumerate(half.tolist()):
        if i < j and (j, i) in key:
            m = key[(j, i)]
            sums.append(float(_angle(points[[opposite[k]]], points[[i]], points[[j]])[0]
                              + _angle(points[[opposite[m]]], points[[i]], points[[j]])[0]))
    return np.array(sums)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_flips_restore_a_scrambled_cube_surface(geometries, seed):
    """The cube's surface mesh with a quarter of its face edges flipped off Delaunay: the flips
    make every edge within a face Delaunay again, never cut across an edge of the cube (every
    triangle stays on one face), and keep the surface closed and its volume."""
    packing = packmesh.pack(geometries / "cube.geo", n=200, seed=0)
    arrays = packing.container_arrays()
    points, tri = packing.cloud()["points"], arrays["boundary_triangles"].astype(np.int64)
    rng = np.random.default_rng(seed)
    scrambled = tri.copy()
    half = scrambled[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    owner = np.repeat(np.arange(len(scrambled)), 3)
    index = {tuple(h): k for k, h in enumerate(half.tolist())}
    used = np.zeros(len(scrambled), bool)
    for k in rng.permutation(len(half))[: len(half) // 4]:
        i, j = half[k]
        m = index.get((j, i))
        t1, t2 = owner[k], owner[m] if m is not None else -1
        if m is None or used[t1] or used[t2]:
            continue
        c = scrambled[t1][~np.isin(scrambled[t1], [i, j])][0]
        d = scrambled[t2][~np.isin(scrambled[t2], [i, j])][0]
        on_face = [np.any(np.all(np.abs(points[[i, j, c, d]][:, ax] - points[i, ax]) < 1e-12)) for ax in range(3)]
        if not any(on_face) or (min(c, d), max(c, d)) in {tuple(sorted(h)) for h in half.tolist()}:
            continue
        scrambled[t1], scrambled[t2] = [i, d, c], [d, j, c]
        used[t1] = used[t2] = True
    assert np.count_nonzero(used) > 20
    mended, flips = delaunay_flips(points, scrambled, packing.container.wall, 0.1)
    assert flips >= np.count_nonzero(used) // 2
    corners = points[mended]
    one_face = np.zeros(len(mended), bool)
    for ax in range(3):
        for side in (0.0, 1.0):
            one_face |= np.all(np.abs(corners[:, :, ax] - side) < 1e-12, axis=1)
    assert one_face.all()
    assert carve.unshared_edges(mended) == 0
    six = np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2]))
    assert abs(six.sum() / 6.0 - 1.0) < 1e-12
    # every edge within a face is Delaunay (the edges along the cube's edges are not flippable)
    for ax in range(3):
        for side in (0.0, 1.0):
            face = mended[np.all(np.abs(corners[:, :, ax] - side) < 1e-12, axis=1)]
            assert _opposite_angles(points, face).max() <= np.pi + 1e-9


def test_no_flip_cuts_across_a_crease():
    """Two triangles meeting along a cube's edge, one on each face, with their far corners close
    to that edge: the edge is far from Delaunay, but its other diagonal cuts across the cube's
    edge, off the wall, so it stays; an empty surface is returned as it is."""
    box = Wall(*box_surface([0, 0, 0], [1, 1, 1]), np.zeros(12, np.int32))
    points = np.array([[0.2, 0, 0], [0.8, 0, 0], [0.5, 0.02, 0], [0.5, 0, 0.02]])
    tri = np.array([[1, 0, 2], [0, 1, 3]])
    assert _opposite_angles(points, tri).max() > np.pi + 0.5
    out, flips = delaunay_flips(points, tri, box, 0.5)
    assert flips == 0 and np.array_equal(out, tri)
    empty, none = delaunay_flips(points, np.zeros((0, 3), np.int64), box, 0.5)
    assert none == 0 and empty.shape == (0, 3)


def test_internal_nodes_outside_the_triangles_go_inside():
    """An internal node beyond a face of a closed surface goes to the margin past the nearest
    point of the surface, along the way to it; nodes inside and boundary nodes stay where they
    are."""
    corners, triangles = box_surface([0, 0, 0], [1, 1, 1])
    nodes = np.array([[0.5, 0.4, 1.05], [0.5, 0.5, 0.5], [1.02, 0.3, 0.6]])
    points = np.concatenate([corners, nodes])
    kind = np.r_[np.ones(8, np.int8), np.zeros(3, np.int8)]
    moved, count = surface_flips.inside_triangles(points, kind, triangles, 0.1, 0.5)
    assert count == 2
    assert np.allclose(moved[8], [0.5, 0.4, 0.9]) and np.allclose(moved[10], [0.9, 0.3, 0.6])
    assert np.array_equal(moved[:8], corners) and np.array_equal(moved[9], nodes[1])
    again, none = surface_flips.inside_triangles(moved, kind, triangles, 0.1, 0.5)
    assert none == 0 and np.array_equal(again, moved)
    # beyond an edge: towards the edge, inside both its faces (along one face's normal it would
    # land on the other face's plane)
    edge = np.concatenate([corners, [[1.05, 0.5, 1.05]]])
    moved, count = surface_flips.inside_triangles(edge, np.r_[np.ones(8, np.int8), 0], triangles, 0.1, 0.5)
    assert count == 1 and np.allclose(moved[8], [1 - 0.1 / 2**0.5, 0.5, 1 - 0.1 / 2**0.5])
