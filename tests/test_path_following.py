"""Dissipation-controlled path following (rockfrac_fx.path) on the bar with a weak layer, whose response
snaps back: the traced curve against the closed form of the material-point driver, the dissipated
energy against the layer's and the rest's, displacement control at the turning point, serial = 2
ranks, and the bordered solver's constraint derivative against finite differences."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI
from stepped_runs import on_all_ranks_and_one, stepped

from cases import weak_layer_bar as bar
from rockfrac_fx import compat

BAR = ["--layers", "10", "--rule", "lebedev-14", "--steps", "50"]
BAND = [*BAR, "--fracture-energy", "400"]    # G_f / h = 4000 J/m³, five times the pre-peak density


def history(out: Path) -> list[dict]:
    with open(out / "history.csv", newline="") as f:
        return list(csv.DictReader(f))


def column(rows: list[dict], name: str) -> np.ndarray:
    return np.array([float(r[name]) for r in rows])


def trace(module_tmp, argv: list[str], name: str):
    out = Path(module_tmp) / name
    assert bar.main([*argv, "--out", str(out)]) == 0
    MPI.COMM_WORLD.barrier()
    return out, history(out), json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def traced(module_tmp):
    return trace(module_tmp, BAR, "bar_dissipation")


@pytest.fixture(scope="module")
def closed_form():
    return bar.reference(bar.parser().parse_args(BAR))


@pytest.fixture(scope="module")
def band_traced(module_tmp):
    return trace(module_tmp, BAND, "bar_band")


@pytest.fixture(scope="module")
def band_closed_form():
    return bar.reference(bar.parser().parse_args(BAND))


LAWS = {"paper": ("traced", "closed_form"), "crack band": ("band_traced", "band_closed_form")}


@pytest.mark.parametrize("law", LAWS)
def test_traced_points_lie_on_the_closed_form_through_the_snap_back(law, request):
    """Every converged state (u, F) lies within 1 % of the closed-form curve (distance in units of the
    peak's u and F: the FE bar is exact for uniaxial strain, the curve's sampling and Newton's
    tolerance are far below), the path passes the turning point (the displacement falls over steps
    under dissipation control, the branch load control cannot follow, to within 2 % of the peak's u of
    the closed form's smallest u past the peak: twice the distance allowed) and the run ends separated,
    with the reaction below 1 % of its peak and no step forced through. The last state, the one that
    ends the run, is held to the separation checks only: a last step whose Δτ exceeds what the layer
    has left overshoots past full separation, beyond the closed form's range (whether it does is
    decided at round-off: by how far above the end force the step before it stopped). With the crack
    band the closed form is the band's point law with the element size h = L/N: in uniaxial strain
    every cell opens along the bar, across which each is one layer thick, so the scene's band width
    (the extent along the opening) must be h in every cell."""
    (out, rows, summary), closed_form = (request.getfixturevalue(name) for name in LAWS[law])
    u, force = column(rows, "displacement"), column(rows, "force")
    distances = [closed_form.distance(a, b) for a, b in zip(u[:-1], force[:-1], strict=True)]
    assert max(distances) < 0.01, max(distances)
    k = int(np.argmax(force))
    falling = np.diff(u[k:]) < 0
    assert falling.sum() >= 5                          # steps on the branch where u decreases
    peak = int(np.argmax(closed_form.force))           # ... down to the closed form's turning point
    turning = closed_form.u[peak:].min()
    assert u[k:].min() < turning + 0.02 * closed_form.u[peak]
    assert "dissipation" in {r["control"] for r in rows[k:]}
    assert summary["end"] == "separated" and summary["completed"] and not summary["unstable_steps"]
    assert force[-1] < 0.01 * force.max()


@pytest.mark.parametrize("law", LAWS)
def test_dissipated_energy_is_the_layer_and_rest_energy(law, request):
    """The accumulated dissipation (Σ of the steps' ½(R₀λ − λ₀R)) equals the closed form's
    A (h D_w + (L − h) D_r) at the last state within 2 % (the trapezoidal work of each step; measured
    0.3 % for the paper's law and 0.26 % with the crack band, whose long tail the last steps cross in
    larger strides; with the band stretched from the bonds' peaks, `--band-onset 1`, 1.2 %, and 2.5 %
    without the cap of Δτ at half the stored energy, docs/design.md §8), and it grows monotonically:
    every step dissipates, none restores energy."""
    (_, rows, _), closed_form = (request.getfixturevalue(name) for name in LAWS[law])
    total = column(rows, "dissipation_total")
    expected = closed_form.dissipation_at(float(rows[-1]["force"]))
    assert total[-1] == pytest.approx(expected, rel=0.02)
    assert np.all(column(rows, "dissipation_step") >= -1e-9 * total[-1])


def test_displacement_control_stops_or_jumps_at_the_turning_point(module_tmp, closed_form):
    """Load control on the same bar cannot pass the peak on the curve: either it stops, or it gets
    through only by a step flagged unstable (explicit breaking or a secant jump), and the state after
    that step is off the closed-form curve by more than 5 % (it jumped across the snap-back) or the
    run never passes the peak."""
    out = Path(module_tmp) / "bar_displacement"
    code = bar.main([*BAR, "--control", "displacement", "--out", str(out)])
    MPI.COMM_WORLD.barrier()
    summary = json.loads((out / "summary.json").read_text())
    rows = history(out)
    assert code == 3 or summary["unstable_steps"]
    u, force = column(rows, "displacement"), column(rows, "force")
    assert np.all(np.diff(u) >= 0)                     # load control never walks back down the branch
    for step in summary["unstable_steps"]:             # the state a forced step reached: off the curve
        assert closed_form.distance(u[step - 1], force[step - 1]) > 0.05


@pytest.mark.parallel
@pytest.mark.parametrize("argv", [BAR, BAND], ids=["paper", "crack band"])
def test_parallel_path_equals_serial(comm, argv):
    """The bar on all ranks and on one (`on_all_ranks_and_one`): the same steps and modes, the
    reactions and the dissipation equal to 1e-6 of the peak and of the total (LU on both; Newton's
    rtol 1e-9 amplified by the softening layer's conditioning)."""
    parallel, serial = on_all_ranks_and_one(comm, bar, argv, 60, lambda r, s: (
        r.control, r.fraction, s.reactions()[0], r.dissipation_total))
    assert [r[0] for r in parallel] == [r[0] for r in serial] and "dissipation" in {r[0] for r in serial}
    peak = max(abs(r[2]) for r in serial)
    np.testing.assert_allclose([r[2] for r in parallel], [r[2] for r in serial], rtol=0, atol=1e-6 * peak)
    energy = serial[-1][3]
    np.testing.assert_allclose([r[3] for r in parallel], [r[3] for r in serial], rtol=0, atol=1e-6 * energy)


def test_constraint_gradient_matches_finite_differences(comm):
    """The dissipation constraint's derivative along an arbitrary direction δu (free dofs) equals the
    central difference of g (the reaction's derivative ∂F(u; ŵ)/∂u assembled over the driven cells):
    relative error below 1e-6 at a softening state of the bar (h = 1e-5 |u|: O(h²) and round-off)."""
    args = bar.parser().parse_args([*BAR, "--out", "unused"])
    scene = bar.build(args, comm)
    path = scene.path
    scene.set_load(0.3)
    assert scene.solver.solve().converged
    path.begin(1.0, (path.load.reaction() * 0.9, 0.2))    # any reference state
    g_u = compat.petsc_vec(scene.u).duplicate()
    path.constraint.gradient(g_u)
    x = compat.petsc_vec(scene.u)
    rng = np.random.default_rng(comm.rank)
    delta = x.duplicate()
    with delta.localForm() as local:
        local.array[:] = rng.uniform(-1, 1, local.array.size)
    with delta.localForm() as local:
        local.array[compat.dirichlet_dofs(scene.boundary.bcs)] = 0.0
    step = 1e-5 * x.norm() / delta.norm()
    x0 = x.copy()
    values = []
    for sign in (1, -1):
        x0.copy(x)
        x.axpy(sign * step, delta)
        scene.u.x.scatter_forward()
        values.append(path.constraint.value())
    fd = (values[0] - values[1]) / (2 * step)
    exact = g_u.dot(delta)
    assert fd == pytest.approx(exact, rel=1e-6)


@pytest.mark.parallel
def test_demo_path_on_all_ranks_equals_one_rank(comm):
    """The notched demo (5×5×9 nodes) under dissipation control, Δτ not adapted to the iterations, for
    40 steps — past the peak, through mode switches to the first growth of the crack: on all ranks and
    on COMM_SELF the same modes and cut cells step by step up to and including the step that first cuts
    a cell beyond the notch, and the reactions equal to 1e-6 of the peak (LU on both; a cut's normal
    follows the strain of a near-void cell, which round-off moves most). Not beyond it: a cut can unload
    the body into an elastic state, where the bordered solver's elasticity check
    (`DissipationConstraint.determines`) compares a quantity that is zero in exact arithmetic (the
    path's tangent against its secant) with its 1e-6 threshold, so round-off decides whether that step
    reloads under load control or goes on under dissipation control (seen: the runs part one step after
    the first growth; docs/reliability.md). Both paths are equilibrium paths of the same model."""
    from cases import demo_notched_tension as demo

    parallel, serial = on_all_ranks_and_one(comm, demo, ["--nodes", "5", "5", "9"], 40, lambda r, s: (
        r.control, s.epm.cells.count(), s.reactions()[0]))
    grown = [i for i, r in enumerate(serial) if r[1] > serial[0][1]]
    assert grown and "dissipation" in {r[0] for r in serial[:grown[0]]}, "no growth under dissipation control"
    n = grown[0] + 1
    assert [r[:2] for r in parallel[:n]] == [r[:2] for r in serial[:n]]
    peak = max(abs(r[2]) for r in serial)
    np.testing.assert_allclose([r[2] for r in parallel[:n]], [r[2] for r in serial[:n]], rtol=0,
                               atol=1e-6 * peak)


def test_restart_resumes_the_dissipation_controlled_path(traced, module_tmp):
    """A run that checkpoints once, two thirds along the path (a checkpoint at the last step would leave
    nothing to redo), restarted from it into a new directory, redoes the steps after it as the
    uninterrupted run did: the checkpoint carries λ, Δτ, the mode and the dissipation so far. Same
    steps and modes; λ, force and total dissipation to 1e-10 (the same computation from the same
    state; LU)."""
    _, reference, _ = traced
    first, again = Path(module_tmp) / "bar_checkpointed", Path(module_tmp) / "bar_restarted"
    every = 2 * len(reference) // 3          # one checkpoint, in dissipation control, steps after it
    assert bar.main([*BAR, "--checkpoint-every", str(every), "--out", str(first)]) == 0
    MPI.COMM_WORLD.barrier()
    saved = json.loads((first / "checkpoint" / "state.json").read_text())
    assert saved["parts"]["stepper"]["mode"] == "dissipation" and saved["step"] >= 20
    assert bar.main([*BAR, "--restart", str(first), "--out", str(again)]) == 0
    MPI.COMM_WORLD.barrier()
    resumed = history(again)
    after = [r for r in reference if int(r["step"]) > saved["step"]]
    assert [r["step"] for r in resumed] == [r["step"] for r in after] and after
    assert [r["control"] for r in resumed] == [r["control"] for r in after]
    for name in ("lambda", "force", "dissipation_total"):
        np.testing.assert_allclose(column(resumed, name), column(after, name), rtol=1e-10, err_msg=name)


def test_inexact_corrections_trace_the_same_path_in_fewer_krylov_iterations(comm):
    """The notched demo under dissipation control with GMRES + GAMG, Δτ not adapted (so both runs take
    the same steps), 20 steps past the switch to dissipation control: with the corrections solved to
    `--krylov-forcing 0.1` of the Newton tolerance (docs/design.md §8) the modes are the same step by
    step and the reactions equal to 1e-6 of the peak (both runs converge to Newton's rtol 1e-9, which the
    softening amplifies, as in the parallel tests), in fewer Krylov iterations: GMRES's residual never
    grows, so a looser tolerance is met no later, and the path tangent starts from the last one."""
    from cases import demo_notched_tension as demo

    def record(r, s):
        return r.control, s.reactions()[0], r.linear_iterations

    runs = [stepped(comm, demo, ["--linear-solver", "gmres", "--krylov-forcing", forcing], 20, record)
            for forcing in ("0.1", "0")]
    inexact, exact = runs
    assert [r[0] for r in inexact] == [r[0] for r in exact]
    dissipation = [i for i, r in enumerate(exact) if r[0] == "dissipation"]
    assert len(dissipation) >= 5
    peak = max(abs(r[1]) for r in exact)
    np.testing.assert_allclose([r[1] for r in inexact], [r[1] for r in exact], rtol=0, atol=1e-6 * peak)
    krylov = [sum(run[i][2] for i in dissipation) for run in runs]
    assert krylov[0] < krylov[1], krylov


def test_the_stall_test_is_a_halving_over_the_window():
    """`stalled`: from iterate 2w on, the merit must have at least halved over the last w iterates.
    A merit that falls by exactly 2 over every w iterates never stalls (the bound is strict; powers of
    2 keep the ratios exact in floating point); one that falls by 1 % less does, at iterate 2w;
    quadratic convergence never does; window 0 never does."""
    from rockfrac_fx.bordered import stalled

    for w in (1, 2, 4, 7):
        within = [1.0 - j / (2 * w) for j in range(w)]          # any decrease inside a window
        halving = [within[k % w] * 0.5 ** (k // w) for k in range(4 * w + 1)]
        slower = [within[k % w] * 0.505 ** (k // w) for k in range(4 * w + 1)]
        assert not any(stalled(halving[:k + 1], w) for k in range(len(halving)))
        assert [k for k in range(len(slower)) if stalled(slower[:k + 1], w)][0] == 2 * w
        assert not stalled([1.0] * (2 * w), w)            # too few iterates to judge
        assert stalled([1.0] * (2 * w + 1), w)
    quadratic = [10.0 ** (2 - 2 ** k) for k in range(8)]
    assert not any(stalled(quadratic[:k + 1], 1) for k in range(len(quadratic)))
    assert not any(stalled([1.0] * k, 0) for k in range(1, 40))


class _Unmet:
    """A constraint no state meets: g = 1 on the scale 1, and so stiff in μ (∂g/∂μ = 1e12) that the
    solve barely moves the load: the merit stays at ~1 while the equilibrium converges."""

    def value(self) -> float:
        return 1.0

    def gradient(self, g_u) -> float:
        g_u.zeroEntries()
        return 1e12

    def scale(self) -> float:
        return 1.0

    def determines(self, derivative: float, g_mu: float) -> bool:
        return True


STALLS = [(0, 30, "DIVERGED_MAX_IT"), (2, 4, "DIVERGED_LOCAL_MIN"), (4, 8, "DIVERGED_LOCAL_MIN")]


@pytest.mark.parametrize("window, iterations, reason", STALLS)
def test_a_bordered_solve_that_cannot_converge_stops_when_it_stalls(window, iterations, reason, comm):
    """A bordered solve on the bar whose constraint no state meets: with the stall test off it runs to
    the iteration limit (30); with a window w it stops at iterate 2w, the first the test may judge,
    as DIVERGED_LOCAL_MIN (its merit stays at ~1)."""
    from rockfrac_fx.bordered import BorderedNewton

    args = bar.parser().parse_args([*BAR, "--stall-window", "3", "--out", "unused"])
    scene = bar.build(args, comm)
    assert scene.path.solver.stall_window == 3         # the option reaches dissipation control
    scene.set_load(0.3)
    assert scene.solver.solve().converged
    solver = BorderedNewton(scene.solver, scene.path.load, _Unmet(), stall_window=window)
    try:
        result = solver.solve()
    finally:
        solver.destroy()
    assert (result.iterations, result.reason_name) == (iterations, reason)
