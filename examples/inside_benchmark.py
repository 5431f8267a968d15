"""Time the vectorised point-in-container test on the bundled shapes.

    python examples/inside_benchmark.py [--sizes 10000,100000,1000000]

Prints seconds per call and, as a machine-independent figure, the ratio to a cKDTree
nearest-neighbour query of the same points against the wall vertices, run in the same process.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

import packmesh

GEOMETRIES = Path(__file__).resolve().parent.parent / "geometries"


def _seconds(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="10000,100000,1000000")
    parser.add_argument("--shapes", default="cube.geo,bracket.step,two_blocks.geo")
    args = parser.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    rows = []
    print(f"{'shape':<16}{'triangles':>10}{'points':>10}{'inside s':>10}{'kdtree s':>10}{'ratio':>8}{'inside %':>10}")
    for name in args.shapes.split(","):
        c = packmesh.load_geometry(GEOMETRIES / name)
        lo, hi = c.bbox
        tree = cKDTree(c.wall.vertices)
        for n in sizes:
            p = np.random.default_rng(0).uniform(lo, hi, size=(n, 3))
            t_in = _seconds(lambda: c.contains(p))  # noqa: B023
            t_kd = _seconds(lambda: tree.query(p, k=1))  # noqa: B023
            share = 100.0 * np.mean(c.contains(p))
            rows.append({"shape": name, "triangles": len(c.wall.triangles), "points": n,
                         "seconds": t_in, "baseline_seconds": t_kd, "ratio": t_in / t_kd})
            print(f"{name:<16}{len(c.wall.triangles):>10}{n:>10}{t_in:>10.3f}{t_kd:>10.3f}"
                  f"{t_in / t_kd:>8.2f}{share:>10.1f}")
    return rows


if __name__ == "__main__":
    main()
