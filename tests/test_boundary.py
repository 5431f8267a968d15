import numpy as np
import pytest

from packmesh import estimate_radius, load_geometry, make_boundary
from packmesh.boundary import overlap_statistics


@pytest.fixture(scope="module")
def cube(geometries):
    return load_geometry(geometries / "cube.geo")


@pytest.mark.parametrize("overlap", [0.3, 0.5, 0.7])
def test_boundary_overlap_median_on_target(cube, overlap):
    r = estimate_radius(cube.volume, 1000)
    b = make_boundary(cube, r, overlap)
    stats = overlap_statistics(b.points, b.radius)
    assert abs(stats["median"] - overlap) <= 0.05
    assert stats["min"] > 0.0  # every boundary sphere overlaps its nearest neighbour
    # nodes lie on the cube's faces
    assert np.all(np.min(np.minimum(np.abs(b.points), np.abs(b.points - 1.0)), axis=1) < 1e-9)


def test_normals_and_tags(cube):
    r = estimate_radius(cube.volume, 1000)
    b = make_boundary(cube, r, 0.5)
    eps = 0.2 * r
    assert not cube.contains(b.points + eps * b.normal).any()
    assert cube.contains(b.points - eps * b.normal).all()
    assert np.allclose(np.linalg.norm(b.normal, axis=1), 1.0)
    interior = np.all((b.points > 1e-9) & (b.points < 1 - 1e-9), axis=1)
    bottom = interior | (np.abs(b.points[:, 2]) < 1e-12)
    face_bottom = bottom & np.all((b.points[:, :2] > 1e-9) & (b.points[:, :2] < 1 - 1e-9), axis=1)
    # cube.geo: physical surface 1 "bottom" is z = 0, 3 "sides"; the normal there is -z
    assert np.all(b.physical_tag[face_bottom] == 1)
    assert np.allclose(b.normal[face_bottom], [0, 0, -1])
    assert set(np.unique(b.physical_tag)) <= {1, 2, 3}
    assert np.all(b.surface_tag >= 1)


def test_file_mesh_sizes_are_ignored(tmp_path, cube):
    tiny = tmp_path / "tiny.geo"
    tiny.write_text(
        'SetFactory("OpenCASCADE");\nBox(1) = {0,0,0,1,1,1};\nMeshSize{ PointsOf{ Volume{1}; } } = 0.0005;\n'
        "Mesh.MeshSizeMax = 0.001;\nField[1] = MathEval;\nField[1].F = \"0.001\";\nBackground Field = 1;\n"
    )
    r = estimate_radius(1.0, 1000)
    clean = make_boundary(cube, r, 0.5)
    b = make_boundary(load_geometry(tiny), r, 0.5)
    assert abs(len(b) - len(clean)) < 0.05 * len(clean)


def test_stl_boundary_sampling(bracket_stl):
    c = load_geometry(bracket_stl)
    r = estimate_radius(c.volume, 1500)
    b = make_boundary(c, r, 0.5, np.random.default_rng(0))
    stats = overlap_statistics(b.points, b.radius)
    assert abs(stats["median"] - 0.5) <= 0.05
    assert not c.contains(b.points + 0.2 * r * b.normal).any()
    assert c.contains(b.points - 0.2 * r * b.normal).mean() > 0.98  # thin features may fail
    assert np.all(b.physical_tag == -1)


def test_a_hole_in_the_boundary_layer_is_refused(cube):
    """A boundary whose nodes miss a patch of a face (as a lost reparametrised patch would) is
    refused; the full layer passes, and the wall samples cover every face of the cube."""
    from dataclasses import replace

    from packmesh.boundary import check_coverage, target_spacing
    from packmesh.boundary_nodes import surface_samples
    from packmesh.errors import GeometryError

    r = estimate_radius(cube.volume, 1000)
    d = target_spacing(r, 0.5)
    b = make_boundary(cube, r, 0.5)
    assert check_coverage(cube, b, d) is b
    samples = surface_samples(cube.wall, d / 2.0).points
    for axis in range(3):
        for side in (0.0, 1.0):
            on_face = np.abs(samples[:, axis] - side) < 1e-12
            assert on_face.sum() > 4.0 / (d * d)  # at least 4 samples per spacing squared of each face
    patch = (np.abs(b.points[:, 2] - 1.0) < 1e-9) & (np.linalg.norm(b.points[:, :2] - 0.5, axis=1) < 2.5 * r)
    holed = replace(b, points=b.points[~patch], radius=b.radius[~patch])
    with pytest.raises(GeometryError, match="leave a hole in the wall"):
        check_coverage(cube, holed, d)


def test_a_stalled_frontal_mesh_gives_way_to_delaunay_within_its_bound(monkeypatch, cube):
    """Frontal-Delaunay gets a deadline from the expected triangle count, well below the quarter
    of the gmsh deadline on a small part, and a stall there hands the mesh to Delaunay."""
    from packmesh import boundary as boundary_mod
    from packmesh import gmsh_adapter
    from packmesh.errors import GmshTimeoutError

    real = gmsh_adapter.mesh_surfaces
    calls = []

    def stalling(path, size, surfaces=None, *, algorithm="frontal-delaunay", timeout=None, **kwargs):
        calls.append((algorithm, timeout))
        if algorithm == "frontal-delaunay":
            raise GmshTimeoutError(f"{path}: gmsh did not finish within {timeout} s")
        return real(path, size, surfaces, algorithm=algorithm, timeout=timeout, **kwargs)

    monkeypatch.setattr(boundary_mod.gmsh_adapter, "mesh_surfaces", stalling)
    r = estimate_radius(cube.volume, 500)
    spheres = make_boundary(cube, r, 0.5)
    frontal = [t for a, t in calls if a == "frontal-delaunay"]
    assert frontal and all(t < 0.25 * boundary_mod.worker.DEFAULT_TIMEOUT for t in frontal)
    assert all(a == "delaunay" for a, _ in calls[1::2])
    assert spheres.method == "gmsh surface mesh" and len(spheres) > 100
    assert boundary_mod.frontal_deadline(1.0, 1.0e-3, 120.0) == 30.0
