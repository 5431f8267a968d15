"""Where a packing's iterations go, and the quality they buy, over seeds.

    python examples/iterations.py [GEOMETRY] [-n N] [--seeds 0,1,...,7] [--size SPEC] [--psd SPEC]
                                  [--set NAME=VALUE ...] [--against NAME=VALUE ...] [--json FILE]

Packs GEOMETRY (default: the bundled cube) once per seed and prints, per seed and as the mean and
standard deviation over the seeds, the iterations of each stage of the "fire" jam (the report's
``stage_iterations``: the first relaxation at the pre-expansion's end, the shrink steps from
above, the bisection of the jamming radius, everything after the first round of moves), the
spheres moved, density (b), the bulk density, the mean coordination, the rattler fraction and the
CPU seconds. ``--size`` and ``--psd`` pack graded or polydisperse spheres (as ``packmesh pack``
takes them). ``--set`` changes :class:`~packmesh.packing.params.PackingParameters` fields for
the run; ``--against`` packs the same seeds a second time with other fields, in the same
command, and prints the difference of the means beside the first run's spread, which is how a
change of the engine is judged: a quality figure that moves by less than its seed-to-seed
spread is unchanged.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import time
from pathlib import Path

import packmesh
from packmesh.packing.params import PackingParameters
from packmesh.packing.run import STAGES

CUBE = Path(__file__).resolve().parent.parent / "geometries" / "cube.geo"
# the quality columns: report key, heading, format
QUALITY = (
    ("packing_density", "density (b)", "{:.4f}"),
    ("packing_density_bulk", "bulk", "{:.4f}"),
    ("mean_coordination", "Z", "{:.3f}"),
    ("rattler_fraction", "rattlers", "{:.3f}"),
)


# PackingParameters' field types as its annotations name them
_TYPES = {"int": int, "float": float, "str": str}


def parse_fields(items: list[str]) -> dict:
    """``NAME=VALUE`` texts as PackingParameters fields, each value of its field's type."""
    types = {f.name: f.type for f in dataclasses.fields(PackingParameters)}
    out = {}
    for item in items:
        name, _, value = item.partition("=")
        if name not in types:
            raise SystemExit(f"iterations.py: unknown parameter '{name}'")
        kind = types[name] if isinstance(types[name], type) else _TYPES.get(types[name], str)
        out[name] = kind(value)
    return out


def pack_seeds(geometry: Path, n: int, seeds: list[int], fields: dict, sizes: dict | None = None) -> list[dict]:
    """One row per seed: stage iterations, moves, quality and CPU seconds. ``sizes``: the
    ``size`` and ``psd`` arguments of :func:`packmesh.pack` (None: equal spheres)."""
    params = PackingParameters(**fields)
    rows = []
    for seed in seeds:
        t = time.process_time()
        report = packmesh.pack(geometry, n=n, seed=seed, params=params, boundary_nodes="wall", **(sizes or {})).report
        if not report["converged"] or report["n_outside"]:
            raise SystemExit(f"iterations.py: seed {seed} did not converge cleanly")
        row = {"seed": seed, "iterations": report["iterations"], "moved": report["moved"],
               "pre-expansion": report["phase_iterations"]["pre-expansion"], "cpu_s": time.process_time() - t}
        row.update({s: report["stage_iterations"].get(s, 0) for s in STAGES})
        row.update({key: report[key] for key, _, _ in QUALITY})
        rows.append(row)
    return rows


def spread(rows: list[dict], key: str) -> tuple[float, float]:
    """Mean and standard deviation of a column (NaN-free values only)."""
    vals = [r[key] for r in rows if r[key] is not None and not math.isnan(r[key])]
    if not vals:
        return math.nan, math.nan
    return statistics.mean(vals), statistics.stdev(vals) if len(vals) > 1 else 0.0


def table(title: str, rows: list[dict]) -> str:
    """The per-seed rows and their mean ± std as a Markdown table."""
    stages = [s for s in STAGES if any(r[s] for r in rows)]
    head = ["seed", "iterations", *stages, "moved", *(h for _, h, _ in QUALITY), "CPU s"]
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def fmt(key: str, value: float) -> str:
        for k, _, f in QUALITY:
            if k == key:
                return "–" if value is None or math.isnan(value) else f.format(value)
        return f"{value:.1f}" if key == "cpu_s" else f"{value:,.0f}"

    keys = ["iterations", *stages, "moved", *(k for k, _, _ in QUALITY), "cpu_s"]
    for r in rows:
        lines.append("| " + " | ".join([str(r["seed"]), *(fmt(k, r[k]) for k in keys)]) + " |")
    cells = []
    for k in keys:
        m, s = spread(rows, k)
        cells.append(f"{fmt(k, m)} ± {fmt(k, s)}")
    lines.append("| mean ± std | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def compare(base: list[dict], other: list[dict]) -> str:
    """The difference of the means (other - base) beside the base run's spread."""
    lines = ["| figure | base mean | other mean | difference | base std |", "|---|---|---|---|---|"]
    for key in ("iterations", *(k for k, _, _ in QUALITY), "cpu_s"):
        (m0, s0), (m1, _) = spread(base, key), spread(other, key)
        lines.append(f"| {key} | {m0:.4g} | {m1:.4g} | {m1 - m0:+.3g} | {s0:.3g} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("geometry", nargs="?", type=Path, default=CUBE)
    parser.add_argument("-n", type=int, default=3000)
    parser.add_argument("--seeds", default="0,1,2,3,4,5,6,7")
    parser.add_argument("--size", help="a size field, as packmesh pack --size takes it")
    parser.add_argument("--psd", help="a size distribution, as packmesh pack --psd takes it")
    parser.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE")
    parser.add_argument("--against", nargs="*", metavar="NAME=VALUE",
                        help="pack the same seeds again with these fields (on top of --set)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    fields = parse_fields(args.set)
    sizes = {k: v for k, v in (("size", args.size), ("psd", args.psd)) if v is not None}
    out = {"geometry": str(args.geometry), "n": args.n, "seeds": seeds, "set": fields, "sizes": sizes,
           "rows": pack_seeds(args.geometry, args.n, seeds, fields, sizes)}
    what = " ".join([*(f"--{k} {v}" for k, v in sizes.items()), *args.set]) or "defaults"
    print(table(f"{args.geometry.name}, n {args.n}, {what}", out["rows"]))
    if args.against is not None:
        other = {**fields, **parse_fields(args.against)}
        out["against"] = other
        out["against_rows"] = pack_seeds(args.geometry, args.n, seeds, other, sizes)
        print()
        print(table(f"{args.geometry.name}, n {args.n}, {what} {' '.join(args.against)}", out["against_rows"]))
        print()
        print(compare(out["rows"], out["against_rows"]))
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
