"""Newton solvers for F(u) = 0 on a DOLFINx Function, and the protocol the load stepper drives.

`NewtonSolver` is a thin, explicit SNES wrapper: callbacks have DOLFINx 0.10's `NonlinearProblem`
shape (`F(snes, x, b)`, `J(snes, x, A, P)`), each problem has its own PETSc options prefix, and the
Jacobian defaults to `ufl.derivative` of the residual (the consistent tangent). Its assembly is public
(`assemble_residual`, `assemble_internal_force`, `assemble_tangent`, `create_ksp`), so solvers that add
unknowns (`rockfrac_fx.bordered`) are built on it rather than on its internals. Forms that read fields
evaluated from u outside them (`CellFields`: a law's stress and tangent per cell) have them refreshed
by every one of these assemblies, the SNES callbacks' included. Linear solvers:

- ``"auto"`` (the default): ``"lu"`` below AUTO_DOFS unknowns, ``"gmres"`` above, and a solve whose
  first Krylov solve fails (the tangent of its start, ill conditioned beside near-void cut cells) is
  redone with ``"lu"``; a Krylov failure at a later iterate fails the solve, for the stepper to cut
  back (`NewtonSolver.solve_with_fallback`; docs/linear_solvers.md measures where the two cross);
- ``"lu"``: MUMPS direct solve, robust for indefinite softening tangents and small meshes. On several
  ranks every rank factorises the whole matrix sequentially (PETSc's redundant preconditioner):
  MUMPS's own parallel factorisation assigns work to processes by their load at run time, so two runs
  of the same problem differ at round-off, and after a cut that can change the step sequence
  (docs/design.md §7);
- ``"cg"``: CG + GAMG with the rigid-body near-nullspace, for symmetric positive definite tangents;
- ``"gmres"``: GMRES + GAMG, for the indefinite tangents past the peak of a softening law.
"""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
import ufl
from dolfinx import fem
from petsc4py import PETSc

from rockfrac_fx import compat
from rockfrac_fx.form_matrix import FormMatrix
from rockfrac_fx.state import State
from rockfrac_fx.validate import check_choice, check_finite_range, check_int_range

LINEAR_SOLVERS = ("auto", "lu", "cg", "gmres")
AUTO_DOFS = 20_000     # "auto": MUMPS below this many unknowns, GMRES + GAMG above
LINE_SEARCHES = ("bt", "cp", "l2", "basic")
MAX_PC_LAG = 1000      # a lag this long sets the preconditioner up once per solve
MAX_STALL_WINDOW = 15  # 2 × 15 = 30, the default Newton iteration limit
MAX_FORCING = 1e-2     # the loosest relative tolerance of an inexact Newton correction's Krylov solve
_prefix_counter = itertools.count()


@dataclass(frozen=True)
class SolverOptions:
    """Newton and linear-solver settings: every one trades speed for accuracy or robustness."""

    linear_solver: str = "auto"
    rtol: float = 1e-9          # Newton relative residual tolerance
    atol: float = 0.0           # Newton absolute residual tolerance [force]; never below the
    #                             round-off floor atol_scale × (largest initial residual seen so far)
    atol_scale: float = 1e-12
    floor_scale: float = 1e-7   # a stalled line search below floor_scale × force scale counts as converged
    stol: float = 0.0           # step tolerance (0: off, so convergence is decided by the residual)
    max_iterations: int = 30
    ksp_rtol: float = 1e-10
    # Krylov solves of a bordered Newton's correction (K z = −r) to the relative tolerance
    # max(ksp_rtol, min(MAX_FORCING, forcing × the Newton target / ‖r‖)): its linear error is then at
    # most `forcing` of what the iteration must reach (an inexact Newton method); the path tangent
    # (K z = q) is solved to ksp_rtol always. 0: every solve to ksp_rtol.
    forcing: float = 0.1
    # under dissipation control a bordered Newton solve stops as stalled (DIVERGED_LOCAL_MIN) once, from
    # iteration 2w on, its merit (the line search's) has not halved over the last w iterations: past
    # the peak such solves ran on to max_iterations and failed (docs/performance.md, "Stalled bordered
    # solves"). 0: off
    stall_window: int = 4
    line_search: str = "bt"     # PETSc SNES line search: bt, basic, l2, cp
    # Krylov solvers: set the GAMG preconditioner up at iterations 0, k, 2k, ... of a solve and reuse it
    # in between (1: every iteration; the default MAX_PC_LAG: once per solve). The Krylov solve is
    # still of the current tangent to ksp_rtol, so the Newton iterates do not change beyond that
    # tolerance; only the Krylov iterations may grow (measured: they do not, docs/pc_lag.md). MUMPS
    # refactorises every iteration whatever this is: a kept factor is modified Newton, which does not
    # converge once the softening starts (docs/mumps_options.md).
    preconditioner_lag: int = MAX_PC_LAG

    def __post_init__(self):
        check_choice("linear_solver", self.linear_solver, LINEAR_SOLVERS)
        check_choice("line_search", self.line_search, LINE_SEARCHES)
        check_int_range("preconditioner_lag", self.preconditioner_lag, 1, MAX_PC_LAG)
        check_finite_range("forcing", self.forcing, low=0.0, high=1.0)
        check_int_range("stall_window", self.stall_window, 0, MAX_STALL_WINDOW)


@dataclass(frozen=True)
class SolveResult:
    converged: bool
    at_floor: bool               # accepted: the residual stalled at the round-off floor
    reason: int                  # PETSc SNESConvergedReason (> 0 converged)
    iterations: int
    linear_iterations: int
    ksp_reason: int
    residual_norm: float
    direct_retry: bool = False   # redone from its start with MUMPS: its first Krylov solve had failed

    @property
    def reason_name(self) -> str:
        return _reason_name(PETSc.SNES.ConvergedReason, self.reason)

    @property
    def ksp_reason_name(self) -> str:
        return _reason_name(PETSc.KSP.ConvergedReason, self.ksp_reason)


def _reason_name(enum, value: int) -> str:
    for name in dir(enum):
        if not name.startswith("_") and getattr(enum, name) == value:   # local: enum lookup by value
            return name
    return str(value)


class CellFields(Protocol):
    """Coefficients of a solver's residual and tangent forms that are functions of u evaluated outside
    the forms (`rockfrac_fx.materials.cell_stress.CellStress`). They are no state: the solver refreshes
    them at the current u before every assembly of a form that reads them. Updates are local (no
    communication) and cover ghost cells."""

    def update_stress(self) -> None:
        """The fields the residual form reads."""

    def update_tangent(self, cells: np.ndarray | None = None) -> None:
        """The fields the tangent form reads, on the local `cells` (None: all)."""


class NoFields:
    """`CellFields` of forms that read none: nothing to refresh."""

    def update_stress(self) -> None:
        pass

    def update_tangent(self, cells: np.ndarray | None = None) -> None:
        pass


def _refresh_nothing() -> None:
    pass


@dataclass(frozen=True)
class TangentForm:
    """A UFL tangent form and the refresh of the fields it reads, which whoever assembles it calls at
    the current u first (a form that reads none: nothing to refresh)."""

    form: ufl.Form
    refresh: Callable[[], None] = _refresh_nothing


def constrained_cells(space: fem.FunctionSpace, bcs: list[fem.DirichletBC]) -> np.ndarray:
    """Local cells (ghosts included) with a dof of `bcs`: the cells the lifting of the Dirichlet values
    integrates the tangent on."""
    blocks, bs = compat.cell_dofs(space)
    imap = space.dofmap.index_map
    marked = np.zeros(imap.size_local + imap.num_ghosts, dtype=bool)
    marked[compat.dirichlet_dofs(bcs) // bs] = True
    return np.flatnonzero(marked[blocks].any(axis=1)).astype(np.int32)


class Solver(Protocol):
    """What the load stepper drives: Newton from the current state, at the load (or constraint) the
    caller has set. Collective; on return the state holds the last iterate, converged or not."""

    def solve(self, max_iterations: int | None = None, secant: bool = False) -> SolveResult:
        """max_iterations and secant (iterate on the secant operator, full steps) apply to this solve."""


class NewtonSolver:
    """Newton/SNES for residual `F` (a UFL form linear in the test function) in the unknown `u`.

    Stateful (`rockfrac_fx.state`): its force scale, the largest initial residual seen, sets the
    round-off floor of the absolute tolerance, so a restarted run must get it back."""

    key = "solver"

    def __init__(
        self,
        F: ufl.Form,
        u: fem.Function,
        bcs: list[fem.DirichletBC],
        options: SolverOptions | None = None,
        J: ufl.Form | None = None,
        prefix: str | None = None,
        J_secant: ufl.Form | None = None,
        fields: CellFields | None = None,
    ):
        """J defaults to the consistent tangent ufl.derivative(F); J_secant, if given, is a secant
        operator `solve(secant=True)` uses instead (slower, but robust where J is indefinite); `fields`:
        what F and J read besides u (default: nothing), refreshed before each assembly (J_secant reads
        none of them)."""
        self.u = u
        self.bcs = bcs
        self.fields = fields or NoFields()
        self._lifted = constrained_cells(u.function_space, bcs)
        self.options = options or SolverOptions()
        if J is None:
            J = ufl.derivative(F, u, ufl.TrialFunction(u.function_space))
        self.L = compat.form(F)
        self.a = compat.form(J)
        self.a_secant = compat.form(J_secant) if J_secant is not None else None
        self._use_secant = False
        self.matrix = FormMatrix(self.a, bcs)
        self.A = self.matrix.mat
        self.b = compat.create_vector(self.L)
        self.x = compat.petsc_vec(u).duplicate()
        self.prefix = prefix or f"rockfrac_{next(_prefix_counter)}_"
        self.force_scale = 0.0
        self.linear = self._resolve(self.options.linear_solver)
        if self.linear != "lu":
            self.A.setNearNullSpace(compat.rigid_body_modes(u.function_space))
        self._set_options(self.linear)
        self.snes = self._create_snes()
        self.fallbacks = 0           # solves redone with MUMPS after their first Krylov solve failed

    def _resolve(self, kind: str) -> str:
        """The linear solver a choice stands for on this problem ("auto": by the number of unknowns)."""
        if kind != "auto":
            return kind
        imap = self.u.function_space.dofmap.index_map
        size = imap.size_global * self.u.function_space.dofmap.index_map_bs
        return "lu" if size < AUTO_DOFS else "gmres"

    def _set_options(self, linear: str) -> None:
        o = self.options
        settings = {
            "snes_type": "newtonls",
            "snes_linesearch_type": o.line_search,
            "snes_rtol": o.rtol,
            "snes_atol": o.atol,
            "snes_stol": o.stol,
            "snes_max_it": o.max_iterations,
            "snes_error_if_not_converged": False,
            "ksp_error_if_not_converged": False,
            "snes_lag_preconditioner": self.preconditioner_lag(linear),
        }
        if linear == "lu":
            if self.comm.size > 1:   # reproducible: one sequential factorisation of the whole matrix per rank
                settings |= {"ksp_type": "preonly", "pc_type": "redundant", "redundant_pc_type": "lu",
                             "redundant_pc_factor_mat_solver_type": "mumps"}
            else:
                settings |= {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}
        else:
            settings |= {
                "ksp_type": linear, "ksp_rtol": o.ksp_rtol, "ksp_atol": 0.0, "ksp_max_it": 2000,
                "ksp_norm_type": "unpreconditioned", "pc_type": "gamg", "mg_levels_ksp_type": "chebyshev",
                "mg_levels_pc_type": "jacobi", "pc_gamg_coarse_eq_limit": 1000,
            }
            if linear == "gmres":
                settings |= {"ksp_gmres_restart": 200}
        opts = PETSc.Options()
        for key, value in settings.items():
            opts.setValue(self.prefix + key, value)

    def preconditioner_lag(self, linear: str | None = None) -> int:
        """Newton iterations a preconditioner serves in a solve with `linear` (default: the current
        linear solver): `SolverOptions.preconditioner_lag` for Krylov, 1 for MUMPS."""
        return 1 if (linear or self.linear) == "lu" else self.options.preconditioner_lag

    def _create_snes(self) -> PETSc.SNES:
        snes = PETSc.SNES().create(self.comm)
        snes.setOptionsPrefix(self.prefix)
        snes.setMonitor(self._monitor)
        snes.setFunction(self._residual, self.b)
        snes.setJacobian(self._jacobian, self.A, self.A)
        snes.setFromOptions()
        snes.getKSP().setFromOptions()
        return snes

    @property
    def comm(self):
        return self.u.function_space.mesh.comm

    # public assembly: what bordered solvers build on -----------------------------------------------
    def assemble_residual(self, b: PETSc.Vec, x: PETSc.Vec | None = None) -> None:
        """The Newton residual at `x` (default: u's vector, which must then be current) into b, with the
        Dirichlet rows x − g. The residual form is evaluated at u, and so is the tangent its lifting of
        the Dirichlet values integrates (on the constrained cells: their tangent fields are refreshed)."""
        self.fields.update_stress()
        self.fields.update_tangent(self._lifted)
        compat.assemble_residual(b, self.L, self.a, self.bcs, compat.petsc_vec(self.u) if x is None else x)

    def assemble_internal_force(self, f: PETSc.Vec) -> None:
        """F(u; φ_i) for every dof i, Dirichlet rows included (the reactions there): no conditions."""
        with f.localForm() as local:
            local.set(0.0)
        self.fields.update_stress()
        compat.assemble_vector(f, self.L)

    def assemble_tangent(self, secant: bool = False) -> None:
        """The tangent at the current u (or the secant operator) into `A`, Dirichlet rows and columns
        the identity."""
        form = self.tangent_form(secant)
        if form is self.a:
            self.fields.update_tangent()
        self.matrix.assemble(form)

    def tangent_form(self, secant: bool = False) -> fem.Form:
        return self.a_secant if secant and self.has_secant else self.a

    def create_ksp(self) -> PETSc.KSP:
        """A linear solver configured like the one inside SNES (same options prefix; call its
        setFromOptions again to follow a fallback, `use_linear`)."""
        ksp = PETSc.KSP().create(self.comm)
        ksp.setOptionsPrefix(self.prefix)
        ksp.setFromOptions()
        return ksp

    def use_linear(self, linear: str) -> None:
        """Switch the linear solver of this problem's prefix (the SNES's KSP follows at once)."""
        if linear != self.linear:
            self.linear = linear
            self._set_options(linear)
            self.snes.setFromOptions()
            self.snes.getKSP().setFromOptions()

    @contextlib.contextmanager
    def direct(self) -> Iterator[None]:
        """MUMPS for the solves inside the block (the fallback of "auto"), then the chosen solver."""
        chosen = self.linear
        self.fallbacks += 1
        self.use_linear("lu")
        try:
            yield
        finally:
            self.use_linear(chosen)

    @property
    def falls_back(self) -> bool:
        """Whether a solve whose first Krylov solve fails is redone with MUMPS ("auto" above AUTO_DOFS;
        `solve_with_fallback`)."""
        return self.options.linear_solver == "auto" and self._resolve("auto") != "lu"

    def solve_with_fallback(self, attempt: Callable[[], SolveResult],
                            restore: Callable[[], None] | None = None) -> SolveResult:
        """`attempt()`, a Newton solve from the current state with this problem's linear solver; where
        it falls back ("auto") and the Krylov solve of its first iteration failed, u back at its start
        (and `restore()`: what else the attempt moved, e.g. a bordered solve's load) and `attempt()`
        again with MUMPS: the start's own tangent defeats GAMG, and no step size changes that. A Krylov
        failure at a later iterate is returned as it is: that iterate has left the start's
        neighbourhood, and a smaller step (the stepper's cut-back) is the cheaper remedy: on case 1's
        paper mesh the MUMPS redos of such solves ran to the iteration limit without converging, at
        twice the cost (docs/performance.md)."""
        if not self.falls_back:
            return attempt()
        start = compat.petsc_vec(self.u).copy()
        try:
            result = attempt()
            if not (result.ksp_reason < 0 and result.iterations == 0):
                return result
            start.copy(compat.petsc_vec(self.u))
            self.u.x.scatter_forward()
            if restore is not None:
                restore()
            with self.direct():
                return replace(attempt(), direct_retry=True)
        finally:
            start.destroy()

    def observe_force(self, norm: float) -> None:
        """Raise the force scale (the round-off floor of the absolute tolerance) to `norm`."""
        if norm > self.force_scale:
            self.force_scale = norm
            self.snes.setTolerances(atol=self.atol)

    def state(self) -> State:
        return State(values={"force_scale": float(self.force_scale)})

    def restore_state(self, state: State) -> None:
        self.force_scale = float(state.values["force_scale"])
        self.snes.setTolerances(atol=self.atol)

    @property
    def atol(self) -> float:
        """The absolute residual tolerance: the option, never below the round-off floor of the force
        scale."""
        return max(self.options.atol, self.options.atol_scale * self.force_scale)

    # SNES callbacks --------------------------------------------------------------------------------
    def _monitor(self, snes: PETSc.SNES, iteration: int, norm: float) -> None:
        """Keep the absolute tolerance at the round-off floor of the problem's force scale: a re-solve
        after a small change starts from a tiny residual that rtol alone could never reduce."""
        if iteration == 0:
            self.observe_force(norm)

    def _residual(self, snes: PETSc.SNES, x: PETSc.Vec, b: PETSc.Vec) -> None:
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        x.copy(compat.petsc_vec(self.u))
        self.u.x.scatter_forward()
        self.assemble_residual(b, x)

    def _jacobian(self, snes: PETSc.SNES, x: PETSc.Vec, A: PETSc.Mat, P: PETSc.Mat) -> None:
        """At the x of the last residual evaluation (newtonls), which u holds."""
        self.assemble_tangent(self._use_secant)

    def _set_line_search(self, kind: str) -> None:
        PETSc.Options().setValue(self.prefix + "snes_linesearch_type", kind)
        self.snes.setFromOptions()

    @property
    def has_secant(self) -> bool:
        return self.a_secant is not None

    def solve(self, max_iterations: int | None = None, secant: bool = False) -> SolveResult:
        """Newton from the current `u`; on return `u` holds the last iterate (converged or not).

        max_iterations and secant apply to this solve only (the stepper's last-resort jump). Secant
        iterations take full steps (line search "basic"): a fixed-point iteration on the secant
        stiffness, which finds the post-snap-back equilibrium where damped Newton stalls. With "auto",
        `solve_with_fallback`."""
        return self.solve_with_fallback(lambda: self._solve(max_iterations, secant))

    def _solve(self, max_iterations: int | None, secant: bool) -> SolveResult:
        compat.petsc_vec(self.u).copy(self.x)
        self._use_secant = secant and self.has_secant
        if self._use_secant:
            self._set_line_search("basic")
        # after any setFromOptions: this solve's iteration limit and the round-off-floor atol
        self.snes.setTolerances(max_it=max_iterations or self.options.max_iterations, atol=self.atol)
        try:
            self.snes.solve(None, self.x)
        finally:
            if self._use_secant:
                self._set_line_search(self.options.line_search)
                self.snes.setTolerances(max_it=self.options.max_iterations, atol=self.atol)
            self._use_secant = False
        self.x.copy(compat.petsc_vec(self.u))
        self.u.x.scatter_forward()
        ksp = self.snes.getKSP()
        reason = int(self.snes.getConvergedReason())
        norm = float(self.snes.getFunctionNorm())
        # A line search that cannot reduce a residual already at the round-off floor of an
        # ill-conditioned system (stiff contact penalties beside near-void cut cells) has converged.
        at_floor = (reason == PETSc.SNES.ConvergedReason.DIVERGED_LINE_SEARCH
                    and norm <= self.options.floor_scale * self.force_scale)
        return SolveResult(
            converged=reason > 0 or at_floor,
            at_floor=at_floor,
            reason=reason,
            iterations=int(self.snes.getIterationNumber()),
            linear_iterations=int(self.snes.getLinearSolveIterations()),
            ksp_reason=int(ksp.getConvergedReason()),
            residual_norm=norm,
        )

    def residual_norm(self) -> float:
        """‖F(u)‖ at the current `u` (Dirichlet rows included)."""
        self.assemble_residual(self.b)
        return float(self.b.norm())

    def destroy(self) -> None:
        for obj in (self.snes, self.A, self.b, self.x):
            obj.destroy()
