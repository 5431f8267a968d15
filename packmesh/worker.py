"""gmsh in a child process, with a deadline per call.

The parent never imports gmsh. One worker process per packmesh process is started on the first
gmsh call and reused for every later one (a loaded model stays loaded between calls); it is
restarted after any failure. The child:

- runs ``python -c`` in a private temporary folder (its working directory, removed when it
  ends) with stdin closed, in a process group of its own;
- writes gmsh's and OpenCASCADE's messages to a log file in that folder, never to the user's
  terminal (the last error line of the log explains a crash);
- reads jobs and writes replies as length-prefixed pickles over two dedicated pipes;
- is killed with its whole process group when a call passes its deadline, when the parent is
  interrupted (Ctrl-C, or SIGTERM turned into an exception by the CLI), when it exits or dies
  during a call (a script's ``Exit``, ``General.AbortOnError``, a segfault), and, through
  Linux's parent-death signal, when the parent dies.

Every such failure becomes a :class:`~packmesh.errors.GmshError` naming the file and the phase.
"""

from __future__ import annotations

import atexit
import fcntl
import io
import json
import os
import pickle
import re
import select
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from . import errors
from .errors import GmshError, GmshTimeoutError, PackmeshError

# Seconds a single gmsh call may take, unless the caller says otherwise.
DEFAULT_TIMEOUT = 120.0
# The share of the machine's available memory (at start) the child may map; beyond it gmsh's
# allocations fail inside the child instead of the machine running out.
_MEMORY_SHARE = 0.9
_HEADER = struct.Struct("<Q")
# The child imports only the modules it needs: the package's __init__ would load the packing
# engine (numba), which takes seconds and which the child never uses. It runs without the site
# module (``-S``, which costs tens of milliseconds of .pth processing) on the parent's absolute
# import path instead.
_BOOT = (
    "import json, sys, types\n"
    "sys.path[:0] = json.loads(sys.argv[5])\n"
    "pkg = types.ModuleType('packmesh')\n"
    "pkg.__path__ = [sys.argv[1]]\n"
    "sys.modules['packmesh'] = pkg\n"
    "from packmesh.worker import serve\n"
    "serve(int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]))\n"
)
_LOG_TAIL = 65536


def _send(fd: int, obj: object) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_HEADER.pack(len(data)) + data)
    while view:
        view = view[os.write(fd, view) :]


def _read_exact(fd: int, n: int, deadline: float | None) -> bytes | None:
    """``n`` bytes from ``fd``; None at end of file; TimeoutError past ``deadline`` (monotonic)."""
    chunks, have = [], 0
    while have < n:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                raise TimeoutError
        chunk = os.read(fd, min(n - have, 1 << 20))
        if not chunk:
            return None
        chunks.append(chunk)
        have += len(chunk)
    return b"".join(chunks)


def _recv_bytes(fd: int, deadline: float | None) -> bytes | None:
    head = _read_exact(fd, _HEADER.size, deadline)
    if head is None:
        return None
    return _read_exact(fd, _HEADER.unpack(head)[0], deadline)


class _ReplyUnpickler(pickle.Unpickler):
    """Unpickles NumPy arrays, builtin containers and packmesh's mesh dataclasses only: the
    child runs gmsh on untrusted files, so its replies get no way to run code in the parent."""

    _ALLOWED = {
        ("packmesh.gmsh_adapter", "ModelInfo"), ("packmesh.gmsh_adapter", "SurfaceMesh"),
        ("packmesh.gmsh_adapter", "VolumeMesh"),
    }
    _NUMPY = {"_reconstruct", "ndarray", "dtype", "scalar", "_frombuffer"}

    def find_class(self, module: str, name: str):
        if (module, name) in self._ALLOWED or (module.split(".")[0] == "numpy" and name in self._NUMPY):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing {module}.{name} in a gmsh worker reply")


def _proc_kib(path: str, key: str) -> int:
    """Bytes of the ``key:`` line (in kB) of a /proc status file, 0 where it is not known."""
    try:
        with open(path) as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 0


def available_memory() -> int:
    """Bytes of memory available now (MemAvailable in /proc/meminfo), 0 where it is not known."""
    return _proc_kib("/proc/meminfo", "MemAvailable")


def _signal_name(code: int) -> str:
    try:
        return signal.Signals(-code).name
    except ValueError:
        return f"signal {-code}"


class Worker:
    """A gmsh child process; :meth:`call` runs one job in it."""

    def __init__(self, memory_limit: int | None = None) -> None:
        #: bytes of address space the child may map (None: ``_MEMORY_SHARE`` of what is available)
        self.memory_limit = memory_limit
        self.proc: subprocess.Popen | None = None
        self.folder: Path | None = None
        self._to_child = self._from_child = -1

    @property
    def pid(self) -> int | None:
        """The child's process id while it runs."""
        return self.proc.pid if self.proc is not None and self.proc.poll() is None else None

    def start(self) -> None:
        self.close()
        self.folder = Path(tempfile.mkdtemp(prefix="packmesh-gmsh-"))
        job_r, job_w = (_above_stdio(fd) for fd in os.pipe())
        reply_r, reply_w = (_above_stdio(fd) for fd in os.pipe())
        memory = self.memory_limit if self.memory_limit is not None else int(_MEMORY_SHARE * available_memory())
        package = str(Path(__file__).resolve().parent)
        search = json.dumps([p for p in sys.path if p and os.path.isabs(p)])
        try:
            with open(self.folder / "gmsh.log", "wb") as log:
                self.proc = subprocess.Popen(
                    [sys.executable, "-S", "-c", _BOOT, package, str(job_r), str(reply_w), str(memory), search],
                    stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, cwd=self.folder,
                    pass_fds=(job_r, reply_w), start_new_session=True,
                )
        except OSError as exc:
            os.close(job_w)
            os.close(reply_r)
            self.close()
            raise GmshError(f"cannot start the gmsh worker process ({exc.strerror})") from exc
        finally:
            os.close(job_r)
            os.close(reply_w)
        self._to_child, self._from_child = job_w, reply_r

    def close(self) -> None:
        """Kill the child and its process group, and remove its folder."""
        proc, self.proc = self.proc, None
        if proc is not None:
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            proc.wait()
        for fd in (self._to_child, self._from_child):
            if fd >= 0:
                os.close(fd)
        self._to_child = self._from_child = -1
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)
            self.folder = None

    def _log_since(self, offset: int) -> str:
        try:
            with open(self.folder / "gmsh.log", "rb") as fh:
                fh.seek(max(offset, fh.seek(0, io.SEEK_END) - _LOG_TAIL))
                return fh.read().decode(errors="replace")
        except (OSError, TypeError):
            return ""

    def _log_size(self) -> int:
        try:
            return (self.folder / "gmsh.log").stat().st_size
        except (OSError, TypeError):
            return 0

    def call(self, job: str, kwargs: dict, *, where: str, phase: str, timeout: float | None = None):
        """Run ``job`` with ``kwargs`` in the child and return its result.

        ``where`` (the file) and ``phase`` (what gmsh was doing) name the failure in the error.
        Raises the job's own PackmeshError, or GmshError / GmshTimeoutError when gmsh dies,
        exits or passes the deadline (``timeout`` seconds; None for DEFAULT_TIMEOUT).
        """
        timeout = DEFAULT_TIMEOUT if timeout is None else float(timeout)
        if self.proc is None or self.proc.poll() is not None:
            self.start()
        offset = self._log_size()
        deadline = time.monotonic() + timeout
        try:
            _send(self._to_child, (job, kwargs))
            data = _recv_bytes(self._from_child, deadline)
        except TimeoutError:
            self.close()
            raise GmshTimeoutError(
                f"{where}: gmsh did not finish the {phase} within {timeout:g} s and was stopped "
                "(--gmsh-timeout sets the limit)"
            ) from None
        except BrokenPipeError:
            data = None
        except BaseException:
            # Ctrl-C, SIGTERM, or anything else: the child must not outlive the call
            self.close()
            raise
        if data is None:
            raise self._died(where, phase, offset)
        try:
            status, *payload = _ReplyUnpickler(io.BytesIO(data)).load()
        except Exception as exc:
            self.close()
            raise GmshError(f"{where}: unreadable reply from the gmsh worker during the {phase} ({exc})") from exc
        if status == "ok":
            return payload[0]
        # the job failed cleanly; its session may be half-built, so start afresh next time
        self.close()
        if status == "failed":
            raise GmshError(f"{where}: gmsh failed during the {phase}: {payload[0]}")
        name, message = payload
        cls = getattr(errors, name, None)
        if not (isinstance(cls, type) and issubclass(cls, PackmeshError)):
            cls = GmshError
        raise cls(message)

    def _died(self, where: str, phase: str, offset: int) -> GmshError:
        """The error for a child that ended during a call; the child is cleaned up."""
        proc = self.proc
        try:
            code = proc.wait(timeout=5) if proc is not None else None
        except subprocess.TimeoutExpired:
            code = None
        log = self._log_since(offset)
        self.close()
        last = [ln.strip() for ln in log.splitlines() if ln.strip().startswith("Error")]
        detail = ": " + re.sub(r"^Error\s*:\s*", "", last[-1]) if last else ""
        if code is not None and code < 0:
            how = f"gmsh crashed ({_signal_name(code)})"
            if code == -signal.SIGKILL:
                how += " - out of memory or killed"
        elif code is not None:
            how = f"gmsh ended the process (exit status {code}; a script's Exit or an abort on error)"
        else:
            how = "gmsh stopped answering"
        return GmshError(f"{where}: {how} during the {phase}{detail}")


def _above_stdio(fd: int) -> int:
    """``fd``, or a copy of it numbered 3 or above (the original closed): where the process runs
    with stdin, stdout or stderr closed, a pipe can get one of their numbers, and the child's
    stdout, set to its log, would then replace the pipe's end."""
    if fd > 2:
        return fd
    moved = fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 3)
    os.close(fd)
    return moved


_worker: Worker | None = None


def shared() -> Worker:
    """The process's worker (started on its first call)."""
    global _worker
    if _worker is None:
        _worker = Worker()
        atexit.register(_worker.close)
    return _worker


def call(job: str, kwargs: dict, *, where: str, phase: str, timeout: float | None = None):
    """:meth:`Worker.call` on the shared worker."""
    return shared().call(job, kwargs, where=where, phase=phase, timeout=timeout)


def shutdown() -> None:
    """End the shared worker (it starts again on the next call)."""
    if _worker is not None:
        _worker.close()


# ---- child side ------------------------------------------------------------------------------


def _die_with_parent() -> None:
    """Ask Linux to kill this process when its parent dies (PR_SET_PDEATHSIG)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        pass


# A failed job whose peak address space came this close to the limit ran out of memory.
_NEAR_LIMIT = 0.95


def _peak_address_space() -> int:
    """Bytes of the largest address space this process has mapped (VmPeak), 0 where unknown."""
    return _proc_kib("/proc/self/status", "VmPeak")


def _out_of_memory(memory: int) -> str:
    return f"out of memory (the gmsh worker may map {memory / 2**30:.2g} GiB)"


def serve(job_fd: int, reply_fd: int, memory: int) -> None:
    """The child's loop: run jobs until the parent closes the job pipe."""
    _die_with_parent()
    if memory > 0:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (memory, memory))
    from . import gmsh_jobs

    while True:
        data = _recv_bytes(job_fd, None)
        if data is None:
            break
        job, kwargs = pickle.loads(data)
        try:
            reply: tuple = ("ok", gmsh_jobs.JOBS[job](**kwargs))
        except PackmeshError as exc:
            reply = ("error", type(exc).__name__, str(exc))
        except MemoryError:
            reply = ("failed", _out_of_memory(memory))
        except Exception as exc:  # gmsh raises bare Exception; anything else is reported the same way
            reply = ("failed", (str(exc).strip() or type(exc).__name__).splitlines()[-1])
        if reply[0] != "ok" and memory > 0 and _peak_address_space() >= _NEAR_LIMIT * memory:
            # gmsh turns a failed allocation into a generic error ("gmsh failed", or a
            # geometry error of the job): the peak mapping at the limit says what it was
            reply = ("failed", _out_of_memory(memory))
        sys.stdout.flush()
        _send(reply_fd, reply)
    gmsh_jobs.end_session()
