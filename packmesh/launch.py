"""The console entry point: start the gmsh worker first, then load the command line.

The worker's start-up (a Python process importing NumPy and gmsh) and the parent's imports
(NumPy, SciPy, meshio and the compiled engine) are each a few tenths of a second; started in
this order they overlap, on a machine with more than one core, instead of adding up. A signal
during the imports ends the run as one during the work does (:mod:`packmesh.cli`): the worker
is killed, its folder removed, and the exit code is 130 or 128 + the signal.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Sequence

from . import stopping

# The commands whose first step is a gmsh call in the worker.
_GMSH_COMMANDS = ("pack", "info", "tetra")


def main(argv: Sequence[str] | None = None) -> int:
    """Start the worker for a command that needs it, then run :func:`packmesh.cli.main`."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not (args and args[0] in _GMSH_COMMANDS and not {"-h", "--help"} & set(args)):
        from .cli import main as cli_main

        return cli_main(args)
    from . import worker

    previous = stopping.install(keyboard=False)
    try:
        try:
            worker.shared().start()
            from .cli import main as cli_main

            # cli_main installs its own handlers over these once it has parsed the command line,
            # and restores these after: a signal before the one or after the other lands here
            return cli_main(args)
        except stopping.Stopped as exc:
            worker.shutdown()
            name = "interrupted" if exc.signum == signal.SIGINT else f"stopped by {signal.Signals(exc.signum).name}"
            print(f"packmesh: {name}", file=sys.stderr)
            return 130 if exc.signum == signal.SIGINT else 128 + exc.signum
    finally:
        stopping.restore(previous)


def run() -> None:
    """The ``packmesh`` command: :func:`main`, then :func:`end` with its exit code. An exception
    from main ends the run the ordinary way."""
    end(main())


def end(code: int) -> None:
    """End the process as soon as its work is done: the worker stopped, the streams flushed, and
    exit with ``code``, without the interpreter's own teardown (freeing every module, numba's
    and the threads' state, the worker stopped by ``atexit``: about 0.2 s of every run). A
    stream that cannot be flushed (a full disk, a closed pipe) makes the code 120, as the
    interpreter's own exit does. Under a profiler, a tracer or coverage the process exits the
    ordinary way, so that they write their results."""
    from . import worker

    worker.shutdown()
    if sys.getprofile() is not None or sys.gettrace() is not None or "coverage" in sys.modules:
        raise SystemExit(code)
    for stream in (sys.stdout, sys.stderr):
        try:
            if stream is not None:
                stream.flush()
        except (OSError, ValueError):
            code = code or 120
    os._exit(code)
