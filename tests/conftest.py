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
