"""The stress and its tangents evaluated once per cell, outside the forms (an external operator).

With P1 tetrahedra and one quadrature point the strain ε(u) is constant in a cell, and so are the
stress σ(ε) and the consistent tangent C = ∂σ/∂ε of any law whose history is constant per cell. Instead
of expanding the law inside every element tensor (the form compiler would repeat the sphere integral of
VMIB inside the 12×12 Jacobian), compiled `dolfinx.fem.Expression`s evaluate σ and C once per cell into
DG0 fields, and the bulk forms only read them:

    residual  ∫ b σ_h : ε(v) dx,        tangent  ∫ b (C_h : ε(δu)) : ε(v) dx,

b the element partition's bulk factor (docs/design.md, "The fast VMIB assembly"). Both fields are kept in
Mandel notation, [ε₁₁, ε₂₂, ε₃₃, √2 ε₂₃, √2 ε₁₃, √2 ε₁₂], so that σ : ε is a dot product of 6-vectors and
C a 6×6 matrix (not symmetric in general: a softening tangent has no major symmetry). C comes from
ufl.diff of σ with respect to ε itself as a `ufl.variable` (the law sees exactly the strain the form
path and the history see, so a bond at its history's tie decides alike), symmetrised in its strain
index pair: ½(∂σ/∂ε_kl + ∂σ/∂ε_lk) is the derivative along a symmetric δε, the one `ufl.derivative`
takes through u in the form path.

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
_PAIRS = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))   # Mandel index -> (i, j)

StressLaw = Callable[[ufl.core.expr.Expr], ufl.core.expr.Expr]
"""ε -> σ(ε): a law's UFL stress of a symmetric UFL strain tensor (its history bound in)."""


def mandel(t: ufl.core.expr.Expr) -> ufl.core.expr.Expr:
    """The Mandel 6-vector of a symmetric 3×3 UFL tensor (off-diagonal entries times √2)."""
    return ufl.as_vector([t[i, j] if i == j else _R2 * t[i, j] for i, j in _PAIRS])


def mandel_tangent(C: ufl.core.expr.Expr) -> ufl.core.expr.Expr:
    """The Mandel 6×6 matrix of a 3×3×3×3 UFL tangent ∂σ_ij/∂ε_kl of a symmetric σ, taken along
    symmetric strains: c_I c_J ½(C_ijkl + C_ijlk), c = 1 on the diagonal pairs and √2 off it."""
    scale = [1.0 if i == j else _R2 for i, j in _PAIRS]
    return ufl.as_matrix([[scale[a] * scale[b] * 0.5 * (C[i, j, k, m] + C[i, j, m, k])
                           for b, (k, m) in enumerate(_PAIRS)] for a, (i, j) in enumerate(_PAIRS)])


class CellStress:
    """σ and C = ∂σ/∂ε of a law, per cell, in DG0 fields (module docstring).

    stress:  the law's σ of a strain (`StressLaw`), differentiated into `tangent`;
    loading: the same law differentiated along continued loading (`Material.loading_stress`), into
             `loading_tangent`; None: no such field.
    Every update evaluates its Expression at the current u (through `eps`) on all local cells, ghosts
    included, so a ghost cell's field is its owner's; updates are local (no communication)."""

    def __init__(self, domain: mesh.Mesh, eps: ufl.core.expr.Expr, stress: StressLaw,
                 loading: StressLaw | None = None):
        e = ufl.variable(eps)
        vectors, matrices = compat.dg0_space(domain, (6,)), compat.dg0_space(domain, (6, 6))
        sigma = stress(e)
        self.stress = fem.Function(vectors, name="cell_stress")
        self._stress = compat.expression(mandel(sigma), vectors)
        self.tangent = fem.Function(matrices, name="cell_tangent")
        self._tangent = compat.expression(mandel_tangent(ufl.diff(sigma, e)), matrices)
        self.loading_tangent: fem.Function | None = None
        self._loading: fem.Expression | None = None        # compiled on first use: path following only
        if loading is not None:
            self.loading_tangent = fem.Function(matrices, name="cell_loading_tangent")
            self._loading_ufl = mandel_tangent(ufl.diff(loading(e), e))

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
