"""Link spheres fitted to an arm's collision geometry: the spheres the solver's obstacle cost and the robot's
self-distance brake see (shared/data/<arm>_link_spheres*.json, read by shared.link_spheres; docs/link_spheres.md).

``meshes``: the geometry as closed meshes per link; ``fit``: k spheres per link that cover it with the least excess
volume; ``measure``: the coverage record shipped with them; ``cli``: ``simppi-fit-spheres`` (and
``scripts/fit_link_spheres.py``), which writes the shipped files.
"""

from .fit import MonteCarlo, box_of, cover, fit_link, monte_carlo, prune, shrink
from .measure import compare_primitives, measure, measure_primitives
from .meshes import (Mesh, arm_spec, box_mesh, check_closed, circumscribed_cylinder_mesh, circumscribed_sphere_mesh,
                     collision_parts, convex_hull_mesh, convex_hull_of, hull_planes, inside_mesh, inside_parts,
                     mesh_volume, primitive_meshes, primitive_parts, surface_points, surface_random)

__all__ = ["Mesh", "MonteCarlo", "arm_spec", "box_mesh", "box_of", "check_closed", "circumscribed_cylinder_mesh",
           "circumscribed_sphere_mesh", "collision_parts", "compare_primitives", "convex_hull_mesh", "convex_hull_of",
           "cover",
           "fit_link", "hull_planes", "inside_mesh", "inside_parts", "measure", "measure_primitives", "mesh_volume",
           "monte_carlo", "primitive_meshes", "primitive_parts", "prune", "shrink", "surface_points",
           "surface_random"]
