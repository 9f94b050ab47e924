"""Penalty contact and fluid pressure on the partition faces of cut tetrahedra (docs/design.md §6).

For a cut cell with gap vector d = x̄_B − x̄_A, crack normal n (group B on its + side) and section
area A_c, the displacement jump of a P1 field is w = ∇u·d, its normal part g = w·n (> 0 opening) and
tangential part w_t = w − g n. Per cut cell, as a cell integral with the DG0 weight A_c/|T|:

    t_n = (K_n/h) ⟨−g⟩₊                    normal penalty, only when closing
    t_t = (K_s/h) w_t  · [g < 0]           shear penalty, only when closed (frictionless scenes)
    t_t = min((K_n/h)|w_t|, μ t_n) w_t/|w_t|   with Coulomb friction μ (stick penalty K_n/h)
    residual  A_c [ −t_n δg + t_t·δw_t − p δg ]     (p: fluid pressure on pressurised faces)

so an open crack transmits nothing, a closed one transmits compression through K_n/h, and a frictional
one sticks while |t_t| < μ t_n. The friction cap is path-independent (no slip history).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import ufl
from dolfinx import fem, mesh
from mpi4py import MPI

from rockfrac_fx import compat
from rockfrac_fx.epm.partition import Partition, merge
from rockfrac_fx.state import State
from rockfrac_fx.validate import check_finite_range


@dataclass(frozen=True)
class ContactParameters:
    """Contact-element parameters. Defaults: the paper's Table 1 (K_n = 1 GPa, K_s = 1e-8 GPa, h = 1 mm)."""

    K_n: float = 1.0e9           # normal contact stiffness [Pa]
    K_s: float = 1.0e-8 * 1.0e9  # shear contact stiffness [Pa]
    h: float = 1.0e-3            # contact element thickness [m]: penalties are K/h [Pa/m]
    friction: float | None = None  # Coulomb coefficient μ (None: frictionless, shear through K_s)
    residual_bulk: float = 1e-6  # factor on the bulk stiffness of a cut cell

    def check(self) -> None:
        check_finite_range("K_n", self.K_n, low=0.0, low_open=True)
        check_finite_range("K_s", self.K_s, low=0.0)
        check_finite_range("h", self.h, low=0.0, low_open=True)
        if self.friction is not None:
            check_finite_range("friction", self.friction, low=0.0, high=10.0)
        check_finite_range("residual_bulk", self.residual_bulk, low=0.0, high=1.0, low_open=True)


class CutCells:
    """The partitioned cells of a mesh as DG0 fields (what the forms see) and numpy arrays (output).

    Owners decide: `add` takes owned cells only and ghosts follow by a forward scatter. Stateful: the
    DG0 fields and, per cell, the partition (kind, polygon, area, and the input nodes of group B: the
    local vertex order depends on the partitioning of the mesh) and the step that cut it (`cut_step`,
    −1 where uncut: set by `stamp`, which the run calls once per accepted step; output only)."""

    key = "cut"
    FIELDS = ("cut", "pressurised", "weight", "normal", "gap")

    def __init__(self, domain: mesh.Mesh):
        self.domain = domain
        self.comm = domain.comm
        self.n_owned = compat.owned_cells(domain)
        scalar, vector = compat.dg0_space(domain), compat.dg0_space(domain, (3,))
        self.cut = fem.Function(scalar, name="cut")
        self.pressurised = fem.Function(scalar, name="pressurised")
        self.weight = fem.Function(scalar, name="cut_area_per_volume")
        self.normal = fem.Function(vector, name="crack_normal")
        self.gap = fem.Function(vector, name="gap_vector")
        self.wet_vertices = fem.Function(compat.vertex_space(domain))   # workspace of the post-step
        self.vertices = compat.cell_vertex_coordinates(domain)
        self.volume = np.abs(np.einsum("ij,ij->i", np.cross(self.vertices[:, 1] - self.vertices[:, 0],
                                                            self.vertices[:, 2] - self.vertices[:, 0]),
                                       self.vertices[:, 3] - self.vertices[:, 0])) / 6.0
        self.partition = Partition.empty()   # owned cut cells, sorted by cell index
        self.cut_step = np.full(len(self.volume), -1, dtype=np.int64)
        self._input_vertices = compat.cell_input_vertices(domain)

    def state(self) -> State:
        n = len(self.volume)
        part = self.partition
        cells = {name: getattr(self, name).x.array.reshape(n, -1).copy() for name in self.FIELDS}
        kind, area = np.zeros(n, dtype=np.int8), np.zeros(n)
        polygon, side_b = np.zeros((n, 4, 3)), np.full((n, 4), -1, dtype=np.int64)
        kind[part.cells], area[part.cells], polygon[part.cells] = part.kind, part.area, part.polygon
        side_b[part.cells] = np.where(part.side_b, self._input_vertices[part.cells], -1)
        return State(cells=cells | {"kind": kind, "area": area, "polygon": polygon, "side_b_nodes": side_b,
                                    "cut_step": self.cut_step.copy()})

    def restore_state(self, state: State) -> None:
        c = state.cells
        for name in self.FIELDS:
            f = getattr(self, name)
            f.x.array[:] = c[name].reshape(-1)
            f.x.scatter_forward()
        self.cut_step[:] = c["cut_step"].reshape(-1)
        cells = np.flatnonzero(c["cut"][: self.n_owned, 0] > 0.5)
        side_b = (self._input_vertices[cells][:, :, None] == c["side_b_nodes"][cells][:, None, :]).any(axis=2)
        self.partition = Partition(cells=cells.astype(np.int64), normal=c["normal"][cells], side_b=side_b,
                                   kind=c["kind"][cells].astype(np.int8), polygon=c["polygon"][cells],
                                   area=c["area"][cells], gap_vector=c["gap"][cells])

    def stamp(self, step: int) -> None:
        """Record `step` as the cut step of the owned cells cut since the last stamp."""
        cells = self.partition.cells
        fresh = cells[self.cut_step[cells] < 0]
        self.cut_step[fresh] = step

    @property
    def mask(self) -> np.ndarray:
        """Bool per local cell (owned and ghost): is it cut?"""
        return self.cut.x.array > 0.5

    def add(self, part: Partition, pressurised: np.ndarray | bool = False) -> int:
        """Cut the owned cells of `part` not cut yet; global number of newly cut cells."""
        pressurised = np.broadcast_to(np.asarray(pressurised, dtype=bool), (len(part),))
        keep = (part.cells < self.n_owned) & ~self.mask[part.cells]
        part, pressurised = part.select(keep), pressurised[keep]
        c = part.cells
        self.cut.x.array[c] = 1.0
        self.pressurised.x.array[c] = pressurised.astype(float)
        self.weight.x.array[c] = part.area / self.volume[c]
        self.normal.x.array.reshape(-1, 3)[c] = part.normal
        self.gap.x.array.reshape(-1, 3)[c] = part.gap_vector
        for f in (self.cut, self.pressurised, self.weight, self.normal, self.gap):
            f.x.scatter_forward()
        self.partition = merge(self.partition, part)
        return int(self.comm.allreduce(len(part), op=MPI.SUM))

    @property
    def is_pressurised(self) -> np.ndarray:
        """Bool per entry of `partition`."""
        return self.pressurised.x.array[self.partition.cells] > 0.5

    def count(self) -> int:
        return int(self.comm.allreduce(len(self.partition), op=MPI.SUM))

    def area(self) -> float:
        """Total crack area (sum of section areas, all ranks)."""
        return float(self.comm.allreduce(float(self.partition.area.sum()), op=MPI.SUM))


def gap(u, cells: CutCells):
    """(w, g, w_t): jump, normal opening and tangential slip of u across each cut cell's crack."""
    w = ufl.dot(ufl.grad(u), cells.gap)
    g = ufl.dot(w, cells.normal)
    return w, g, w - g * cells.normal


def contact_tractions(u, cells: CutCells, K_n, K_s, h, friction=None):
    """(t_n, t_t): compressive normal traction (≥ 0) and tangential traction on the crack faces."""
    _, g, w_t = gap(u, cells)
    kn = K_n / h
    t_n = kn * ufl.max_value(-g, 0.0)
    closed = ufl.conditional(ufl.lt(g, 0.0), 1.0, 0.0)
    if friction is None:
        return t_n, (K_s / h) * closed * w_t
    slip = ufl.sqrt(ufl.dot(w_t, w_t) + 1e-300)
    return t_n, ufl.min_value(kn * slip, friction * t_n) * w_t / slip


def contact_residual(u, v, cells: CutCells, dx, K_n, K_s, h, friction=None, pressure=None) -> ufl.Form:
    """Residual of the contact (and fluid pressure) terms: a cell integral weighted by A_c/|T|."""
    t_n, t_t = contact_tractions(u, cells, K_n, K_s, h, friction)
    _, dg, dw_t = gap(v, cells)
    integrand = -t_n * dg + ufl.dot(t_t, dw_t)
    if pressure is not None:
        integrand = integrand - pressure * cells.pressurised * dg
    return cells.weight * integrand * dx
