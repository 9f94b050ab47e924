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
ufl.diff of σ with respect to the six independent strain components as a `ufl.variable`, the law
evaluated at the symmetric tensor made of them: entry by entry the strain the form path and the history
see (no √2 round trip), so a bond at its history's tie decides alike; moving an off-diagonal component
moves ε_kl and ε_lk together, the derivative along a symmetric δε that `ufl.derivative` takes through u
in the form path.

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


def strain_components(eps: ufl.core.expr.Expr) -> tuple[ufl.core.expr.Expr, ufl.core.expr.Expr]:
    """(e, ε̂): e = `ufl.variable` of the six independent components of the symmetric strain `eps`
    (ε_ij for ij in Mandel order, unscaled), and ε̂ the symmetric tensor made of them, equal to `eps`
    entry by entry (no rounding)."""
    e = ufl.variable(ufl.as_vector([eps[i, j] for i, j in _PAIRS]))
    entry = {}
    for k, (i, j) in enumerate(_PAIRS):
        entry[i, j] = entry[j, i] = e[k]
    return e, ufl.as_matrix([[entry[i, j] for j in range(3)] for i in range(3)])


def mandel_tangent(sigma: ufl.core.expr.Expr, e: ufl.core.expr.Expr) -> ufl.core.expr.Expr:
    """The Mandel 6×6 tangent of a symmetric σ(ε̂) with respect to the strain components e
    (`strain_components`): c_a ∂σ_ij/∂e_b / c_b, c = 1 on the diagonal pairs and √2 off it (moving e_b
    off the diagonal moves both ε_kl and ε_lk: its derivative is twice the symmetrised one)."""
    scale = [1.0 if i == j else _R2 for i, j in _PAIRS]
    D = ufl.diff(ufl.as_vector([sigma[i, j] for i, j in _PAIRS]), e)
    return ufl.as_matrix([[scale[a] / scale[b] * D[a, b] for b in range(6)] for a in range(6)])


class CellStress:
    """σ and C = ∂σ/∂ε of a law, per cell, in DG0 fields (module docstring).

    stress:  the law's σ of a strain (`StressLaw`), differentiated into `tangent`;
    loading: the same law differentiated along continued loading (`Material.loading_stress`), into
             `loading_tangent`; None: no such field.
    Every update evaluates its Expression at the current u (through `eps`) on all local cells, ghosts
    included, so a ghost cell's field is its owner's; updates are local (no communication)."""

    def __init__(self, domain: mesh.Mesh, eps: ufl.core.expr.Expr, stress: StressLaw,
                 loading: StressLaw | None = None):
        e, strain = strain_components(eps)
        vectors, matrices = compat.dg0_space(domain, (6,)), compat.dg0_space(domain, (6, 6))
        sigma = stress(strain)
        self.stress = fem.Function(vectors, name="cell_stress")
        self._stress = compat.expression(mandel(sigma), vectors)
        self.tangent = fem.Function(matrices, name="cell_tangent")
        self._tangent = compat.expression(mandel_tangent(sigma, e), matrices)
        self.loading_tangent: fem.Function | None = None
        self._loading: fem.Expression | None = None        # compiled on first use: path following only
        if loading is not None:
            self.loading_tangent = fem.Function(matrices, name="cell_loading_tangent")
            self._loading_ufl = mandel_tangent(loading(strain), e)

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
