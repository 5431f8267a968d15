"""Numbers that describe a result: the sphere packing (:mod:`.spheres`, in a periodic box
:mod:`.periodic`, a bed's porosity profile against a smooth wall :mod:`.bed`) and the node set
(:mod:`.nodes`).

The names below load their modules on first use, so a run loads only the metrics it reports.
"""

from __future__ import annotations

from .. import _lazy

# submodule -> the public names it provides
_NAMES = {
    "bed": ("Cylinder", "Profile", "integrated_solid_fraction", "porosity_profile", "radial_profile",
            "section_porosity", "wall_profile"),
    "members": ("fill_distance", "member_table", "members_report", "point_members", "split_by_thickness"),
    "nodes": ("circumcentres", "load_packing", "node_quality", "quality_report", "spacing_statistics",
              "voronoi_candidates"),
    "periodic": ("max_overlap_rate_periodic", "minimum_image", "nonrattlers", "periodic_contacts", "periodic_report",
                 "radial_distribution_periodic"),
    "sizes": ("distribution_report", "grading_report", "local_mesh_ratio", "spacing_over_target"),
    "spheres": ("Lattice", "bulk_density", "contacts", "coordination_histogram", "coordination_numbers", "covered",
                "envelope_volume", "max_overlap_rate", "radial_distribution", "sphere_volume",
                "wall_density_profile", "wall_distance"),
}

__all__ = sorted(name for names in _NAMES.values() for name in names)

__getattr__, __dir__ = _lazy.attributes(__name__, {name: (module, name) for module, names in _NAMES.items()
                                                   for name in names})
