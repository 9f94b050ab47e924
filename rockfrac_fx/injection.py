"""Injection (fluid volume) control of pressurised cracks: the pressure becomes an unknown.

Under pressure control a pressurised crack that softens through its tips has no equilibrium beyond
the breakdown pressure: the fluid pressure must drop while the crack grows. Injecting a prescribed
volume of incompressible fluid instead (no leak-off, one pressure in every connected crack, the
opening volume V = bᵀu being linear in u) turns the problem into

    R(u) − p b = 0,      bᵀu = V,      b = ∂V/∂u = ∫ (A_c/|T|) · pressurised · δg dx,

a bordered Newton (`rockfrac_fx.bordered`: `PressureLoad` + `VolumeConstraint`). Its path derivative
bᵀK⁻¹b, the injection compliance dV/dp, is finite and non-zero past the pressure peak (negative where
the pressure falls as the volume grows, the branch pressure control cannot follow) and vanishes only
at a volume turning point.

A compliance far above the elastic one (in magnitude) is no crack: a penny crack's is
16(1 − ν²)a³/(3E) (Sneddon), so `mechanism_growth` = 1e3 times the first step's means a tenfold
radius, more than any flaw of a few cells can reach inside its block. It flags a near-zero-stiffness
mode of the cut cells (their bulk is a residual; a band of them around a vertex, which the post-step
filter `epm.marking.keep_vertices_held` prevents, or a floating piece opens almost for free): the
first committed state beyond it is kept in `mechanism` (volume, pressure, growth), and the pressure
after it is not physical. A smooth pressure peak, where the tangent is singular, could trip it too:
the flag is a diagnostic, not a proof.
"""

from __future__ import annotations

import math

import ufl
from dolfinx import fem

from rockfrac_fx.bordered import BorderedNewton, PressureLoad, VolumeConstraint
from rockfrac_fx.solver import NewtonSolver, SolveResult
from rockfrac_fx.state import State
from rockfrac_fx.stepping import NoHooks


class VolumeControl(NoHooks):
    """Newton for R(u) − p b = 0 with the injected volume bᵀu = fraction × `total_volume` [m³].

    `newton` supplies the residual and tangent forms (the pressure term in its residual uses the
    constant `pressure`, which this solver owns from now on), the Dirichlet conditions and the linear
    solver settings. `volume` is the UFL form of the pressurised opening volume, linear in `newton.u`.
    A `Solver` (rockfrac_fx.solver), `Stateful` (the pressure, the reference compliance, the flag) and
    step hooks (`commit` checks the compliance)."""

    key = "volume_control"

    def __init__(self, newton: NewtonSolver, pressure: fem.Constant, volume: ufl.Form, total_volume: float,
                 mechanism_growth: float = 1e3):
        self.load = PressureLoad(newton, pressure, volume)
        self.constraint = VolumeConstraint(self.load)
        self.bordered = BorderedNewton(newton, self.load, self.constraint)
        self.pressure = pressure
        self.total_volume = total_volume
        self.initial_compliance = math.nan   # bᵀK⁻¹b of the first committed state
        self.mechanism_growth = mechanism_growth
        self.mechanism: dict | None = None

    @property
    def compliance(self) -> float:
        """bᵀK⁻¹b [m³/Pa] at the last iterate before convergence."""
        return self.bordered.derivative

    @compliance.setter
    def compliance(self, value: float) -> None:
        self.bordered.derivative = value

    @property
    def compliance_growth(self) -> float:
        """|bᵀK⁻¹b| as a multiple of the first committed state's."""
        return abs(self.compliance / self.initial_compliance)

    def state(self) -> State:
        return State(values={"pressure": float(self.pressure.value), "mechanism": self.mechanism,
                             "initial_compliance": float(self.initial_compliance)})

    def restore_state(self, state: State) -> None:
        v = state.values
        self.pressure.value = v["pressure"]
        self.initial_compliance, self.mechanism = float(v["initial_compliance"]), v["mechanism"]

    def set_load(self, fraction: float) -> None:
        """The injected volume to reach: `fraction` of the total."""
        self.constraint.target = fraction * self.total_volume

    def solve(self, max_iterations: int | None = None, secant: bool = False) -> SolveResult:
        return self.bordered.solve(max_iterations, secant)

    def commit(self) -> None:
        if math.isnan(self.initial_compliance):
            self.initial_compliance = self.compliance
        growth = self.compliance_growth
        if self.mechanism is None and growth > self.mechanism_growth:
            self.mechanism = {"volume": self.constraint.target, "pressure": float(self.pressure.value),
                              "compliance_growth": growth}

    def destroy(self) -> None:
        self.bordered.destroy()
