"""The element partition method of a scene: flaws, contact/pressure terms, the post-step routine.

    epm = ElementPartition(domain, ContactParameters(), flaws=[disc(...)], pressure=1e6)
    scene = Scene(domain, law, fixed, driven, epm=epm)

Flaws cut their cells before the first step. The scene multiplies the bulk stress of cut cells by
`residual_bulk` and adds the contact (and fluid pressure) residual. After each converged step the
post-step routine cuts the cells the law names (`cut_candidates()` of the law's hooks), with the
law's crack normals or, where it gives none (VMIB), along the most tensile principal strain — in a
fully softened cell the stress is ~0 and its direction is round-off, while the strain is dominated by
the opening — and the stepper re-solves the same load until nothing changes.
Scenes without flaws and without growth (`grow=False`) get no contact terms at all.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import ufl
from dolfinx import fem, mesh
from mpi4py import MPI

from rockfrac_fx import compat
from rockfrac_fx.epm.contact import ContactParameters, CutCells, contact_residual, gap
from rockfrac_fx.epm.flaws import Flaw
from rockfrac_fx.epm.marking import (
    cut_through_centroids,
    keep_vertices_held,
    principal_normals,
    touches_pressurised,
)
from rockfrac_fx.epm.partition import flaw_cut
from rockfrac_fx.loading import bounding_box
from rockfrac_fx.materials.base import CutCandidates
from rockfrac_fx.stepping import NoHooks
from rockfrac_fx.validate import ParameterError, check_finite_range


class ElementPartition:
    """EPM state and terms for one mesh. `pressure` is the total fluid pressure on pressurised cracks
    (it follows the load fraction); `grow` turns the post-step cutting on."""

    def __init__(self, domain: mesh.Mesh, contact: ContactParameters | None = None,
                 flaws: Sequence[Flaw] = (), pressure: float | None = None, grow: bool = True):
        self.contact = contact or ContactParameters()
        self.contact.check()
        if pressure is not None:
            check_finite_range("pressure", pressure, low=0.0)
        self.domain = domain
        self.flaws = list(flaws)
        self.grow = grow
        self.cells = CutCells(domain)
        self.length_scale = _global_max_edge(domain)
        self._check_flaws_inside()
        for flaw in self.flaws:
            part = flaw_cut(self.cells.vertices[: self.cells.n_owned], flaw, length_scale=self.length_scale)
            if self.cells.add(part, pressurised=flaw.pressurised) == 0:
                raise ParameterError(f"flaw {flaw.name or flaw.shape!r} cuts no cell: it is smaller than the "
                                     "mesh can resolve or outside the domain")
        c = self.contact
        self.K_n = fem.Constant(domain, c.K_n)
        self.K_s = fem.Constant(domain, c.K_s)
        self.h = fem.Constant(domain, c.h)
        self.friction = fem.Constant(domain, c.friction) if c.friction is not None else None
        self.residual_bulk = fem.Constant(domain, c.residual_bulk)
        self.total_pressure = pressure
        self.pressure = fem.Constant(domain, 0.0) if pressure is not None else None

    @property
    def active(self) -> bool:
        """Whether the scene needs contact terms: something is cut, or cells may be cut later."""
        return self.grow or self.cells.count() > 0

    def _check_flaws_inside(self) -> None:
        lo, hi = bounding_box(self.domain)
        for flaw in self.flaws:
            if np.any(flaw.center < lo) or np.any(flaw.center > hi):
                raise ParameterError(f"flaw {flaw.name or flaw.shape!r}: center {flaw.center.tolist()} is "
                                     f"outside the domain [{lo.tolist()}, {hi.tolist()}]")

    def bulk_factor(self):
        """UFL factor on the bulk stress: 1, or residual_bulk in cut cells."""
        return 1 - (1 - self.residual_bulk) * self.cells.cut

    def residual(self, u: fem.Function, v: ufl.Argument, dx: ufl.Measure) -> ufl.Form:
        return contact_residual(u, v, self.cells, dx, self.K_n, self.K_s, self.h, self.friction,
                                self.pressure)

    def set_load(self, fraction: float) -> None:
        if self.pressure is not None:
            self.pressure.value = fraction * self.total_pressure

    # Observables -----------------------------------------------------------------------------
    def opening_volume(self, u: fem.Function, dx: ufl.Measure, pressurised_only: bool = True,
                       region: fem.Function | None = None) -> fem.Form:
        """Compiled form of Σ A_c (w·n) over (pressurised) cut cells: the crack's opening volume
        (signed: closure counts negative); `region`, a DG0 0/1 field, restricts it to some cells
        (e.g. one of several cracks)."""
        return compat.form(self.opening_volume_form(u, dx, pressurised_only, region))

    def opening_volume_form(self, u: fem.Function, dx: ufl.Measure, pressurised_only: bool = True,
                            region: fem.Function | None = None) -> ufl.Form:
        """The UFL form of `opening_volume`; with pressurised_only, its derivative in u is the fluid
        pressure's load vector per unit pressure."""
        _, g, _ = gap(u, self.cells)
        marker = self.cells.pressurised if pressurised_only else 1.0
        if region is not None:
            marker = marker * region
        return self.cells.weight * marker * g * dx


def _global_max_edge(domain: mesh.Mesh) -> float:
    v = compat.cell_vertex_coordinates(domain)
    edges = [np.linalg.norm(v[:, i] - v[:, j], axis=1) for i in range(4) for j in range(i + 1, 4)]
    local = float(np.max(edges)) if v.size else 0.0
    return float(domain.comm.allreduce(local, op=MPI.MAX))


class Growth(NoHooks):
    """The post-step routine of the element partition method (step hooks): after a committed step, cut
    the cells the law names.

    candidates() -> (owned cells, unit crack normals or None) is the law's criterion
    (`Material.cut_candidates`); where it gives no normals (VMIB), the crack runs normal to the most
    tensile principal direction of `strain`, the scene's strain. A cell not cut yet is cut, and one that
    would join a pressurised crack only if it frees no vertex (`keep_vertices_held`)."""

    def __init__(self, epm: ElementPartition, strain: ufl.core.expr.Expr, candidates: CutCandidates):
        self.epm = epm
        self.candidates = candidates
        self._tensor = fem.Function(compat.dg0_space(epm.domain, (3, 3)))
        self._tensor_expr = compat.expression(strain, self._tensor.function_space)

    def post_step(self) -> int:
        """Global number of new cuts."""
        epm, cells = self.epm, self.epm.cells
        owned, normals = self.candidates()
        owned = np.asarray(owned, dtype=np.int32)
        new = ~cells.mask[owned]
        wet = touches_pressurised(epm.domain, cells, owned[new])
        keep = keep_vertices_held(cells, owned[new]) | ~wet
        new[new], wet = keep, wet[keep]
        owned = owned[new]
        if epm.domain.comm.allreduce(len(owned), op=MPI.SUM) == 0:
            return 0
        if normals is None:
            self._tensor.interpolate(self._tensor_expr)
            normals = principal_normals(self._tensor.x.array.reshape(-1, 3, 3)[owned])
        else:
            normals = np.asarray(normals)[new]
        part = cut_through_centroids(cells, owned, normals, epm.length_scale)
        return cells.add(part, pressurised=np.isin(part.cells, owned[wet]))
