"""The engine on 1, 2 and 4 threads: the same seed gives the same bytes (issue 18)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numba
import numpy as np
import pytest

from packmesh.errors import InputError
from packmesh.packing import OverlapSystem, forces, threads
from packmesh.packing.fire_loop import BLOCK, FireArrays, Lists, _forces_and_sums, blocks

# Packs a container, a periodic box and a smooth wall on 1, 2 and 4 threads in one process (numba
# fixes its pool when it starts: NUMBA_NUM_THREADS=4 lets 4 run on any machine), every small run
# on the threads asked (one thread per sphere), and prints the npz bytes' digests and the counts
# the engine ran on.
_SCRIPT = """
import hashlib, io, json, sys
import packmesh
from packmesh.packing import PackingParameters, threads

threads.SPHERES_PER_THREAD = 1
used = []
count = threads.for_spheres
threads.for_spheres = lambda n, t=None: used.append(count(n, t)) or used[-1]
geometry, out = sys.argv[1], sys.argv[2]
params = PackingParameters(max_iterations=700)
runs = {"container": dict(geometry_source=geometry, n=1100), "periodic": dict(n=1100, periodic="1,1,1"),
        "smooth": dict(geometry_source=geometry, n=1100, wall="smooth")}
digests = {}
for name, kw in runs.items():
    for t in (1, 2, 4):
        packmesh.pack(**kw, seed=3, params=params, threads=t).write(out)
        digests[name, t] = hashlib.sha256(open(out, "rb").read()).hexdigest()
print(json.dumps({"digests": [[k[0], k[1], v] for k, v in digests.items()], "used": used}))
"""


def test_npz_identical_on_1_2_and_4_threads(geometries, tmp_path):
    assert 1100 > 4 * BLOCK  # every thread count splits the blocks differently
    env = {**os.environ, "NUMBA_NUM_THREADS": "4"}
    env.pop(threads.ENV, None)
    proc = subprocess.run([sys.executable, "-c", _SCRIPT, str(geometries / "cube.geo"), str(tmp_path / "p.npz")],
                          env=env, capture_output=True, text=True, check=True)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    by_run: dict[str, set[str]] = {}
    for name, _, digest in out["digests"]:
        by_run.setdefault(name, set()).add(digest)
    assert sorted(by_run) == ["container", "periodic", "smooth"]
    assert all(len(d) == 1 for d in by_run.values()), by_run
    assert len({d for ds in by_run.values() for d in ds}) == 3  # three different packings
    assert out["used"] == [1, 2, 4] * 3  # each run on the threads asked


def _system() -> OverlapSystem:
    rng = np.random.default_rng(5)
    x = rng.uniform(0.0, 1.0, (2000, 3))
    x[:40, 2] = rng.uniform(1.0, 1.03, 40)  # centres above the lid: pushed back one-sidedly
    g = np.linspace(0.0, 1.0, 20)
    b = np.stack(np.meshgrid(g, g, [1.0], indexing="ij"), -1).reshape(-1, 3)
    nb = np.tile([0.0, 0.0, 1.0], (len(b), 1))
    return OverlapSystem.of(x, rng.uniform(0.03, 0.05, len(x)), b, np.full(len(b), 0.05), 0.3, nb,
                            lambda p: p[:, 2] < 1.0)


def test_row_forces_repeat_the_pair_loop_on_any_thread_count():
    # each sphere's force gathered along its rows is the serial pair loops' sum, to the bit
    system = _system()
    lists, escaped = system.lists, system.escaped()
    assert escaped.sum() > 10
    ref = np.zeros((3, system.n))
    forces.internal_pull(system.X, system.r, lists.i, lists.j, ref)
    forces.boundary_pull(system.X, system.r, system.walls, lists.bi, lists.bj, escaped, ref)
    rows = Lists(lists.i, lists.j, lists.bi, lists.bj, lists.cls).rows
    got = []
    for count in (1, min(2, threads.available())):
        F = np.full((3, system.n), np.nan)
        s = FireArrays(system.X, system.r, np.ones((3, system.n)), F, system.X, escaped)
        part = np.zeros((3, blocks(system.n)))
        before = numba.get_num_threads()
        numba.set_num_threads(count)
        try:
            _forces_and_sums(s, rows, lists.bj, lists.wt, system.walls, part)
        finally:
            numba.set_num_threads(before)
        assert F.tobytes() == ref.tobytes()
        got.append(part.tobytes())
    assert got[0] == got[-1]


def test_thread_counts(monkeypatch):
    monkeypatch.delenv(threads.ENV, raising=False)
    assert threads.maximum() == threads.available() == numba.config.NUMBA_NUM_THREADS
    assert threads.for_spheres(10) == 1
    assert threads.for_spheres(10**9) == threads.available()
    assert threads.for_spheres(10**9, 1) == 1
    assert threads.for_spheres(2 * threads.SPHERES_PER_THREAD + 1) == min(3, threads.available())
    monkeypatch.setenv(threads.ENV, "1")
    assert threads.maximum() == 1 and threads.for_spheres(10**9) == 1
    assert threads.within(None, None).threads is None  # the environment is read at the run
    assert threads.within(None, threads.available()).threads == threads.available()
    for bad in ("two", "0", "-1", "1.5"):
        monkeypatch.setenv(threads.ENV, bad)
        with pytest.raises(InputError, match=threads.ENV):
            threads.within(None, None)
    monkeypatch.delenv(threads.ENV)
    for bad in (0, -1, threads.available() + 1, 1.5, True):
        with pytest.raises(InputError, match="threads"):
            threads.within(None, bad)


def test_a_bad_thread_count_is_refused_before_any_work(geometries, tmp_path):
    out = tmp_path / "c.npz"
    cmd = [sys.executable, "-m", "packmesh", "pack", str(geometries / "cube.geo"), "-n", "50", "-o", str(out),
           "--quiet"]
    proc = subprocess.run([*cmd, "--threads", "0"], capture_output=True, text=True)
    assert proc.returncode == 2 and "--threads" in proc.stderr
    proc = subprocess.run([*cmd, "--threads", str(threads.available() + 1)], capture_output=True, text=True)
    assert proc.returncode != 0 and "threads numba can start" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_pair_search_is_the_same_on_any_thread_count():
    from packmesh.packing.neighbours import grid_pairs

    rng = np.random.default_rng(2)
    P, Q = rng.uniform(0.0, 1.0, (3, 9000)), rng.uniform(0.0, 1.0, (3, 3000))
    got = []
    for count in (1, min(2, threads.available())):
        before = numba.get_num_threads()
        numba.set_num_threads(count)
        try:
            got.append([a.tobytes() for a in (*grid_pairs(P, None, 0.04), *grid_pairs(P, Q, 0.04))])
        finally:
            numba.set_num_threads(before)
    assert got[0] == got[-1] and len(got[0][0]) > 4 * 9000
