"""What running gmsh in its worker process costs: the gmsh calls of a packing run (read the
file, the reference surface mesh, the boundary surface mesh) made in this process with gmsh
imported here, against the same calls through packmesh's worker (started for the run), each in a
fresh Python process, fastest of ``--repeat`` rounds.

    python examples/worker_overhead.py [--geometry geometries/cube.geo] [--repeat 5]

The difference is the overhead per run: the child's start (Python, NumPy and gmsh imports) and
the pickled arrays over the pipes, less nothing (the in-process variant imports gmsh too).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_CALLS = """
import json, sys, time
import numpy as np
import packmesh
from packmesh import geometry
path = sys.argv[1]
t0 = time.perf_counter()
if sys.argv[2] == "in-process":
    from packmesh import gmsh_jobs as g
    info, _ = g.load(path)
    diag = float(np.linalg.norm(info.bbox[1] - info.bbox[0]))
    g.mesh_surfaces(path, diag / 40, info.surfaces, curvature=48, size_min=diag * 1e-4)
    g.mesh_surfaces(path, diag / 20, info.surfaces)
    g.end_session()
else:
    from packmesh import gmsh_adapter as g
    info, _ = g.load(path)
    diag = float(np.linalg.norm(info.bbox[1] - info.bbox[0]))
    g.mesh_surfaces(path, diag / 40, info.surfaces, curvature=48, size_min=diag * 1e-4)
    g.mesh_surfaces(path, diag / 20, info.surfaces)
    from packmesh import worker
    worker.shutdown()
print(json.dumps({"seconds": time.perf_counter() - t0}))
"""


def run(geometry: str, how: str) -> float:
    out = subprocess.run([sys.executable, "-c", _CALLS, geometry, how], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])["seconds"]


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--geometry", default=str(ROOT / "geometries" / "cube.geo"))
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    times: dict[str, list[float]] = {"in-process": [], "worker": []}
    for _ in range(args.repeat):
        for how in times:
            times[how].append(run(args.geometry, how))
    best = {how: min(t) for how, t in times.items()}
    print(f"{'gmsh calls of one run':<24}{'fastest s':>10}{'all runs (s)':>40}")
    for how, t in times.items():
        print(f"{how:<24}{best[how]:>10.3f}{'  '.join(f'{x:.3f}' for x in t):>40}")
    print(f"overhead of the worker: {best['worker'] - best['in-process']:+.3f} s per run "
          f"(ratio {best['worker'] / best['in-process']:.2f})")
    return {"times": times, "overhead": best["worker"] - best["in-process"]}


if __name__ == "__main__":
    main()
