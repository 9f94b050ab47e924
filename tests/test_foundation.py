"""Solver layer: patch test, one-iteration linear solve, load-stepper cut-back, serial = parallel."""

import numpy as np
import pytest
import ufl
from dolfinx import fem, mesh
from mpi4py import MPI

from rockfrac_fx import compat
from rockfrac_fx.bordered import BorderedNewton
from rockfrac_fx.loading import Displacement, Face, Fixed
from rockfrac_fx.materials.elastic import Elastic, lame, strain, stress
from rockfrac_fx.scene import Scene
from rockfrac_fx.solver import NewtonSolver, SolverOptions
from rockfrac_fx.stepping import LoadStepper, StepperOptions

E, NU = 30.5e9, 0.2


def unit_cube(comm, n=4):
    return mesh.create_unit_cube(comm, n, n, n, cell_type=mesh.CellType.tetrahedron)


@pytest.mark.parametrize("linear_solver", ["lu", "cg"])
def test_patch_test_reproduces_linear_field(comm, linear_solver):
    """u = A x + b on the boundary: P1 reproduces it exactly in the interior (to round-off, 1e-10 rel)
    and Newton needs exactly one iteration because the problem is linear."""
    domain = unit_cube(comm)
    V = compat.vector_space(domain)
    A = np.array([[1.0, 0.3, -0.2], [0.1, -0.5, 0.4], [0.25, 0.2, 0.7]]) * 1e-3
    b = np.array([1e-4, -2e-4, 3e-4])
    exact = fem.Function(V)
    exact.interpolate(lambda x: (A @ x) + b[:, None])
    u = fem.Function(V)
    v = ufl.TestFunction(V)
    F = ufl.inner(stress(strain(u), E, NU), strain(v)) * ufl.dx
    facets = mesh.locate_entities_boundary(domain, 2, lambda x: np.full(x.shape[1], True))
    bc = compat.dirichlet_bc(exact, compat.locate_dofs_topological(V, 2, facets))
    options = SolverOptions(linear_solver=linear_solver, rtol=1e-10, atol=1e-12, ksp_rtol=1e-13)
    result = NewtonSolver(F, u, [bc], options).solve()
    assert result.converged, result.reason_name
    # LU solves the linear system exactly; CG to ksp_rtol = 1e-13 < rtol, so one Newton step suffices.
    assert result.iterations == 1
    error = comm.allreduce(np.abs(u.x.array - exact.x.array).max(), op=MPI.MAX)
    assert error <= 1e-10 * np.abs(A).max()


def stiffening_law(beta):
    """Hyperelastic law σ = λ tr ε I + 2μ (1 + β ε:ε) ε: path-independent, strongly nonlinear for large β."""

    class Stiffening:
        name = "stiffening"

        def build(self, domain, eps, cut_mask=None):
            from rockfrac_fx.materials.base import Material

            lmbda, mu = lame(E, NU)
            sigma = lmbda * ufl.tr(eps) * ufl.Identity(3) + 2 * mu * (1 + beta * ufl.inner(eps, eps)) * eps
            return Material(sigma)

    return Stiffening()


def tension_scene(comm, law, options=None, n=3):
    domain = unit_cube(comm, n)
    fixed = [Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))]
    driven = [Displacement(Face("zmax"), 2, 0.05)]
    return Scene(domain, law, fixed, driven, solver_options=options, name="tension")


def test_stepper_cuts_back_and_recovers(comm):
    """One step of the whole load with Newton limited to 4 iterations diverges; the stepper halves the
    increment until Newton converges and reaches the full load. The final state of a path-independent
    law must equal a reference solved in 64 equal steps (to the Newton tolerance, 1e-8 relative)."""
    law = stiffening_law(beta=4000.0)
    scene = tension_scene(comm, law, SolverOptions(max_iterations=4, rtol=1e-11, atol=1e-6))
    stepper = LoadStepper(scene,
                          StepperOptions(initial_step=1.0, max_step=1.0, min_step=1e-3))
    report = stepper.run()
    assert report.completed, report.failure
    assert report.records[0].cutbacks >= 1
    assert len(report.records) >= 2
    reference = tension_scene(comm, law, SolverOptions(max_iterations=30, rtol=1e-11, atol=1e-6))
    ref = LoadStepper(reference,
                      StepperOptions(initial_step=1 / 64, max_step=1 / 64, growth=1.0)).run()
    assert ref.completed and len(ref.records) == 64
    diff = comm.allreduce(np.abs(scene.u.x.array - reference.u.x.array).max(), op=MPI.MAX)
    assert diff <= 1e-8 * 0.05


def test_stepper_stops_at_min_step_keeping_last_state(comm):
    """Newton limited to 1 iteration never converges a nonlinear step (and the snap-back jump is off):
    the stepper must stop at its minimum step with a report and leave the last converged state (zero
    load, zero displacement)."""
    scene = tension_scene(comm, stiffening_law(beta=4000.0), SolverOptions(max_iterations=1, rtol=1e-12))
    report = LoadStepper(scene,
                         StepperOptions(initial_step=0.5, min_step=0.1, jump_iterations=0)).run()
    assert not report.completed
    assert "minimum step" in report.failure
    assert report.final_fraction == 0.0
    assert comm.allreduce(np.abs(scene.u.x.array).max(), op=MPI.MAX) == 0.0


def test_uniaxial_reaction_matches_closed_form(comm):
    """Rollers on three faces, top pulled by d: uniaxial stress σ_zz = E d / L, so the reaction is
    E d (unit cube). P1 reproduces the homogeneous state exactly: 1e-10 relative."""
    scene = tension_scene(comm, Elastic(E, NU))
    scene.set_load(1.0)
    assert scene.solver.solve().converged
    (reaction,) = scene.reactions()
    assert reaction == pytest.approx(E * 0.05, rel=1e-10)


@pytest.mark.parallel
def test_parallel_answer_equals_serial(comm):
    """The same nonlinear stepped problem on COMM_WORLD and on COMM_SELF (a serial solve on every
    rank) gives the same reaction history to round-off (1e-10 relative; LU and identical steps)."""
    law = stiffening_law(beta=1000.0)
    histories = []
    for c in (comm, MPI.COMM_SELF):
        scene = tension_scene(c, law)
        values = []
        LoadStepper(scene,
                    StepperOptions(initial_step=0.25, max_step=0.25, growth=1.0),
                    on_step=lambda rec, s=scene, out=values: out.append(s.reactions()[0])).run()
        histories.append(np.array(values))
    assert histories[0].shape == (4,)
    np.testing.assert_allclose(histories[0], histories[1], rtol=1e-10)


@pytest.mark.parametrize("line_search", ["bt", "cp"])
def test_line_search_option_reaches_snes_and_solves(comm, line_search):
    """SolverOptions.line_search sets the SNES line search of the solver's prefix (what --line-search
    passes), and either one solves the stiffening problem in one step to the answer of another
    algorithm: 16 load steps of full Newton steps (line search "basic"). The law is hyperelastic and
    convex, so the solution is unique and path-independent (Newton rtol 1e-9 → 1e-7)."""
    from petsc4py import PETSc

    scene = tension_scene(comm, stiffening_law(beta=1000.0), SolverOptions(line_search=line_search))
    prefix = scene.solver.snes.getOptionsPrefix()
    assert PETSc.Options().getString(prefix + "snes_linesearch_type") == line_search
    scene.set_load(1.0)
    assert scene.solver.solve().converged
    reference = tension_scene(comm, stiffening_law(beta=1000.0), SolverOptions(line_search="basic"))
    for k in range(1, 17):
        reference.set_load(k / 16)
        assert reference.solver.solve().converged
    assert scene.reactions()[0] == pytest.approx(reference.reactions()[0], rel=1e-7)


def test_auto_linear_solver_picks_by_size_and_falls_back_to_lu(comm, monkeypatch):
    """"auto" is MUMPS below AUTO_DOFS unknowns and GMRES + GAMG above; a solve whose Krylov iterations
    fail (here: one GMRES iteration allowed) is redone from its start with MUMPS, once, and reaches the
    answer of a plain LU solve (the problem is linear: one Newton iteration each, equal to round-off
    of two direct solves, 1e-10)."""
    from petsc4py import PETSc

    from rockfrac_fx import solver

    small = tension_scene(comm, Elastic(E, NU))
    assert small.newton.linear == "lu"
    monkeypatch.setattr(solver, "AUTO_DOFS", 10)
    large = tension_scene(comm, Elastic(E, NU), SolverOptions(ksp_rtol=1e-14))
    assert large.newton.linear == "gmres" and large.newton.falls_back
    PETSc.Options().setValue(large.newton.prefix + "ksp_max_it", 1)
    large.newton.snes.getKSP().setFromOptions()
    large.set_load(1.0)
    result = large.solver.solve()
    assert result.converged and large.newton.fallbacks == 1 and large.newton.linear == "gmres"
    small.set_load(1.0)
    assert small.solver.solve().converged
    assert large.reactions()[0] == pytest.approx(small.reactions()[0], rel=1e-10)


class KrylovFailsAt:
    """Make the Krylov solve of Newton iteration `iteration` (0: the first) fail: one GMRES iteration
    allowed from there on, against ksp_rtol 1e-14 (a fallback's setFromOptions restores the limit)."""

    def __init__(self, ksp, iteration: int):
        self.ksp, self.iteration, self.solves = ksp, iteration, 0

    def __call__(self, *args) -> None:
        if self.solves == self.iteration:
            self.ksp.setTolerances(max_it=1)
        self.solves += 1


@pytest.mark.parametrize("bordered", [False, True])
@pytest.mark.parametrize("failing", [0, 1])
def test_auto_redoes_with_lu_only_a_solve_whose_first_krylov_solve_fails(comm, monkeypatch, bordered,
                                                                         failing):
    """"auto" redoes a solve with MUMPS where the tangent of its start defeats the Krylov solver, and
    only there: a failure at a later iterate is the solve's failure (DIVERGED_LINEAR_SOLVE at that
    iteration), for the stepper to cut back, with no MUMPS redo. The strongly nonlinear law takes at
    least 3 Newton iterations, so iteration 1 exists; a redo converges to the plain LU answer (Newton
    tolerance rtol 1e-9, so 1e-7 on the reaction), and counts as the solver's one fallback, flagged on
    its result. Both the SNES Newton and the bordered one (constraint λ = 1) follow the rule."""
    from petsc4py import PETSc

    from rockfrac_fx import solver

    monkeypatch.setattr(solver, "AUTO_DOFS", 10)
    scene = tension_scene(comm, stiffening_law(beta=1000.0), SolverOptions(ksp_rtol=1e-14))
    assert scene.newton.linear == "gmres" and scene.newton.falls_back
    if bordered:
        newton = BorderedNewton(scene.newton, scene.path.load, FullLoad(scene.path.load))
        inject = KrylovFailsAt(newton.ksp, failing)
        assemble = newton._assemble_tangent

        def counted(secant):
            inject()
            return assemble(secant)

        monkeypatch.setattr(newton, "_assemble_tangent", counted)
    else:
        scene.set_load(1.0)
        newton = scene.solver
        scene.newton.snes.setMonitor(KrylovFailsAt(scene.newton.snes.getKSP(), failing))
    result = newton.solve()
    reference = tension_scene(comm, stiffening_law(beta=1000.0), SolverOptions(linear_solver="lu"))
    reference.set_load(1.0)
    assert reference.solver.solve().converged
    if failing == 0:
        assert result.converged and result.direct_retry and scene.newton.fallbacks == 1
        assert scene.newton.linear == "gmres"
        assert scene.reactions()[0] == pytest.approx(reference.reactions()[0], rel=1e-7)
    else:
        assert not result.converged and not result.direct_retry and scene.newton.fallbacks == 0
        assert result.reason == PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE
        assert result.ksp_reason < 0 and result.iterations == failing


class FullLoad:
    """The bordered constraint g = μ − 1 (`rockfrac_fx.bordered.Constraint`): the full load."""

    def __init__(self, load):
        self.load = load

    def value(self) -> float:
        return self.load.get() - 1.0

    def gradient(self, g_u) -> float:
        g_u.set(0.0)
        return 1.0

    def scale(self) -> float:
        return 1.0

    def determines(self, derivative: float, g_mu: float) -> bool:
        return True


def test_preconditioner_lag_sets_gamg_up_once_per_solve_and_keeps_the_answer(comm):
    """SolverOptions.preconditioner_lag (--pc-lag) reaches the SNES of a Krylov solver and only there
    (MUMPS would turn into modified Newton). With a lag longer than the solve, GAMG's Galerkin coarse
    operators (PETSc's MatPtAPNumeric event, one per coarse level and set-up) are computed at the
    first of the strongly nonlinear solve's Newton iterations only: a k-th of the count at lag 1. The
    Krylov solves still meet ksp_rtol = 1e-10 of the current tangent, so the answer is the direct
    solve's to the Newton tolerance (rtol 1e-9 → 1e-7)."""
    from petsc4py import PETSc

    PETSc.Log.begin()
    galerkin = PETSc.Log.Event("MatPtAPNumeric")
    counts, reactions = {}, {}
    for lag in (1, 1000):
        scene = tension_scene(comm, stiffening_law(beta=1000.0),
                              SolverOptions(linear_solver="gmres", preconditioner_lag=lag))
        assert PETSc.Options().getInt(scene.newton.prefix + "snes_lag_preconditioner") == lag
        scene.set_load(1.0)
        before = galerkin.getPerfInfo()["count"]
        result = scene.solver.solve()
        assert result.converged and result.iterations >= 3
        counts[lag] = (galerkin.getPerfInfo()["count"] - before, result.iterations)
        reactions[lag] = scene.reactions()[0]
    (lagged, _), (every, iterations) = counts[1000], counts[1]
    assert lagged > 0 and every == iterations * lagged
    assert reactions[1000] == pytest.approx(reactions[1], rel=1e-7)
    # the bordered Newton (dissipation and volume control) follows the same schedule: with the
    # constraint g = λ − 1 it is Newton at the full load, two Krylov solves per iteration
    for lag in (1, 1000):
        scene = tension_scene(comm, stiffening_law(beta=1000.0),
                              SolverOptions(linear_solver="gmres", preconditioner_lag=lag))
        bordered = BorderedNewton(scene.newton, scene.path.load, FullLoad(scene.path.load))
        before = galerkin.getPerfInfo()["count"]
        result = bordered.solve()
        assert result.converged and result.iterations >= 3
        counts[lag] = (galerkin.getPerfInfo()["count"] - before, result.iterations)
        assert scene.load_fraction() == pytest.approx(1.0, rel=1e-12)
        assert scene.reactions()[0] == pytest.approx(reactions[1], rel=1e-7)
    (lagged, _), (every, iterations) = counts[1000], counts[1]
    assert lagged > 0 and every == iterations * lagged
    direct = tension_scene(comm, stiffening_law(beta=1000.0),
                           SolverOptions(linear_solver="lu", preconditioner_lag=1000))
    assert PETSc.Options().getInt(direct.newton.prefix + "snes_lag_preconditioner") == 1
    direct.set_load(1.0)
    assert direct.solver.solve().converged
    assert reactions[1000] == pytest.approx(direct.reactions()[0], rel=1e-7)


@pytest.mark.parallel
def test_direct_solves_are_reproducible(comm):
    """Two runs on the same ranks must take the same steps, so a factorisation of the same assembled
    matrix must give the same solution bit for bit every time. MUMPS's parallel factorisation does not
    (it distributes fronts by the processes' load at run time: seen 3e-17–1e-16 apart between solves
    of one elastic system on 2 ranks); "lu" factorises redundantly, sequential MUMPS on every rank."""
    domain = unit_cube(comm, 12)
    fixed = [Fixed(Face("zmin"), (0, 1, 2))]
    scene = Scene(domain, Elastic(E, NU), fixed, [Displacement(Face("zmax"), 2, 1e-4)],
                  SolverOptions(linear_solver="lu"))
    scene.set_load(1.0)
    newton = scene.newton
    newton.assemble_tangent()
    newton.assemble_residual(newton.b)
    solutions = []
    for _ in range(4):
        ksp = newton.create_ksp()
        ksp.setOperators(newton.A)
        x = newton.b.duplicate()
        ksp.solve(newton.b, x)
        solutions.append(x.getArray().copy())
        ksp.destroy()
        x.destroy()
    assert np.abs(solutions[0]).max() > 0
    for x in solutions[1:]:
        np.testing.assert_array_equal(x, solutions[0])
