"""Dissipation-controlled path following of displacement-driven scenes (Gutiérrez 2004; Verhoosel,
Remmers & Gutiérrez 2009).

Past the peak of a brittle crack the equilibrium path snaps back: the reaction and the imposed
displacement both fall while the crack runs, so neither can be stepped. The energy dissipated grows
monotonically along any physical path, so it can: the load fraction λ that scales the prescribed
displacements becomes an unknown, and a step prescribes the dissipation Δτ,

    g(u, λ) = ½ (R₀ λ − λ₀ R(u)) − Δτ = 0,

with (R₀, λ₀) of the last committed state and R = ŵᵀ F(u) the reaction conjugate to λ (the stored
energy of a secant-unloading solid is ½ λ R; docs/design.md derives it). Elastic steps dissipate
nothing, so the load stepper runs in load control until dissipation starts (rockfrac_fx.stepping).
"""

from __future__ import annotations

import ufl
from dolfinx import fem

from rockfrac_fx import compat
from rockfrac_fx.bordered import BorderedNewton, DisplacementLoad, DissipationConstraint
from rockfrac_fx.loading import BoundaryConditions
from rockfrac_fx.solver import NewtonSolver, TangentForm

# line-search halvings of the dissipation-controlled Newton (the bar with a weak layer: 45 steps with,
# 332 without, for the same curve; docs/path_following.md)
BACKTRACKS = 6


class DissipationControl:
    """λ as an unknown, fixed by the dissipation of the step (the stepper's `PathControl`).

    tangent: the tangent form of the bordered solves (the loading branch at a committed state,
    `Material.loading_stress`), or None: the Newton solver's.
    law_dissipation: a compiled scalar form of the energy the law's history change in the trial state
    dissipates (`Material.dissipation` integrated), or None: the law updates its history between solves
    (`implicit` False), so a step advances under load control and only its re-solves after the history
    changed are dissipation-controlled (rockfrac_fx.stepping)."""

    def __init__(self, newton: NewtonSolver, boundary: BoundaryConditions, residual: ufl.Form,
                 test: ufl.Argument, law_dissipation: fem.Form | None = None,
                 tangent: TangentForm | None = None):
        self.load = DisplacementLoad(newton, boundary, residual, test)
        self.implicit = law_dissipation is not None
        self.constraint = DissipationConstraint(self.load, elastic_share=1e-6 if self.implicit else 0.0)
        self.solver = BorderedNewton(newton, self.load, self.constraint, tangent, max_backtracks=BACKTRACKS)
        self.comm = newton.comm
        self._law = law_dissipation
        # ½ F(u; u): the stored energy of a solid whose every term is positive-homogeneous of degree 2
        # in u (secant bulk laws, penalty contact; a Coulomb cap only approximately)
        self._energy = compat.form(0.5 * ufl.replace(residual, {test: newton.u}))

    def work(self) -> tuple[float, float]:
        """(R, λ) at the current state."""
        return self.load.reaction(), self.load.get()

    def begin(self, amount: float, start: tuple[float, float]) -> None:
        """Prescribe Δτ = `amount` [J] from the committed state whose work pair is `start` = (R₀, λ₀)."""
        self.constraint.begin_step(start, amount)

    def energy(self) -> float:
        return compat.assemble_scalar(self._energy, self.comm)

    def law_dissipation(self) -> float:
        return compat.assemble_scalar(self._law, self.comm) if self._law is not None else 0.0
