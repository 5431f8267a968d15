"""packmesh against gmsh's own 3D mesher on the unit cube, in one run.

    python examples/benchmark.py [--sizes 1000,10000,100000,1000000] [--quick] [--repeat K]
                                 [--seeds 0,1,2] [--kinds uniform,graded,lognormal,uniform10]
                                 [--json FILE] [--png FILE] [--no-gmsh] [--threads 1,2]

For each n: packmesh's wall seconds split by phase, iterations, ms per iteration, peak RSS and
bytes per sphere (the growth of peak RSS from the previous size per added sphere), density and
coordination; and gmsh's 3D mesh of the same cube with the same
node count (the nodes written: internal plus boundary), its seconds and peak RSS. The uniform rows
write ``--boundary-nodes`` (default ``wall``: the spheres themselves, so the rows measure the
packing; ``interior``, packmesh's default node set, adds its ``nodes`` phase, the node set made
after the packing, and writes fewer boundary nodes). Every measurement runs
in a fresh subprocess, so peak RSS is that run's alone and imports are not shared. The ratios
(packmesh over gmsh at the same n, and t(n) over t(n / 10)) are the figures that count: both
sides run on the same machine within minutes of each other.

With ``--repeat K`` every measurement is made K times, in rounds over all sizes (so a slow spell
of the machine does not fall on one size only), and each row keeps the fastest of its K runs
(other work on a shared machine only ever adds time); the JSON keeps every run's seconds. The
same seed gives the same packing in every round, which the rows check.

With ``--kinds`` (comma-separated, or ``all``) the sizes are packed graded and polydisperse as
well, at the same n (the count fixes the scale, the field or distribution the shape): ``graded``
(a linear 10:1 field, ``size="0.1 + 0.9 * x"``), ``lognormal`` (``psd="lognormal:1,0.3"``,
6:1 after truncation), ``uniform10`` (``psd="uniform:0.1,1"``, 10:1). Each sized row gives its
seconds per sphere and its engine seconds (pre-expansion and shrinking) per sphere over those of
the uniform row of the same n and seed, measured in the same command (the issue's target: within
2x), and its CPU seconds (the worker's and its children's) over the uniform row's: on a shared
machine other load stretches wall seconds from one run to the next, but hardly the CPU seconds
a run uses. gmsh runs for the uniform rows only.

With ``--seeds`` every size is packed once per seed (in each round) and its row gives the means
over the seeds (seconds, phases, iterations, density, coordination; ms per iteration as total
over total), the per-seed rows kept in the JSON: the iteration count of one seed moves by ±25 %
with any change of rounding, so one seed's t(n) / t(n / 10) is one draw of a wide distribution.

With ``--threads`` (comma-separated counts) every uniform packing runs once per count (in each
round, the counts in turn), and a table gives per count the engine seconds (pre-expansion and
shrinking), the whole process's seconds (the subprocess as the parent sees it: start, imports,
everything) and the speed-ups over the first count. The packing must be the same on every count
(the written files' bytes): otherwise the script stops. The main table shows the first count.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CUBE = Path(__file__).resolve().parent.parent / "geometries" / "cube.geo"
# gmsh tetra vertices per unit volume at mesh size h, times h^3 (measured on the unit cube).
_GMSH_NODES_H3 = 1.43
# the sizes of each kind of row: packmesh.pack keyword arguments (with n, they give the shape)
KINDS = {
    "uniform": {},
    "graded": {"size": "0.1 + 0.9 * x"},
    "lognormal": {"psd": "lognormal:1,0.3"},
    "uniform10": {"psd": "uniform:0.1,1"},
}


def _peak_rss() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _cpu_seconds() -> float:
    """CPU seconds of this process and its finished children (the gmsh worker) so far: on a
    shared machine the work a run does, which other load does not stretch as it stretches wall
    seconds."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _worker_pack(n: int, seed: int, out: str, kind: str = "uniform", boundary_nodes: str = "wall",
                 threads: str = "0") -> dict:
    """One packing in this process: phase seconds and the numbers of the report. The uniform
    kind writes the node set ``boundary_nodes``; the sized kinds write their spheres. The engine
    runs on at most ``threads`` threads ("0": packmesh's default)."""
    import packmesh

    t0, c0 = time.perf_counter(), _cpu_seconds()
    base = _peak_rss()
    choice = {"boundary_nodes": boundary_nodes} if kind == "uniform" else {}
    count = {"threads": int(threads)} if int(threads) else {}
    result = packmesh.pack(CUBE, n, seed=seed, **KINDS[kind], **choice, **count)
    t_export = time.perf_counter()
    result.write(out)
    export = time.perf_counter() - t_export
    digest = hashlib.sha256(Path(out).read_bytes()).hexdigest()
    seconds = time.perf_counter() - t0
    rep = result.report
    phases = dict(rep["phase_seconds"])
    phases["export"] = export
    return {
        "n": n,
        "kind": kind,
        "n_boundary": rep["n_boundary"],
        "nodes": len(result.cloud()["points"]),
        "seconds": seconds,
        "cpu_seconds": _cpu_seconds() - c0,
        "phase_seconds": phases,
        "iterations": rep["iterations"],
        "ms_per_iteration": 1e3 * (phases["pre-expansion"] + phases["shrinking"]) / max(rep["iterations"], 1),
        "peak_rss": _peak_rss(),
        "import_rss": base,
        "packing_density": rep["packing_density"],
        "mean_coordination": rep["mean_coordination"],
        "converged": rep["converged"],
        "n_outside": rep["n_outside"],
        "max_overlap_rate": rep["max_overlap_rate"],
        "digest": digest,
        "load": os.getloadavg()[0],
    }


def _worker_gmsh(nodes: int) -> dict:
    """gmsh's default 3D mesh of the unit cube with about ``nodes`` nodes, in packmesh's gmsh
    worker process; the worker is started and the cube read before the clock starts, so that
    the time is gmsh's meshing alone."""
    from packmesh import gmsh_adapter

    gmsh_adapter.load(CUBE)
    t0 = time.perf_counter()
    h = (_GMSH_NODES_H3 / nodes) ** (1.0 / 3.0)
    got = len(gmsh_adapter.mesh_volume(CUBE, h).nodes)
    return {"nodes": got, "size": h, "seconds": time.perf_counter() - t0, "peak_rss": _peak_rss()}


def _run_worker(args: list[str]) -> dict:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, __file__, "--worker", *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark worker {args} failed:\n{proc.stderr[-2000:]}")
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    res["process_seconds"] = time.perf_counter() - t0  # the whole process, as the parent sees it
    return res


def threads_table(sizes: list[int], seeds: list[int], counts: list[int],
                  runs: dict[tuple[int, int, int], list[dict]]) -> list[dict]:
    """Per size and thread count: engine and whole-process seconds (fastest over the rounds,
    means over the seeds) and the speed-ups over the first count; prints them as a table.
    Raises if a packing differs between the counts (the seed alone fixes it)."""
    print(f"{'n':>8}{'threads':>8}{'engine s':>9}{'speed-up':>9}{'process s':>10}{'speed-up':>9}{'iters':>7}"
          f"{'load':>6}")
    out = []
    for n in sizes:
        for seed in seeds:
            digests = {r["digest"] for t in counts for r in runs[n, seed, t]}
            if len(digests) != 1:
                raise RuntimeError(f"n = {n}, seed {seed}: the packing differs between thread counts {counts}")
        base = None
        for t in counts:
            best = [min(runs[n, s, t], key=_engine_seconds) for s in seeds]
            row = {"n": n, "threads": t, "engine_seconds": float(np.mean([_engine_seconds(r) for r in best])),
                   "process_seconds": float(np.mean([min(r["process_seconds"] for r in runs[n, s, t])
                                                     for s in seeds])),
                   "iterations": float(np.mean([r["iterations"] for r in best])),
                   "load": float(np.mean([r["load"] for r in best])),
                   "engine_all": [[_engine_seconds(r) for r in runs[n, s, t]] for s in seeds],
                   "process_all": [[r["process_seconds"] for r in runs[n, s, t]] for s in seeds]}
            base = base or row
            row["engine_speedup"] = base["engine_seconds"] / row["engine_seconds"]
            row["process_speedup"] = base["process_seconds"] / row["process_seconds"]
            out.append(row)
            print(f"{n:>8}{t:>8}{row['engine_seconds']:>9.2f}{row['engine_speedup']:>9.2f}"
                  f"{row['process_seconds']:>10.2f}{row['process_speedup']:>9.2f}{round(row['iterations']):>7}"
                  f"{row['load']:>6.1f}", flush=True)
    return out


def gmsh_at(nodes: int) -> tuple[dict, int]:
    """gmsh at the node count, the size corrected once from a first measured run; returns the
    run and the node count to ask for in repeats."""
    first = _run_worker(["gmsh", str(nodes)])
    if abs(first["nodes"] / nodes - 1.0) < 0.05:
        return first, nodes
    corrected = round(nodes * nodes / first["nodes"])
    return _run_worker(["gmsh", str(corrected)]), corrected


def _fastest(runs: list[dict]) -> dict:
    """The fastest of repeated packings of one size, with every run's seconds; raises if the
    runs did not give the same packing (the seed fixes it)."""
    same = {(r["iterations"], r["packing_density"], r["mean_coordination"]) for r in runs}
    if len(same) != 1:
        raise RuntimeError(f"repeated runs of n = {runs[0]['n']} differ: {sorted(same)}")
    row = dict(min(runs, key=lambda r: r["seconds"]))
    row["seconds_all"] = [r["seconds"] for r in runs]
    return row


def _mean_row(runs: list[dict], seeds: list[int]) -> dict:
    """One row for the per-seed rows ``runs`` of one size: means over the seeds, extremes
    where a mean would hide a failure, and the per-seed rows themselves."""
    row = {key: float(np.mean([r[key] for r in runs]))
           for key in ("seconds", "cpu_seconds", "iterations", "packing_density", "mean_coordination")}
    row["n"] = runs[0]["n"]
    row["n_boundary"] = runs[0]["n_boundary"]
    row["nodes"] = round(float(np.mean([r["nodes"] for r in runs])))
    row["phase_seconds"] = {k: float(np.mean([r["phase_seconds"][k] for r in runs])) for k in runs[0]["phase_seconds"]}
    busy = sum(r["phase_seconds"]["pre-expansion"] + r["phase_seconds"]["shrinking"] for r in runs)
    row["ms_per_iteration"] = 1e3 * busy / max(sum(r["iterations"] for r in runs), 1)
    row["peak_rss"] = max(r["peak_rss"] for r in runs)
    row["import_rss"] = min(r["import_rss"] for r in runs)
    row["converged"] = all(r["converged"] for r in runs)
    row["n_outside"] = max(r["n_outside"] for r in runs)
    row["max_overlap_rate"] = max(r["max_overlap_rate"] for r in runs)
    row["seconds_all"] = [r["seconds_all"] for r in runs]
    row["seeds"] = seeds
    row["per_seed"] = runs
    return row


def fit_exponent(n: list[float], t: list[float]) -> float:
    """Slope of log t against log n (least squares); nan with fewer than two sizes."""
    if len(n) < 2:
        return math.nan
    return float(np.polyfit(np.log(n), np.log(t), 1)[0])


def plot(rows: list[dict], path: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    n = [r["n"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for key, label in (("seconds", "packmesh"), ("gmsh_seconds", "gmsh 3D mesh, same node count")):
        pts = [(r["n"], r[key]) for r in rows if r.get(key)]
        if pts:
            x, y = zip(*pts)
            ax.loglog(x, y, "o-", label=f"{label} (slope {fit_exponent(list(x), list(y)):.2f})")
    ax.set_xlabel("internal spheres n")
    ax.set_ylabel("wall seconds")
    ax.set_title(f"unit cube, {min(n)}-{max(n)} spheres")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.savefig(path, dpi=150, bbox_inches="tight")
    plt.close(fig)
    return True


def _engine_seconds(row: dict) -> float:
    return row["phase_seconds"]["pre-expansion"] + row["phase_seconds"]["shrinking"]


def sized_table(uniform: list[dict], sized: list[str], sizes: list[int], seeds: list[int],
                packs: dict[tuple[str, int, int], list[dict]]) -> list[dict]:
    """Rows of the graded and polydisperse kinds, each with its cost per sphere over that of the
    uniform row of the same n (whole run and engine alone); prints them as a table."""
    if not sized:
        return []
    base = {r["n"]: r for r in uniform}
    print(f"{'n':>8}{'kind':>11}{'nodes':>9}{'total s':>9}{'us/sph':>8}{'engine s':>9}{'cpu s':>8}{'iters':>7}"
          f"{'dens':>7}{'conv':>5}{'x unif':>8}{'engine x':>9}{'cpu x':>7}")
    out = []
    for n in sizes:
        u = base[n]
        print(f"{n:>8}{'uniform':>11}{u['nodes']:>9}{u['seconds']:>9.2f}{1e6 * u['seconds'] / n:>8.0f}"
              f"{_engine_seconds(u):>9.2f}{u['cpu_seconds']:>8.2f}{round(u['iterations']):>7}"
              f"{u['packing_density']:>7.3f}{'yes' if u['converged'] else 'NO':>5}{1.0:>8.2f}{1.0:>9.2f}{1.0:>7.2f}")
        for kind in sized:
            per_seed = [_fastest(packs[kind, n, s]) for s in seeds]
            row = per_seed[0] if len(seeds) == 1 else _mean_row(per_seed, seeds)
            row["kind"] = kind
            row["us_per_sphere"] = 1e6 * row["seconds"] / n
            row["ratio_to_uniform"] = row["seconds"] / u["seconds"]
            row["engine_ratio_to_uniform"] = _engine_seconds(row) / max(_engine_seconds(u), 1e-12)
            row["cpu_ratio_to_uniform"] = row["cpu_seconds"] / max(u["cpu_seconds"], 1e-12)
            out.append(row)
            print(f"{n:>8}{kind:>11}{row['nodes']:>9}{row['seconds']:>9.2f}{row['us_per_sphere']:>8.0f}"
                  f"{_engine_seconds(row):>9.2f}{row['cpu_seconds']:>8.2f}{round(row['iterations']):>7}"
                  f"{row['packing_density']:>7.3f}{'yes' if row['converged'] else 'NO':>5}"
                  f"{row['ratio_to_uniform']:>8.2f}{row['engine_ratio_to_uniform']:>9.2f}"
                  f"{row['cpu_ratio_to_uniform']:>7.2f}", flush=True)
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1000,10000,100000,1000000")
    parser.add_argument("--quick", action="store_true", help="sizes 300,1000 (a smoke run)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seeds", help="comma-separated seeds: every row the mean over them (overrides --seed)")
    parser.add_argument("--json", type=Path, default=Path("benchmark.json"))
    parser.add_argument("--png", type=Path, help="log-log plot of seconds against n")
    parser.add_argument("--no-gmsh", action="store_true", help="packmesh only")
    parser.add_argument("--repeat", type=int, default=1, help="runs per measurement, the fastest kept")
    from packmesh.node_export import BOUNDARY_NODES

    parser.add_argument("--boundary-nodes", default="wall", choices=BOUNDARY_NODES,
                        help="the node set the uniform rows write (default wall: the spheres themselves, the "
                             "paper's node set; interior: packmesh's default node set, made after the packing)")
    parser.add_argument("--kinds", default="uniform",
                        help=f"rows of {', '.join(KINDS)} or 'all' (default uniform only)")
    parser.add_argument("--threads", help="comma-separated thread counts: every uniform packing on each, and the "
                                          "speed-ups over the first (default: packmesh's own count, once)")
    args = parser.parse_args(argv)
    try:
        counts = [int(t) for t in args.threads.split(",")] if args.threads else [0]
    except ValueError:
        parser.error("--threads takes comma-separated whole numbers")
    if min(counts) < 0 or len(set(counts)) != len(counts) or (args.threads and min(counts) < 1):
        parser.error("--threads takes distinct counts of at least 1")
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")
    sized = [k for k in (KINDS if args.kinds == "all" else args.kinds.split(",")) if k != "uniform"]
    if not set(sized) <= set(KINDS):
        parser.error(f"--kinds from {', '.join(KINDS)}, or all")
    sizes = [300, 1000] if args.quick else [int(s) for s in args.sizes.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")] if args.seeds else [args.seed]
    if len(set(seeds)) != len(seeds):
        parser.error("--seeds must not repeat a seed")
    tmp = args.json.with_suffix(".pack.npz")
    head = (f"{'n':>8}{'nodes':>9}{'total s':>9}{'mesh':>7}{'seed':>7}{'pre':>7}{'shrink':>8}{'metric':>7}"
            f"{'nodes':>7}{'export':>7}{'iters':>7}{'ms/it':>7}{'MB':>7}{'B/sph':>7}{'dens':>7}{'Z':>6}"
            f"{'gmsh s':>8}{'gmsh MB':>8}{'ratio':>7}")
    # numba compiles the kernels on the first run after an install or a change and caches
    # them; a small run first keeps that one-off cost out of the measured rows
    t0 = time.perf_counter()
    _run_worker(["pack", "300", str(seeds[0]), str(tmp)])
    warmup = time.perf_counter() - t0
    print(f"warm-up run (n = 300, compiles the kernels if not cached): {warmup:.1f} s")
    packs: dict[tuple[int, int], list[dict]] = {(n, s): [] for n in sizes for s in seeds}
    thread_packs: dict[tuple[int, int, int], list[dict]] = {(n, s, t): [] for n in sizes for s in seeds
                                                             for t in counts}
    sized_packs: dict[tuple[str, int, int], list[dict]] = {(k, n, s): [] for k in sized for n in sizes for s in seeds}
    meshes: dict[int, list[dict]] = {n: [] for n in sizes}
    ask: dict[int, int] = {}
    for rnd in range(args.repeat):
        for n in sizes:
            for seed in seeds:
                for t in counts:
                    thread_packs[n, seed, t].append(_run_worker(["pack", str(n), str(seed), str(tmp), "uniform",
                                                                 args.boundary_nodes, str(t)]))
                    print(f"round {rnd + 1}/{args.repeat}, n = {n}, seed {seed}"
                          f"{f', {t} threads' if t else ''}: packmesh "
                          f"{thread_packs[n, seed, t][-1]['seconds']:.2f} s", flush=True)
                packs[n, seed].append(thread_packs[n, seed, counts[0]][-1])
                for kind in sized:
                    sized_packs[kind, n, seed].append(_run_worker(["pack", str(n), str(seed), str(tmp), kind]))
                    print(f"round {rnd + 1}/{args.repeat}, n = {n}, seed {seed}, {kind}: packmesh "
                          f"{sized_packs[kind, n, seed][-1]['seconds']:.2f} s", flush=True)
            if not args.no_gmsh:
                nodes = packs[n, seeds[0]][0]["nodes"]
                if n in ask:
                    meshes[n].append(_run_worker(["gmsh", str(ask[n])]))
                else:
                    g, ask[n] = gmsh_at(nodes)
                    meshes[n].append(g)
                # a progress line per measurement (the table comes once every round is done)
                print(f"round {rnd + 1}/{args.repeat}, n = {n}: gmsh {meshes[n][-1]['seconds']:.2f} s", flush=True)
    print(head)
    rows = []
    for n in sizes:
        per_seed = [_fastest(packs[n, s]) for s in seeds]
        row = per_seed[0] if len(seeds) == 1 else _mean_row(per_seed, seeds)
        ph = row["phase_seconds"]
        nodes = row["nodes"]
        # marginal memory: the growth of peak RSS from the previous size, per added sphere
        prev = rows[-1] if rows else None
        row["bytes_per_sphere"] = ((row["peak_rss"] - prev["peak_rss"]) / (n - prev["n"]) if prev
                                   else (row["peak_rss"] - row["import_rss"]) / n)
        if meshes[n]:
            g = min(meshes[n], key=lambda m: m["seconds"])
            row.update(gmsh_nodes=g["nodes"], gmsh_seconds=g["seconds"], gmsh_peak_rss=g["peak_rss"],
                       gmsh_seconds_all=[m["seconds"] for m in meshes[n]])
            row["ratio_to_gmsh"] = row["seconds"] / g["seconds"]
        rows.append(row)
        gm = (f"{row['gmsh_seconds']:>8.2f}{row['gmsh_peak_rss'] / 2**20:>8.0f}{row['ratio_to_gmsh']:>7.2f}"
              if "gmsh_seconds" in row else f"{'-':>8}{'-':>8}{'-':>7}")
        print(f"{n:>8}{nodes:>9}{row['seconds']:>9.2f}{ph['surface_mesh'] + ph['geometry']:>7.2f}"
              f"{ph['seeding']:>7.2f}{ph['pre-expansion']:>7.2f}{ph['shrinking']:>8.2f}{ph['metrics']:>7.2f}"
              f"{ph.get('node_export', 0.0):>7.2f}{ph['export']:>7.2f}{round(row['iterations']):>7}"
              f"{row['ms_per_iteration']:>7.2f}"
              f"{row['peak_rss'] / 2**20:>7.0f}{row['bytes_per_sphere']:>7.0f}{row['packing_density']:>7.3f}"
              f"{row['mean_coordination']:>6.2f}{gm}", flush=True)
    tmp.unlink(missing_ok=True)
    sized_rows = sized_table(rows, sized, sizes, seeds, sized_packs)
    threads_rows = threads_table(sizes, seeds, counts, thread_packs) if args.threads else []
    growth = [b["seconds"] / a["seconds"] * (a["n"] / b["n"]) for a, b in zip(rows, rows[1:])]
    summary = {
        "warmup_seconds": warmup,
        "repeat": args.repeat,
        "seeds": seeds,
        "rows": rows,
        "exponent": fit_exponent([r["n"] for r in rows], [r["seconds"] for r in rows]),
        "gmsh_exponent": fit_exponent([r["n"] for r in rows if "gmsh_seconds" in r],
                                      [r["gmsh_seconds"] for r in rows if "gmsh_seconds" in r]),
        "time_ratio_per_decade": [b["seconds"] / a["seconds"] for a, b in zip(rows, rows[1:])],
        "normalised_growth": growth,
        "kinds": ["uniform", *sized],
        "sized_rows": sized_rows,
        "threads_rows": threads_rows,
    }
    print(f"fitted exponent: packmesh {summary['exponent']:.2f}, gmsh {summary['gmsh_exponent']:.2f}; "
          "t(next)/t(previous): " + ", ".join(f"{x:.1f}" for x in summary["time_ratio_per_decade"]))
    args.json.write_text(json.dumps(summary, indent=2) + "\n")
    if args.png:
        plot(rows, args.png)
    return summary


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        kind, *rest = sys.argv[2:]
        res = _worker_pack(int(rest[0]), int(rest[1]), *rest[2:]) if kind == "pack" else _worker_gmsh(int(rest[0]))
        print(json.dumps(res))
        from packmesh import launch

        launch.end(0)  # as the packmesh command ends
    else:
        main()
