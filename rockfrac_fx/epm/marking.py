"""The post-step routine of the element partition method: which cells to cut next, and how.

After a converged step the law names candidate cells (VMIB: the worst bond fully softened; damage:
D ≥ D_c) with a crack normal each; each new cut goes through the cell's centroid (so it always splits
the tetrahedron cleanly). A newly cut cell that shares a vertex with a pressurised cut cell is
pressurised too: fluid follows the crack it joins. Vectorised numpy; owners decide.
"""

from __future__ import annotations

import numpy as np
from dolfinx import mesh

from rockfrac_fx.epm.contact import CutCells
from rockfrac_fx.epm.partition import Partition, cut_tetrahedra


def principal_normals(stress: np.ndarray) -> np.ndarray:
    """(k, 3) unit eigenvector of the largest (most tensile) principal stress of each (k, 3, 3) tensor."""
    sym = 0.5 * (stress + np.swapaxes(stress, 1, 2))
    _, vectors = np.linalg.eigh(sym)
    return vectors[:, :, -1]


def cut_through_centroids(cells: CutCells, candidates: np.ndarray, normals: np.ndarray,
                          length_scale: float) -> Partition:
    """Partition of the owned `candidates` (local cell indices) by planes through their centroids."""
    vertices = cells.vertices[candidates]
    centroids = vertices.mean(axis=1)
    return cut_tetrahedra(vertices, centroids, normals, cells=candidates, length_scale=length_scale)


def touches_pressurised(domain: mesh.Mesh, cells: CutCells, candidates: np.ndarray) -> np.ndarray:
    """Bool per candidate: shares a vertex with a pressurised cut cell (owned or ghost)."""
    if len(candidates) == 0:
        return np.zeros(0, dtype=bool)
    c2v = domain.geometry.dofmap          # P1 geometry: geometry nodes are the vertices
    wet = np.zeros(domain.geometry.x.shape[0], dtype=bool)
    wet[c2v[cells.pressurised.x.array > 0.5].ravel()] = True
    return wet[c2v[candidates]].any(axis=1)
