"""Pack every file of the CAD corpus (../shared/cad-corpus) and print one row per file: outcome,
n, density, mean coordination Z, the rattler share (spheres with fewer than 4 contacts) and the
mean coordination of the others, seconds, and the reason of a refusal; writes a JSON report.

    python examples/cad_corpus.py [-n 1000] [--size auto] [--geometries] [--corpus DIR] [--json F]
                                  [--boundary-nodes wall|interior|thinned] [--tet] [--wall smooth]

``--size`` packs with that size spec (``auto``: graded to the local thickness); ``--geometries``
adds the bundled ``geometries/`` parts; ``--boundary-nodes`` chooses the node set written (the
default: packmesh's); ``--tet`` also meshes each packed node set (``packmesh.mesh_packing``) and
adds its smallest dihedral angle, volume error and centroids outside the wall (within the
tolerance), or the one-line reason it is refused (its rows' seconds then include the mesh; the
JSON's ``seconds_packing`` is the packing alone). A "packed" row has passed packmesh's checks after
packing: every centre inside by two independent inside tests, a possible density.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import packmesh
from packmesh.errors import PackmeshError
from packmesh.metrics.periodic import RATTLER_CONTACTS

SUFFIXES = {".stl", ".step", ".stp", ".iges", ".igs", ".brep"}


def find_corpus(start: Path | None = None) -> Path | None:
    """``shared/cad-corpus`` next to the repository root or next to one of its ancestors."""
    root = (start or Path(__file__)).resolve().parent
    for folder in [root, *root.parents]:
        candidate = folder / "shared" / "cad-corpus"
        if candidate.is_dir():
            return candidate
    return None


def corpus_files(corpus: Path) -> list[Path]:
    return sorted(p for p in corpus.iterdir() if p.suffix.lower() in SUFFIXES)


GEOMETRIES = Path(__file__).resolve().parent.parent / "geometries"


def run_one(path: Path, n: int, seed: int = 0, size: str | None = None, boundary_nodes: str | None = None,
            tet: bool = False, wall: str = "spheres") -> dict:
    """Pack one file (and with ``tet`` mesh it); a packmesh refusal becomes a row with its
    one-line reason."""
    t0 = time.perf_counter()
    row = {"file": path.name, "n": n}
    try:
        result = packmesh.pack(path, n, seed=seed, size=size, boundary_nodes=boundary_nodes, wall=wall)
        rep, z = result.report, np.asarray(result.contacts_per_sphere)
        loaded = z >= RATTLER_CONTACTS
        row.update(outcome="packed" if rep["converged"] else "not converged", density=rep["packing_density"],
                   z=rep["mean_coordination"], rattlers=rep["rattler_fraction"],
                   z_loaded=float(z[loaded].mean()) if loaded.any() else None, n_outside=rep["n_outside"],
                   repairs=rep["repairs"], reason="")
        if tet:
            row["seconds_packing"] = round(time.perf_counter() - t0, 2)
            row["mesh"] = mesh_row(result, path)
    except PackmeshError as exc:
        reason = str(exc).splitlines()[0].replace(str(path), path.name)
        row.update(outcome="refused", density=None, z=None, rattlers=None, z_loaded=None, n_outside=None,
                   repairs=[], reason=reason)
    row["seconds"] = round(time.perf_counter() - t0, 2)
    return row


def mesh_row(result, path: Path) -> dict:
    """The mesh of a packed node set: smallest dihedral angle, volume error, centroids outside
    the wall; or the one-line reason it is refused."""
    try:
        rep = packmesh.mesh_packing(result).report
    except PackmeshError as exc:
        return {"refused": str(exc).splitlines()[0].replace(str(path), path.name)}
    return {"min_dihedral": rep["min_dihedral"], "volume_error": rep["volume_error"], "n_outside": rep["n_outside"],
            "max_outside_per_edge": rep["max_outside_per_edge"]}


def mesh_text(mesh: dict | None) -> str:
    """A row's mesh cell: the smallest dihedral angle, volume error and centroids outside, or the
    refusal."""
    if mesh is None:
        return "-"
    if "refused" in mesh:
        return "refused: " + mesh["refused"].split(": ", 1)[-1]
    return (f"{mesh['min_dihedral']:.1f} deg, volume {100 * mesh['volume_error']:+.2f} %, "
            f"{mesh['n_outside']} outside")


def table(rows: list[dict]) -> str:
    meshed = any("mesh" in r for r in rows)
    lines = ["| file | outcome | n | density | Z | rattlers | Z non-rattlers | seconds | reason / repairs |"
             + (" mesh |" if meshed else ""), "|---|---|---|---|---|---|---|---|---|" + ("---|" if meshed else "")]
    for r in rows:
        dens = "-" if r["density"] is None else f"{r['density']:.3f}"
        z = "-" if r["z"] is None else f"{r['z']:.2f}"
        rat = "-" if r.get("rattlers") is None else f"{100 * r['rattlers']:.0f} %"
        zl = "-" if r.get("z_loaded") is None else f"{r['z_loaded']:.2f}"
        note = r["reason"].removeprefix(f"{r['file']}: ") or "; ".join(r["repairs"])
        mesh = f" {mesh_text(r['mesh'])} |" if "mesh" in r else (" - |" if meshed else "")
        lines.append(f"| {r['file']} | {r['outcome']} | {r['n']} | {dens} | {z} | {rat} | {zl} | {r['seconds']:.1f} "
                     f"| {note} |{mesh}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=1000)
    ap.add_argument("--corpus", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=Path("cad_corpus.json"))
    ap.add_argument("--files", nargs="*", help="only these file names")
    ap.add_argument("--size", default=None, help="a size spec for every run (e.g. auto)")
    ap.add_argument("--geometries", action="store_true", help="also the bundled geometries/ parts")
    ap.add_argument("--boundary-nodes", default=None, choices=("wall", "interior", "thinned"),
                    help="the node set written (default: packmesh's)")
    ap.add_argument("--tet", action="store_true", help="also mesh each packed node set")
    ap.add_argument("--wall", default="spheres", choices=("spheres", "smooth"), help="the container's wall")
    args = ap.parse_args(argv)
    corpus = args.corpus or find_corpus()
    if corpus is None:
        raise SystemExit("cad_corpus.py: no shared/cad-corpus folder found; give --corpus DIR")
    rows = []
    bundled = sorted(p for p in GEOMETRIES.iterdir() if p.suffix.lower() in SUFFIXES | {".geo"})
    paths = corpus_files(corpus) + (bundled if args.geometries else [])
    for path in paths:
        if args.files and path.name not in args.files:
            continue
        rows.append(run_one(path, args.n, size=args.size, boundary_nodes=args.boundary_nodes, tet=args.tet,
                            wall=args.wall))
        print(table(rows[-1:]).splitlines()[-1], flush=True)
    print()
    print(table(rows))
    summary = {"n": args.n, "size": args.size, "wall": args.wall, "corpus": str(corpus), "rows": rows}
    args.json.write_text(json.dumps(summary, indent=1))
    return rows


if __name__ == "__main__":
    main()
