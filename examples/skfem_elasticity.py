"""Linear elasticity with scikit-fem on a packmesh mesh: a bundled part under its own weight.

    python examples/skfem_elasticity.py                          # the two-storey civil structure
    python examples/skfem_elasticity.py --geometry bracket --n 800

Concrete (E = 30 GPa, nu = 0.2, density 2400 kg/m^3) under gravity along -z, clamped where it
stands: every boundary node at the lowest z. Lengths are read as metres. The displacement is
written to a .vtu with the mesh.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import meshio
import numpy as np
import skfem
from skfem.models.elasticity import lame_parameters, linear_elasticity

import packmesh

GEOMETRIES = Path(__file__).resolve().parent.parent / "geometries"
YOUNG, POISSON, DENSITY, GRAVITY = 30e9, 0.2, 2400.0, 9.81


@skfem.LinearForm
def _weight(v, w):
    return -DENSITY * GRAVITY * v[2]


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--geometry", default="civil_structure", help="bundled geometry name")
    parser.add_argument("--n", type=int, default=4000, help="internal spheres")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--overlap", type=float, default=0.2,
                        help="boundary sphere overlap (default 0.2: boundary spacing 1.6 r, near the interior 2 r)")
    parser.add_argument("--out", type=Path, default=Path("out"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    packing = packmesh.pack(GEOMETRIES / f"{args.geometry}.geo", n=args.n, seed=args.seed, overlap=args.overlap)
    tet = packmesh.mesh_packing(packing)
    mesh = packmesh.to_skfem(tet)
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTetP1()))
    a = skfem.asm(linear_elasticity(*lame_parameters(YOUNG, POISSON)), basis)
    b = skfem.asm(_weight, basis)
    z_min = mesh.p[2].min()
    base = mesh.facets_satisfying(lambda x: np.isclose(x[2], z_min), boundaries_only=True)
    fixed = basis.get_dofs(base).all()
    u = skfem.solve(*skfem.condense(a, b, D=fixed))
    displacement = u[basis.nodal_dofs].T  # (nodes, 3)

    out = args.out / f"{args.geometry}_elasticity.vtu"
    mesh_io = tet.to_meshio()
    mesh_io.point_data["displacement"] = displacement
    meshio.write(out, mesh_io)
    weight = DENSITY * GRAVITY * float(packmesh.tetra.tet_volumes(tet.points, tet.tets).sum())
    result = {
        "geometry": args.geometry,
        "nodes": mesh.nvertices,
        "tetrahedra": mesh.nelements,
        "clamped_facets": int(len(base)),
        "weight_N": weight,
        "max_displacement_m": float(np.linalg.norm(displacement, axis=1).max()),
        "min_uz_m": float(displacement[:, 2].min()),
        "max_uz_m": float(displacement[:, 2].max()),
        "output": str(out),
    }
    width = max(map(len, result))
    for key, value in result.items():
        print(f"{key:<{width}}  {value:.6g}" if isinstance(value, float) else f"{key:<{width}}  {value}")
    return result


if __name__ == "__main__":
    main()
