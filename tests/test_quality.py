"""Node-set quality: lattices whose q, h and h/(2q) are known, boundary thinning, the quality CLI,
and the node-quality and RBF-FD examples at small size."""

import json
import math
import runpy
from pathlib import Path

import numpy as np
import pytest
from conftest import fcc_lattice

from packmesh import load_geometry, read_npz
from packmesh.boundary_nodes import feature_class, thin_cloud
from packmesh.cli import main
from packmesh.metrics import load_packing, node_quality

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
GROUP_KEYS = {"n", "domain", "nearest_neighbour", "separation_distance", "fill_distance", "fill_distance_point",
              "mesh_ratio", "coverage"}
CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)


@pytest.fixture(scope="module")
def cube(geometries):
    return load_geometry(geometries / "cube.geo")


@pytest.fixture(scope="module")
def packing(tmp_path_factory, geometries):
    out = tmp_path_factory.mktemp("quality") / "cube.npz"
    assert main(["pack", str(geometries / "cube.geo"), "-n", "300", "-o", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def wall_packing(tmp_path_factory, geometries):
    """The same packing with its boundary spheres as the boundary nodes (--boundary-nodes wall)."""
    out = tmp_path_factory.mktemp("quality") / "cube-wall.npz"
    assert main(["pack", str(geometries / "cube.geo"), "-n", "300", "-o", str(out), "--quiet",
                 "--boundary-nodes", "wall"]) == 0
    return out


def _on_wall(p: np.ndarray) -> np.ndarray:
    return np.any((p < 1e-12) | (p > 1 - 1e-12), axis=1).astype(np.int8)


def _simple_cubic(m: int) -> np.ndarray:
    g = np.linspace(0.0, 1.0, m + 1)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)


def test_simple_cubic_lattice(cube):
    a = 1.0 / 6
    p = _simple_cubic(6)
    q = node_quality(p, cube, _on_wall(p), coverage_samples=50_000)
    whole = q["all"]
    assert whole["nearest_neighbour"]["min"] == pytest.approx(a) == whole["nearest_neighbour"]["max"]
    assert whole["nearest_neighbour"]["cv"] == pytest.approx(0.0, abs=1e-9)
    assert whole["separation_distance"] == pytest.approx(a / 2)
    # the cell centres are Voronoi vertices: h is found exactly
    assert whole["fill_distance"] == pytest.approx(a * math.sqrt(3) / 2)
    assert whole["mesh_ratio"] == pytest.approx(math.sqrt(3) / 2)
    # balls of radius a/2 on a closed simple cubic lattice fill pi/6 of the cube exactly
    assert whole["coverage"] == pytest.approx(math.pi / 6, abs=0.01)
    assert q["interior"]["fill_distance"] == pytest.approx(a * math.sqrt(3) / 2)
    assert q["interior"]["n"] == 5**3 and q["boundary"]["n"] == 7**3 - 5**3
    # on a face the nodes form a square grid: covering radius a/sqrt(2), found within the wall sampling
    hb = q["boundary"]["fill_distance"]
    assert a / math.sqrt(2) - q["surface_resolution"] <= hb <= a / math.sqrt(2) + 1e-12
    assert q["interior_boundary_gap"]["min_over_interior_spacing"] == pytest.approx(1.0)


def test_fcc_lattice(cube):
    a = 1.0 / 5
    p = fcc_lattice(5, 1.0 / 5, closed=True)
    whole = node_quality(p, cube, _on_wall(p), coverage_samples=50_000)["all"]
    assert whole["separation_distance"] == pytest.approx(a / (2 * math.sqrt(2)))
    # octahedral holes, and the square holes of the faces, are a/2 from their nodes
    assert whole["fill_distance"] == pytest.approx(a / 2)
    assert whole["mesh_ratio"] == pytest.approx(1 / math.sqrt(2))
    assert whole["coverage"] == pytest.approx(math.pi / (3 * math.sqrt(2)), abs=0.01)


def test_random_points_have_a_worse_mesh_ratio(cube):
    rng = np.random.default_rng(3)
    p = rng.random((800, 3))
    q = node_quality(p, cube, coverage_samples=20_000)
    assert q["all"]["mesh_ratio"] > 3 and q["boundary"]["n"] == 0 and q["boundary"]["mesh_ratio"] is None
    # h is the farthest distance from any point of the cube: at least that of a few probes
    probes = np.vstack([CORNERS, rng.random((2000, 3))])
    far = np.min(np.linalg.norm(probes[:, None] - p[None], axis=2), axis=1).max()
    assert q["all"]["fill_distance"] >= far - 1e-12


@pytest.mark.parametrize("which", ["packing", "wall_packing"])
def test_feature_classes_on_the_cube(which, request):
    cloud, box = load_packing(request.getfixturevalue(which))
    b = cloud["points"][cloud["kind"] == 1]
    cls = feature_class(b, box.wall, 1e-6)
    at_bound = np.sum((b < 1e-9) | (b > 1 - 1e-9), axis=1)
    assert np.array_equal(cls, np.select([at_bound == 3, at_bound == 2], [0, 1], 2))
    assert np.count_nonzero(cls == 0) == 8


def test_thinning_keeps_corners_edges_and_reaches_the_spacing(wall_packing):
    cloud, box = load_packing(wall_packing)
    thinned, info = thin_cloud(cloud, box)
    d = 2 * cloud["radius"][cloud["kind"] == 0].mean()
    b = thinned["points"][thinned["kind"] == 1]
    assert np.array_equal(thinned["points"][thinned["kind"] == 0], cloud["points"][cloud["kind"] == 0])
    assert np.min(np.linalg.norm(CORNERS[:, None] - b[None], axis=2), axis=1).max() < 1e-12
    # along every edge of the cube, no point is farther than d from a kept node on that edge
    t = np.linspace(0, 1, 401)
    for axis in range(3):
        for u, v in ((0, 0), (0, 1), (1, 0), (1, 1)):
            line = np.zeros((len(t), 3))
            line[:, axis] = t
            line[:, [k for k in range(3) if k != axis]] = (u, v)
            others = [k for k in range(3) if k != axis]
            on_edge = b[np.all(np.abs(b[:, others] - [u, v]) < 1e-9, axis=1)]
            assert np.min(np.abs(line[:, None, axis] - on_edge[None, :, axis]), axis=1).max() <= d
    nn = np.sort(np.linalg.norm(b[:, None] - b[None], axis=2), axis=1)[:, 1]
    # a subset of the boundary nodes reaches sqrt(3) times their spacing, here 1.1 d
    assert np.median(nn) == pytest.approx(d, rel=0.12) == info["median_spacing"]
    assert nn.min() > info["exclusion_distance"] >= 0.5 * d
    assert info["nodes_kept"]["corner"] == 8
    assert len(thinned["boundary_triangles"]) == 0


def test_quality_cli_report(packing, wall_packing, tmp_path, capsys):
    reps = {}
    for name, path in (("interior", packing), ("wall", wall_packing)):
        report = tmp_path / f"{name}.json"
        assert main(["quality", str(path), "--report", str(report), "--samples", "20000"]) == 0
        assert "mesh ratio h/(2q)" in capsys.readouterr().out
        rep = reps[name] = json.loads(report.read_text())
        for group in ("all", "interior", "boundary"):
            g = rep["nodes"][group]
            assert set(g) == GROUP_KEYS and all(v is not None for v in g.values()), (name, group)
            assert set(g["nearest_neighbour"]) == {"min", "mean", "max", "max_over_min", "cv"}
            assert g["mesh_ratio"] == pytest.approx(g["fill_distance"] / (2 * g["separation_distance"]))
            assert 0 < g["coverage"] < 1
        assert rep["nodes"]["interior_boundary_gap"]["min_over_interior_spacing"] > 0.6
        assert rep["n_interior"] <= 300
    # the wall's boundary spheres sit one radius apart, half the interior spacing: the default
    # boundary nodes, made for the interior spacing, have a larger q and a smaller mesh ratio
    full, ours = reps["wall"]["nodes"]["all"], reps["interior"]["nodes"]["all"]
    assert ours["separation_distance"] > 1.5 * full["separation_distance"]
    assert ours["mesh_ratio"] < 0.6 * full["mesh_ratio"]


def test_quality_cli_bad_inputs(geometries, tmp_path, capsys):
    np.savez(tmp_path / "bare.npz", points=np.eye(4, 3) + [0.1, 0.2, 0.3], kind=np.array([0, 0, 1, 1], np.int8),
             radius=np.ones(4))
    (tmp_path / "junk.npz").write_text("not a zip\n")
    report = str(tmp_path / "r.json")
    for argv, message in (
        ([str(tmp_path / "missing.npz"), "--report", report], "missing.npz: no such file"),
        ([str(geometries / "cube.geo"), "--report", report], "a packing file is a .npz"),
        ([str(tmp_path / "bare.npz"), "--report", report], "no container data"),
        ([str(tmp_path / "junk.npz"), "--report", report], "junk.npz: not a readable .npz file"),
        ([str(tmp_path / "bare.npz"), "--report", str(tmp_path / "r.txt")], "give a .json file name"),
    ):
        assert main(["quality", *argv]) == 1
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bare.npz", "junk.npz"]


def test_pack_writes_thinned_boundary(wall_packing, geometries, tmp_path):
    out = tmp_path / "thin.npz"
    assert main(["pack", str(geometries / "cube.geo"), "-n", "300", "--boundary-nodes", "thinned",
                 "-o", str(out), "--report", str(tmp_path / "thin.json"), "--quiet"]) == 0
    written = read_npz(out)
    cloud, box = load_packing(wall_packing)
    # the same packing (same seed); the boundary nodes a subset of its boundary spheres, corners kept
    inside = written["kind"] == 0
    assert np.array_equal(written["points"][inside], cloud["points"][cloud["kind"] == 0])
    wall = {tuple(p) for p in cloud["points"][cloud["kind"] == 1]}
    b = written["points"][~inside]
    assert all(tuple(p) in wall for p in b)
    assert np.min(np.linalg.norm(CORNERS[:, None] - b[None], axis=2), axis=1).max() < 1e-12
    assert len(b) < 0.4 * len(wall) and len(written["boundary_triangles"]) == 0
    nodes = json.loads((tmp_path / "thin.json").read_text())["nodes"]
    d = 2 * cloud["radius"][cloud["kind"] == 0].mean()
    assert nodes["boundary_nodes"] == "thinned" and nodes["median_spacing"] == pytest.approx(d, rel=0.12)


def test_example_node_quality(capsys):
    example = runpy.run_path(str(EXAMPLES / "node_quality.py"))
    rows = example["main"](["--n", "800", "--samples", "5000"])
    names = [r["name"] for r in rows]
    assert names[:5] == ["packmesh (default)", "packmesh --boundary-nodes wall", "gmsh tet vertices",
                         "scipy PoissonDisk", "FCC lattice"]
    assert [r["name"] for r in rows[5:]] == [name for name, _ in example["PUBLISHED"]]
    by = dict(zip(names, rows))
    assert by["FCC lattice"]["mesh_ratio"] == pytest.approx(1 / math.sqrt(2))
    assert all(abs(r["n"] / 800 - 1) < 0.2 for r in rows[:5])
    # the boundary nodes made for the interior spacing beat the boundary spheres and gmsh's vertices
    assert by["packmesh (default)"]["mesh_ratio"] < 0.6 * by["packmesh --boundary-nodes wall"]["mesh_ratio"]
    assert by["packmesh (default)"]["mesh_ratio"] < by["gmsh tet vertices"]["mesh_ratio"]
    out = capsys.readouterr().out
    assert "h/(2q)" in out and "published" in out


def test_example_rbffd_error_decreases():
    example = runpy.run_path(str(EXAMPLES / "rbffd_poisson.py"))
    res = example["main"](["--n", "50", "150", "350"])
    rows = res["rows"]
    for kind in ("full", "thinned", "fem"):
        rms = [r[f"{kind}_rms"] for r in rows]
        assert rms[0] > rms[1] > rms[2], (kind, rms)
        assert res["rates"][kind] > 1.0
    assert all(r["fem_nodes"] == pytest.approx(r["full_nodes"], rel=0.1) for r in rows)
