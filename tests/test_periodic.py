"""Periodic boxes: minimum-image forces and lists, the packed box (no overlap across the faces,
centres in the box, density and coordination in bands, determinism), the periodic mesh (tiles
the box, each node once, a valid 3-torus triangulation), the periodic finite-element solve
against its known answer, and the refusals."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

import packmesh
from packmesh import metrics, periodic_mesh
from packmesh.cli import main
from packmesh.errors import InputError
from packmesh.packing import forces
from packmesh.packing.system import OverlapSystem
from packmesh.periodic import pack_box, parse_box

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
# The box of examples/periodic_poisson.py
BOX = np.array([1.0, 1.0, 2.0])
MOLR_TOL = packmesh.PackingParameters().molr_tol


def _example(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def box2000():
    """2000 equal spheres jammed in the periodic box 1 x 1 x 2."""
    return pack_box(BOX, 2000, seed=3)


def _brute_min_image_overlap(x: np.ndarray, r: np.ndarray, box: np.ndarray) -> float:
    """Largest overlap rate over every pair, minimum image, by brute force (independent of the
    neighbour search)."""
    worst = 0.0
    for lo in range(0, len(x), 400):
        d = x[lo : lo + 400, None, :] - x[None, :, :]
        d -= box * np.round(d / box)
        dist = np.sqrt((d * d).sum(-1))
        rs = r[lo : lo + 400, None] + r[None, :]
        rate = (rs - dist) / rs
        idx = np.arange(lo, min(lo + 400, len(x)))
        rate[idx - lo, idx] = -np.inf  # a sphere with itself
        worst = max(worst, float(rate.max()))
    return worst


def test_a_pair_across_a_face_pushes_apart_through_the_image():
    L = np.array([2.0, 3.0, 4.0])
    # sphere 0 just inside x = 0, sphere 1 just inside x = L: 0.1 apart through the face
    x = np.array([[0.05, 1.0, 2.0], [1.95, 1.0, 2.0], [1.0, 2.0, 2.0]])
    r = np.full(3, 0.1)
    system = OverlapSystem.of(x, r, np.zeros((0, 3)), np.zeros(0), 0.5, box=L)
    pairs = set(zip(system.lists.i.tolist(), system.lists.j.tolist()))
    assert (0, 1) in pairs and (0, 2) not in pairs
    force, count, molr, _ = system.forces()
    # overlap 0.2 - 0.1 = 0.1 along x: 0 is pushed to +x (away from 1's image at -0.05), 1 to -x
    assert force[:, 0] == pytest.approx([0.1, 0.0, 0.0])
    assert force[:, 1] == pytest.approx([-0.1, 0.0, 0.0])
    assert count.tolist() == [1, 1, 0]
    assert molr == pytest.approx(0.5)
    # the compiled FIRE loop's kernel gives the same force
    pull = np.zeros((3, 3))
    forces.internal_pull_periodic(system.X, system.r, system.lists.i, system.lists.j, pull, system.walls.box)
    assert np.allclose(pull, force)
    # the pair distances (of the plug and load checks) are through the image too
    d, rs = system.pair_distances(np.array([0, 0, 1], dtype=np.int32), np.array([1, 2, 2], dtype=np.int32))
    assert d == pytest.approx([0.1, math.hypot(0.95, 1.0), math.hypot(0.95, 1.0)]) and rs == pytest.approx(0.2)
    # without the box the two are far apart and nothing overlaps
    free = OverlapSystem.of(x, r, np.zeros((0, 3)), np.zeros(0), 0.5)
    assert free.forces()[2] == 0.0
    assert free.pair_distances(np.array([0], dtype=np.int32), np.array([1], dtype=np.int32))[0] == pytest.approx(1.9)


def test_lists_wrap_the_centres_and_find_every_image_pair():
    rng = np.random.default_rng(1)
    L = np.array([3.0, 3.5, 4.0])
    x = rng.random((400, 3)) * L + rng.integers(-2, 3, (400, 3)) * L  # anywhere, some boxes away
    r = np.full(400, 0.25)
    system = OverlapSystem.of(x, r, np.zeros((0, 3)), np.zeros(0), 0.5, box=L)
    X = system.X.T
    assert np.all((X >= 0) & (X < L))
    shift = (X - x) / L
    assert np.allclose(shift, np.round(shift), atol=1e-12)  # moved by whole boxes only
    listed = list(zip(system.lists.i.tolist(), system.lists.j.tolist()))
    got = {tuple(sorted(p)) for p in listed}
    assert len(got) == len(listed)  # each pair once
    d = X[:, None, :] - X[None, :, :]
    d -= L * np.round(d / L)
    dist = np.sqrt((d * d).sum(-1))
    within = {(a, b) for a, b in zip(*np.nonzero(dist < 2.5 * 0.25)) if a < b}  # the cutoff (2 + skin) r
    assert got == within


def test_packed_box_no_overlap_centres_inside_density_and_coordination(box2000):
    p = box2000
    rep = p.report
    assert rep["converged"] and rep["n_internal"] == 2000
    assert np.all((p.centres >= 0.0) & (p.centres < BOX))
    assert _brute_min_image_overlap(p.centres, p.radius, BOX) < MOLR_TOL * 1.0001
    # exact density: the spheres' volume over the box volume
    assert rep["packing_density"] == pytest.approx(4 / 3 * math.pi * np.sum(p.radius**3) / np.prod(BOX), rel=1e-12)
    # a jammed packing of equal frictionless spheres (O'Hern et al. 2003: phi_J 0.639 +- 0.005 in
    # a periodic box; isostatic non-rattler Z = 6)
    assert 0.630 < rep["packing_density"] < 0.650
    assert 5.9 < rep["mean_coordination_nonrattler"] < 6.3
    assert 0.0 < rep["rattler_fraction"] < 0.08
    r, g = rep["radial_distribution"]["r_over_diameter"], rep["radial_distribution"]["g"]
    assert r[int(np.argmax(g))] == pytest.approx(1.0, abs=0.03)  # the contact peak
    assert np.mean(g[-20:]) == pytest.approx(1.0, abs=0.1)  # g -> 1 far away


def test_contacts_count_pairs_across_the_faces():
    L = np.full(3, 10.0)
    x = np.array([[0.0, 5.0, 5.0], [9.0, 5.0, 5.0], [5.0, 5.0, 5.0]])
    pairs = metrics.periodic_contacts(x, np.full(3, 0.5), L)
    assert sorted(map(tuple, pairs.tolist())) == [(0, 1)]
    assert metrics.nonrattlers(3, pairs).sum() == 0  # one contact each: rattlers all


def test_same_seed_same_packing_and_a_psd_box():
    a = pack_box((4.0, 4.0, 4.0), 300, seed=7)
    b = pack_box((4.0, 4.0, 4.0), 300, seed=7)
    c = pack_box((4.0, 4.0, 4.0), 300, seed=8)
    assert np.array_equal(a.centres, b.centres) and np.array_equal(a.radius, b.radius)
    assert not np.array_equal(a.centres, c.centres)
    psd = pack_box((6.0, 6.0, 6.0), 400, psd="lognormal:1,0.2", seed=2)
    rep = psd.report
    assert rep["converged"] and rep["psd_spec"] == "lognormal:1,0.2"
    assert np.all((psd.centres >= 0) & (psd.centres < 6.0))
    assert _brute_min_image_overlap(psd.centres, psd.radius, np.full(3, 6.0)) < MOLR_TOL * 1.0001
    assert 0.63 < rep["packing_density"] < 0.67 and rep["distribution"]["ks_distance"] < 0.05


def test_periodic_mesh_tiles_the_box_each_node_once(box2000):
    m = periodic_mesh.mesh_periodic(box2000)
    assert m.report["volume"] == pytest.approx(np.prod(BOX), rel=1e-12)
    vols = np.abs(np.einsum("ij,ij->i", np.cross(*(m.vertices()[:, 1:3] - m.vertices()[:, :1]).transpose(1, 0, 2)),
                            m.vertices()[:, 3] - m.vertices()[:, 0])) / 6
    assert vols.sum() == pytest.approx(np.prod(BOX), rel=1e-12)  # recomputed here
    assert len(m.points) == 2000 and np.array_equal(np.unique(m.tets), np.arange(2000))
    assert np.array_equal(m.points, box2000.centres)
    # a triangulation of the 3-torus: every face in exactly two tetrahedra (F = 2T), and Euler's
    # characteristic V - E + F - T = 0; edges and faces keyed by node ids and relative shifts

    def simplices(cols):
        ids, sh = m.tets[:, cols], m.shift[:, cols].astype(np.int64)
        order = np.argsort(ids, axis=1)
        ids = np.take_along_axis(ids, order, 1)
        sh = np.take_along_axis(sh, order[:, :, None], 1)
        sh = (sh - sh[:, :1]).reshape(len(ids), -1)
        return np.concatenate([ids, sh], axis=1)

    faces = np.unique(np.concatenate([simplices(f) for f in ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3))]), axis=0)
    edges = np.unique(np.concatenate([simplices(e) for e in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))]), axis=0)
    T = len(m.tets)
    assert len(faces) == 2 * T
    assert 2000 - len(edges) + len(faces) - T == 0


def test_periodic_poisson_matches_the_manufactured_solution(box2000):
    example = _example("periodic_poisson")
    fine = example.solve_on(box2000)
    coarse = example.solve(500, 0)
    assert fine["dofs"] == 2000 and fine["volume_error"] == pytest.approx(0.0, abs=1e-12)
    assert fine["rel_l2"] < 0.12
    order = math.log(coarse["rel_l2"] / fine["rel_l2"]) / math.log(coarse["h"] / fine["h"])
    assert 1.5 < order < 2.5  # P1: h^2


@pytest.mark.parametrize("spec", ["1,2", "a,1,1", "0,1,1", "-1,1,1", "inf,1,1", "1,1,1,1", "", "1_0,1,1"])
def test_bad_periodic_specs_are_one_line_usage_errors(spec, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["pack", "--periodic", spec, "-n", "100"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--periodic" in err
    with pytest.raises(InputError):
        parse_box(spec)


@pytest.mark.parametrize("extra", [["cube.geo"], ["--size", "0.1"], ["--overlap", "0.3"], ["--volume", "1"],
                                   ["--boundary-nodes", "wall"], []])
def test_periodic_refuses_container_options(extra, capsys, tmp_path):
    sizes = [] if extra == [] else ["-n", "100"]
    with pytest.raises(SystemExit) as exc:
        main(["pack", "--periodic", "5", *sizes, *extra, "-o", str(tmp_path / "x.npz")])
    assert exc.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "x.npz").exists()


def test_library_refusals(geometries):
    with pytest.raises(InputError, match="shortest edge"):
        pack_box((2.0, 2.0, 2.0), 10)  # spheres almost as large as the box
    with pytest.raises(InputError, match="no a geometry"):
        packmesh.pack(geometries / "cube.geo", 100, periodic=(5, 5, 5))
    with pytest.raises(InputError):
        packmesh.pack(n=100, periodic=(5, 5))
    with pytest.raises(InputError):
        pack_box((5, 5, 5), 100, radius=0.3)
    with pytest.raises(InputError):
        pack_box((5, 5, 5))


def test_cli_pack_and_tetra_files(tmp_path, capsys):
    out, rep, tet = tmp_path / "box.npz", tmp_path / "box.json", tmp_path / "box.vtu"
    assert main(["pack", "--periodic", "4,4,5", "-n", "300", "-o", str(out), "--report", str(rep), "--tet", str(tet),
                 "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "non-rattler coordination" in text and "volume / box volume" in text
    data = packmesh.read_npz(out)
    assert data["periodic_box"].tolist() == [4.0, 4.0, 5.0] and np.all(data["kind"] == 0)
    import json

    report = json.loads(rep.read_text())
    for key in ("packing_density", "mean_coordination", "mean_coordination_nonrattler", "rattler_fraction",
                "periodic_box", "radial_distribution"):
        assert key in report
    import meshio

    mesh = meshio.read(tet)
    assert len(mesh.points) == 300 and "periodic_shift_0" in mesh.cell_data
    assert main(["tetra", str(out), "-o", str(tmp_path / "t.xdmf")]) == 0
    assert main(["tetra", str(out), "-o", str(tmp_path / "t.msh")]) == 1
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "t.msh").exists()
    assert main(["quality", str(out)]) == 1


def test_periodic_npz_with_a_node_outside_the_box_is_refused(tmp_path, capsys):
    p = pack_box((4.0, 4.0, 4.0), 300, seed=1)
    p.write(tmp_path / "ok.npz")
    for suffix in (".vtu", ".csv", ".xdmf"):  # the other writers take a periodic cloud as it is
        p.write(tmp_path / f"ok{suffix}")
    import meshio

    assert np.allclose(meshio.read(tmp_path / "ok.vtu").points, p.centres)
    data = dict(np.load(tmp_path / "ok.npz"))
    data["points"][5, 0] = 4.5
    np.savez(tmp_path / "bad.npz", **data)
    assert main(["tetra", str(tmp_path / "bad.npz"), "-o", str(tmp_path / "m.vtu")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "outside the periodic box" in err
    assert not (tmp_path / "m.vtu").exists()


def test_radial_distribution_of_uncorrelated_points_is_one():
    rng = np.random.default_rng(0)
    x = rng.random((3000, 3)) * 10.0
    r, g = metrics.radial_distribution_periodic(x, np.full(3, 10.0), 4.0, 40)
    assert len(r) == 40 and r[-1] < 4.0
    assert np.mean(g[5:]) == pytest.approx(1.0, abs=0.03)  # minimum image: no edge loss
    with pytest.raises(ValueError):
        metrics.radial_distribution_periodic(x, np.full(3, 10.0), 5.0)


def test_radius_alone_sets_the_count():
    p = pack_box((4.0, 4.0, 4.0), radius=0.3, seed=1)
    rep = p.report
    assert rep["n_estimated"] == rep["n_internal"] == round(0.64 * 64 / (4 / 3 * math.pi * 0.3**3))
    assert rep["converged"] and rep["radius"] == pytest.approx(0.3, rel=0.03)


FAKE_PG = '''#!{python}
"""A stand-in for PackingGeneration.exe: a simple cubic lattice of unit-diameter spheres, and a
packing.nfo whose final porosity scales them to 0.999 of the lattice spacing."""
import math, os, pathlib, re, sys, time
if sys.argv[1] == "-ls" and "FAKE_PG_SLEEP" in os.environ:  # an LS that never jams
    print("Time: 0.01, reduced pressure: 1234.5", flush=True)
    time.sleep(float(os.environ["FAKE_PG_SLEEP"]))
import numpy as np
conf = pathlib.Path("generation.conf").read_text()
n = int(re.search(r"Particles count: *(\\d+)", conf).group(1))
edge = float(re.search(r"Packing size: *([0-9.eE+-]+)", conf).group(1))
m = round(n ** (1 / 3))
g = (np.arange(m) + 0.5) * edge / m
x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
np.column_stack([x, np.ones(n)]).astype("<f8").tofile("packing.xyzd")
theory = n * math.pi / 6 / edge**3
final = theory * (0.999 * edge / m) ** 3
pathlib.Path("packing.nfo").write_text(
    f"N: {{n}}\\n Dimensions: {{edge}}\\n Theoretical Porosity: {{1 - theory!r}}\\n"
    f"Final Porosity: {{1 - final!r}} (Tolerance: 1.000100)\\n")
print(sys.argv[1])
'''


def test_vs_packing_generation_reads_its_files_and_measures_both_alike(tmp_path, capsys):
    import json
    import sys

    example = _example("vs_packing_generation")
    assert example.main(["--exe", str(tmp_path / "missing.exe")]) == []
    assert "git clone" in capsys.readouterr().err
    fake = tmp_path / "pg.exe"
    fake.write_text(FAKE_PG.format(python=sys.executable))
    fake.chmod(0o755)
    rows = example.main(["--exe", str(fake), "-n", "512", "--json", str(tmp_path / "rows.json")])
    assert [r["tool"].split()[0] for r in rows] == ["packmesh", "packing-generation", "packing-generation"]
    assert json.loads((tmp_path / "rows.json").read_text()) == rows
    pm, fba, ls = rows
    assert pm["converged"] and 0.62 < pm["density"] < 0.66
    # the lattice: 6 contacts each at 0.999 of the spacing, its density (pi / 6) 0.999^3
    for r in (fba, ls):
        assert r["Z"] == r["Z_nonrattler"] == 6.0 and r["rattlers"] == 0.0
        assert r["density"] == pytest.approx(math.pi / 6 * 0.999**3, rel=1e-9)
        assert r["Z_nonrattler_tol_1e-4"] is None  # a gap of 1e-3 is no contact at 1e-4
        assert r["cpu_seconds"] >= 0.0 and r["seconds"] > 0.0
    table = capsys.readouterr().out
    assert "CPU / packmesh" in table and table.count("| packing-generation") == 2


def test_vs_packing_generation_reports_an_ls_stopped_at_its_budget(tmp_path, capsys, monkeypatch):
    import sys

    example = _example("vs_packing_generation")
    fake = tmp_path / "pg.exe"
    fake.write_text(FAKE_PG.format(python=sys.executable))
    fake.chmod(0o755)
    monkeypatch.setenv("FAKE_PG_SLEEP", "60")
    rows = example.main(["--exe", str(fake), "-n", "343", "--ls-budget", "3"])
    ls = rows[-1]
    assert ls["finished"] is False and ls["last_reduced_pressure"] == 1234.5 and "density" not in ls
    assert 3.0 <= ls["seconds"] < 60.0
    assert "stopped at its time budget, not jammed" in capsys.readouterr().out
