"""What a run loads and computes once: the imports a pack needs, and the compiled inside test
against the crossings it counts."""

import subprocess
import sys
from pathlib import Path

import numpy as np

from packmesh import geometry
from packmesh.geometry import _ROTATION, rotate

GEOMETRIES = Path(__file__).resolve().parent.parent / "geometries"

_PIPELINE_IMPORTS = """
import sys
import packmesh.pipeline
print(",".join(m for m in ("gmsh", "meshio", "matplotlib", "skfem") if m in sys.modules))
print(",".join(sorted(m for m in sys.modules if m.startswith("packmesh.metrics."))))
import packmesh.export
packmesh.export.to_meshio({k: __import__("numpy").zeros((1, 3) if k in ("points", "normal") else 1)
                           for k in packmesh.export.FIELDS})
print("meshio" in sys.modules)
"""


def test_the_pipeline_imports_neither_gmsh_nor_the_writers_it_does_not_use():
    # gmsh runs in the worker only; meshio loads with the first write of one of its formats; the
    # metrics package loads the modules whose numbers a run reports
    out = subprocess.run([sys.executable, "-c", _PIPELINE_IMPORTS], capture_output=True, text=True, check=True)
    absent, metrics, meshio_later = out.stdout.splitlines()
    assert absent == ""
    assert "packmesh.metrics.bed" not in metrics.split(",") and "packmesh.metrics.periodic" not in metrics.split(",")
    assert meshio_later == "True"


def _winding_from_pairs(locator, points):
    """The winding numbers from the (pairs,) crossings of every point and candidate triangle."""
    out = np.zeros(len(points), dtype=np.int32)
    p = rotate(points, _ROTATION)
    inside = np.all((p[:, :2] >= locator.origin) & (p[:, :2] <= locator.origin + locator.cell * locator.ncell), axis=1)
    idx = np.flatnonzero(inside)
    ci = locator._cell_index(p[idx, :2])
    cid = ci[:, 0] * locator.ncell + ci[:, 1]
    start = locator.cell_start[cid]
    pi, zc, w = locator._crossings(p[idx, :2], start, locator.cell_start[cid + 1] - start)
    above = zc > p[idx][pi, 2]
    out[idx] = np.bincount(pi[above], weights=w[above], minlength=len(idx)).astype(np.int32)
    return out


def test_the_compiled_inside_test_counts_the_same_crossings():
    # random points around the gourd, its wall's vertices and triangle centroids (on the wall,
    # where the tie rule decides) and points on a coarse grid (lined up with nothing)
    container = geometry.load(GEOMETRIES / "gourd.geo")
    lo, hi = container.bbox
    rng = np.random.default_rng(5)
    points = np.concatenate([
        rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), size=(50000, 3)),
        container.wall.vertices, container.wall.corners.mean(axis=1),
        np.round(rng.uniform(lo, hi, size=(5000, 3)), 2),
    ])
    locator = container._locator
    winding = locator.winding(points)
    assert np.array_equal(winding, _winding_from_pairs(locator, points))
    assert 0.1 < np.mean(winding > 0) < 0.9


def test_row_keys_sort_and_group_as_the_rows_do():
    # np.unique of the keys: the same first indices and inverse as np.unique of the rows
    from packmesh.surface import row_keys

    rng = np.random.default_rng(2)
    for columns, base in ((2, 50), (3, 20), (2, 3_000_000_000)):
        rows = rng.integers(0, base, size=(5000, columns))
        rows[::7] = rows[1::7][: len(rows[::7])]  # repeated rows
        _, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
        _, key_first, key_inverse = np.unique(row_keys(rows, base), return_index=True, return_inverse=True)
        assert np.array_equal(first, key_first) and np.array_equal(inverse.reshape(-1), key_inverse)
    assert row_keys(np.zeros((3, 3), np.int64), 3_000_000) is None  # base**3 beyond int64


def test_physical_tags_are_the_lookup_of_each_surface():
    from packmesh.boundary import physical_tags

    surface = np.random.default_rng(0).integers(0, 9, size=500).astype(np.int32)
    mapping = {1: 10, 4: 40, 8: 80}
    assert physical_tags(mapping, surface).tolist() == [mapping.get(int(s), -1) for s in surface]
