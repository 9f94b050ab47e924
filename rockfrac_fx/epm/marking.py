"""The post-step routine of the element partition method: which cells to cut next, and how.

After a converged step the law names candidate cells (VMIB: the worst bond fully softened; damage:
D ≥ D_c) with a crack normal each (or the most tensile principal direction of the strain); each new
cut goes through the cell's centroid, so it always splits the tetrahedron cleanly. A newly cut cell
that shares a vertex with a pressurised cut cell is pressurised too: fluid follows the crack it joins.
Vectorised numpy; owners decide.
"""

from __future__ import annotations

import numpy as np
from dolfinx import mesh

from rockfrac_fx import compat
from rockfrac_fx.epm.contact import CutCells
from rockfrac_fx.epm.partition import Partition, cut_tetrahedra


def principal_normals(tensor: np.ndarray) -> np.ndarray:
    """(k, 3) unit eigenvector of the largest (most tensile) eigenvalue of each (k, 3, 3) tensor."""
    sym = 0.5 * (tensor + np.swapaxes(tensor, 1, 2))
    _, vectors = np.linalg.eigh(sym)
    return vectors[:, :, -1]


def cut_through_centroids(cells: CutCells, candidates: np.ndarray, normals: np.ndarray,
                          length_scale: float) -> Partition:
    """Partition of the owned `candidates` (local cell indices) by planes through their centroids."""
    vertices = cells.vertices[candidates]
    centroids = vertices.mean(axis=1)
    return cut_tetrahedra(vertices, centroids, normals, cells=candidates, length_scale=length_scale)


def touches_pressurised(domain: mesh.Mesh, cells: CutCells, candidates: np.ndarray) -> np.ndarray:
    """Bool per candidate: shares a vertex with a pressurised cut cell, wherever that cell is owned
    (collective: wet vertices are accumulated across ranks through a P1 field)."""
    wet = cells.wet_vertices
    dofs = wet.function_space.dofmap.list
    wet.x.array[:] = 0.0
    owned_wet = np.flatnonzero(cells.pressurised.x.array[: cells.n_owned] > 0.5)
    wet.x.array[dofs[owned_wet].ravel()] = 1.0
    compat.accumulate_ghosts(wet)
    return (wet.x.array[dofs[candidates]] > 0).any(axis=1) if len(candidates) else np.zeros(0, dtype=bool)


def keep_vertices_held(cells: CutCells, candidates: np.ndarray) -> np.ndarray:
    """Bool per owned candidate cell: cutting all the candidates leaves each of its vertices at least one
    uncut cell (collective). A crack is a surface, and a plane cannot cut every cell around a vertex it
    does not pass through; a vertex whose cells are all cut is held only by the residual bulk and the
    crack penalties, and a fluid pressure opens such a band of cut cells almost for free (measured: the
    pressure of a volume-controlled hydraulic fracture collapsing to a few Pa). The post-step routine
    refuses, among the cuts that would join a pressurised crack, those at a vertex the candidates would
    free (all of them: deterministic, the same on any number of ranks); they stay uncut, softened cells
    of the law. Dry cuts are not filtered: an open dry band carries nothing, as it should."""
    uncut = _count_around_vertices(cells, np.flatnonzero(~cells.mask[: cells.n_owned]))
    cutting = _count_around_vertices(cells, candidates)
    dofs = cells.wet_vertices.function_space.dofmap.list[candidates]
    return (uncut[dofs] > cutting[dofs]).all(axis=1) if len(candidates) else np.zeros(0, dtype=bool)


def _count_around_vertices(cells: CutCells, owned: np.ndarray) -> np.ndarray:
    """Per local vertex (owned and ghost): how many of the given owned cells of all ranks contain it
    (collective; overwrites the workspace field)."""
    count = cells.wet_vertices
    dofs = count.function_space.dofmap.list
    count.x.array[:] = 0.0
    np.add.at(count.x.array, dofs[owned].ravel(), 1.0)
    compat.accumulate_ghosts(count)
    return count.x.array.copy()
