"""Node-set quality: lattices whose q, h and h/(2q) are known, boundary thinning, the quality CLI,
and the node-quality and RBF-FD examples at small size."""

import json
import math
import runpy
from pathlib import Path

import numpy as np
import pytest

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


def _on_wall(p: np.ndarray) -> np.ndarray:
    return np.any((p < 1e-12) | (p > 1 - 1e-12), axis=1).astype(np.int8)


def _simple_cubic(m: int) -> np.ndarray:
    g = np.linspace(0.0, 1.0, m + 1)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)


def _fcc(cells: int) -> np.ndarray:
    a = 1.0 / cells
    base = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]]) * a
    g = np.arange(cells + 1) * a
    p = (np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 1, 3) + base).reshape(-1, 3)
    return p[np.all(p <= 1 + 1e-12, axis=1)]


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
    p = _fcc(5)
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


def test_feature_classes_on_the_cube(packing):
    cloud, box = load_packing(packing)
    b = cloud["points"][cloud["kind"] == 1]
    cls = feature_class(b, box.wall, 1e-6)
    at_bound = np.sum((b < 1e-9) | (b > 1 - 1e-9), axis=1)
    assert np.array_equal(cls, np.select([at_bound == 3, at_bound == 2], [0, 1], 2))
    assert np.count_nonzero(cls == 0) == 8


def test_thinning_keeps_corners_edges_and_reaches_the_spacing(packing):
    cloud, box = load_packing(packing)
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


def test_quality_cli_report(packing, tmp_path, capsys):
    report = tmp_path / "q.json"
    assert main(["quality", str(packing), "--report", str(report), "--samples", "20000"]) == 0
    out = capsys.readouterr().out
    assert "mesh ratio h/(2q)" in out and "all thinned" in out
    rep = json.loads(report.read_text())
    for way in ("full", "thinned"):
        for group in ("all", "interior", "boundary"):
            g = rep[way][group]
            assert set(g) == GROUP_KEYS and all(v is not None for v in g.values()), (way, group)
            assert set(g["nearest_neighbour"]) == {"min", "mean", "max", "max_over_min", "cv"}
            assert g["mesh_ratio"] == pytest.approx(g["fill_distance"] / (2 * g["separation_distance"]))
            assert 0 < g["coverage"] < 1
        assert rep[way]["interior_boundary_gap"]["min_over_interior_spacing"] > 0.9  # spheres do not overlap
    assert rep["full"]["interior"] == rep["thinned"]["interior"]
    # full boundary nodes sit one radius apart, half the interior spacing: thinning raises q
    assert rep["thinned"]["all"]["separation_distance"] > 1.5 * rep["full"]["all"]["separation_distance"]
    assert rep["thinned"]["all"]["mesh_ratio"] < rep["full"]["all"]["mesh_ratio"]
    assert rep["n_interior"] == 300 and rep["thinning"]["nodes_kept"]["corner"] == 8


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


def test_pack_writes_thinned_boundary(packing, geometries, tmp_path):
    out = tmp_path / "thin.npz"
    assert main(["pack", str(geometries / "cube.geo"), "-n", "300", "--boundary-spacing", "interior",
                 "-o", str(out), "--report", str(tmp_path / "thin.json"), "--quiet"]) == 0
    written = read_npz(out)
    cloud, box = load_packing(packing)
    thinned, info = thin_cloud(cloud, box)
    assert set(written) == set(thinned)
    assert all(np.array_equal(written[k], thinned[k]) for k in written)
    assert np.count_nonzero(written["kind"] == 1) < 0.4 * np.count_nonzero(cloud["kind"] == 1)
    assert json.loads((tmp_path / "thin.json").read_text())["boundary_thinning"] == info


def test_example_node_quality(capsys):
    example = runpy.run_path(str(EXAMPLES / "node_quality.py"))
    rows = example["main"](["--n", "800", "--samples", "5000"])
    names = [r["name"] for r in rows]
    assert names == ["packmesh, full boundary", "packmesh, thinned boundary", "gmsh tet vertices",
                     "scipy PoissonDisk", "FCC lattice"]
    by = dict(zip(names, rows))
    assert by["FCC lattice"]["mesh_ratio"] == pytest.approx(1 / math.sqrt(2))
    assert all(abs(r["n"] / 800 - 1) < 0.2 for r in rows)
    assert by["packmesh, thinned boundary"]["mesh_ratio"] < by["packmesh, full boundary"]["mesh_ratio"]
    assert "h/(2q)" in capsys.readouterr().out


def test_example_rbffd_error_decreases():
    example = runpy.run_path(str(EXAMPLES / "rbffd_poisson.py"))
    res = example["main"](["--n", "50", "150", "350"])
    rows = res["rows"]
    for kind in ("full", "thinned", "fem"):
        rms = [r[f"{kind}_rms"] for r in rows]
        assert rms[0] > rms[1] > rms[2], (kind, rms)
        assert res["rates"][kind] > 1.0
    assert all(r["fem_nodes"] == pytest.approx(r["full_nodes"], rel=0.1) for r in rows)
