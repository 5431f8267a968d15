"""The studies in examples/ at small size: complete, sane tables and files (speed is measured
by the examples themselves, never here)."""

import json
import math
import runpy
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _example(name):
    return runpy.run_path(str(EXAMPLES / name))


def test_benchmark_quick(tmp_path, capsys):
    out = tmp_path / "bench.json"
    summary = _example("benchmark.py")["main"](["--quick", "--json", str(out), "--png", str(tmp_path / "b.png")])
    rows = summary["rows"]
    assert [r["n"] for r in rows] == [300, 1000]
    for r in rows:
        assert r["converged"] and r["n_outside"] == 0 and r["max_overlap_rate"] < 2.0e-4
        phases = r["phase_seconds"]
        assert {"surface_mesh", "seeding", "pre-expansion", "shrinking", "metrics", "export"} <= set(phases)
        assert all(v >= 0 for v in phases.values()) and sum(phases.values()) <= r["seconds"] * 1.01
        assert r["iterations"] > 0 and r["ms_per_iteration"] > 0 and r["peak_rss"] > 0
        # gmsh's mesh has about the same number of nodes as the packing
        assert abs(r["gmsh_nodes"] / r["nodes"] - 1) < 0.15 and r["gmsh_seconds"] > 0
        assert r["ratio_to_gmsh"] == pytest.approx(r["seconds"] / r["gmsh_seconds"])
    assert summary["warmup_seconds"] > 0
    assert math.isfinite(summary["exponent"]) and json.loads(out.read_text()) == json.loads(json.dumps(summary))
    assert (tmp_path / "b.png").read_bytes()[:4] == b"\x89PNG"
    table = capsys.readouterr().out
    assert "gmsh s" in table and "fitted exponent" in table and "round 1/1, n = 1000" in table


def test_benchmark_repeat_keeps_fastest_of_identical_runs(tmp_path, capsys):
    out = tmp_path / "bench.json"
    main = _example("benchmark.py")["main"]
    summary = main(["--sizes", "300", "--repeat", "2", "--json", str(out)])
    (row,) = summary["rows"]
    assert summary["repeat"] == 2 and len(row["seconds_all"]) == 2 and len(row["gmsh_seconds_all"]) == 2
    assert row["seconds"] == min(row["seconds_all"]) and row["gmsh_seconds"] == min(row["gmsh_seconds_all"])
    assert row["ratio_to_gmsh"] == pytest.approx(row["seconds"] / row["gmsh_seconds"])
    assert "round 2/2, n = 300" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["--sizes", "300", "--repeat", "0", "--json", str(out)])


def test_benchmark_seeds_give_means_over_distinct_packings(tmp_path, capsys):
    main = _example("benchmark.py")["main"]
    summary = main(["--sizes", "300", "--seeds", "0,1", "--no-gmsh", "--json", str(tmp_path / "b.json")])
    (row,) = summary["rows"]
    runs = row["per_seed"]
    assert summary["seeds"] == row["seeds"] == [0, 1] and len(runs) == 2
    # the seed reaches the packing: two seeds, two different packings
    assert len({(r["iterations"], r["packing_density"], r["mean_coordination"]) for r in runs}) == 2
    for key in ("seconds", "iterations", "packing_density", "mean_coordination"):
        assert row[key] == pytest.approx((runs[0][key] + runs[1][key]) / 2)
    busy = sum(r["phase_seconds"]["pre-expansion"] + r["phase_seconds"]["shrinking"] for r in runs)
    assert row["ms_per_iteration"] == pytest.approx(1e3 * busy / (runs[0]["iterations"] + runs[1]["iterations"]))
    assert row["converged"] and row["n_outside"] == 0 and row["max_overlap_rate"] < 2.0e-4
    out = capsys.readouterr().out
    assert "n = 300, seed 0" in out and "n = 300, seed 1" in out
    with pytest.raises(SystemExit):
        main(["--sizes", "300", "--seeds", "1,1", "--json", str(tmp_path / "b.json")])


def test_overlap_study_small(tmp_path):
    rows = _example("overlap_study.py")["main"](["--n", "300", "--rates", "0.4,0.5,0.7", "--out", str(tmp_path)])
    assert [r["overlap"] for r in rows] == [0.4, 0.5, 0.7]
    assert all(r["converged"] for r in rows)
    # a denser boundary layer has more spheres: about (1 - overlap)^-2
    counts = [r["n_boundary"] for r in rows]
    assert counts[0] < counts[1] < counts[2]
    assert counts[2] / counts[1] == pytest.approx((0.5 / 0.3) ** 2, rel=0.2)
    assert rows[1]["seconds_vs_0.5"] == 1.0
    assert json.loads((tmp_path / "overlap.json").read_text()) == rows
    assert (tmp_path / "overlap.png").exists()


def test_structure_button_hole_profile(tmp_path):
    data = _example("structure.py")["main"](
        ["--geometry", str(EXAMPLES.parent / "geometries" / "button.geo"), "--n", "1500", "--surfaces", "4,5,6,7",
         "--out", str(tmp_path)])
    x = np.array(data["wall_distance_over_d"])
    phi = np.array(data["wall_solid_fraction"], dtype=float)
    # the first layer next to the hole wall: a peak of solid fraction within about one
    # diameter of the wall, above the mean of the next diameter (layering)
    first = np.nanmax(phi[(x > 0.3) & (x < 1.2)])
    assert first > np.nanmean(phi[(x > 1.2) & (x < 2.0)])


def test_graded_rbffd_beats_uniform_at_equal_node_count(capsys):
    # the peak's width in proportion to the uniform spacing as at n = 10,000 with eps = 0.05
    # (eps / h about 1): below that neither set resolves the peak and a few nodes decide
    out = _example("graded_rbffd.py")["main"](["--n", "600", "--eps", "0.13"])
    (row,) = out["rows"]
    uniform, graded = row["uniform"], row["graded"]
    assert uniform["converged"] and graded["converged"]
    # the same total node count (interior plus thinned boundary) within the 1 % the count
    # matching aims at, with room for one more percent
    assert abs(graded["nodes"] / uniform["nodes"] - 1.0) < 0.02
    # the graded set has more nodes at the corner peak and wins on both norms (measured: 2.5x
    # and 2.1x with seed 0, 1.9x and 2.1x with seed 1)
    assert graded["max"] < 0.8 * uniform["max"] and graded["l2"] < 0.8 * uniform["l2"]
    assert "graded size field" in capsys.readouterr().out


def test_packed_bed_reproduces_the_sieve_curve_and_packs_densely(tmp_path, capsys):
    out = _example("packed_bed.py")["main"](["--n", "1500", "--margin", "1", "--out", str(tmp_path)])
    assert out["converged"] and out["n_outside"] == 0 and out["n"] == 1500
    dist = out["distribution"]
    # stratified draws: the number distribution within 1 / n of the curve (KS distance), and
    # every quantile by number and by mass within 2 % of the requested one
    assert dist["ks_distance"] <= 1.5 / 1500
    for weight in ("number", "volume"):
        got, want = np.array(dist[f"achieved_by_{weight}"]), np.array(dist[f"requested_by_{weight}"])
        assert np.all(np.abs(got / want - 1.0) < 0.02)
    # the core (one largest diameter from the wall) packs above equal spheres' 0.64 and at most
    # 0.02 above the Desmond-Weeks fit (0.676 for this curve)
    phi = out["density"]["core_density"]
    assert 0.645 < phi < out["desmond_weeks_requested"] + 0.02
    assert (tmp_path / "packed_bed.png").read_bytes()[:4] == b"\x89PNG"
    assert json.loads((tmp_path / "packed_bed.json").read_text())["n"] == 1500
    assert "Desmond & Weeks fit" in capsys.readouterr().out


def test_benchmark_sized_rows_beside_uniform(tmp_path, capsys):
    summary = _example("benchmark.py")["main"](
        ["--sizes", "600", "--kinds", "graded,uniform10", "--no-gmsh", "--json", str(tmp_path / "b.json")])
    (uniform,) = summary["rows"]
    rows = summary["sized_rows"]
    assert summary["kinds"] == ["uniform", "graded", "uniform10"]
    assert [r["kind"] for r in rows] == ["graded", "uniform10"]
    for r in rows:
        assert r["n"] == 600 and r["converged"] and r["n_outside"] == 0
        assert r["ratio_to_uniform"] == pytest.approx(r["seconds"] / uniform["seconds"])
        engine = r["phase_seconds"]["pre-expansion"] + r["phase_seconds"]["shrinking"]
        base = uniform["phase_seconds"]["pre-expansion"] + uniform["phase_seconds"]["shrinking"]
        assert r["engine_ratio_to_uniform"] == pytest.approx(engine / base)
        assert r["cpu_seconds"] > 0
        assert r["cpu_ratio_to_uniform"] == pytest.approx(r["cpu_seconds"] / uniform["cpu_seconds"])
    # a 10:1 uniform distribution packs denser than equal spheres (polydisperse close packing)
    assert rows[1]["packing_density"] > uniform["packing_density"]
    assert "engine x" in capsys.readouterr().out


def test_packed_bed_wall_small(tmp_path, capsys):
    """One tube, D/d = 5 and 8 diameters long: the middle's porosity near the packed-bed
    correlations (Benyahia & O'Neill 2005: 0.436 at D/d = 5), and a profile that starts empty at
    the wall and has its first minimum about half a diameter from it."""
    result = _example("packed_bed_wall.py")["main"](["--ratios", "5", "--length", "8", "--ends", "2",
                                                       "--out", str(tmp_path)])
    (row,) = result["rows"]
    assert row["converged"] and 4.8 < row["D_over_d"] < 5.2
    assert 0.39 < row["porosity"] < 0.47 and abs(row["porosity"] - row["benyahia_oneil"]) < 0.04
    y, eps = np.array(row["profile"]["y"]), np.array(row["profile"]["porosity"])
    assert eps[0] > 0.9 and 0.35 < y[np.argmin(np.where(y < 1, eps, np.inf))] < 0.65
    assert (tmp_path / "packed_bed_wall.json").exists()
    assert (tmp_path / "packed_bed_wall.png").read_bytes()[:4] == b"\x89PNG"
    assert "Benyahia & O'Neill" in capsys.readouterr().out


def test_iterations_stages_add_up_and_a_change_is_compared(capsys):
    out = _example("iterations.py")["main"](["-n", "300", "--seeds", "0", "--against", "fire_beta=0.2"])
    stages = ("compressed", "from above", "bisection", "after moves", "finish")
    for row in out["rows"] + out["against_rows"]:
        assert row["pre-expansion"] + sum(row[s] for s in stages) == row["iterations"]
        assert row["compressed"] > 0 and 0.5 < row["packing_density"] < 0.64
    # the same seeds with another shrink factor: other packings, compared in the same command
    assert out["against"] == {"fire_beta": 0.2}
    assert [r["iterations"] for r in out["rows"]] != [r["iterations"] for r in out["against_rows"]]
    table = capsys.readouterr().out
    assert "| mean ± std |" in table and "| mean_coordination |" in table


def test_iterations_of_a_graded_packing():
    main = _example("iterations.py")["main"]
    graded = main(["-n", "400", "--seeds", "0", "--size", "0.5 + 0.5 * x"])
    uniform = main(["-n", "400", "--seeds", "0"])
    row = graded["rows"][0]
    assert graded["sizes"] == {"size": "0.5 + 0.5 * x"}
    # the field reaches the packing: a graded run has no moves (equal spheres only) and other iterations
    assert row["moved"] == 0 and row["after moves"] == 0
    assert row["iterations"] != uniform["rows"][0]["iterations"] and 0.5 < row["packing_density"] < 0.64
