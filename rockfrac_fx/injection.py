"""Injection (fluid volume) control of pressurised cracks: the pressure becomes an unknown.

Under pressure control a pressurised crack that softens through its tips has no equilibrium beyond
the breakdown pressure: the fluid pressure must drop while the crack grows. Injecting a prescribed
volume of incompressible fluid instead (no leak-off, one pressure in every connected crack, the
opening volume V = bᵀu being linear in u) turns the problem into

    R(u) − p b = 0,      bᵀu = V,      b = ∂V/∂u = ∫ (A_c/|T|) · pressurised · δg dx,

whose bordered Newton step needs two solves with the same tangent K per iteration:

    K z₁ = R,   K z₂ = b,   Δp = (V − bᵀu + bᵀz₁) / bᵀz₂,   Δu = −z₁ + Δp z₂.

bᵀz₂ = bᵀK⁻¹b, the injection compliance dV/dp, stays positive on a snap-back in pressure, where
pressure control fails: that is the branch this control follows. `VolumeControl` has the
`NewtonSolver` interface the load stepper uses (`u`, `solve`, `force_scale`) plus the step hooks that
keep the pressure with the rest of the state.

A compliance far above the elastic one is no crack: a penny crack's is 16(1 − ν²)a³/(3E) (Sneddon),
so `mechanism_growth` = 1e3 times the first step's means a tenfold radius, more than any flaw of a few
cells can reach inside its block. It flags a near-zero-stiffness mode of the cut cells (their bulk is
a residual; a band of them around a vertex or a floating piece opens almost for free): the first
committed state beyond it is kept in `mechanism` (volume, pressure, growth), and the pressure after it
is not physical.
"""

from __future__ import annotations

import math

import ufl
from dolfinx import fem
from petsc4py import PETSc

from rockfrac_fx import compat
from rockfrac_fx.solver import NewtonSolver, SolveResult

_REASON = PETSc.SNES.ConvergedReason


class VolumeControl:
    """Newton for R(u) − p b = 0 with the injected volume bᵀu = fraction × `total_volume` [m³].

    `newton` supplies the residual and tangent forms (the pressure term in its residual uses the
    constant `pressure`, which this solver owns from now on), the Dirichlet conditions and the linear
    solver settings (its options prefix). `volume` is the UFL form of the pressurised opening volume,
    linear in `newton.u`; its derivative is b, re-assembled every solve (the pressurised set grows).
    """

    def __init__(self, newton: NewtonSolver, pressure: fem.Constant, volume: ufl.Form, total_volume: float,
                 mechanism_growth: float = 1e3):
        self.newton = newton
        self.u = newton.u
        self.options = newton.options
        self.pressure = pressure
        self.total_volume = total_volume
        self.target = 0.0
        self.committed_pressure = float(pressure.value)
        self.compliance = math.nan           # bᵀK⁻¹b [m³/Pa] of the last iteration
        self.initial_compliance = math.nan   # ... of the first committed state
        self.mechanism_growth = mechanism_growth
        self.mechanism: dict | None = None
        v = ufl.TestFunction(self.u.function_space)
        self.L_volume = compat.form(ufl.derivative(volume, self.u, v))
        self.volume = compat.form(volume)
        self.load = compat.create_vector(self.L_volume)
        self.z1, self.z2 = self.load.duplicate(), self.load.duplicate()
        self.ksp = PETSc.KSP().create(self.u.function_space.mesh.comm)
        self.ksp.setOptionsPrefix(newton.prefix)
        self.ksp.setFromOptions()

    @property
    def force_scale(self) -> float:
        return self.newton.force_scale

    def set_force_scale(self, value: float) -> None:
        self.newton.set_force_scale(value)

    @property
    def has_secant(self) -> bool:
        return self.newton.has_secant

    def set_load(self, fraction: float) -> None:
        """The injected volume to reach: `fraction` of the total."""
        self.target = fraction * self.total_volume

    def injected_volume(self) -> float:
        """bᵀu: the opening volume of the pressurised cracks in the current state."""
        return compat.assemble_scalar(self.volume, self.u.function_space.mesh.comm)

    def _assemble_load(self) -> None:
        """b = ∂V/∂u with zero Dirichlet rows (prescribed displacements do not take fluid)."""
        with self.load.localForm() as local:
            local.set(0.0)
        compat.assemble_vector(self.load, self.L_volume)
        compat.zero_dirichlet_rows(self.load, self.newton.bcs)

    def solve(self, max_iterations: int | None = None, secant: bool = False) -> SolveResult:
        """Bordered Newton (full steps) from the current (u, p); on return they hold the last iterate.

        Converged when ‖R‖ ≤ max(rtol ‖p b‖, the round-off floor of the force scale): the equilibrium
        residual relative to the fluid load (the constraint, linear, holds after every update)."""
        n, o = self.newton, self.options
        max_iterations = max_iterations or o.max_iterations
        x = compat.petsc_vec(self.u)
        A, R = n.A, n.b
        a = n.a_secant if secant and n.has_secant else n.a
        self._assemble_load()
        b_norm = self.load.norm()
        p = float(self.pressure.value)
        iterations = linear = 0
        reason, ksp_reason = _REASON.ITERATING, 0
        while True:
            compat.assemble_residual(R, n.L, n.a, n.bcs, x)
            norm = R.norm()
            load_norm = abs(p) * b_norm
            n.force_scale = max(n.force_scale, load_norm)
            if not math.isfinite(norm):
                reason = _REASON.DIVERGED_FNORM_NAN
                break
            if iterations > 0 and norm <= max(o.rtol * load_norm, o.atol, o.atol_scale * n.force_scale):
                reason = _REASON.CONVERGED_FNORM_RELATIVE
                break
            if iterations == max_iterations:
                reason = _REASON.DIVERGED_MAX_IT
                break
            compat.assemble_matrix(A, a, n.bcs)
            self.ksp.setOperators(A, A)
            for rhs, z in ((R, self.z1), (self.load, self.z2)):
                self.ksp.solve(rhs, z)
                linear += self.ksp.getIterationNumber()
                ksp_reason = int(self.ksp.getConvergedReason())
                if ksp_reason < 0:
                    break
            if ksp_reason < 0:
                reason = _REASON.DIVERGED_LINEAR_SOLVE
                break
            self.compliance = self.load.dot(self.z2)      # zero only at a volume turning point
            if self.compliance == 0.0 or not math.isfinite(self.compliance):
                reason = _REASON.DIVERGED_LINEAR_SOLVE
                break
            dp = (self.target - self.load.dot(x) + self.load.dot(self.z1)) / self.compliance
            x.axpy(-1.0, self.z1)
            x.axpy(dp, self.z2)
            self.u.x.scatter_forward()
            p += dp
            self.pressure.value = p
            iterations += 1
        return SolveResult(converged=reason > 0, at_floor=False, reason=int(reason), iterations=iterations,
                           linear_iterations=linear, ksp_reason=ksp_reason, residual_norm=float(norm))

    def destroy(self) -> None:
        for obj in (self.ksp, self.load, self.z1, self.z2):
            obj.destroy()

    # StepHooks: the pressure is part of the state the stepper commits and restores ----------------
    def accept(self) -> tuple[bool, str]:
        return True, ""

    def commit(self) -> None:
        self.committed_pressure = float(self.pressure.value)
        if math.isnan(self.initial_compliance):
            self.initial_compliance = self.compliance
        growth = self.compliance / self.initial_compliance
        if self.mechanism is None and growth > self.mechanism_growth:
            self.mechanism = {"volume": self.target, "pressure": self.committed_pressure,
                              "compliance_growth": growth}

    def restore(self) -> None:
        self.pressure.value = self.committed_pressure

    def post_step(self) -> int:
        return 0

    def force(self) -> int:
        return 0
