"""Pack the bundled bracket (a non-convex part with a through hole) from Python and write
the node cloud, the report, and the boundary nodes of one physical surface group.

    python examples/pack_bracket.py --n 3000 --out out/
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import packmesh

HERE = Path(__file__).resolve().parent.parent / "geometries"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("out"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    container = packmesh.load_geometry(HERE / "bracket.step")
    result = packmesh.pack(container, n=args.n, seed=args.seed)
    result.write(args.out / "bracket.vtu")
    result.write(args.out / "bracket.npz")
    (args.out / "bracket.json").write_text(json.dumps(result.report, indent=2))

    # Boundary nodes with their outward normals, e.g. for Neumann conditions in a meshless solver.
    wall = result.boundary
    hole = np.abs(np.hypot(wall.points[:, 0] - 0.65, wall.points[:, 1] - 0.3) - 0.12) < 1e-6
    rep = result.report
    print(f"{rep['n_internal']} internal and {rep['n_boundary']} boundary nodes, "
          f"{int(hole.sum())} of them on the hole; density {rep['packing_density']:.3f}, "
          f"coordination {rep['mean_coordination']:.2f}")
    return rep


if __name__ == "__main__":
    main()
