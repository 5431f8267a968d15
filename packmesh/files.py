"""Input files checked before anything reads them: a missing file, a folder, a named pipe or
device, an unreadable or empty file each get their own one-line message."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from .errors import PackmeshError


def check_input(path: str | Path, error: type[PackmeshError]) -> None:
    """Raise ``error`` naming ``path`` unless it is a readable, non-empty regular file.

    A named pipe is refused without opening it: opening one blocks until a writer comes.
    """
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror})") from exc
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{path}: is a folder, not a file")
    if stat.S_ISFIFO(st.st_mode):
        raise error(f"{path}: is a named pipe (FIFO), not a regular file")
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{path}: is not a regular file (a device or socket)")
    try:
        with path.open("rb") as fh:
            fh.read(1)
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror})") from exc
    if st.st_size == 0:
        raise error(f"{path}: the file is empty")
