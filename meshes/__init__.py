"""Mesh generators of rockfrac_fx: structured 5-tet boxes and gmsh cylinders/prisms (P1 tetrahedra).

- `box_points_cells`, `box_mesh`: the paper's structured meshes (each hexahedron → 5 tetrahedra).
- `cylinder_mesh`, `prism_mesh`: gmsh meshes, generated on rank 0 and cached on disk by their parameters.
"""

from meshes.box import box_cell_count, box_mesh, box_points_cells, grid_spacing, signed_volumes
from meshes.cache import mesh_cache_dir
from meshes.gmsh_shapes import CYLINDER_FACETS, PRISM_FACETS, cylinder_mesh, prism_mesh

__all__ = [
    "CYLINDER_FACETS",
    "PRISM_FACETS",
    "box_cell_count",
    "box_mesh",
    "box_points_cells",
    "cylinder_mesh",
    "grid_spacing",
    "mesh_cache_dir",
    "prism_mesh",
    "signed_volumes",
]
