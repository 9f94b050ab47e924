"""The crack band of the VMIB law (`--fracture-energy`): the width of each cell across its crack and the
stretch β of its bonds' branch past the band's onset that makes a band of such cells dissipate G_f per
unit crack area (docs/design.md §3).

The width h_e of a cell is its extent along its opening direction, the most tensile principal direction
of its strain, taken at each committed state until one of the cell's bonds passes its peak and frozen
from then on: the cell softens with the β of the state it left its pre-peak branch from. Before the
first commit (no strain yet) h_e is the cell's width, its smallest extent over all directions.
The geometry is pure numpy; `CrackBand` binds it to a mesh: the DG0 field of β the law's UFL reads, and
the widths, which a checkpoint and a rollback carry (the law's history state holds both).
"""

from __future__ import annotations

import math

import numpy as np
from dolfinx import fem
from mpi4py import MPI

from rockfrac_fx import compat
from rockfrac_fx.validate import ParameterError

BETA_MIN = 0.05
"""The smallest stretch a cell gets: a cell thicker across its opening than G_f allows (β ≤ 0: it
dissipates more than G_f / h_e before the onset) softens 20× steeper than the paper's law instead
of not at all; it dissipates more than G_f per unit crack area (our choice; counted, and warned of)."""


def tetra_width(vertices: np.ndarray) -> np.ndarray:
    """The width of each tetrahedron (k, 4, 3): its smallest extent over all directions, the smallest of
    its four heights and the three distances between opposite edges (a tetrahedron's width is attained
    vertex–face or edge–edge)."""
    v = vertices
    volume6 = np.abs(np.einsum("ij,ij->i", np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), v[:, 3] - v[:, 0]))
    widths = []
    for face in ((1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2)):
        a, b, c = (v[:, i] for i in face)
        widths.append(volume6 / np.linalg.norm(np.cross(b - a, c - a), axis=1))       # 3V / face area
    for (i, j), (k, m) in (((0, 1), (2, 3)), ((0, 2), (1, 3)), ((0, 3), (1, 2))):
        normal = np.cross(v[:, j] - v[:, i], v[:, m] - v[:, k])
        widths.append(volume6 / np.linalg.norm(normal, axis=1))                          # |(a×b)·d| / |a×b|
    return np.min(widths, axis=0)


def extent(vertices: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """max − min of x·n over each tetrahedron's vertices (k, 4, 3), n its unit direction (k, 3)."""
    along = np.einsum("cvk,ck->cv", vertices, directions)
    return along.max(axis=1) - along.min(axis=1)


def opening_directions(strain: np.ndarray) -> np.ndarray:
    """The unit eigenvector of the largest eigenvalue of each symmetric strain (k, 3, 3)."""
    return np.linalg.eigh(strain)[1][:, :, -1]


class CrackBand:
    """β per cell for the VMIB law's crack band. `stretch` is the DG0 field the UFL reads; `update` moves
    the cells whose bonds have not passed their peak to the opening of a committed strain; `width` (h_e
    per local cell) and the field's values are the state to carry."""

    def __init__(self, domain, fracture_energy: float, stretch_of, strength_scale, pre_density):
        """stretch_of(h, cells) -> β of `cells` at widths h (`vmib.crack_band_stretch` with the cells'
        strength); pre_density(scale) the energy density a bond law of that strength scale dissipates
        before the band's onset (for the refusal). Refuses (ParameterError, collective) a mesh with a cell too
        thick in every direction for G_f."""
        self.comm = domain.comm
        self.n_owned = compat.owned_cells(domain)
        self.vertices = compat.cell_vertex_coordinates(domain)
        self.fracture_energy = fracture_energy
        self._stretch_of = stretch_of
        self.width = tetra_width(self.vertices)
        all_cells = np.arange(len(self.width))
        owned = stretch_of(self.width, all_cells)[: self.n_owned]
        lowest = self.comm.allreduce(float(owned.min(initial=math.inf)), op=MPI.MIN)
        if not lowest > 0.0:
            coarsest = self.comm.allreduce(float(self.width[: self.n_owned].max(initial=0.0)), op=MPI.MAX)
            largest = fracture_energy / pre_density(float(np.max(strength_scale)))
            raise ParameterError(f"fracture-energy = {fracture_energy:g} J/m²: only cells under "
                                 f"{largest:.4g} m thick can dissipate it (a thicker one dissipates more "
                                 f"before its bonds' stretch starts); the thickest cell is {coarsest:.4g} m "
                                 "thick (its smallest extent): refine the mesh or raise the fracture energy")
        self.stretch = fem.Function(compat.dg0_space(domain), name="crack_band_stretch")
        self.clamped = np.zeros(len(self.width), dtype=bool)
        self._set(all_cells, self.width)

    def _set(self, cells: np.ndarray, width: np.ndarray) -> None:
        beta = self._stretch_of(width, cells)
        self.clamped[cells] = beta < BETA_MIN
        self.stretch.x.array[cells] = np.maximum(beta, BETA_MIN)

    def update(self, strain: np.ndarray, frozen: np.ndarray) -> None:
        """Give the cells not `frozen` (bool per local cell: a bond past its peak) the width along the
        opening of `strain` (k, 3, 3 per local cell, a committed state). Every rank evaluates its ghosts
        from the same values as their owners, so no scatter is needed."""
        cells = np.flatnonzero(~frozen)
        self.width[cells] = extent(self.vertices[cells], opening_directions(strain[cells]))
        self._set(cells, self.width[cells])

    def clamped_softened(self, frozen: np.ndarray) -> int:
        """Owned cells (global count) that soften with β = BETA_MIN: thicker across their opening than
        G_f allows."""
        mine = int(np.count_nonzero((self.clamped & frozen)[: self.n_owned]))
        return int(self.comm.allreduce(mine, op=MPI.SUM))

    def state(self) -> dict[str, np.ndarray]:
        return {"crack_band_width": self.width.copy()}

    def restore(self, cells: dict[str, np.ndarray]) -> None:
        self.width[:] = cells["crack_band_width"].reshape(-1)
        self._set(np.arange(len(self.width)), self.width)
