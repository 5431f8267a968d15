"""packmesh: random close packings of spheres in any container, as node clouds for meshless
methods and nodes for FEM meshes.

Five lines from a geometry file to a node cloud::

    import packmesh
    result = packmesh.pack("geometries/cube.geo", n=10000, seed=0)
    print(result.report["packing_density"], result.report["mean_coordination"])
    result.write("cube.vtu")
"""

__version__ = "0.1.0"

from .boundary import BoundarySpheres, make_boundary
from .boundary_nodes import thin_cloud
from .errors import GeometryError, InputError, OutputError, PackmeshError, ResourceError, UnsafeGeometryError
from .export import read_npz
from .geometry import Container
from .geometry import load as load_geometry
from .metrics import node_quality, quality_report
from .packing import PackingParameters, estimate_radius
from .pipeline import Packing, pack
from .tetra import TetMesh, mesh_packing, tetrahedralize, to_skfem

__all__ = [
    "BoundarySpheres",
    "Container",
    "GeometryError",
    "InputError",
    "OutputError",
    "Packing",
    "PackingParameters",
    "PackmeshError",
    "ResourceError",
    "TetMesh",
    "UnsafeGeometryError",
    "__version__",
    "estimate_radius",
    "load_geometry",
    "make_boundary",
    "mesh_packing",
    "node_quality",
    "pack",
    "quality_report",
    "read_npz",
    "tetrahedralize",
    "thin_cloud",
    "to_skfem",
]
