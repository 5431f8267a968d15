"""The per-member report: members by thickness on voxel volumes, by physical volume on a
two-block model, and the fill distance."""

from pathlib import Path

import numpy as np
import pytest

import packmesh
from packmesh.metrics import fill_distance, member_table, split_by_thickness

GEOMETRIES = Path(__file__).resolve().parent.parent / "geometries"


def _box(shape, *spans):
    mask = np.zeros(shape, dtype=bool)
    mask[tuple(slice(a, b) for a, b in spans)] = True
    return mask


def test_two_blocks_joined_by_a_bar_are_two_members():
    # blocks 20 voxels across, a bar 2 across between them (too small a part to be a member of
    # its own): the bar joins the nearer block
    mask = _box((70, 24, 24), (2, 22), (2, 22), (2, 22)) | _box((70, 24, 24), (48, 68), (2, 22), (2, 22))
    mask |= _box((70, 24, 24), (22, 48), (11, 13), (11, 13))
    labels, t = split_by_thickness(mask)
    assert labels.max() == 2 and t >= 2.0
    assert (labels[mask] > 0).all() and (labels[~mask] == 0).all()
    left, right = labels[12, 12, 12], labels[58, 12, 12]
    assert left != right
    assert labels[30, 12, 12] == left and labels[40, 12, 12] == right


def test_a_block_is_one_member_and_a_column_on_a_slab_two():
    block = _box((30, 30, 30), (2, 28), (2, 28), (2, 28))
    labels, t = split_by_thickness(block)
    assert labels.max() == 1 and t == 0.0
    # a slab 8 voxels thick under a column 12 voxels wide: the column fits a ball the slab does not
    frame = _box((50, 50, 50), (1, 49), (1, 49), (1, 9)) | _box((50, 50, 50), (19, 31), (19, 31), (9, 49))
    labels, _ = split_by_thickness(frame)
    assert labels.max() == 2
    assert labels[5, 5, 5] != labels[25, 25, 40]


def test_fill_distance_is_the_distance_to_the_nearest_node():
    nodes = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    points = np.array([[0.5, 0.0, 0.0], [0.0, 2.0, 0.0], [1.0, 0.0, 0.3]])
    assert np.allclose(fill_distance(points, nodes), [0.5, 2.0, 0.3])


def test_member_table_counts_and_densities():
    points = np.array([[x, 0.0, 0.0] for x in np.arange(10) + 0.5])
    label = (points[:, 0] > 5).astype(np.intp)
    free = np.ones(10, dtype=bool)
    free[0] = False
    radius = np.array([0.5, 0.5, 0.5])
    rows = member_table(label, np.array([0, 0, 1]), free, 1.0, points, radius, np.array([6, 2, 5]),
                        np.array([[0.5, 0, 0], [9.5, 0, 0]]), 1.0)
    sphere = 4.0 / 3.0 * np.pi * 0.125
    assert [r["n"] for r in rows] == [2, 1]
    assert np.isclose(rows[0]["packing_density"], 2 * sphere / 4.0)  # 4 of its 5 points are free
    assert np.isclose(rows[1]["packing_density"], sphere / 5.0)
    assert rows[0]["mean_coordination"] == 4.0 and rows[0]["rattler_fraction"] == 0.5
    assert np.isclose(rows[0]["fill_distance"], 4.0) and np.isclose(rows[1]["fill_distance"], 4.0)


def test_two_block_model_reports_its_two_volumes():
    result = packmesh.pack(GEOMETRIES / "two_blocks.geo", 400, seed=0)
    members = result.report["members"]
    assert len(members) == 2
    left = np.count_nonzero(result.centres[:, 0] < 1.0)
    assert sorted(m["n"] for m in members) == sorted([left, len(result.centres) - left])
    assert abs(members[0]["volume"] - 1.0) < 0.01 and abs(members[1]["volume"] - 1.0) < 0.01
    assert 0.5 < result.report["fill_distance"] < 1.5
    assert "members" not in packmesh.pack(GEOMETRIES / "cube.geo", 300, seed=0).report


# The civil structure reduced to one column per storey: two storeys of a 0.6 x 0.6 column 2.0
# high under a 1.6 x 1.6 slab 0.5 thick (the civil structure's members), 4.0 m^3
_TOWER = """SetFactory("OpenCASCADE");
Box(1) = {0.5, 0.5, 0, 0.6, 0.6, 2.0};
Box(2) = {0, 0, 2.0, 1.6, 1.6, 0.5};
Box(3) = {0.5, 0.5, 2.5, 0.6, 0.6, 2.0};
Box(4) = {0, 0, 4.5, 1.6, 1.6, 0.5};
BooleanUnion(100) = { Volume{1}; Delete; }{ Volume{2:4}; Delete; };
"""


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_member_of_a_two_storey_tower_jams(tmp_path, seed):
    # 1800 spheres: the members are 3.5-4.3 diameters across, as in the civil structure at a
    # third of the paper's count. Without the moves between jamming rounds (jam_rounds=0) seed 0
    # ends at Z 2.97 with 47 % rattlers, whole members rattling; with them every member is
    # jammed: member Z 4.57-5.10 at seed 0 (BAND below), 7.7-13.8 % rattlers over seeds 0-2
    path = tmp_path / "tower.geo"
    path.write_text(_TOWER)
    result = packmesh.pack(path, 1800, seed=seed, boundary_nodes="wall")
    rep = result.report
    assert rep["converged"] and rep["n_outside"] == 0
    assert rep["n_internal"] + rep["n_removed"] == 1800
    members = rep["members"]
    assert len(members) >= 3 and sum(m["n"] for m in members) == rep["n_internal"]
    assert min(m["mean_coordination"] for m in members) > 4.3
    assert rep["mean_coordination"] > 4.6 and rep["rattler_fraction"] < 0.2
    assert rep["fill_distance"] < 1.1
    # the stages of the jam partition the shrinking's iterations, and the moves have their own
    stages = rep["stage_iterations"]
    assert sum(stages.values()) == rep["phase_iterations"]["shrinking"]
    assert (rep["moved"] > 0) == (stages.get("after moves", 0) > 0)


@pytest.mark.parametrize("radius", [0.02, 0.05, 2.0])
def test_fill_distance_measured_outside_the_spheres_keeps_every_maximum(radius):
    # lattice points inside a node's sphere are skipped where a farther point decides the
    # maximum (the small radii), and measured where none does (2.0 covers everything): the
    # maximum over the whole set and over each member is the full measurement's, exactly
    from packmesh.metrics.members import _lattice_fill
    from packmesh.metrics.spheres import covered

    rng = np.random.default_rng(3)
    points, nodes = rng.random((20000, 3)), rng.random((300, 3))
    label = (3 * points[:, 0]).astype(np.intp)
    near = covered(points, nodes, np.full(len(nodes), radius))
    full = fill_distance(points, nodes)
    whole = _lattice_fill(points, nodes, near, radius)
    assert whole.max() == full.max()
    per = _lattice_fill(points, nodes, near, radius, label)
    assert [per[label == m].max() for m in range(3)] == [full[label == m].max() for m in range(3)]
    assert (0.0 < near.mean() < 1.0) if radius < 1.0 else near.all()
