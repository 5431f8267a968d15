"""Command line: ``packmesh pack``, ``info``, ``tetra`` and ``quality``.

Only this module turns packmesh exceptions into one-line messages and exit codes:
1 for bad input or a failed run, 2 for usage errors, 3 for a run that wrote its results but
did not converge.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import tempfile
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import NoReturn, TextIO

from . import (
    __version__,
    export,
    geometry,
    metrics,
    node_export,
    periodic_cli,
    pipeline,
    smooth_cli,
    stopping,
    tetra_cli,
    worker,
)
from .cli_args import box_type as _box_type
from .cli_args import positive_float as _positive_float
from .cli_args import positive_int as _positive_int
from .cli_args import rate as _rate
from .cli_args import seed as _seed
from .cli_args import spec_type as _spec_type
from .errors import InputError, OutputError, PackmeshError
from .packing import METHODS, MOLR_SCOPES, PackingParameters

# Exit code of a run that finished and wrote its files but did not converge.
EXIT_NOT_CONVERGED = 3


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error message."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


class Progress:
    """A one-line progress display on stderr: redrawn in place on a terminal, else a line every few seconds."""

    def __init__(self, stream: TextIO, every: float = 5.0):
        self.stream = stream
        self.tty = stream.isatty()
        self.every = 0.2 if self.tty else every
        self.last = -math.inf
        self.t0 = time.perf_counter()

    def __call__(self, phase: str, iteration: int, molr: float, density: float) -> None:
        now = time.perf_counter()
        if now - self.last < self.every:
            return
        self.last = now
        text = f"[{now - self.t0:7.1f} s] {phase:<13} iteration {iteration:>7}"
        if not math.isnan(molr):
            text += f"  molr {molr:9.3e}  density {density:.4f}"
        if self.tty:
            self.stream.write("\r" + text.ljust(78))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self.last > -math.inf:
            self.stream.write("\n")
            self.stream.flush()


def _add_gmsh_options(parser: argparse.ArgumentParser, script: bool = True) -> None:
    parser.add_argument("--gmsh-timeout", type=_positive_float, default=worker.DEFAULT_TIMEOUT, metavar="S",
                        help="stop a gmsh call (reading, meshing) after S seconds (default %(default)g)")
    if script:
        parser.add_argument("--trust-script", "--allow-shell", dest="trust_script", action="store_true",
                            help="skip the safety check of a .geo script: it may then run programs and write files")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="packmesh", description="Random close packing of spheres in any container.")
    parser.add_argument("--version", action="version", version=f"packmesh {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("pack", help="pack a container with spheres and write the node cloud")
    p.add_argument("geometry", nargs="?", help="a .geo, .step/.stp, .brep, .iges/.igs, .stl or .msh file "
                   "(none with --periodic)")
    p.add_argument("--periodic", type=_box_type, metavar="LX,LY,LZ",
                   help="pack the periodic box [0, LX) x [0, LY) x [0, LZ) instead of a container (minimum-image "
                        "distances, no boundary spheres); one length L for a cube; with -n, --radius or --psd")
    size = p.add_mutually_exclusive_group()
    size.add_argument("-n", type=_positive_int, help="number of internal spheres")
    size.add_argument("--radius", type=_positive_float, help="target sphere radius instead of -n")
    p.add_argument("--size", type=_spec_type("size"), metavar="SPEC",
                   help="local sphere diameter: a number, an expression in x, y, z, 'auto' or 'gmsh'; with -n "
                        "it gives the shape and -n the scale, without -n the count is estimated")
    p.add_argument("--psd", type=_spec_type("psd"), metavar="SPEC",
                   help="sphere diameters from a distribution: lognormal:MEDIAN,SIGMA, uniform:DMIN,DMAX, "
                        "discrete:D1=F1,..., sieve:FILE.csv; with --size, around its local diameter")
    p.add_argument("-o", "--output", help="node cloud file: .vtu .vtk .xdmf .npz .csv")
    p.add_argument("--overlap", type=_rate, help="boundary sphere overlap rate (default 0.5)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed, 0 or more (default 0)")
    p.add_argument("--method", choices=METHODS, default="fire", help="relaxation method (default fire)")
    p.add_argument("--molr", choices=MOLR_SCOPES, default="all",
                   help="with --method paper: the largest overlap rate that drives shrinking is over all pairs "
                        "(default) or over internal pairs only ('internal')")
    p.add_argument("--wall", choices=("spheres", "smooth"),
                   help="the container's wall: the paper's boundary spheres (spheres, default) or the surface "
                        "itself, each centre kept its radius from it (smooth)")
    p.add_argument("--report", help="write the JSON report here")
    p.add_argument("--volume", type=int, action="append", metavar="TAG", help="pack only this volume (repeatable)")
    p.add_argument("--physical", action="append", metavar="TAG_OR_NAME",
                   help="pack only this physical volume (repeatable)")
    p.add_argument("--max-iterations", type=_positive_int, default=PackingParameters.max_iterations,
                   help="stop after this many relaxation iterations (default %(default)s)")
    _add_gmsh_options(p)
    p.add_argument("--threads", type=_positive_int, metavar="N",
                   help="the most threads the packing engine uses (default: $PACKMESH_THREADS, else every core); "
                        "the packing is the same for any count")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.add_argument("--keep-unconverged", action="store_true",
                   help="write the outputs of a run that did not converge (exit 3 all the same)")
    p.add_argument("--tet", metavar="MESH", help="also write the tetrahedral mesh on the nodes: .msh .vtu .xdmf")
    p.add_argument("--boundary-nodes", choices=node_export.BOUNDARY_NODES, default=None,
                   help="boundary nodes of the written node set: made at the interior spacing 2r, with the "
                        "first internal layer relaxed against them (interior, the default for equal spheres); "
                        "the boundary spheres at the packing's overlap (wall, the default with a graded --size "
                        "or --psd); those thinned to their spacing, corners and edges kept (thinned)")

    i = sub.add_parser("info", help="describe a geometry: volumes, groups, size, sphere counts")
    i.add_argument("geometry")
    i.add_argument("--spacing", type=_positive_float, action="append",
                   help="sphere diameter to estimate the count for (repeatable)")
    _add_gmsh_options(i)
    t = sub.add_parser("tetra", help="tetrahedral mesh on exactly the nodes of a packing")
    t.add_argument("packing", help="a packing .npz written by packmesh pack (of a container or a periodic box)")
    t.add_argument("-o", "--output", required=True,
                   help="mesh file: .msh (gmsh 4.1) .vtu .xdmf; a periodic box's mesh: .vtu .xdmf")
    t.add_argument("--report", help="write the JSON mesh report here")
    _add_gmsh_options(t, script=False)
    q = sub.add_parser("quality", help="node-set quality of a packing: spacing, q, h, h/(2q), coverage")
    q.add_argument("packing", help="a .npz written by packmesh pack")
    q.add_argument("--report", help="write the JSON report here")
    q.add_argument("--samples", type=_positive_int, default=200_000,
                   help="random sample points for the coverage share (default %(default)s)")
    q.add_argument("--seed", type=_seed, default=0,
                   help="random seed of the coverage samples (default 0)")
    return parser


def _write_tet_mesh(mesh, output: str, report_path: str | None, periodic: bool) -> None:
    mesh.write(output)
    if report_path:
        export.write_json(report_path, mesh.report)
    print(periodic_cli.tetra_summary(mesh.report) if periodic else tetra_cli.summary(mesh.report))


def _cmd_tetra(args: argparse.Namespace) -> int:
    _check_outputs([(args.output, "mesh", export.suffixes("mesh")), (args.report, "report", (".json",))],
                   [args.packing])
    periodic = "periodic_box" in export.read_packing(args.packing)
    if periodic:
        from . import periodic_mesh

        periodic_mesh.check_mesh_path(args.output)
    _write_tet_mesh(tetra_cli.make_mesh(args.packing, periodic, args.gmsh_timeout), args.output, args.report, periodic)
    return 0


def _size_rows(report: dict) -> list[tuple[str, str]]:
    """Summary rows of a run with --size or --psd."""
    if report.get("size_spec") is None and report.get("psd_spec") is None:
        return []
    rows = [("size / psd", f"{report['size_spec'] or '-'} / {report['psd_spec'] or '-'}")]
    if report.get("n_estimated") is not None:
        rows.append(("spheres estimated from the sizes", str(report["n_estimated"])))
    if report.get("scale") is not None:
        rows.append(("final scale", f"{report['scale']:.4f}"))
    grading = report.get("grading")
    if grading and grading["spacing_over_target"]:
        g = grading["spacing_over_target"]
        rows.append(("nn distance / target median (q05-q95)", f"{g['median']:.3f} ({g['q05']:.3f}-{g['q95']:.3f})"))
        if grading["local_mesh_ratio"]:
            rows.append(("local mesh ratio median", f"{grading['local_mesh_ratio']['median']:.3f}"))
    dist = report.get("distribution")
    if dist:
        mid = dist["quantiles"].index(0.5)
        rows.append(("median diameter requested / achieved",
                     f"{dist['requested_by_number'][mid]:.4g} / {dist['achieved_by_number'][mid]:.4g}"))
        rows.append(("size distribution KS distance", f"{dist['ks_distance']:.4f}"))
    return rows


def _summary(report: dict) -> str:
    bulk = report["packing_density_bulk"]
    smooth = report.get("wall") == "smooth"
    rows = [
        ("geometry", report["geometry"]),
        ("spheres (internal / boundary)", f"{report['n_internal']} / {report['n_boundary']}"),
        ("radius (internal / boundary)",
         f"{report['radius']:.6g} / {'-' if smooth else format(report['boundary_radius'], '.6g')}"),
        *_size_rows(report),
        ("packing density (envelope)", f"{report['packing_density']:.4f}"),
        ("packing density (container)", f"{report['packing_density_container']:.4f}"),
        ("packing density (bulk)", "n/a (too few spheres)" if bulk is None else f"{bulk:.4f}"),
        ("mean coordination", f"{report['mean_coordination']:.3f}"),
        ("rattlers (< 4 contacts)", f"{100 * report['rattler_fraction']:.1f} %"),
        ("max overlap rate", f"{report['max_overlap_rate']:.2e}"),
        *smooth_cli.wall_rows(report),
        ("centres outside", str(report["n_outside"])),
        (f"nodes written ({report['nodes']['boundary_nodes']})",
         f"{report['nodes']['n_internal']} internal / {report['nodes']['n_boundary']} boundary"),
        ("iterations", f"{report['iterations']} ({'converged' if report['converged'] else 'NOT converged'})"),
        ("method / seed", f"{report['method']} / {report['seed']}"),
        ("seconds", f"{report['seconds']:.1f}"),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def _not_converged(rep: dict) -> str:
    if rep.get("wall") == "smooth":
        return smooth_cli.not_converged(rep)
    return (f"{rep['geometry']}: not converged after {rep['iterations']} iterations (largest overlap rate "
            f"{rep['max_overlap_rate']:.3g}); parts of the container thinner than about four sphere radii "
            f"({4 * rep['boundary_radius']:.3g}) cannot hold a sphere: use a larger -n")


def _cmd_pack(args: argparse.Namespace) -> int:
    periodic = args.periodic is not None
    _check_outputs([(args.output, "output", export.suffixes()), (args.tet, "mesh", export.suffixes("mesh")),
                    (args.report, "report", (".json",))], [] if periodic else [args.geometry])
    if periodic and args.tet:
        from . import periodic_mesh

        periodic_mesh.check_mesh_path(args.tet)
    _warn_trust(args)
    progress = None if args.quiet else Progress(sys.stderr)
    container = {} if periodic else dict(overlap=0.5 if args.overlap is None else args.overlap, volumes=args.volume,
                                         physical=args.physical, trust_script=args.trust_script,
                                         gmsh_timeout=args.gmsh_timeout)
    try:
        result = pipeline.pack(
            args.geometry,
            args.n,
            radius=args.radius,
            size=args.size,
            psd=args.psd,
            periodic=args.periodic,
            seed=args.seed,
            method=args.method,
            **({} if args.wall is None else {"wall": args.wall}),
            **container,
            params=PackingParameters(method=args.method, max_iterations=args.max_iterations, molr_scope=args.molr),
            progress=progress,
            boundary_nodes=args.boundary_nodes,
            threads=args.threads,
        )
    finally:
        if progress is not None:
            progress.close()
    rep = result.report
    summary = periodic_cli.pack_summary(rep, _size_rows(rep)) if periodic else _summary(rep)
    unconverged = periodic_cli.not_converged(rep) if periodic else _not_converged(rep)
    if not rep["converged"] and not args.keep_unconverged:
        print(summary)
        print(f"packmesh: error: {unconverged}; nothing written (--keep-unconverged writes it anyway)",
              file=sys.stderr)
        return EXIT_NOT_CONVERGED
    # the mesh is made before anything is written: one that fails leaves no output behind
    mesh = None
    if args.tet:
        try:
            mesh = tetra_cli.make_mesh(result, periodic, args.gmsh_timeout)
        except PackmeshError as exc:
            print(summary)
            print(f"packmesh: error: --tet {args.tet}: {exc}; nothing written (without --tet the packing is written, "
                  "and packmesh tetra meshes it)", file=sys.stderr)
            return 1
    if args.output:
        result.write(args.output)
    if args.report:
        export.write_json(args.report, rep)
    print(summary)
    if mesh is not None:
        _write_tet_mesh(mesh, args.tet, None, periodic)
    if not rep["converged"]:
        print(f"packmesh: warning: {unconverged}; written as asked, with converged: false in the report",
              file=sys.stderr)
        return EXIT_NOT_CONVERGED
    return 0


def _check_output(path: str, what: str, suffixes: Iterable[str]) -> Path:
    """Fail before any work if the ``what`` file ``path`` could not be written; its resolved path."""
    p = Path(path)
    if path.endswith(("/", os.sep)) or p.is_dir():
        raise OutputError(f"{path}: is a folder; give a file name for the {what}")
    suffix = p.suffix.lower()
    if suffix not in suffixes:
        kind = {"report": "the report is JSON; give a .json file name"}.get(
            what, f"unknown {what} format '{suffix}' (use one of {', '.join(suffixes)})")
        raise OutputError(f"{path}: {kind}")
    parent = p.parent
    if not parent.exists():
        raise OutputError(f"{path}: folder {parent} does not exist")
    if not parent.is_dir():
        raise OutputError(f"{path}: {parent} is not a folder")
    if p.exists() and not p.is_file():
        raise OutputError(f"{path}: exists and is not a regular file")
    try:  # os.access says yes to root even on a read-only file system: try for real
        fd, probe = tempfile.mkstemp(prefix=".packmesh-probe-", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write in folder {parent} ({exc.strerror})") from exc
    return p.resolve()


def _check_outputs(outputs: list[tuple[str | None, str, Iterable[str]]], inputs: list[str]) -> None:
    """:func:`_check_output` of every given output, and no two of them (or an input) the same file."""
    seen = {Path(f).resolve(): "input" for f in inputs}
    for path, what, suffixes in outputs:
        if path is None:
            continue
        resolved = _check_output(path, what, suffixes)
        if resolved in seen:
            raise OutputError(f"{path}: the {what} would overwrite the {seen[resolved]} file; give another name")
        seen[resolved] = what


def _warn_trust(args: argparse.Namespace) -> None:
    if getattr(args, "trust_script", False):
        print("packmesh: warning: --trust-script: the .geo safety check is skipped; the script may run programs "
              "and write files", file=sys.stderr)


def _cmd_info(args: argparse.Namespace) -> int:
    _warn_trust(args)
    c = geometry.load(args.geometry, trust_script=args.trust_script, gmsh_timeout=args.gmsh_timeout)
    lo, hi = c.bbox
    print(f"geometry        {c.source}")
    print(f"volumes         {', '.join(map(str, c.volumes)) or '(surface mesh: one region)'}")
    for dim, tag, name, ents in c.physical_groups:
        kind = {0: "point", 1: "curve", 2: "surface", 3: "volume"}[dim]
        print(f"physical        {kind} {tag} {name!r}: entities {', '.join(map(str, ents))}")
    print(f"bounding box    [{lo[0]:.6g}, {lo[1]:.6g}, {lo[2]:.6g}] - [{hi[0]:.6g}, {hi[1]:.6g}, {hi[2]:.6g}]")
    print(f"volume          {c.volume:.6g} ({c.volume_method})")
    print(f"surface area    {c.surface_area:.6g}")
    phi = PackingParameters.phi_estimate
    spacings = args.spacing or [float(hi[k] - lo[k]) / d for k in (int((hi - lo).argmax()),) for d in (10, 20, 40)]
    for s in spacings:
        count = phi * c.volume / (math.pi / 6.0 * s**3)
        print(f"spacing {s:<8.4g}n = {max(1, round(count))} spheres (density {phi})")
    return 0


def _cell(value: float | None, fmt: str = ".4g") -> str:
    return "-" if value is None else format(value, fmt)


def _quality_table(rep: dict) -> str:
    """Rows of metrics, columns interior / boundary / all of the node set."""
    nodes = rep["nodes"]
    cols = [(name, nodes[name]) for name in ("interior", "boundary", "all")]

    def nn(key: str):
        return lambda g: None if g["nearest_neighbour"] is None else g["nearest_neighbour"][key]

    rows = [
        ("nodes", lambda g: g["n"], "d"),
        ("nn distance min", nn("min"), ".4g"),
        ("nn distance mean", nn("mean"), ".4g"),
        ("nn distance max", nn("max"), ".4g"),
        ("nn max / min", nn("max_over_min"), ".3f"),
        ("nn cv", nn("cv"), ".3f"),
        ("separation q", lambda g: g["separation_distance"], ".4g"),
        ("fill distance h", lambda g: g["fill_distance"], ".4g"),
        ("mesh ratio h/(2q)", lambda g: g["mesh_ratio"], ".3f"),
        ("covered by q-balls", lambda g: g["coverage"], ".3f"),
    ]
    width = max(len(name) for name, _ in cols)
    lines = [f"{'':<20}" + "".join(f"{name:>{width + 2}}" for name, _ in cols)]
    for label, get, fmt in rows:
        lines.append(f"{label:<20}" + "".join(f"{_cell(get(g), fmt):>{width + 2}}" for _, g in cols))
    gap = nodes["interior_boundary_gap"]
    if gap is not None:
        lines.append(f"interior-boundary nearest distance / interior spacing: {gap['min_over_interior_spacing']:.3f}")
    lines.append(f"h is a lower bound within {nodes['surface_resolution']:.2g} "
                 f"({nodes['surface_samples']} wall samples); coverage on {nodes['coverage_samples']} random points")
    return "\n".join(lines)


def _cmd_quality(args: argparse.Namespace) -> int:
    _check_outputs([(args.report, "report", (".json",))], [args.packing])
    if "periodic_box" in export.read_packing(args.packing):
        raise InputError(f"{args.packing}: a periodic box's packing; quality measures the nodes of a container "
                         "(the packing's report has the coordination, rattlers and g(r))")
    cloud, container = metrics.load_packing(args.packing)
    rep = metrics.quality_report(cloud, container, coverage_samples=args.samples, seed=args.seed)
    if args.report:
        export.write_json(args.report, rep)
    print(_quality_table(rep))
    return 0


def _check_pack_sizes(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Usage errors of the size options: one of -n, --radius, --size, --psd is needed, and
    --radius (the size of equal spheres) goes with neither --size nor --psd. A periodic box
    takes no geometry and none of a container's options; a container needs its geometry."""
    if args.periodic is not None:
        problem = periodic_cli.usage_problem(args)
        if problem:
            parser.error(problem)
    elif args.geometry is None:
        parser.error("pack: the geometry file is required (or --periodic LX,LY,LZ)")
    problem = smooth_cli.usage_problem(args)
    if problem:
        parser.error(problem)
    if args.n is None and args.radius is None and args.size is None and args.psd is None:
        parser.error("pack: one of the arguments -n --radius --size --psd is required")
    if args.radius is not None and (args.size is not None or args.psd is not None):
        parser.error("pack: --radius sets the size of equal spheres; give --size / --psd with -n or alone")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code (so tests can call it in-process)."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command == "pack":
        _check_pack_sizes(parser, args)
    previous = stopping.install()
    try:
        commands = {"pack": _cmd_pack, "info": _cmd_info, "tetra": _cmd_tetra, "quality": _cmd_quality}
        return commands[args.command](args)
    except PackmeshError as exc:
        print(f"packmesh: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("packmesh: interrupted", file=sys.stderr)
        return 130
    except stopping.Stopped as exc:
        print(f"packmesh: stopped by {signal.Signals(exc.signum).name}", file=sys.stderr)
        return 128 + exc.signum
    except MemoryError:
        print("packmesh: error: out of memory", file=sys.stderr)
        return 1
    finally:
        stopping.restore(previous)


if __name__ == "__main__":
    sys.exit(main())
