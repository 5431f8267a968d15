"""Packed beds against a smooth wall: mean porosity against D/d and the profile near the wall.

Cylinders of diameter D (OpenCASCADE, written to a temporary .geo) are packed with equal
spheres against the smooth wall (``packmesh.pack(..., wall="smooth")``); the count is the one
that fills the tube at Benyahia & O'Neill's porosity for the D/d asked for, so the spheres jam
at close to that D/d (the table gives the D/d they reach). The mean porosity is exact, over the
middle of the tube (``--ends`` sphere diameters from each end plane, where the end walls' own
ordering does not reach); the radial profile is measured on random points in that section.

Correlations compared (spheres in circular tubes):

- Benyahia & O'Neill (2005), Particulate Science and Technology 23, 169-177:
  eps = 0.390 + 1.740 / (D/d + 1.140)^2 (1.5 < D/d < 50; as python-fluids quotes it);
- Dixon (1988), Can. J. Chem. Eng. 66, 705-708: eps = 0.4 + 0.05 (d/D) + 0.412 (d/D)^2
  (d/D <= 0.5);
- the radial profile: the features that measurements of beds of equal spheres agree on
  (Benenati & Brosilow 1962, AIChE J. 8, 359-361; Goodling et al. 1983, Powder Technol. 35,
  23-29): porosity 1 at the wall, a first minimum of about 0.2-0.25 half a diameter from it,
  then a damped oscillation of period a little under one diameter, flat beyond about 4-5
  diameters. The table gives the measured profile's first minimum and maximum.

(Dixon's paper is not at hand here; its constants agree with two independent quotations of it
in public code, one citing it as reproduced in Eppinger et al. (2011), eq. 5, and Hamzah et al.
(2020), eq. 17, the other giving eps = 0.4198 at D/d = 6. The profile's features are quoted from
memory of the papers.)

    python examples/packed_bed_wall.py                        # D/d 3 5 8 12 20, 12 d long
    python examples/packed_bed_wall.py --length 30 --seeds 0 1 2 --out out/bed_wall
    python examples/packed_bed_wall.py --speed 1000 4000 16000   # CPU s, spheres against smooth

With matplotlib (``pip install .[plot]``) it writes ``packed_bed_wall.png``: the mean porosity
against D/d with the correlations, and the radial profiles.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

import packmesh
from packmesh import metrics


def benyahia_oneil(ratio: float) -> float:
    """Benyahia & O'Neill (2005), spheres: the mean porosity at D/d = ``ratio``."""
    return 0.390 + 1.740 / (ratio + 1.140) ** 2


def dixon(ratio: float) -> float:
    """Dixon (1988), spheres, d/D <= 0.5: the mean porosity at D/d = ``ratio``."""
    x = 1.0 / ratio
    return 0.4 + 0.05 * x + 0.412 * x * x


def tube_geo(folder: Path, diameter: float, length: float) -> Path:
    path = folder / f"tube_{diameter:g}_{length:g}.geo"
    path.write_text(f'SetFactory("OpenCASCADE");\nCylinder(1) = {{0, 0, 0, 0, 0, {length!r}, {0.5 * diameter!r}}};\n')
    return path


def bed(ratio: float, length: float, ends: float, seed: int, folder: Path, method: str = "fire") -> dict:
    """One tube of D = 1 at D/d = ``ratio``, ``length`` and ``ends`` in sphere diameters."""
    d = 1.0 / ratio
    L = length * d
    volume = math.pi / 4.0 * L
    n = max(1, round((1.0 - benyahia_oneil(ratio)) * volume / (math.pi / 6.0 * d**3)))
    t = time.process_time()
    result = packmesh.pack(tube_geo(folder, 1.0, L), n, wall="smooth", seed=seed, method=method)
    cpu = time.process_time() - t
    rep = result.report
    x, r = result.centres, result.radius
    d_real = 2.0 * float(r.mean())
    cyl = metrics.Cylinder(np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.5, L)
    eps = metrics.section_porosity(cyl, x, r, ends * d_real)
    prof = metrics.radial_profile(cyl, x, r, ends * d_real, bin_width=0.02, max_distance=min(4.0, 0.5 / d_real))
    return {
        "ratio_asked": ratio, "n": len(x), "D_over_d": 1.0 / d_real, "length_over_d": L / d_real, "seed": seed,
        "porosity": eps, "benyahia_oneil": benyahia_oneil(1.0 / d_real), "dixon": dixon(1.0 / d_real),
        "porosity_container": 1.0 - rep["packing_density"], "converged": rep["converged"],
        "wall_contact_fraction": rep["wall_contact_fraction"], "max_overlap_rate": rep["max_overlap_rate"],
        "cpu_seconds": round(cpu, 2),
        "profile": {"y": prof.centres.tolist(), "porosity": prof.porosity.tolist()},
    }


def summarise(rows: list[dict]) -> list[dict]:
    """Per D/d asked: the mean over seeds of the measured and the correlations' porosity."""
    out = []
    for ratio in sorted({r["ratio_asked"] for r in rows}):
        sel = [r for r in rows if r["ratio_asked"] == ratio]
        eps = np.array([r["porosity"] for r in sel])
        out.append({
            "ratio_asked": ratio, "D_over_d": float(np.mean([r["D_over_d"] for r in sel])), "seeds": len(sel),
            "porosity": float(eps.mean()), "porosity_sd": float(eps.std(ddof=1)) if len(sel) > 1 else None,
            "benyahia_oneil": float(np.mean([r["benyahia_oneil"] for r in sel])),
            "dixon": float(np.mean([r["dixon"] for r in sel])),
            "n": int(np.mean([r["n"] for r in sel])), "converged": all(r["converged"] for r in sel),
            "cpu_seconds": float(np.sum([r["cpu_seconds"] for r in sel])),
        })
    return out


def table(summary: list[dict]) -> str:
    head = ("| D/d asked | D/d reached | n | seeds | porosity (middle) | Benyahia & O'Neill 2005 | diff | "
            "Dixon 1988 | diff | CPU s |")
    lines = [head, "|" + "---|" * 10]
    for s in summary:
        sd = "" if s["porosity_sd"] is None else f" ± {s['porosity_sd']:.3f}"
        lines.append(
            f"| {s['ratio_asked']:g} | {s['D_over_d']:.2f} | {s['n']} | {s['seeds']} | {s['porosity']:.3f}{sd} | "
            f"{s['benyahia_oneil']:.3f} | {s['porosity'] - s['benyahia_oneil']:+.3f} | {s['dixon']:.3f} | "
            f"{s['porosity'] - s['dixon']:+.3f} | {s['cpu_seconds']:.0f} |")
    return "\n".join(lines)


def profile_table(rows: list[dict]) -> str:
    """The first minimum and the next maximum of the radial profile (y in sphere diameters from
    the wall), and the porosity beyond 3 diameters, per tube of the first seed."""
    lines = ["| D/d | first minimum: y / porosity | next maximum: y / porosity | mean porosity beyond 3 d |",
             "|---|---|---|---|"]
    for r in rows:
        if r["seed"] != rows[0]["seed"]:
            continue
        y = np.array(r["profile"]["y"])
        e = np.array(r["profile"]["porosity"])
        i = int(np.nanargmin(np.where(y < 1.0, e, np.nan)))
        after = np.where((y > y[i]) & (y < y[i] + 1.0), e, np.nan)
        j = int(np.nanargmax(after)) if np.isfinite(after).any() else i
        core = e[(y > 3.0) & np.isfinite(e)]
        tail = f"{core.mean():.3f}" if len(core) else "-"
        lines.append(f"| {r['D_over_d']:.2f} | {y[i]:.2f} / {e[i]:.3f} | {y[j]:.2f} / {e[j]:.3f} | {tail} |")
    return "\n".join(lines)


def plot(rows: list[dict], summary: list[dict], out: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    grid = np.linspace(2.5, 25.0, 200)
    ax1.plot(grid, [benyahia_oneil(g) for g in grid], label="Benyahia & O'Neill 2005")
    ax1.plot(grid, [dixon(g) for g in grid], "--", label="Dixon 1988")
    ax1.plot([r["D_over_d"] for r in rows], [r["porosity"] for r in rows], "ko", label="packmesh, smooth wall")
    ax1.set_xlabel("D / d")
    ax1.set_ylabel("mean porosity (middle section)")
    ax1.legend()
    for r in rows:
        if r["seed"] != rows[0]["seed"]:
            continue
        y = np.array(r["profile"]["y"])
        ax2.plot(y, r["profile"]["porosity"], label=f"D/d {r['D_over_d']:.1f}")
    ax2.set_xlabel("distance from the wall / d")
    ax2.set_ylabel("porosity (middle section)")
    ax2.set_xlim(0, 4)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return True


def speed(counts: list[int], geometry: Path) -> list[dict]:
    """CPU seconds of a pack of ``geometry`` with the paper's boundary spheres and with the smooth
    wall, at each count (the same command, so the ratio holds on a loaded machine too)."""
    rows = []
    packmesh.pack(geometry, min(counts), wall="smooth")  # compile the kernels outside the timing
    for n in counts:
        row = {"n": n}
        for wall in ("spheres", "smooth"):
            t = time.process_time()
            rep = packmesh.pack(geometry, n, wall=wall).report
            row[wall] = time.process_time() - t
            row[f"{wall}_iterations"] = rep["iterations"]
        rows.append(row)
    print("| n | CPU s, boundary spheres | CPU s, smooth wall | smooth / spheres | smooth CPU s per 1000 spheres |")
    print("|---|---|---|---|---|")
    for row in rows:
        print(f"| {row['n']} | {row['spheres']:.1f} | {row['smooth']:.1f} | {row['smooth'] / row['spheres']:.2f} | "
              f"{1000 * row['smooth'] / row['n']:.2f} |")
    return rows


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ratios", type=float, nargs="+", default=[3, 5, 8, 12, 20], help="D/d values")
    ap.add_argument("--length", type=float, default=12.0, help="tube length in sphere diameters (default 12)")
    ap.add_argument("--ends", type=float, default=3.0,
                    help="sphere diameters left out at each end for the mean and the profile (default 3)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--method", choices=("fire", "paper"), default="fire")
    ap.add_argument("--out", type=Path, help="folder for packed_bed_wall.json and .png")
    ap.add_argument("--speed", type=int, nargs="+", metavar="N",
                    help="instead: CPU seconds of the unit cube at these counts, boundary spheres against smooth wall")
    args = ap.parse_args(argv)
    if args.speed:
        return {"speed": speed(args.speed, Path(__file__).resolve().parent.parent / "geometries" / "cube.geo")}
    if not args.length > 2.0 * args.ends:
        ap.error("--length must exceed twice --ends")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for ratio in args.ratios:
            for seed in args.seeds:
                rows.append(bed(ratio, args.length, args.ends, seed, Path(tmp), args.method))
    summary = summarise(rows)
    print(table(summary))
    print()
    print(profile_table(rows))
    result = {"rows": rows, "summary": summary, "length": args.length, "ends": args.ends}
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "packed_bed_wall.json").write_text(json.dumps(result, indent=1))
        if plot(rows, summary, args.out / "packed_bed_wall.png"):
            print(f"\nplot: {args.out / 'packed_bed_wall.png'}")
    return result


if __name__ == "__main__":
    main()
