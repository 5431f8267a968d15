"""A run stopped by a signal: SIGTERM, SIGHUP or SIGINT raised where the program is, so that
every cleanup (the gmsh worker, a half-written output's temporary file) runs on the way out.

Both entry points install it: :mod:`packmesh.launch` while the gmsh worker starts and the
command line loads, :mod:`packmesh.cli` for the command itself. It imports nothing but
:mod:`signal`, so that the launcher can install it before its heavy imports.
"""

from __future__ import annotations

import functools
import signal

SIGNALS = (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)


class Stopped(BaseException):
    """SIGTERM or SIGHUP (a BaseException, as KeyboardInterrupt is for SIGINT: no ``except
    Exception`` on the way may swallow it)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def on_stop(signum: int, frame, keyboard: bool = True) -> None:
    """The handler: KeyboardInterrupt for SIGINT (with ``keyboard``), :class:`Stopped` for the
    others, and every further signal ignored (one cleanup: a second signal must not cut the
    first one's short)."""
    for sig in SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    if keyboard and signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Stopped(signum)


def install(keyboard: bool = True) -> dict:
    """:func:`on_stop` for every one of :data:`SIGNALS`; the previous handlers, to restore (none
    off the main thread, where Python allows no handler). Without ``keyboard`` SIGINT raises
    :class:`Stopped` too: the launcher's handler, whose signal can land in the middle of an
    import, where a KeyboardInterrupt, even one caught, makes the interpreter end by SIGINT
    (exit status -2, not the 130 it returns; measured: one run in two with the signal 50 ms
    after the worker starts)."""
    handler = on_stop if keyboard else functools.partial(on_stop, keyboard=False)
    try:
        return {sig: signal.signal(sig, handler) for sig in SIGNALS}
    except ValueError:
        return {}


def restore(previous: dict) -> None:
    """Put back the handlers :func:`install` replaced."""
    for sig, handler in previous.items():
        signal.signal(sig, handler)
