"""How many threads the engine's compiled loops use.

The most a run may use is ``threads`` given (``--threads``, ``pack(threads=)``), else
``PACKMESH_THREADS``, else every thread numba may start (``NUMBA_NUM_THREADS``, by default the
available cores). A run of n spheres uses at most one thread per :data:`SPHERES_PER_THREAD`
spheres: below that, an iteration is too short to pay for handing its passes to the threads and
back. The results do not depend on the count (the passes run by fixed blocks of spheres and
every sum has a fixed order, see :mod:`.fire_loop`), so only the time changes.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from typing import TYPE_CHECKING

from ..errors import InputError

if TYPE_CHECKING:
    from .params import PackingParameters

ENV = "PACKMESH_THREADS"
# A run gets one thread per this many spheres (at least one, at most the maximum). On the busy
# 2-core machine this was written on, 2 threads were 5x slower than 1 at 2k spheres and even at
# 10k; a quiet machine should be measured (examples/benchmark.py --threads) to set it.
SPHERES_PER_THREAD = 5_000


def available() -> int:
    """The most threads numba can run here (``NUMBA_NUM_THREADS``, fixed when numba starts)."""
    import numba

    return int(numba.config.NUMBA_NUM_THREADS)


def requested(threads: int | None = None) -> tuple[int | None, str]:
    """The count asked for, ``threads`` or else ``$PACKMESH_THREADS`` (None: neither), and
    where it comes from; InputError if it is not a whole number of at least 1. Does not load
    numba, so that a bad count is refused at once, ahead of the packing."""
    where = "threads"
    if threads is None:
        text = os.environ.get(ENV, "").strip()
        if not text:
            return None, where
        where = ENV
        try:
            threads = int(text)
        except ValueError:
            raise InputError(f"{ENV} must be a whole number of threads, got '{text}'") from None
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise InputError(f"{where} must be a whole number of at least 1, got {threads!r}")
    return threads, where


def maximum(threads: int | None = None) -> int:
    """The most threads a run may use: :func:`requested`, else :func:`available`. InputError
    if it is not a whole number from 1 to :func:`available`."""
    threads, where = requested(threads)
    if threads is None:
        return available()
    if threads > available():
        raise InputError(f"{where} = {threads} is more than the {available()} threads numba can start here "
                         "(set NUMBA_NUM_THREADS before the run to allow more)")
    return threads


def for_spheres(n: int, threads: int | None = None) -> int:
    """The threads a run of n spheres uses: :func:`maximum` (threads), one per
    :data:`SPHERES_PER_THREAD` spheres at most."""
    return max(1, min(maximum(threads), math.ceil(n / SPHERES_PER_THREAD)))


@contextmanager
def running(n: int, threads: int | None = None) -> Iterator[int]:
    """Run the compiled loops of this thread on :func:`for_spheres` (n, threads) threads inside
    the block; yields the count."""
    import numba

    count = for_spheres(n, threads)
    before = numba.get_num_threads()
    numba.set_num_threads(count)
    try:
        yield count
    finally:
        numba.set_num_threads(before)


def within(params: PackingParameters | None, threads: int | None) -> PackingParameters:
    """``params`` (default: the defaults) with the most threads ``threads`` if given; a bad
    count, or a bad ``$PACKMESH_THREADS``, is refused (InputError) before any work."""
    from .params import PackingParameters

    maximum(threads)
    params = params or PackingParameters()
    return params if threads is None else replace(params, threads=threads)
