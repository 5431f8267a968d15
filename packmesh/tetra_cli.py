"""The command line's tetrahedral-mesh parts that print nothing: making the mesh of a packing
and the summary :mod:`packmesh.cli` prints."""

from __future__ import annotations

from . import tetra


def summary(report: dict) -> str:
    """The summary rows of a tetrahedral mesh's report."""
    rows = [
        ("nodes (internal / boundary)", f"{report['n_internal']} / {report['n_boundary']}"),
        ("tetrahedra / boundary faces", f"{report['n_tetrahedra']} / {report['n_boundary_faces']}"),
        ("volume (error)", f"{report['volume']:.6g} ({100 * report['volume_error']:+.3f} %)"),
        ("min / mean dihedral", f"{report['min_dihedral']:.2f} / {report['mean_dihedral']:.2f} deg"),
        ("min dihedral before repair", f"{report['before_optimisation']['min_dihedral']:.2f} deg"),
        ("tetrahedra below 5 / 10 deg", f"{report['n_below_5deg']} / {report['n_below_10deg']}"),
        ("radius ratio q1 / median / q3", " / ".join(f"{q:.3f}" for q in report["radius_ratio_quartiles"])),
        ("centroids outside (most / edge)", f"{report['n_outside']} ({report['max_outside_per_edge']:.3f})"),
        ("gmsh algorithm / flips", f"{report['algorithm']} / {report['flips']}"),
        ("seconds", f"{report['seconds']:.2f}"),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def make_mesh(source, periodic: bool, gmsh_timeout: float | None):
    """The tetrahedral mesh of a packing (a path or a result): periodic or on the container."""
    if periodic:
        from . import periodic_mesh

        return periodic_mesh.mesh_periodic(source)
    return tetra.mesh_packing(source, gmsh_timeout=gmsh_timeout)
