"""gmsh in its worker process: deadlines, exits, aborts, crashes, signals, no gmsh in the parent,
and STL containers remeshed by gmsh's reparametrisation."""

import json
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import packmesh
from packmesh import gmsh_adapter, tetra, worker
from packmesh.cli import main
from packmesh.errors import GmshError, GmshTimeoutError

TUTORIALS = Path(sys.prefix) / "share" / "doc" / "gmsh" / "tutorials"
BOX = 'SetFactory("OpenCASCADE");\nBox(1) = {0, 0, 0, 1, 1, 1};\n'
LOOP = BOX + "For i In {1:1e12}\n  x = i;\nEndFor\n"


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def _children(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _packmesh(args, tmp_path, **kwargs) -> subprocess.Popen:
    env = dict(os.environ, TMPDIR=str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir(exist_ok=True)
    return subprocess.Popen([sys.executable, "-m", "packmesh", *args], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


def test_hanging_script_stops_at_the_deadline(tmp_path, capsys):
    geo = tmp_path / "loop.geo"
    geo.write_text(LOOP)
    with pytest.raises(GmshTimeoutError, match=r"loop\.geo: gmsh did not finish the reading of the file within 2 s"):
        packmesh.load_geometry(geo, gmsh_timeout=2)
    assert main(["pack", str(geo), "-n", "50", "--quiet", "--gmsh-timeout", "2", "-o", str(tmp_path / "a.npz")]) == 1
    assert "within 2 s" in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "a.npz").exists()


def test_curvature_sizing_of_t5_is_bounded(tmp_path, capsys):
    t5 = TUTORIALS / "t5.geo"
    if not t5.exists():
        pytest.skip(f"gmsh's tutorials are not installed at {TUTORIALS}")
    out = tmp_path / "t5.npz"
    # gmsh's curvature sizing of t5 does not return: after a quarter of the 3 s deadline the loader falls back to
    # a uniform reference mesh, which either finishes (a quiet machine) or is ended by the deadline
    rep = tmp_path / "t5.json"
    code = main(["pack", str(t5), "-n", "100", "--quiet", "--gmsh-timeout", "3", "-o", str(out), "--report", str(rep)])
    if code == 0:
        assert any("uniform size" in note for note in json.loads(rep.read_text())["repairs"])
    else:
        assert code == 1
        err = _one_line(capsys.readouterr().err)
        assert "t5.geo: gmsh did not finish the uniform reference surface mesh within 3 s" in err, err
        assert not out.exists()


@pytest.mark.parametrize(
    "script, message",
    [
        # a script's Exit ends gmsh with its error count as the status (Msg::Exit), not always 0 under load
        (BOX + "Exit;\n", "gmsh ended the process (exit status"),
        ("General.AbortOnError = 4;\n" + BOX + 'Error("stop here");\n', "stop here"),
        (BOX + "General.AbortOnError = 2;\nPoint(1) = {0, 0, 0};\nPoint(1) = {1, 0, 0};\n", "already exists"),
    ],
)
def test_exit_and_abort_are_one_line_errors(tmp_path, capsys, script, message):
    geo = tmp_path / "s.geo"
    geo.write_text(script)
    assert main(["pack", str(geo), "-n", "50", "--quiet", "--trust-script", "-o", str(tmp_path / "a.npz")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    # the warning that the check is skipped, then the error
    assert len(err) == 2 and "safety check is skipped" in err[0], err
    assert err[1].startswith("packmesh: error: ") and "s.geo" in err[1] and message in err[1], err
    assert not (tmp_path / "a.npz").exists()


def test_error_in_script_is_reported(tmp_path):
    geo = tmp_path / "e.geo"
    geo.write_text(BOX + 'Error("broken model");\n')
    with pytest.raises(packmesh.GeometryError, match="e.geo: broken model"):
        packmesh.load_geometry(geo)


def test_crash_is_reported_and_worker_restarts(tmp_path, geometries):
    geo = tmp_path / "crash.geo"
    # the worker is the shell's parent: SIGSEGV it while gmsh reads the file
    geo.write_text('SystemCall "kill -SEGV $PPID";\n' + BOX)
    with pytest.raises(GmshError, match=r"crash\.geo: gmsh crashed \(SIGSEGV\) during the reading of the file"):
        packmesh.load_geometry(geo, trust_script=True)
    assert worker.shared().pid is None
    assert packmesh.load_geometry(geometries / "cube.geo").volume == pytest.approx(1.0)


def test_worker_is_reused_and_restarted_after_failure(tmp_path, geometries):
    packmesh.load_geometry(geometries / "cube.geo")
    pid = worker.shared().pid
    packmesh.load_geometry(geometries / "bracket.geo")
    assert worker.shared().pid == pid
    geo = tmp_path / "loop.geo"
    geo.write_text(LOOP)
    with pytest.raises(GmshTimeoutError):
        packmesh.load_geometry(geo, gmsh_timeout=1)
    assert worker.shared().pid is None and not _alive(pid)
    packmesh.load_geometry(geometries / "cube.geo")
    assert worker.shared().pid not in (None, pid)


def test_memory_blow_up_is_a_one_line_error(tmp_path, monkeypatch, geometries):
    geo = tmp_path / "hog.geo"
    geo.write_text(BOX + "hog[] = {1:2e8};\n")  # a list of 1.6 GB
    worker.shutdown()
    # the worker's own imports map about 0.4 GiB; the list cannot fit beside them
    monkeypatch.setattr(worker, "_worker", worker.Worker(memory_limit=640 * 2**20))
    with pytest.raises(GmshError) as err:
        packmesh.load_geometry(geo)
    message = str(err.value)
    assert "\n" not in message
    assert "hog.geo" in message and "reading of the file" in message and "out of memory" in message
    assert packmesh.load_geometry(geometries / "cube.geo").volume == pytest.approx(1.0)
    worker.shutdown()


def test_reply_unpickler_refuses_code():
    evil = pickle.dumps(("ok", os.system))
    with pytest.raises(pickle.UnpicklingError, match="refusing"):
        worker._ReplyUnpickler(__import__("io").BytesIO(evil)).load()
    ok = pickle.dumps(("ok", gmsh_adapter.SurfaceMesh(np.zeros((2, 3)), np.zeros((0, 3), np.int64), np.zeros(0))))
    assert worker._ReplyUnpickler(__import__("io").BytesIO(ok)).load()[1].nodes.shape == (2, 3)


def test_parent_never_imports_gmsh(geometries, tmp_path):
    code = (
        "import sys, packmesh, packmesh.cli\n"
        f"p = packmesh.pack({str(geometries / 'cube.geo')!r}, 40, seed=0)\n"
        "m = packmesh.mesh_packing(p)\n"
        "assert p.report['converged'] and len(m.tets) > 0\n"
        "print(sorted(k for k in sys.modules if k == 'gmsh' or k.startswith('gmsh.')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_gmsh_chatter_stays_off_stdout(tmp_path, capfd):
    bad = tmp_path / "bad.step"
    bad.write_text("ISO-10303-21;\nHEADER;\nthis is not STEP\nENDSEC;\n")
    assert main(["pack", str(bad), "-n", "20", "--quiet"]) == 1
    out, err = capfd.readouterr()
    assert out == ""
    assert "bad.step" in _one_line(err)


def test_sigterm_during_gmsh_kills_the_worker(tmp_path):
    (tmp_path / "loop.geo").write_text(LOOP)
    proc = _packmesh(["pack", "loop.geo", "-n", "50", "--quiet", "--gmsh-timeout", "300", "-o", "a.vtu"], tmp_path)
    child = _wait_for_child(proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM
    assert "stopped by SIGTERM" in _one_line(err)
    assert not _alive(child)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["loop.geo", "tmp"]
    assert list((tmp_path / "tmp").iterdir()) == []


def test_sigterm_while_the_command_loads_leaves_nothing(tmp_path, geometries):
    # the worker starts before the command line's imports: a signal as soon as it exists
    # (while the parent still imports) ends the run the same way as one during the work
    proc = _packmesh(["pack", str(geometries / "cube.geo"), "-n", "50", "--quiet", "-o", "a.vtu"], tmp_path)
    end = time.monotonic() + 60
    while not _children(proc.pid) and time.monotonic() < end:
        time.sleep(0.005)
    child = _children(proc.pid)[0]
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM
    assert "stopped by SIGTERM" in _one_line(err)
    assert not _alive(child)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tmp"]
    assert list((tmp_path / "tmp").iterdir()) == []


def test_ctrl_c_during_gmsh_kills_the_worker(tmp_path):
    (tmp_path / "loop.geo").write_text(LOOP)
    proc = _packmesh(["info", "loop.geo", "--gmsh-timeout", "300"], tmp_path)
    child = _wait_for_child(proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted" in _one_line(err)
    assert not _alive(child)
    assert list((tmp_path / "tmp").iterdir()) == []


def _wait_for_child(proc: subprocess.Popen, limit: float = 120.0) -> int:
    """The pid of ``proc``'s gmsh worker, once it has run a little; fails if it never appears."""
    end = time.monotonic() + limit
    while time.monotonic() < end:
        kids = _children(proc.pid)
        if kids:
            time.sleep(1.0)  # let the worker reach gmsh
            return kids[0]
        if proc.poll() is not None:
            raise AssertionError(f"packmesh ended before its worker started: {proc.communicate()}")
        time.sleep(0.1)
    proc.kill()
    raise AssertionError("no gmsh worker appeared")


WRITE_AND_SIGNAL = """
import os, signal, sys
from packmesh import cli, export

original = export._WRITERS["cloud", ".vtu"]

def slow_writer(path, cloud):
    original(path, cloud)
    os.kill(os.getpid(), signal.SIGTERM)  # arrives while the temporary file exists
    raise AssertionError("the signal did not interrupt the write")

export._WRITERS["cloud", ".vtu"] = slow_writer
sys.exit(cli.main(sys.argv[1:]))
"""


def test_sigterm_during_the_write_leaves_no_temporary_file(tmp_path, geometries):
    (tmp_path / "w.py").write_text(WRITE_AND_SIGNAL)
    env = dict(os.environ, TMPDIR=str(tmp_path))
    out = subprocess.run([sys.executable, "w.py", "pack", str(geometries / "cube.geo"), "-n", "30", "--quiet",
                          "-o", "cloud.vtu"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 128 + signal.SIGTERM, out.stderr
    assert "stopped by SIGTERM" in _one_line(out.stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.py"]


def _cube_stl(path: Path, offset=(0.0, 0.0, 0.0), size: float = 1.0) -> Path:
    """An ASCII STL of a cube: 12 outward triangles."""
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float) * size + offset
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    lines = ["solid cube"]
    for a, b, c, d in quads:
        for tri in ((a, b, c), (a, c, d)):
            corners = [f"vertex {v[i, 0]:.17g} {v[i, 1]:.17g} {v[i, 2]:.17g}" for i in tri]
            lines += ["facet normal 0 0 0", "outer loop", *corners]
            lines += ["endloop", "endfacet"]
    path.write_text("\n".join(lines + ["endsolid cube"]) + "\n")
    return path


def _check_stl_packing(packing, volume: float) -> None:
    rep = packing.report
    assert rep["converged"] and rep["n_outside"] == 0
    assert rep["boundary_method"] == "gmsh surface mesh of the reparametrised surface"
    assert len(packing.boundary.triangles) > 0
    mesh = tetra.mesh_packing(packing)
    assert mesh.report["n_nodes_used"] == len(packing.cloud()["points"])
    assert tetra.tet_volumes(mesh.points, mesh.tets).sum() == pytest.approx(volume, rel=0.02)


def test_stl_cube_gets_a_gmsh_boundary_and_tetrahedra(tmp_path):
    stl = _cube_stl(tmp_path / "cube.stl")
    packing = packmesh.pack(stl, 200, seed=1)
    _check_stl_packing(packing, 1.0)
    b = packing.boundary.points
    # every boundary node lies on a face of the cube
    assert np.all(np.min(np.minimum(np.abs(b), np.abs(b - 1.0)), axis=1) < 1e-9)
    # the classification splits the cube at its edges: every patch lies on one face
    tri, tags = packing.boundary.triangles, packing.boundary.triangle_surface
    for s in np.unique(tags):
        nodes = b[np.unique(tri[tags == s])]
        assert np.any(np.ptp(nodes, axis=0) < 1e-9)


def test_t13_stl_gets_a_closed_gmsh_boundary_at_the_spacing():
    """gmsh's STL tutorial part: a real boundary mesh at the boundary spacing, closed, outward,
    enclosing the STL's volume."""
    stl = TUTORIALS / "t13_data.stl"
    if not stl.exists():
        pytest.skip(f"gmsh's tutorials are not installed at {TUTORIALS}")
    container = packmesh.load_geometry(stl)
    r = packmesh.estimate_radius(container.volume, 1000)
    walls = packmesh.make_boundary(container, r, 0.5)
    assert walls.method == "gmsh surface mesh of the reparametrised surface"
    spacing = np.median(packmesh.boundary.nearest_neighbour_distance(walls.points))
    assert spacing == pytest.approx(r, rel=0.05)  # target spacing 2 r (1 - overlap)
    edges = np.sort(walls.triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    assert np.all(np.unique(edges, axis=0, return_counts=True)[1] == 2)
    c = walls.points[walls.triangles]
    enclosed = np.einsum("ij,ij->i", c[:, 0] - c[0, 0], np.cross(c[:, 1] - c[0, 0], c[:, 2] - c[0, 0])).sum() / 6
    assert enclosed == pytest.approx(container.volume, rel=0.01)
    # the nodes lie on the STL's triangles: the inside test puts a step inward inside, outward outside
    assert container.contains(walls.points - 0.1 * r * walls.normal).mean() > 0.99
    assert not container.contains(walls.points + 0.1 * r * walls.normal).mean() > 0.01


def test_cli_pack_tet_of_an_stl(tmp_path, capsys):
    stl = _cube_stl(tmp_path / "cube.stl")
    out = tmp_path / "cube.vtu"
    assert main(["pack", str(stl), "-n", "60", "--quiet", "--tet", str(out)]) == 0
    assert out.exists()
    assert "gmsh algorithm / flips" in capsys.readouterr().out


_LAUNCH = """
import sys
from packmesh import launch, worker
start = worker.Worker.start
def noting_start(self):
    print("numpy loaded at the worker's start:", "numpy" in sys.modules)
    start(self)
worker.Worker.start = noting_start
sys.exit(launch.main(sys.argv[1:]))
"""


def test_command_starts_the_worker_before_its_imports(geometries):
    out = subprocess.run([sys.executable, "-c", _LAUNCH, "info", str(geometries / "cube.geo")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[0] == "numpy loaded at the worker's start: False"
    assert "volume" in out.stdout


_EARLY_SIGNAL = """
import os, signal, sys, time
from packmesh import cli, launch, worker
def early(argv):
    # a signal after the command line's imports, before its own handlers are installed
    print(worker.shared().pid, flush=True)
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(30)
    return 0
cli.main = early
sys.exit(launch.main(sys.argv[1:]))
"""


def test_signal_before_the_command_installs_its_handlers(geometries):
    out = subprocess.run([sys.executable, "-c", _EARLY_SIGNAL, "info", str(geometries / "cube.geo")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 128 + signal.SIGTERM, out.stderr
    assert "stopped by SIGTERM" in _one_line(out.stderr)
    assert not _alive(int(out.stdout.split()[0]))


def test_example_worker_overhead(capsys):
    import runpy

    example = runpy.run_path(str(Path(__file__).resolve().parent.parent / "examples" / "worker_overhead.py"))
    result = example["main"](["--repeat", "1"])
    assert set(result["times"]) == {"in-process", "worker", "worker started first"}
    assert all(len(t) == 1 and t[0] > 0 for t in result["times"].values())
    assert "overhead of the worker" in capsys.readouterr().out


def test_the_command_ends_without_the_teardown_and_leaves_nothing_behind(tmp_path, geometries):
    """The ``packmesh`` command (``launch.run``): the exit code and every line of output of a pack
    and of a refused input, with unbuffered output off (so the final flush matters), no handler of
    the interpreter's teardown run, the worker gone and its folder removed."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    env["TMPDIR"] = str(tmp_path / "tmp")
    (tmp_path / "tmp").mkdir()
    wrapper = ("import atexit, sys; atexit.register(lambda: print('TEARDOWN', file=sys.stderr)); "
               "sys.argv[0] = 'packmesh'; from packmesh import launch; launch.run()")
    out = tmp_path / "c.npz"
    proc = subprocess.run([sys.executable, "-c", wrapper, "pack", str(geometries / "cube.geo"), "-n", "200", "-o",
                           str(out), "--boundary-nodes", "wall"], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "centres outside" in proc.stdout and proc.stdout.endswith("\n") and out.stat().st_size > 0
    assert "TEARDOWN" not in proc.stderr
    bad = tmp_path / "bad.stl"
    bad.write_text("solid x\nendsolid x\n")
    proc = subprocess.run([sys.executable, "-c", wrapper, "pack", str(bad), "-n", "50", "-o", str(tmp_path / "b.npz")],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "bad.stl" in _one_line(proc.stderr) and not (tmp_path / "b.npz").exists()
    assert list((tmp_path / "tmp").iterdir()) == []  # the worker's folder removed both times
    # the worker died with the command
    assert not any(p.name.isdigit() and "packmesh.worker" in _cmdline(p) and str(tmp_path) in _environ(p)
                   for p in Path("/proc").iterdir())
    # output that cannot be written is an error (as the interpreter's own exit makes it), a closed
    # stdout is not
    command = f"{sys.executable} -m packmesh quality {out}"
    full = subprocess.run(["sh", "-c", f"{command} > /dev/full"], env=env, capture_output=True, text=True, timeout=120)
    assert full.returncode == 120
    closed = subprocess.run(["sh", "-c", f"{command} >&-"], env=env, capture_output=True, text=True, timeout=120)
    assert closed.returncode == 0 and "Traceback" not in closed.stderr
    # with stdout closed a pipe to the worker gets its number; the worker must still answer
    info = f"{sys.executable} -m packmesh info {geometries / 'cube.geo'}"
    closed = subprocess.run(["sh", "-c", f"{info} >&-"], env=env, capture_output=True, text=True, timeout=120)
    assert closed.returncode == 0, closed.stderr


def _cmdline(p: Path) -> str:
    try:
        return (p / "cmdline").read_bytes().decode(errors="replace")
    except OSError:
        return ""


def _environ(p: Path) -> str:
    try:
        return (p / "environ").read_bytes().decode(errors="replace")
    except OSError:
        return ""
