"""Bordered Newton: a scalar load parameter μ as an extra unknown, fixed by one scalar constraint.

The equilibrium r(u, μ) = 0 on the free dofs is completed by one constraint g(u, μ) = 0. Newton on
the pair needs, per iteration, two solves with the same tangent K (Dirichlet rows the identity):

    K z₁ = −r,    K z₂ = q,    q = −∂r/∂μ on the free rows,
    t = z₂ + d,   d = ∂u/∂μ on the Dirichlet rows (a prescribed displacement that μ scales; else 0),
    Δμ = −(g + g_u·z₁) / (g_u·t + g_μ),    Δu = z₁ + Δμ t.

t is the tangent du/dμ of the path, and g_u·t + g_μ the derivative of the constraint along it: it is
finite where the load turns back (the branch plain load control cannot follow) and vanishes only where
the constraint itself turns.

What μ is and what fixes it are separate, pluggable parts:

- a `LoadParameter`: `DisplacementLoad` (μ = λ, the load fraction that scales the prescribed
  displacements) or `PressureLoad` (μ = p, the fluid pressure on the pressurised cracks);
- a `Constraint`: `VolumeConstraint` (the injected fluid volume, `rockfrac_fx.injection`) or
  `DissipationConstraint` (the energy dissipated in the step, `rockfrac_fx.path`).

Every load parameter has a work-conjugate pair (a, b), force-like and displacement-like, so that the
external work increment is a db: for prescribed displacements (a, b) = (R, λ) with R the reaction
conjugate to λ, for a pressure (a, b) = (p, V) with V the pressurised opening volume. The dissipation
constraint is written with it once for both (docs/design.md, "Path following").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import ufl
from dolfinx import fem
from petsc4py import PETSc

from rockfrac_fx import compat
from rockfrac_fx.loading import BoundaryConditions
from rockfrac_fx.solver import MAX_FORCING, NewtonSolver, SolveResult, TangentForm

_REASON = PETSc.SNES.ConvergedReason


def stalled(merits: Sequence[float], window: int) -> bool:
    """Whether a Newton solve with these merits (one per iterate, the first at its start) has stalled:
    from iterate 2·window on, the last merit is above half the one `window` iterates before; never for
    window 0. A converging Newton solve loses a decade or more per iterate at its end; a stalled one
    is cut back by the stepper, which is cheaper than running it to the iteration limit
    (docs/performance.md, "Stalled bordered solves")."""
    k = len(merits) - 1
    return window > 0 and k >= 2 * window and merits[k] > 0.5 * merits[k - window]


class LoadParameter(Protocol):
    """The scalar μ a bordered Newton solves for, and how the residual and the work depend on it."""

    def get(self) -> float:
        """The current μ."""

    def set(self, value: float) -> None:
        """Make μ the load the residual sees."""

    def begin(self) -> None:
        """Once per solve: assemble what the solve holds fixed (e.g. the pressurised faces' load)."""

    def rate(self, tangent: fem.Form, q: PETSc.Vec) -> PETSc.Vec | None:
        """q = −∂r/∂μ at the current state (zero Dirichlet rows) with the solve's `tangent` form;
        returns d = ∂u/∂μ on the Dirichlet rows, or None where μ prescribes no displacement."""

    def load_norm(self, f: PETSc.Vec) -> float:
        """The size of the load μ applies at the current state (f: the internal force F(u; φ_i) of
        every dof): the scale of the equilibrium residual."""

    def work(self) -> tuple[float, float]:
        """The work-conjugate pair (a, b) at the current state: the external work increment is a db."""

    def work_gradient(self, ga: PETSc.Vec, gb: PETSc.Vec) -> tuple[float, float]:
        """∂a/∂u into ga and ∂b/∂u into gb (every dof), at the current state; returns (∂a/∂μ, ∂b/∂μ)."""

    def residual_work(self) -> float:
        """The load's own term in the residual tested with u, F(u; u), at the current state (after
        `begin`): what separates F(u; u) from twice the stored energy."""


class Constraint(Protocol):
    """g(u, μ) = 0, the equation that fixes μ."""

    def value(self) -> float:
        """g at the current state."""

    def gradient(self, g_u: PETSc.Vec) -> float:
        """∂g/∂u into g_u (every dof); returns ∂g/∂μ."""

    def scale(self) -> float:
        """The magnitude g is measured against: |g| ≤ rtol × scale has converged."""

    def determines(self, derivative: float, g_mu: float) -> bool:
        """Whether g fixes μ near the start of a solve, given dg/dμ along the path and ∂g/∂μ there
        (False: the solve stops, `BorderedNewton.undetermined`)."""


class DisplacementLoad:
    """μ = λ, the load fraction: every driven displacement is λ × its total.

    The reaction conjugate to λ is R = Σ_d total_d F_d = ŵᵀf, ŵ the prescribed displacement at λ = 1
    (zero elsewhere), so that the external work increment is R dλ. R and its gradient
    ∂R/∂u = ∂F(u; ŵ)/∂u are integrated over the cells ŵ touches only (it vanishes elsewhere)."""

    def __init__(self, newton: NewtonSolver, boundary: BoundaryConditions, residual: ufl.Form,
                 test: ufl.Argument):
        if not boundary.driven:
            raise ValueError("DisplacementLoad needs at least one driven displacement")
        self.newton = newton
        self.boundary = boundary
        pattern = boundary.pattern()
        self.pattern = compat.petsc_vec(pattern)                 # ŵ: d = ∂u/∂λ
        self.mask = boundary.pattern(unit=True)                 # 1 on driven dofs
        self._near = ufl.replace(compat.restrict_to_cells(residual, boundary.driven_cells()), {test: pattern})
        self._test = test
        self.R = compat.form(self._near)
        self._gradient: fem.Form | None = None      # compiled on first use: only dissipation control needs it
        self._work = compat.create_vector(newton.L)

    def get(self) -> float:
        return self.boundary.fraction

    def set(self, value: float) -> None:
        self.boundary.set_fraction(value)

    def begin(self) -> None:
        pass

    def rate(self, tangent: fem.Form, q: PETSc.Vec) -> PETSc.Vec:
        """q = −K_fD ŵ_D: the lifting of the prescribed displacement per unit λ."""
        with q.localForm() as local:
            local.set(0.0)
        compat.lift(q, tangent, self.boundary.pattern_bcs)
        compat.zero_dirichlet_rows(q, self.newton.bcs)
        return self.pattern

    def load_norm(self, f: PETSc.Vec) -> float:
        self._work.pointwiseMult(f, compat.petsc_vec(self.mask))
        return float(self._work.norm())

    def reaction(self) -> float:
        """R = F(u; ŵ) [J per unit λ] at the current u."""
        return compat.assemble_scalar(self.R, self.newton.comm)

    def work(self) -> tuple[float, float]:
        return self.reaction(), self.get()

    def work_gradient(self, ga: PETSc.Vec, gb: PETSc.Vec) -> tuple[float, float]:
        if self._gradient is None:
            self._gradient = compat.form(ufl.derivative(self._near, self.newton.u, self._test))
        with ga.localForm() as local:
            local.set(0.0)
        compat.assemble_vector(ga, self._gradient)
        with gb.localForm() as local:
            local.set(0.0)
        return 0.0, 1.0

    def residual_work(self) -> float:
        """0: prescribed displacements enter through the Dirichlet values, not the residual."""
        return 0.0


class PressureLoad:
    """μ = p, the fluid pressure on the pressurised faces (`pressure`, the constant the residual's
    −p b term uses). b = ∂V/∂u, V the pressurised opening volume (linear in u), is re-assembled at the
    start of every solve (the pressurised set grows between solves)."""

    def __init__(self, newton: NewtonSolver, pressure: fem.Constant, volume: ufl.Form):
        self.newton = newton
        self.pressure = pressure
        v = ufl.TestFunction(newton.u.function_space)
        self.L_volume = compat.form(ufl.derivative(volume, newton.u, v))
        self.b = compat.create_vector(self.L_volume)          # b, every dof: V = bᵀu
        self.b_free = self.b.duplicate()                        # b with zero Dirichlet rows
        self.b_free_norm = 0.0

    def get(self) -> float:
        return float(self.pressure.value)

    def set(self, value: float) -> None:
        self.pressure.value = value

    def begin(self) -> None:
        with self.b.localForm() as local:
            local.set(0.0)
        compat.assemble_vector(self.b, self.L_volume)
        self.b.copy(self.b_free)
        compat.zero_dirichlet_rows(self.b_free, self.newton.bcs)
        self.b_free_norm = float(self.b_free.norm())

    def rate(self, tangent: fem.Form, q: PETSc.Vec) -> None:
        self.b_free.copy(q)           # r = F(u) − p b, so −∂r/∂p = b

    def load_norm(self, f: PETSc.Vec) -> float:
        return abs(self.get()) * self.b_free_norm

    def volume(self) -> float:
        """V = bᵀu, the pressurised opening volume at the current u (with this solve's b)."""
        return float(self.b.dot(compat.petsc_vec(self.newton.u)))

    def work(self) -> tuple[float, float]:
        return self.get(), self.volume()

    def work_gradient(self, ga: PETSc.Vec, gb: PETSc.Vec) -> tuple[float, float]:
        with ga.localForm() as local:
            local.set(0.0)
        self.b.copy(gb)
        return 1.0, 0.0

    def residual_work(self) -> float:
        """−p V: the residual's pressure term −p b·v at v = u."""
        return -self.get() * self.volume()


class VolumeConstraint:
    """g = V(u) − V_target: the injected fluid volume (incompressible, no leak-off) fills the cracks."""

    def __init__(self, load: PressureLoad):
        self.load = load
        self.target = 0.0

    def value(self) -> float:
        return self.load.volume() - self.target

    def gradient(self, g_u: PETSc.Vec) -> float:
        self.load.b.copy(g_u)
        return 0.0

    def scale(self) -> float:
        return max(abs(self.target), 1e-300)

    def determines(self, derivative: float, g_mu: float) -> bool:
        return True           # the compliance bᵀK⁻¹b vanishes only at a volume turning point


class DissipationConstraint:
    """g = ½(a₀ b − b₀ a) − Δτ: the energy dissipated since the start of the step is Δτ.

    (a, b) is the load parameter's work-conjugate pair and (a₀, b₀) its value in the last committed
    state (`begin_step`). For elastic-damage unloading (secant: VMIB bonds with their history, the
    damage law, penalty contact) the stored energy is ½ a b, the work of a step is ½(a₀ + a)(b − b₀)
    by the trapezoidal rule, and their difference is the dissipation above (docs/design.md)."""

    def __init__(self, load: LoadParameter, elastic_share: float = 1e-6):
        self.load = load
        self.elastic_share = elastic_share
        self.a0 = self.b0 = 0.0
        self.amount = 0.0
        self._ga = self._gb = None

    def begin_step(self, start: tuple[float, float], amount: float) -> None:
        """The committed state's work pair (a₀, b₀) and the dissipation Δτ to prescribe."""
        self.a0, self.b0 = start
        self.amount = amount

    def dissipated(self) -> float:
        """½(a₀ b − b₀ a) at the current state."""
        a, b = self.load.work()
        return 0.5 * (self.a0 * b - self.b0 * a)

    def value(self) -> float:
        return self.dissipated() - self.amount

    def gradient(self, g_u: PETSc.Vec) -> float:
        if self._ga is None:
            self._ga, self._gb = g_u.duplicate(), g_u.duplicate()
        a_mu, b_mu = self.load.work_gradient(self._ga, self._gb)
        g_u.set(0.0)
        g_u.axpy(0.5 * self.a0, self._gb)
        g_u.axpy(-0.5 * self.b0, self._ga)
        return 0.5 * (self.a0 * b_mu - self.b0 * a_mu)

    def scale(self) -> float:
        """The larger of Δτ and the stored energy ½ a₀ b₀: g is held to the relative accuracy of the
        equilibrium residual, in energy."""
        return max(abs(self.amount), 0.5 * abs(self.a0 * self.b0), 1e-300)

    def determines(self, derivative: float, g_mu: float) -> bool:
        """dg/dμ along the path, `derivative` = ½(a₀ − b₀ da/dμ), over ∂g/∂μ = `g_mu` = ½ a₀ is
        1 − (tangent/secant stiffness of the path): in an elastic state (no bond loading on, every one
        unloaded or intact) it vanishes, the first update has no bound and no dissipation can be
        prescribed there. Refused below `elastic_share` in magnitude, set by the caller: a law whose
        history follows the strain inside the solve is elastic below 1e-6, far above the accuracy of
        the computed path tangent (Krylov rtol 1e-10) and below the share a small process zone has in
        a large body (case 2 at the paper's mesh dissipates at states under 1e-3); a staggered law has
        no such floor (its re-solves after a change are elastic
        but for the change, a few cells' worth). A negative ratio is no objection: past a snap-back's
        turning point the dissipation grows as the load falls."""
        return abs(derivative) >= self.elastic_share * abs(g_mu)


class BorderedNewton:
    """Newton for r(u, μ) = 0, g(u, μ) = 0 (module docstring): two back-solves with one tangent per
    iteration, optionally a backtracking line search. Implements `rockfrac_fx.solver.Solver`.

    tangent: the tangent form to use instead of the Newton solver's (same residual, another
    derivative where the law is not differentiable, e.g. `Material.loading_stress`), refreshed before
    each assembly; compiled at the first solve. max_backtracks: halvings of the line search (0: full
    steps). stall_window: the window of the stall test (`stalled`; 0: off, run to the iteration
    limit)."""

    def __init__(self, newton: NewtonSolver, load: LoadParameter, constraint: Constraint,
                 tangent: TangentForm | None = None, max_backtracks: int = 0, stall_window: int = 0):
        self.newton = newton
        self._tangent_ufl = tangent
        self._tangent: fem.Form | None = None
        self.u = newton.u
        self.options = newton.options
        self.load = load
        self.constraint = constraint
        self.ksp = newton.create_ksp()
        self.f = compat.create_vector(newton.L)
        self.r = self.f.duplicate()
        self.q = self.f.duplicate()
        self.z1, self.z2, self.t, self.g_u = (self.f.duplicate() for _ in range(4))
        self.derivative = math.nan        # g_u·t + g_μ at the last iterate: dg/dμ along the path
        self.undetermined = False         # the last solve stopped at once: g does not fix μ there
        self.max_backtracks = max_backtracks
        self.stall_window = stall_window

    def _assemble_tangent(self, secant: bool) -> fem.Form:
        """The solve's tangent (or the secant operator) at the current state into the Newton solver's
        matrix, Dirichlet rows and columns the identity; returns its form (for the load's rate)."""
        n = self.newton
        if secant or self._tangent_ufl is None:
            n.assemble_tangent(secant)
            return n.tangent_form(secant)
        if self._tangent is None:
            self._tangent = compat.form(self._tangent_ufl.form)
        self._tangent_ufl.refresh()
        n.matrix.assemble(self._tangent)
        return self._tangent

    def _evaluate(self) -> tuple[float, float, float]:
        """(‖r‖, g, the load's norm) at the current state (assembles f and r)."""
        self.newton.assemble_internal_force(self.f)
        self.f.copy(self.r)
        compat.zero_dirichlet_rows(self.r, self.newton.bcs)
        return float(self.r.norm()), self.constraint.value(), self.load.load_norm(self.f)

    def _correction_rtol(self, norm: float, load_norm: float, floor: float) -> float:
        """The Krylov tolerance of the correction K z₁ = −r at residual `norm` (inexact Newton,
        `SolverOptions.forcing`): its linear error at most `forcing` × the Newton target
        max(rtol × load norm, floor), never tighter than ksp_rtol nor looser than MAX_FORCING. Near
        convergence a step then needs a few Krylov iterations instead of ten decades of them; the
        converged state meets the same Newton tolerance."""
        o = self.options
        if o.forcing == 0.0 or not norm > 0.0:
            return o.ksp_rtol
        return min(max(o.ksp_rtol, o.forcing * max(o.rtol * load_norm, floor) / norm), MAX_FORCING)

    def _move(self, x0: PETSc.Vec, mu0: float, dmu: float, alpha: float) -> None:
        """(u, μ) = (u₀, μ₀) + α (z₁ + Δμ t, Δμ), with the Dirichlet values exactly those of μ."""
        x = compat.petsc_vec(self.u)
        x0.copy(x)
        x.axpy(alpha, self.z1)
        x.axpy(alpha * dmu, self.t)
        self.load.set(mu0 + alpha * dmu)
        compat.set_dirichlet_values(x, self.newton.bcs)
        self.u.x.scatter_forward()

    def solve(self, max_iterations: int | None = None, secant: bool = False) -> SolveResult:
        """`_solve`, with the Newton solver's fallback to MUMPS (`NewtonSolver.solve_with_fallback`),
        which restarts from μ at the start too."""
        mu = self.load.get()
        return self.newton.solve_with_fallback(lambda: self._solve(max_iterations, secant),
                                               lambda: self.load.set(mu))

    def _solve(self, max_iterations: int | None, secant: bool) -> SolveResult:
        """Bordered Newton from the current (u, μ); on return they hold the last iterate.

        Converged after at least one update when ‖r‖ ≤ max(rtol × the load's norm, atol, the round-off
        floor of the force scale) and |g| ≤ rtol × the constraint's scale, or when ‖r‖ stalls below the
        floor_scale × force scale (an ill-conditioned system at its round-off floor). The force
        scale grows only with converged load norms: a wild iterate of a failed solve must not loosen
        the floor of later ones. Stopped as DIVERGED_LOCAL_MIN where the merit below has `stalled`
        (`stall_window`). With `max_backtracks` > 0 (and a line search other than "basic"), an
        update that does not reduce the merit ‖r‖/(load norm) + |g|/(constraint scale) is halved, up to
        that many times (the softening tangents of fracture make full Newton steps cycle)."""
        n, o = self.newton, self.options
        max_iterations = max_iterations or o.max_iterations
        self.ksp.setFromOptions()          # the Newton solver's current linear solver
        krylov = self.ksp.getType() != PETSc.KSP.Type.PREONLY
        x = compat.petsc_vec(self.u)
        x0 = x.duplicate()
        A = n.A
        self.load.begin()
        self.undetermined = False
        iterations = linear = 0
        reason, ksp_reason, at_floor, previous = _REASON.ITERATING, 0, False, math.inf
        merits: list[float] = []           # the line search's merit at each iterate (the stall test)
        norm, g, load_norm = self._evaluate()
        while True:
            if not (math.isfinite(norm) and math.isfinite(g)):
                reason = _REASON.DIVERGED_FNORM_NAN
                break
            floor = max(o.atol, o.atol_scale * n.force_scale)
            g_scale = self.constraint.scale()
            g_ok = abs(g) <= o.rtol * g_scale
            at_floor = iterations > 1 and norm >= previous and norm <= o.floor_scale * n.force_scale and g_ok
            if at_floor or (iterations > 0 and norm <= max(o.rtol * load_norm, floor) and g_ok):
                reason = _REASON.CONVERGED_FNORM_ABS if at_floor else _REASON.CONVERGED_FNORM_RELATIVE
                n.observe_force(load_norm)
                break
            previous = norm
            if iterations == max_iterations:
                reason = _REASON.DIVERGED_MAX_IT
                break
            force = max(load_norm, floor)          # 0 only at rest: then full steps
            merit = norm / force + abs(g) / g_scale if force > 0 else math.nan
            merits.append(merit)
            if stalled(merits, self.stall_window):
                reason = _REASON.DIVERGED_LOCAL_MIN
                break
            a = self._assemble_tangent(secant)
            self.ksp.getPC().setReusePreconditioner(iterations % n.preconditioner_lag() != 0)
            self.ksp.setOperators(A, A)
            d = self.load.rate(a, self.q)
            self.r.scale(-1.0)
            inexact = self._correction_rtol(norm, load_norm, floor)
            for rhs, z, rtol, guess in ((self.r, self.z1, inexact, False),
                                        (self.q, self.z2, o.ksp_rtol, krylov and iterations > 0)):
                self.ksp.setTolerances(rtol=rtol)
                self.ksp.setInitialGuessNonzero(guess)   # the tangent of the last iteration
                self.ksp.solve(rhs, z)
                linear += self.ksp.getIterationNumber()
                ksp_reason = int(self.ksp.getConvergedReason())
                if ksp_reason < 0:
                    break
            if ksp_reason < 0:
                reason = _REASON.DIVERGED_LINEAR_SOLVE
                break
            self.z2.copy(self.t)
            if d is not None:
                self.t.axpy(1.0, d)
            g_mu = self.constraint.gradient(self.g_u)
            self.derivative = self.g_u.dot(self.t) + g_mu
            scale = self.g_u.norm() * self.t.norm() + abs(g_mu)
            if not abs(self.derivative) > 1e-14 * scale:      # also catches NaN
                reason = _REASON.DIVERGED_LINEAR_SOLVE
                break
            dmu = -(g + self.g_u.dot(self.z1)) / self.derivative
            if iterations == 0 and not self.constraint.determines(self.derivative, g_mu):
                self.undetermined = True
                reason = _REASON.DIVERGED_INNER      # the constraint does not determine μ here
                break
            x.copy(x0)
            mu0 = self.load.get()
            alpha = 1.0
            for halving in range(self.max_backtracks + 1):   # halving == max: take what it reached
                self._move(x0, mu0, dmu, alpha)
                norm, g, load_norm = self._evaluate()
                if (o.line_search == "basic" or not math.isfinite(merit) or halving >= self.max_backtracks
                        or norm / force + abs(g) / g_scale <= (1 - 1e-4 * alpha) * merit):
                    break
                alpha *= 0.5
            iterations += 1
        x0.destroy()
        return SolveResult(converged=reason > 0, at_floor=at_floor, reason=int(reason), iterations=iterations,
                           linear_iterations=linear, ksp_reason=ksp_reason, residual_norm=float(norm))

    def destroy(self) -> None:
        for obj in (self.ksp, self.f, self.r, self.q, self.z1, self.z2, self.t, self.g_u):
            obj.destroy()
