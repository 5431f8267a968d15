import os
from pathlib import Path

import gmsh
import numpy as np
import pytest

# The suite runs one pytest-xdist worker per core: an engine on more threads than one would share
# the cores with the other workers' engines (each parallel pass then waits for a descheduled
# thread). tests/test_threads.py asks for its thread counts explicitly.
if "PYTEST_XDIST_WORKER" in os.environ:
    os.environ.setdefault("PACKMESH_THREADS", "1")

GEOMETRIES = Path(__file__).resolve().parent.parent / "geometries"
# Exact volumes of the bundled shapes (see the comments in each file).
CUBE_VOLUME = 1.0
BRACKET_VOLUME = 0.15 + 0.0825 - np.pi * 0.12**2 * 0.25


def inside_bracket(p: np.ndarray, tol: float = 0.0) -> np.ndarray:
    """Analytic point-in-bracket test, independent of packmesh's ray caster."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    in_y = (y > tol) & (y < 0.6 - tol)
    foot = (x > tol) & (x < 1.0 - tol) & (z > tol) & (z < 0.25 - tol)
    upright = (x > tol) & (x < 0.25 - tol) & (z > tol) & (z < 0.8 - tol)
    hole = (x - 0.65) ** 2 + (y - 0.3) ** 2 < (0.12 + tol) ** 2
    return in_y & (upright | (foot & ~hole))


def inside_cube(p: np.ndarray, tol: float = 0.0) -> np.ndarray:
    return np.all((p > tol) & (p < 1.0 - tol), axis=1)


def fcc_lattice(cells: int, a: float = 1.0, closed: bool = False) -> np.ndarray:
    """(N, 3) the FCC lattice of ``cells``^3 cubic cells of edge ``a`` from the origin (nearest
    neighbours a / sqrt(2) apart), four points per cell; ``closed`` adds the points on the far
    faces, so the lattice fills the cube [0, cells a]^3 up to its surface."""
    base = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]]) * a
    g = np.arange(cells + 1 if closed else cells) * a
    p = (np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 1, 3) + base).reshape(-1, 3)
    return p[np.all(p <= cells * a * (1 + 1e-12), axis=1)] if closed else p


def box_surface(lo, hi, inward: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The (8, 3) corners and (12, 3) outward (or inward) triangles of the axis-aligned box
    [lo, hi]."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[hi[i] if (k >> i) & 1 else lo[i] for i in range(3)] for k in range(8)])
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    tri = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    return corners, tri[:, ::-1] if inward else tri


@pytest.fixture(scope="session")
def geometries() -> Path:
    return GEOMETRIES


def gmsh_export(geo: Path, out: Path, size: float | None = None) -> Path:
    """Convert ``geo`` with gmsh to ``out`` (format by suffix); with ``size``, mesh its surfaces
    first and save every element (no physical-group filter), as for an STL or ``.msh``."""
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(str(geo))
        if size is not None:
            gmsh.option.setNumber("Mesh.MeshSizeMax", size)
            gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 48)
            gmsh.option.setNumber("Mesh.SaveAll", 1)
            gmsh.model.mesh.generate(2)
        gmsh.write(str(out))
    finally:
        gmsh.finalize()
    return out


@pytest.fixture(scope="session")
def bracket_stl(tmp_path_factory, geometries) -> Path:
    return gmsh_export(geometries / "bracket.geo", tmp_path_factory.mktemp("stl") / "bracket.stl", 0.05)


# The slowest tests (seconds of one, in a fresh-clone CI run), started first and shared out
# between the xdist workers: run in collection order, the longest of them began near the end and
# kept one worker busy for a minute after the other had finished.
SLOW_FIRST = {
    "tests/test_examples.py::test_benchmark_quick": 110,
    "tests/test_table1.py::test_reduced_table1_shape[civil_structure]": 60,
    "tests/test_examples.py::test_packed_bed_wall_small": 54,
    "tests/test_threads.py::test_npz_identical_on_1_2_and_4_threads": 40,
    "tests/test_smooth_wall.py::test_container_with_holes": 30,
    "tests/test_examples.py::test_graded_rbffd_beats_uniform_at_equal_node_count": 28,
    "tests/test_table1.py::test_reduced_table1_shape[button]": 27,
    "tests/test_examples.py::test_benchmark_sized_rows_beside_uniform": 25,
    "tests/test_members.py::test_every_member_of_a_two_storey_tower_jams[2]": 24,
    "tests/test_metrics.py::test_wall_profile_of_simple_cubic_lattice": 22,
    "tests/test_examples.py::test_benchmark_repeat_keeps_fastest_of_identical_runs": 21,
}


def pytest_collection_modifyitems(config, items):
    """Under xdist's load scheduling (each worker first gets a chunk of len(items) / workers / 4
    consecutive tests), put the slow tests at the start of the workers' first chunks, the
    longest first, each to the worker with the fewest seconds so far."""
    workers = int(getattr(config, "workerinput", {}).get("workercount", 0))
    slow = sorted((it for it in items if it.nodeid in SLOW_FIRST), key=lambda it: -SLOW_FIRST[it.nodeid])
    if workers < 2 or not slow:
        return
    rest = [it for it in items if it.nodeid not in SLOW_FIRST]
    chunk = max(len(items) // workers // 4, 2)
    load, share = [0] * workers, [[] for _ in range(workers)]
    for it in slow:
        k = load.index(min(load))
        load[k] += SLOW_FIRST[it.nodeid]
        share[k].append(it)
    ordered = []
    for k in range(workers):
        take = max(chunk - len(share[k]), 0)
        ordered += share[k] + rest[:take]
        rest = rest[take:]
    items[:] = ordered + rest
