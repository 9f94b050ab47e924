"""The stress and its tangents evaluated once per cell, outside the forms (an external operator).

With P1 tetrahedra and one quadrature point the strain ε(u) is constant in a cell, and so are the
stress σ(ε) and the consistent tangent C = ∂σ/∂ε of any law whose history is constant per cell. Instead
of expanding the law inside every element tensor (the form compiler would repeat the sphere integral of
VMIB inside the 12×12 Jacobian), compiled `dolfinx.fem.Expression`s evaluate σ and C once per cell into
DG0 fields, and the bulk forms only read them:

    residual  ∫ b σ_h : ε(v) dx,        tangent  ∫ b (C_h : ε(δu)) : ε(v) dx,

b the element partition's bulk factor (docs/design.md, "The fast VMIB assembly"). Both fields are kept in
Mandel notation, [ε₁₁, ε₂₂, ε₃₃, √2 ε₂₃, √2 ε₁₃, √2 ε₁₂], so that σ : ε is a dot product of 6-vectors and
C a 6×6 matrix (not symmetric in general: a softening tangent has no major symmetry), C = ∂m(σ)/∂m(ε).
The law gives both as UFL of the strain (`StressLaw`, `TangentLaw`): VMIB's tangent is organised by
bonds (`rockfrac_fx.materials.vmib.tangent`), equal to the derivative of its stress to round-off.

The fields are functions of u and the law's history, not state: a checkpoint or a rollback carries
neither, and whoever assembles a form that reads them refreshes them first from the current u
(`rockfrac_fx.solver.NewtonSolver` through its `fields`, the bordered solvers through their
`TangentForm`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import ufl
from dolfinx import fem, mesh

from rockfrac_fx import compat

_R2 = math.sqrt(2.0)
MANDEL_PAIRS = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))   # Mandel index -> (i, j)

StressLaw = Callable[[ufl.core.expr.Expr], ufl.core.expr.Expr]
"""ε -> σ(ε): a law's UFL stress of a symmetric UFL strain tensor (its history bound in)."""
TangentLaw = Callable[[ufl.core.expr.Expr], ufl.core.expr.Expr]
"""ε -> C(ε) = ∂m(σ)/∂m(ε): a law's UFL Mandel 6×6 tangent at a symmetric UFL strain tensor."""


def mandel_entries(t) -> list:
    """The six Mandel entries of a symmetric 3×3 tensor, UFL or numpy (off-diagonal entries times √2)."""
    return [t[i, j] if i == j else _R2 * t[i, j] for i, j in MANDEL_PAIRS]


def mandel(t: ufl.core.expr.Expr) -> ufl.core.expr.Expr:
    """The Mandel 6-vector of a symmetric 3×3 UFL tensor."""
    return ufl.as_vector(mandel_entries(t))


class CellStress:
    """σ and C = ∂m(σ)/∂m(ε) of a law, per cell, in DG0 fields (module docstring).

    stress:  the law's σ of a strain (`StressLaw`), into `stress`;
    tangent: its tangent (`TangentLaw`), into `tangent`;
    loading: the tangent along continued loading (the law's ties differentiated along loading,
             `Material.loading_stress`), into `loading_tangent`; None: no such field.
    Every update evaluates its Expression at the current u (through `eps`) on all local cells, ghosts
    included, so a ghost cell's field is its owner's; updates are local (no communication)."""

    def __init__(self, domain: mesh.Mesh, eps: ufl.core.expr.Expr, stress: StressLaw, tangent: TangentLaw,
                 loading: TangentLaw | None = None):
        vectors, matrices = compat.dg0_space(domain, (6,)), compat.dg0_space(domain, (6, 6))
        self.stress = fem.Function(vectors, name="cell_stress")
        self._stress = compat.expression(mandel(stress(eps)), vectors)
        self.tangent = fem.Function(matrices, name="cell_tangent")
        self._tangent = compat.expression(tangent(eps), matrices)
        self.loading_tangent: fem.Function | None = None
        self._loading: fem.Expression | None = None        # compiled on first use: path following only
        if loading is not None:
            self.loading_tangent = fem.Function(matrices, name="cell_loading_tangent")
            self._loading_ufl = loading(eps)

    def update_stress(self) -> None:
        """σ at the current u into `stress`."""
        compat.evaluate_cellwise(self._stress, self.stress)

    def update_tangent(self, cells: np.ndarray | None = None) -> None:
        """C at the current u into `tangent`, on the local `cells` (None: all, ghosts included)."""
        compat.evaluate_cellwise(self._tangent, self.tangent, cells)

    def update_loading_tangent(self) -> None:
        """The tangent along continued loading at the current u into `loading_tangent`."""
        if self._loading is None:
            self._loading = compat.expression(self._loading_ufl, self.loading_tangent.function_space)
        compat.evaluate_cellwise(self._loading, self.loading_tangent)

    def virtual_work(self, test_strain: ufl.core.expr.Expr) -> ufl.core.expr.Expr:
        """σ_h : ε(v), with ε(v) = `test_strain` (the residual's integrand, but for the bulk factor)."""
        return ufl.dot(self.stress, mandel(test_strain))

    def tangent_work(self, trial_strain: ufl.core.expr.Expr, test_strain: ufl.core.expr.Expr,
                     loading: bool = False) -> ufl.core.expr.Expr:
        """(C_h : ε(δu)) : ε(v) with the tangent field, or the loading tangent field with `loading`."""
        C = self.loading_tangent if loading else self.tangent
        return ufl.dot(ufl.dot(C, mandel(trial_strain)), mandel(test_strain))
