"""Poisson's equation with scikit-fem on a packmesh tetrahedral mesh of a bundled part.

    python examples/skfem_poisson.py                       # unit cube, u = 0 on "bottom"
    python examples/skfem_poisson.py --n 3000 --out out/

-lap u = 1 in the cube, u = 0 on the physical surface "bottom" (z = 0), zero flux on all other
surfaces (the natural condition, nothing to assemble). The exact solution is u = z - z^2 / 2,
so the run prints its error too. The solution is written to a .vtu with the mesh.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import meshio
import numpy as np
import skfem
from skfem.models.poisson import laplace, unit_load

import packmesh

GEOMETRIES = Path(__file__).resolve().parent.parent / "geometries"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2000, help="internal spheres")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--overlap", type=float, default=0.2,
                        help="boundary sphere overlap (default 0.2: boundary spacing 1.6 r, near the interior 2 r)")
    parser.add_argument("--dirichlet", default="bottom", help="physical surface with u = 0")
    parser.add_argument("--out", type=Path, default=Path("out"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    packing = packmesh.pack(GEOMETRIES / "cube.geo", n=args.n, seed=args.seed, overlap=args.overlap)
    tet = packmesh.mesh_packing(packing)
    mesh = packmesh.to_skfem(tet)  # boundaries named after the physical surfaces
    basis = skfem.Basis(mesh, skfem.ElementTetP1())
    a = skfem.asm(laplace, basis)
    b = skfem.asm(unit_load, basis)
    fixed = basis.get_dofs(args.dirichlet).all()
    u = skfem.solve(*skfem.condense(a, b, D=fixed))

    z = mesh.p[2]
    exact = z - 0.5 * z**2
    out = args.out / "poisson.vtu"
    mesh_io = tet.to_meshio()
    mesh_io.point_data.update({"u": u, "u_exact": exact})
    meshio.write(out, mesh_io)
    result = {
        "nodes": mesh.nvertices,
        "tetrahedra": mesh.nelements,
        "dirichlet_nodes": int(len(fixed)),
        "u_max": float(u.max()),
        "max_nodal_error": float(np.abs(u - exact).max()),
        "min_dihedral": tet.report["min_dihedral"],
        "output": str(out),
    }
    width = max(map(len, result))
    for key, value in result.items():
        print(f"{key:<{width}}  {value:.6g}" if isinstance(value, float) else f"{key:<{width}}  {value}")
    return result


if __name__ == "__main__":
    main()
