"""Reject meshes with degenerate or inverted tetrahedra before any form is compiled.

    domain = check_mesh(box_mesh(comm, lengths, nodes))

For each owned cell, q = V / h³ with V the signed volume det[x1−x0, x2−x0, x3−x0]/6 and h the cell's
longest edge (a regular tetrahedron has q = 1/(6√2) ≈ 0.118, the corner cells of the 5-tet box split
0.059). A cell is degenerate when |q| ≤ `min_quality` and inverted when its orientation opposes the
mesh's: the orientation is the sign of the mesh's total signed volume, so a mesh whose cells all have
the other handedness is accepted (DOLFINx, meshes/box.py and gmsh all orient cells positively). The
check is collective (every rank raises the same ParameterError) and costs one pass over the cells.
"""

from __future__ import annotations

import math

import numpy as np
from dolfinx import mesh
from mpi4py import MPI

from rockfrac_fx import compat
from rockfrac_fx.validate import ParameterError

# Far below any usable element (aspect ratios of 10⁴ still give q ≈ 1e-5), far above round-off (~1e-16).
MIN_QUALITY = 1e-9


def cell_quality(domain: mesh.Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(signed volume V, longest edge h, V/h³) of every owned cell (P1 geometry)."""
    n = compat.owned_cells(domain)
    v = compat.cell_vertex_coordinates(domain)[:n]
    volume = np.linalg.det(v[:, 1:] - v[:, :1]) / 6.0 if n else np.zeros(0)
    edges = [np.linalg.norm(v[:, i] - v[:, j], axis=1) for i in range(4) for j in range(i + 1, 4)]
    h = np.max(edges, axis=0) if n else np.zeros(0)
    with np.errstate(divide="ignore", invalid="ignore"):
        quality = np.where(h > 0, volume / h**3, 0.0)
    return volume, h, quality


def check_mesh(domain: mesh.Mesh, min_quality: float = MIN_QUALITY) -> mesh.Mesh:
    """Raise ParameterError naming "mesh" and the worst cell unless every cell is non-degenerate and
    consistently oriented; returns `domain` (collective)."""
    if domain.topology.cell_type != mesh.CellType.tetrahedron or domain.geometry.cmap.degree != 1:
        raise ParameterError(f"mesh: cells are {domain.topology.cell_type.name} of geometry degree "
                             f"{domain.geometry.cmap.degree}; rockfrac_fx needs P1 tetrahedra")
    comm = domain.comm
    x = domain.geometry.x
    if not comm.allreduce(bool(np.isfinite(x).all()), op=MPI.LAND):
        raise ParameterError("mesh: node coordinates must be finite (found NaN or inf)")
    volume, h, quality = cell_quality(domain)
    orientation = 1.0 if comm.allreduce(float(volume.sum()), op=MPI.SUM) >= 0 else -1.0
    oriented = orientation * quality
    original = compat.original_cell_index(domain)[: oriented.size]
    local = (math.inf, -1, None)
    if oriented.size:   # the worst cell, ties broken by input index: the same report for any partition
        k = int(np.lexsort((original, oriented))[0])
        local = (float(oriented[k]), int(original[k]),
                 (float(volume[k]), float(h[k]), compat.cell_vertex_coordinates(domain)[k].tolist()))
    worst, cell, (vol, edge, vertices) = min(comm.allgather(local), key=lambda t: t[:2])
    if worst > min_quality:
        return domain
    bad = int(comm.allreduce(int(np.count_nonzero(oriented <= min_quality)), op=MPI.SUM))
    kind = "inverted" if worst < -min_quality else "degenerate"
    raise ParameterError(
        f"mesh: {bad} degenerate or inverted cell(s); the worst, cell {cell} (input index), is {kind}: "
        f"oriented volume {orientation * vol:.3e} = {worst:.3e} h³ with h = {edge:.3e} its longest edge "
        f"(allowed: volume > {min_quality:g} h³, oriented like the mesh), vertices {vertices}")
