"""Dissipation-controlled path following (Gutiérrez 2004; Verhoosel, Remmers & Gutiérrez 2009) of
displacement-driven and of pressure-driven scenes.

Past the peak of a brittle crack the equilibrium path snaps back: the load and its conjugate
displacement both fall while the crack runs, so neither can be stepped. The energy dissipated grows
monotonically along any physical path, so it can: the load parameter μ becomes an unknown, and a step
prescribes the dissipation Δτ,

    g(u, μ) = ½ (a₀ b − b₀ a) − Δτ = 0,

with (a, b) the load's work-conjugate pair and (a₀, b₀) its value in the last committed state: for
prescribed displacements (R, λ), R = ŵᵀ F(u) the reaction conjugate to the load fraction λ = μ; for a
fluid pressure on the cracks (p, V), V the pressurised opening volume and μ = p (the stored energy of a
secant-unloading solid is ½ a b; docs/design.md derives it). Elastic steps dissipate nothing, so the
load stepper runs in load control until dissipation starts (rockfrac_fx.stepping).
"""

from __future__ import annotations

import ufl
from dolfinx import fem

from rockfrac_fx import compat
from rockfrac_fx.bordered import BorderedNewton, DissipationConstraint, LoadParameter
from rockfrac_fx.solver import NewtonSolver, TangentForm

# line-search halvings of the dissipation-controlled Newton (the bar with a weak layer: 45 steps with,
# 332 without, for the same curve; docs/path_following.md)
BACKTRACKS = 6


class DissipationControl:
    """μ as an unknown, fixed by the dissipation of the step (the stepper's `PathControl`).

    load: the load parameter (`DisplacementLoad`, `PressureLoad`) whose μ the bordered solves find;
    unit: μ at load fraction 1 (1 for the load fraction itself, the total pressure for a pressure).
    tangent: the tangent form of the bordered solves (the loading branch at a committed state,
    `Material.loading_stress`), or None: the Newton solver's.
    law_dissipation: a compiled scalar form of the energy the law's history change in the trial state
    dissipates (`Material.dissipation` integrated), or None: the law updates its history between solves
    (`implicit` False), so a step advances under load control and only its re-solves after the history
    changed are dissipation-controlled (rockfrac_fx.stepping)."""

    def __init__(self, newton: NewtonSolver, load: LoadParameter, residual: ufl.Form, test: ufl.Argument,
                 law_dissipation: fem.Form | None = None, tangent: TangentForm | None = None,
                 unit: float = 1.0):
        if not unit > 0.0:
            raise ValueError(f"unit = {unit!r}: the load at fraction 1 must be positive")
        self.load = load
        self.unit = unit
        self.implicit = law_dissipation is not None
        self.constraint = DissipationConstraint(load, elastic_share=1e-6 if self.implicit else 0.0)
        self.solver = BorderedNewton(newton, load, self.constraint, tangent, max_backtracks=BACKTRACKS,
                                     stall_window=newton.options.stall_window)
        self.comm = newton.comm
        self._law = law_dissipation
        # ½ (F(u; u) − the load's own term): the stored energy of a solid whose every term is
        # positive-homogeneous of degree 2 in u (secant bulk laws, penalty contact; a Coulomb cap only
        # approximately)
        self._tested_with_u = compat.form(ufl.replace(residual, {test: newton.u}))

    def fraction(self) -> float:
        """The load fraction λ = μ / unit at the current state."""
        return self.load.get() / self.unit

    def work(self) -> tuple[float, float]:
        """(a, b) at the current state (with the current discretisation: a cut since the last solve
        changes what V integrates)."""
        self.load.begin()
        return self.load.work()

    def begin(self, amount: float, start: tuple[float, float]) -> None:
        """Prescribe Δτ = `amount` [J] from the state whose work pair is `start` = (a₀, b₀)."""
        self.constraint.begin_step(start, amount)

    def energy(self) -> float:
        self.load.begin()
        return 0.5 * (compat.assemble_scalar(self._tested_with_u, self.comm) - self.load.residual_work())

    def law_dissipation(self) -> float:
        return compat.assemble_scalar(self._law, self.comm) if self._law is not None else 0.0
