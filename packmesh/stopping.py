"""A run stopped by a signal: SIGTERM, SIGHUP or SIGINT raised where the program is, so that
every cleanup (the gmsh worker, a half-written output's temporary file) runs on the way out.

Both entry points install it: :mod:`packmesh.launch` while the gmsh worker starts and the
command line loads, :mod:`packmesh.cli` for the command itself. It imports nothing but
:mod:`signal`, so that the launcher can install it before its heavy imports.
"""

from __future__ import annotations

import signal

SIGNALS = (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)


class Stopped(BaseException):
    """SIGTERM or SIGHUP (a BaseException, as KeyboardInterrupt is for SIGINT: no ``except
    Exception`` on the way may swallow it)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def on_stop(signum: int, frame) -> None:
    """The handler: KeyboardInterrupt for SIGINT, :class:`Stopped` for the others, and every
    further signal ignored (one cleanup: a second signal must not cut the first one's short)."""
    for sig in SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Stopped(signum)


def install() -> dict:
    """:func:`on_stop` for every one of :data:`SIGNALS`; the previous handlers, to restore (none
    off the main thread, where Python allows no handler)."""
    try:
        return {sig: signal.signal(sig, on_stop) for sig in SIGNALS}
    except ValueError:
        return {}


def restore(previous: dict) -> None:
    """Put back the handlers :func:`install` replaced."""
    for sig, handler in previous.items():
        signal.signal(sig, handler)
