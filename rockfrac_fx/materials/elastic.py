"""Isotropic linear elasticity: the reference every other law reduces to in its linear limit."""

from __future__ import annotations

import ufl
from dolfinx import fem

from rockfrac_fx.materials.base import Material
from rockfrac_fx.validate import check_finite_range


def strain(u: ufl.core.expr.Expr) -> ufl.core.expr.Expr:
    """Small strain ε = sym(∇u)."""
    return ufl.sym(ufl.grad(u))


def lame(E, nu) -> tuple:
    """Lamé parameters (λ, μ) from Young's modulus and Poisson's ratio (numbers or UFL)."""
    return E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))


def stress(eps: ufl.core.expr.Expr, E, nu) -> ufl.core.expr.Expr:
    """σ = λ tr(ε) I + 2μ ε."""
    lmbda, mu = lame(E, nu)
    return lmbda * ufl.tr(eps) * ufl.Identity(eps.ufl_shape[0]) + 2 * mu * eps


class Elastic:
    """Linear elasticity as a scene law (E, ν are fem.Constants: change them without recompiling)."""

    name = "elastic"

    def __init__(self, E: float, nu: float):
        self.E_value = check_finite_range("E", E, low=0.0, low_open=True)
        self.nu_value = check_finite_range("nu", nu, low=0.0, high=0.5, high_open=True)

    def build(self, domain, eps, cut_mask=None) -> Material:
        self.E = fem.Constant(domain, self.E_value)
        self.nu = fem.Constant(domain, self.nu_value)
        return Material(stress(eps, self.E, self.nu), parameters={"E": self.E_value, "nu": self.nu_value})
