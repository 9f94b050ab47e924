"""Injection (fluid volume) control of pressurised cracks: the pressure becomes an unknown.

Under pressure control a pressurised crack that softens through its tips has no equilibrium beyond
the breakdown pressure: the fluid pressure must drop while the crack grows. Injecting a prescribed
volume of incompressible fluid instead (no leak-off, one pressure in every connected crack, the
opening volume V = bᵀu being linear in u) turns the problem into

    R(u) − p b = 0,      bᵀu = V,      b = ∂V/∂u = ∫ (A_c/|T|) · pressurised · δg dx,

whose bordered Newton step needs two solves with the same tangent K per iteration:

    K z₁ = R,   K z₂ = b,   Δp = (V − bᵀu + bᵀz₁) / bᵀz₂,   Δu = −z₁ + Δp z₂.

bᵀz₂ = bᵀK⁻¹b, the injection compliance dV/dp along the path, is finite and non-zero past the
pressure peak (negative where the pressure falls as the volume grows, the branch pressure control
cannot follow) and vanishes only at a volume turning point. `VolumeControl` has the `NewtonSolver`
interface the load stepper uses (`u`, `solve`, `force_scale`) plus the step hooks that keep the
pressure with the rest of the state.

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
        self.compliance = math.nan           # bᵀK⁻¹b [m³/Pa] at the last iterate before convergence
        self.initial_compliance = math.nan   # ... of the first committed state
        self.mechanism_growth = mechanism_growth
        self.mechanism: dict | None = None
        v = ufl.TestFunction(self.u.function_space)
        self.L_volume = compat.form(ufl.derivative(volume, self.u, v))
        self.load = compat.create_vector(self.L_volume)          # b with zero Dirichlet rows: K z₂ = b
        self.load_full = self.load.duplicate()                    # b: the volume's gradient, bᵀu = V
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
    def compliance_growth(self) -> float:
        """|bᵀK⁻¹b| as a multiple of the first committed state's."""
        return abs(self.compliance / self.initial_compliance)

    def state(self) -> dict:
        """What a checkpoint keeps besides the fields: the pressure, the reference compliance, the flag."""
        return {"pressure": float(self.pressure.value), "initial_compliance": float(self.initial_compliance),
                "mechanism": self.mechanism}

    def restore_state(self, state: dict) -> None:
        """The inverse of `state`, committed."""
        self.pressure.value = self.committed_pressure = state["pressure"]
        self.initial_compliance, self.mechanism = state["initial_compliance"], state["mechanism"]

    def set_load(self, fraction: float) -> None:
        """The injected volume to reach: `fraction` of the total."""
        self.target = fraction * self.total_volume

    def _assemble_load(self) -> None:
        """b = ∂V/∂u, whole and with zero Dirichlet rows (a prescribed displacement has no increment)."""
        with self.load.localForm() as local:
            local.set(0.0)
        compat.assemble_vector(self.load, self.L_volume)
        self.load.copy(self.load_full)
        compat.zero_dirichlet_rows(self.load, self.newton.bcs)

    def solve(self, max_iterations: int | None = None, secant: bool = False) -> SolveResult:
        """Bordered Newton (full steps) from the current (u, p); on return they hold the last iterate.

        Converged when ‖R‖ ≤ max(rtol ‖p b‖, atol, the round-off floor of the force scale): the
        equilibrium residual relative to the fluid load (the constraint, linear, holds after every
        update). The force scale grows only with converged pressures: a wild iterate of a failed
        solve must not loosen the floor of later ones."""
        n, o = self.newton, self.options
        max_iterations = max_iterations or o.max_iterations
        x = compat.petsc_vec(self.u)
        A, R = n.A, n.b
        a = n.a_secant if secant and n.has_secant else n.a
        self._assemble_load()
        b_norm = self.load.norm()
        p = float(self.pressure.value)
        iterations = linear = 0
        reason, ksp_reason, at_floor, previous = _REASON.ITERATING, 0, False, math.inf
        while True:
            compat.assemble_residual(R, n.L, n.a, n.bcs, x)
            norm = R.norm()
            load_norm = abs(p) * b_norm
            if not math.isfinite(norm):
                reason = _REASON.DIVERGED_FNORM_NAN
                break
            # as NewtonSolver: a residual that stops falling at the round-off floor of an ill-conditioned
            # system (stiff penalties beside near-void cut cells) has converged
            at_floor = iterations > 1 and norm >= previous and norm <= o.floor_scale * n.force_scale
            if at_floor or (iterations > 0 and
                            norm <= max(o.rtol * load_norm, o.atol, o.atol_scale * n.force_scale)):
                reason = _REASON.CONVERGED_FNORM_ABS if at_floor else _REASON.CONVERGED_FNORM_RELATIVE
                n.force_scale = max(n.force_scale, load_norm)
                break
            previous = norm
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
            if not abs(self.compliance) > 1e-14 * b_norm * self.z2.norm():   # also catches NaN
                reason = _REASON.DIVERGED_LINEAR_SOLVE
                break
            dp = (self.target - self.load_full.dot(x) + self.load_full.dot(self.z1)) / self.compliance
            x.axpy(-1.0, self.z1)
            x.axpy(dp, self.z2)
            self.u.x.scatter_forward()
            p += dp
            self.pressure.value = p
            iterations += 1
        return SolveResult(converged=reason > 0, at_floor=at_floor, reason=int(reason), iterations=iterations,
                           linear_iterations=linear, ksp_reason=ksp_reason, residual_norm=float(norm))

    def destroy(self) -> None:
        for obj in (self.ksp, self.load, self.load_full, self.z1, self.z2):
            obj.destroy()
        self.newton.destroy()

    # StepHooks: the pressure is part of the state the stepper commits and restores ----------------
    def accept(self) -> tuple[bool, str]:
        return True, ""

    def commit(self) -> None:
        self.committed_pressure = float(self.pressure.value)
        if math.isnan(self.initial_compliance):
            self.initial_compliance = self.compliance
        growth = self.compliance_growth
        if self.mechanism is None and growth > self.mechanism_growth:
            self.mechanism = {"volume": self.target, "pressure": self.committed_pressure,
                              "compliance_growth": growth}

    def restore(self) -> None:
        self.pressure.value = self.committed_pressure

    def post_step(self) -> int:
        return 0

    def force(self) -> int:
        return 0
