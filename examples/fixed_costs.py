"""Every cost of a packmesh run that is not the packing engine, in CPU seconds, in one command.

    python examples/fixed_costs.py [--n 10000] [--seed 0] [--geometries cube.geo,gourd.geo] [--keep DIR]

Each geometry is packed in a fresh subprocess, as the command line does it (the gmsh worker is
started first, then packmesh is imported; ``boundary_nodes="wall"``; the ``.npz`` and the JSON
report are written). The subprocess times every step in CPU seconds: its own (``process_time``)
and the gmsh worker's (from ``/proc/<pid>/stat`` before and after each gmsh call), so that other
load on a shared machine hardly moves the numbers. A row's seconds are its own, without the rows
nested in it, so the rows add up to the whole process (parent plus worker, ``other`` is the
rest). The share is of that whole.

Baselines in the same command: ``python -c pass`` (the interpreter), the worker's imports alone
(``python -S -c "import numpy, gmsh"``), and gmsh alone meshing the same surfaces at the size of
packmesh's last boundary mesh (``gmsh.model.mesh.generate(2)``, and its whole process).

The subprocesses inherit the environment: ``PYTHONPATH=<another checkout>`` measures that
version of packmesh with the same rows (a before / after in two commands).

With ``--keep DIR`` the outputs stay in DIR (``<geometry>.npz``, ``<geometry>.json``): the same
seed gives the same ``.npz`` and the same report numbers, apart from the timings.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GEOMETRIES = ROOT / "geometries"
_TICK = os.sysconf("SC_CLK_TCK")


def _proc_cpu(pid: int | None) -> float:
    """CPU seconds (user + system) the process ``pid`` has used, 0 where it is gone."""
    if pid is None:
        return 0.0
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _TICK
    except (OSError, IndexError, ValueError):
        return 0.0


def _proc_state(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return "?"


# ---- the measured run (in its own process) ----------------------------------------------------


class _Rows:
    """CPU seconds per row, each row's own: the time of rows nested inside it goes to them."""

    def __init__(self) -> None:
        self.cpu: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self.stack: list[float] = []  # per open row: nested seconds so far

    def add(self, name: str, seconds: float) -> None:
        self.cpu[name] = self.cpu.get(name, 0.0) + seconds
        self.calls[name] = self.calls.get(name, 0) + 1

    def wrap(self, owner, attribute: str, name: str) -> None:
        """Time ``owner.attribute`` (a function or method) as the row ``name``."""
        original = getattr(owner, attribute)
        rows = self

        def timed(*args, **kwargs):
            rows.stack.append(0.0)
            t = time.process_time()
            try:
                return original(*args, **kwargs)
            finally:
                spent = time.process_time() - t
                nested = rows.stack.pop()
                rows.add(name, spent - nested)
                if rows.stack:
                    rows.stack[-1] += spent

        setattr(owner, attribute, timed)


def _worker_phase_row(phase: str) -> str:
    if phase.startswith("reading"):
        return "gmsh: load the file (worker)"
    if "reference" in phase:
        return "gmsh: reference surface mesh (worker)"
    if "boundary" in phase:
        return "gmsh: boundary surface mesh (worker)"
    return f"gmsh: {phase} (worker)"


def _wait_idle(pid: int, settle: float = 0.05, limit: float = 60.0) -> None:
    """Wait until the process ``pid`` sleeps with its CPU time unchanged for ``settle`` seconds
    (the worker has booted and waits for its first job)."""
    end = time.monotonic() + limit
    last, since = -1.0, time.monotonic()
    while time.monotonic() < end:
        now = _proc_cpu(pid)
        if now != last or _proc_state(pid) != "S":
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= settle:
            return
        time.sleep(0.005)


def child(source: str, n: int, seed: int, out: str) -> None:
    """Pack ``source`` and print the rows as JSON (the process's last line)."""
    start = time.process_time()
    from packmesh import launch, worker

    rows = _Rows()
    rows.add("interpreter start (and this script's imports)", start)
    w = worker.shared()
    w.start()
    rows.add("worker start (parent)", time.process_time() - start)
    t = time.process_time()
    _wait_idle(w.proc.pid)
    rows.add("worker start (worker: Python, NumPy, gmsh)", _proc_cpu(w.proc.pid))
    rows.add("measuring: waiting for the worker to idle", time.process_time() - t)
    t = time.process_time()
    import packmesh.pipeline as pipeline
    from packmesh import boundary, checks, geometry, gmsh_adapter, metrics, surface

    rows.add("import packmesh.pipeline", time.process_time() - t)
    original_call = worker.Worker.call

    def call(self, job, kwargs, *, where, phase, timeout=None):
        before = _proc_cpu(self.pid)
        pid = self.pid
        try:
            return original_call(self, job, kwargs, where=where, phase=phase, timeout=timeout)
        finally:
            rows.add(_worker_phase_row(phase), _proc_cpu(pid if pid is not None else self.pid) - before)

    worker.Worker.call = call
    rows.wrap(worker.Worker, "call", "gmsh calls (parent: send, receive, unpickle)")
    from numba.core import caching

    rows.wrap(caching.Cache, "load_overload", "numba: load the cached kernels")
    rows.wrap(gmsh_adapter, "load", "gmsh: load the file (parent: file and script checks)")
    rows.wrap(geometry, "load", "container (parent: wall check, volume)")
    rows.wrap(surface, "validate", "container (parent: wall check, volume)")
    rows.wrap(checks, "check_thickness", "thickness check")
    rows.wrap(boundary, "place_boundary", "boundary placement (parent)")
    rows.wrap(pipeline, "envelope", "metric: envelope lattice and volume")
    rows.wrap(pipeline, "seed_points", "seeding")
    rows.wrap(pipeline, "relax_and_shrink", "ENGINE (not a fixed cost)")
    rows.wrap(metrics, "contacts", "metric: contacts and coordination")
    rows.wrap(metrics, "bulk_density", "metric: bulk density")
    rows.wrap(metrics, "max_overlap_rate", "metric: largest overlap")
    rows.wrap(metrics, "members_report", "metric: members and fill distance")
    rows.wrap(checks, "check_result", "metric: result check (two inside tests)")
    rows.wrap(boundary, "overlap_statistics", "metric: boundary overlap statistics")
    rows.wrap(pipeline, "_finish", "metric: report (the rest of _finish)")
    rows.wrap(pipeline, "pack", "pack (the rest)")
    result = pipeline.pack(source, n=n, seed=seed, boundary_nodes="wall")
    t = time.process_time()
    result.write(Path(out).with_suffix(".npz"))
    rows.add("write .npz", time.process_time() - t)
    t = time.process_time()
    report = {k: v for k, v in result.report.items() if k not in ("seconds", "phase_seconds")}
    Path(out).with_suffix(".json").write_text(json.dumps(result.report, indent=1))
    rows.add("write report .json", time.process_time() - t)
    worker_pid = w.pid
    worker_total = _proc_cpu(worker_pid)
    parent_total = time.process_time()
    print(json.dumps({"cpu": rows.cpu, "calls": rows.calls, "parent_total": parent_total,
                      "worker_total": worker_total, "mesh_size": report["boundary_mesh_size"],
                      "n_boundary": report["n_boundary"], "wall_surfaces": list(result.container.wall_surfaces),
                      "phase_seconds": result.report["phase_seconds"]}))
    getattr(launch, "end", sys.exit)(0)  # as the command ends (a checkout without launch.end: as it did)


# ---- baselines ----------------------------------------------------------------------------------


_GMSH_ALONE = """
import sys, time, json
t0 = time.process_time()
import gmsh
gmsh.initialize(readConfigFiles=False)
gmsh.option.setNumber("General.Terminal", 0)
gmsh.open(sys.argv[1])
t1 = time.process_time()
gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
gmsh.option.setNumber("Mesh.MeshSizeMax", float(sys.argv[2]))
gmsh.option.setNumber("Mesh.MeshSizeMin", float(sys.argv[2]))
gmsh.option.setNumber("Mesh.Algorithm", 6)
gmsh.model.mesh.generate(2)
t2 = time.process_time()
nodes = len(gmsh.model.mesh.getNodes()[0])
gmsh.finalize()
print(json.dumps({"load": t1 - t0, "mesh": t2 - t1, "nodes": nodes}))
"""


def _run(cmd: list[str], **kw) -> tuple[float, float, str]:
    """(CPU seconds of the subprocess and its children, wall seconds, its stdout)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    proc = subprocess.run(cmd, check=True, capture_output=True, text=True, **kw)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return cpu, wall, proc.stdout


def _environment(folder: Path) -> dict[str, str]:
    """The subprocesses' environment: Python's bytecode cache in ``folder`` (written even where
    the environment says not to, as an installed package has it), so that the import rows
    measure imports rather than compiling the sources."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(folder / "pycache")
    return env


def warm_up(folder: Path) -> None:
    """A small run of every geometry's code path first: bytecode and numba's caches written."""
    env = _environment(folder)
    _run([sys.executable, __file__, "--child", str(GEOMETRIES / "cube.geo"), "300", "0", str(folder / "warm")],
         cwd=folder, env=env)


def measure(geometry: Path, n: int, seed: int, folder: Path) -> None:
    out = folder / geometry.stem
    env = _environment(folder)
    cpu, wall, stdout = _run([sys.executable, __file__, "--child", str(geometry), str(n), str(seed), str(out)],
                             cwd=folder, env=env)
    data = json.loads(stdout.strip().splitlines()[-1])
    pass_cpu, _, _ = _run([sys.executable, "-c", "pass"], env=env)
    search = json.dumps([p for p in sys.path if p and os.path.isabs(p)])
    boot = f"import sys; sys.path[:0] = {search}; import numpy, gmsh"
    boot_cpu, _, _ = _run([sys.executable, "-S", "-c", boot], env=env)
    gmsh_cpu, _, gmsh_out = _run([sys.executable, "-c", _GMSH_ALONE, str(geometry), str(data["mesh_size"])],
                                 cwd=folder, env=env)
    alone = json.loads(gmsh_out.strip().splitlines()[-1])
    rows = dict(data["cpu"])
    counted = sum(rows.values())
    rows["process exit (worker stopped)"] = cpu - data["worker_total"] - data["parent_total"]
    rows["other (the rest of the parent)"] = data["parent_total"] + data["worker_total"] - counted
    print(f"\n{geometry.name}, n = {n}, seed {seed}: {data['n_boundary']} boundary spheres, "
          f"process {cpu:.2f} s CPU ({data['parent_total']:.2f} parent, {data['worker_total']:.2f} gmsh worker), "
          f"{wall:.2f} s wall")
    print(f"{'step':<58} {'calls':>5} {'CPU s':>7} {'share':>6}")
    fixed = 0.0
    for name, seconds in sorted(rows.items(), key=lambda kv: -kv[1]):
        calls = data["calls"].get(name, "")
        print(f"{name:<58} {calls!s:>5} {seconds:7.3f} {100 * seconds / cpu:5.1f}%")
        if not name.startswith("ENGINE"):
            fixed += seconds
    print(f"{'all but the engine':<58} {'':>5} {fixed:7.3f} {100 * fixed / cpu:5.1f}%")
    print("baselines (CPU s, same command):")
    print(f"  python -c pass                                          {pass_cpu:7.3f}")
    print(f"  python -S -c 'import numpy, gmsh' (the worker's imports) {boot_cpu:7.3f}")
    print(f"  gmsh alone, surface mesh at size {data['mesh_size']:.4g} ({alone['nodes']} nodes):"
          f" generate(2) {alone['mesh']:.3f}, load {alone['load']:.3f}, whole process {gmsh_cpu:.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=10000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--geometries", default="cube.geo,gourd.geo")
    parser.add_argument("--keep", type=Path, default=None, help="keep the outputs in this folder")
    parser.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        geometry, n, seed, out = args.child
        child(geometry, int(n), int(seed), out)
        return
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        warm_up(folder.resolve())
        for name in args.geometries.split(","):
            measure((GEOMETRIES / name).resolve(), args.n, args.seed, folder.resolve())


if __name__ == "__main__":
    main()
