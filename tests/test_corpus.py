"""Every file of the CAD corpus (``../shared/cad-corpus``, or ``shared/cad-corpus`` beside an
ancestor of the repository) either packs, with every centre inside by a generalised winding
number computed here independently of packmesh's ray locator and a plausible density, or is
refused with a one-line reason of a known kind."""

from __future__ import annotations

import runpy
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

import packmesh
from packmesh import carve, node_export
from packmesh.errors import PackmeshError

EXAMPLE = runpy.run_path(str(Path(__file__).resolve().parent.parent / "examples" / "cad_corpus.py"))
CORPUS = EXAMPLE["find_corpus"](Path(__file__).resolve().parent.parent / "examples" / "x")
FILES = EXAMPLE["corpus_files"](CORPUS) if CORPUS else []
REASONS = ("not closed", "not manifold", "overlap", "intersects itself", "too thin", "do not bound the solid",
           "no closed volume", "fill the whole container")
N = 300


def winding_numbers(vertices: np.ndarray, triangles: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(P,) generalised winding number (solid angle / 4 pi) of an oriented triangulation."""
    out = np.zeros(len(points))
    for lo in range(0, len(triangles), 20_000):
        c = vertices[triangles[lo: lo + 20_000]]
        a, b, d = (c[None, :, k, :] - points[:, None, :] for k in range(3))
        la, lb, ld = (np.linalg.norm(x, axis=2) for x in (a, b, d))
        det = np.einsum("ptk,ptk->pt", a, np.cross(b, d))
        den = (la * lb * ld + np.einsum("ptk,ptk->pt", a, b) * ld + np.einsum("ptk,ptk->pt", b, d) * la
               + np.einsum("ptk,ptk->pt", d, a) * lb)
        out += 2.0 * np.arctan2(det, den).sum(1)
    return out / (4.0 * np.pi)


def test_the_corpus_is_there():
    assert CORPUS is not None and len(FILES) >= 20


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_corpus_file_packs_or_is_refused(path):
    try:
        result = packmesh.pack(path, N, seed=0)
    except PackmeshError as exc:
        msg = str(exc)
        assert "\n" not in msg and path.name in msg and any(r in msg for r in REASONS), msg
        return
    rep = result.report
    wall = result.container.wall
    w = winding_numbers(wall.vertices, wall.triangles, result.centres)
    assert np.all(w > 0.5), f"{int(np.sum(w <= 0.5))} centres outside"
    assert rep["n_outside"] == 0 and rep["packing_density"] <= 0.75
    # the written node set: no two nodes at one place (a meshless stencil or a mesh cannot use both)
    points = result.cloud()["points"]
    close = cKDTree(points).query_pairs(1e-6 * float(np.linalg.norm(np.ptp(points, axis=0))))
    assert not close, f"{len(close)} pairs of coincident nodes"
    # and its internal nodes inside its own surface triangles, where it has them (tetra meshes inside those)
    faces, kind = result.container_arrays()["boundary_triangles"], result.cloud()["kind"]
    if len(faces):
        inside = winding_numbers(points, faces, points[kind != 1])
        assert np.all(np.abs(inside) > 0.5), f"{int(np.sum(np.abs(inside) <= 0.5))} internal nodes outside"
    if rep["converged"]:
        assert 0.40 < rep["packing_density"] < 0.66


MULTIBODY = next((p for p in FILES if p.name == "multibody.stl"), None)


@pytest.mark.skipif(MULTIBODY is None, reason="the CAD corpus (shared/cad-corpus) is not beside the repository")
def test_multibody_with_thinned_boundary_nodes_is_tetrahedralised():
    """multibody.stl's two bodies with their boundary spheres thinned (no triangles: the surface
    is carved): a fan of slivers on one of its flat faces, cut in part by the flatness bound,
    pinched the carved surface along two edges; carved away whole, it meshes, every node used,
    the volume whole, no tetrahedron outside and none flat."""
    packing = packmesh.pack(MULTIBODY, 1000, seed=0, boundary_nodes="thinned")
    mesh = packmesh.mesh_packing(packing)
    assert np.array_equal(np.unique(mesh.tets), np.arange(len(mesh.points)))
    assert mesh.report["volume_error"] == pytest.approx(0.0, abs=1e-3)
    assert mesh.report["n_outside"] == 0 and mesh.report["min_dihedral"] > 10.0


TORUS = next((p for p in FILES if p.name == "torus.STL"), None)
XYZ_CUBE = next((p for p in FILES if p.name == "20mm-xyz-cube.stl"), None)


@pytest.mark.skipif(TORUS is None, reason="the CAD corpus (shared/cad-corpus) is not beside the repository")
def test_torus_default_nodes_lie_inside_their_mended_triangles_and_mesh():
    """torus.STL at -n 2000: the carve does not close (an edge of four faces), so the node set
    ships gmsh's triangles mended by flips, chords that cut inside the thin ring's curved wall;
    the internal nodes that lay between chord and wall are moved inside, and the mesh uses every
    node."""
    packing = packmesh.pack(TORUS, 2000, seed=0)
    nodes = packing.nodes
    assert nodes.info["triangles"].startswith("gmsh") and nodes.info["n_moved_inside_triangles"] > 0
    mesh = packmesh.mesh_packing(packing)
    assert np.array_equal(np.unique(mesh.tets), np.arange(len(mesh.points)))
    assert mesh.report["n_outside"] == 0


@pytest.mark.skipif(TORUS is None, reason="the CAD corpus (shared/cad-corpus) is not beside the repository")
@pytest.mark.parametrize("name, n", [("torus.STL", 1000), ("20mm-xyz-cube.stl", 3000)])
def test_nodes_beside_chords_are_dropped_and_the_carve_meshes(name, n):
    """The thin ring of torus.STL at -n 1000 and the engraved letters of 20mm-xyz-cube.stl at
    -n 3000 are finer than the spacing: their boundary nodes chord across them, and a few
    interior nodes lie on or just under the chords. Without those the carve closes, and the mesh
    uses every node written, with no sliver below 5 degrees (the chords' apexes made them down
    to 0.02 degrees)."""
    packing = packmesh.pack(next(p for p in FILES if p.name == name), n, seed=0)
    nodes = packing.nodes
    assert nodes.info["triangles"] == node_export.CARVED
    assert 0 < nodes.info["n_removed_exposed"] <= carve._EXPOSED_SHARE * n
    mesh = packmesh.mesh_packing(packing)
    assert np.array_equal(np.unique(mesh.tets), np.arange(len(mesh.points)))
    assert len(mesh.points) == len(nodes.points)
    assert mesh.report["min_dihedral"] > 5.0
