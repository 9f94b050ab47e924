"""The load stepper on one-dof problems (no mesh): rules that need a state no scene makes on demand.

The spring is a staggered secant solid driven by its displacement u = λ: reaction k u, stored energy
½ k u², and one event, the onset at λ* = 1/4, which halves k when committed. Its fixed-load re-solve
after the event is made to fail (as contact chattering does in the cylinder's rupture), so the settle
falls back to the dissipation constraint, whose solver here returns what a release small against the
stored energy admits: the unloaded state λ = 0 (every state on the secant through the start dissipates
nothing). That state is no point of the path: it must fail the step, not end the run as `separated`
(the reaction is 0 there), which is what the 7.9k-tet cylinder did before the rule (docs/design.md §8).
Before that fallback, the re-solve is retried with full (secant) steps.

`SofteningPath` is a one-dof implicit law under dissipation control whose committed state can be made
not to determine λ (the bordered solve stops at once): the step must start again from the path
predictor.

`Brittle` is a one-dof implicit solid with no equilibrium past a limit load until a cell is broken
explicitly, whose cut then leaves the fixed load without one: the settle of the forced step must fall
back to the release prescribed under dissipation control.
"""

import re
from dataclasses import dataclass, field, replace
from types import SimpleNamespace

import numpy as np
import pytest

from rockfrac_fx.solver import SolveResult
from rockfrac_fx.state import State
from rockfrac_fx.stepping import LoadStepper, StepperOptions, _Outcome, _Step

ONSET = 0.25
CONVERGED, DIVERGED = 2, -5      # PETSc SNES reasons: CONVERGED_FNORM_RELATIVE, DIVERGED_MAX_IT


def result(ok: bool) -> SolveResult:
    return SolveResult(converged=ok, at_floor=False, reason=CONVERGED if ok else DIVERGED, iterations=1,
                       linear_iterations=1, ksp_reason=1, residual_norm=0.0)


@dataclass
class Spring:
    """The problem (`stepping.Problem`), its hooks, events and path control in one object."""

    k: float = 1.0
    armed: bool = False
    fired: bool = False
    changed: int = 0
    fixed_fails: bool = False
    secant_converges: bool = False     # whether full-step (secant) iterations solve what Newton does not
    key: str = "spring"
    predictable: bool = False          # its u is its load fraction: nothing to extrapolate
    u: SimpleNamespace = field(default_factory=lambda: SimpleNamespace(x=SimpleNamespace(array=np.zeros(1))))

    def __post_init__(self):
        self.solver = SimpleNamespace(solve=self._fixed)
        self.path = SimpleNamespace(implicit=False, work=self.work, energy=self.energy,
                                    begin=lambda amount, start: None, law_dissipation=lambda: 0.0,
                                    solver=SimpleNamespace(solve=self._unload, undetermined=False))
        self.hooks, self.events, self.stateful = self, self, [self]

    # Problem
    def set_load(self, fraction: float) -> None:
        self.u.x.array[:] = fraction

    def load_fraction(self) -> float:
        return float(self.u.x.array[0])

    def work(self) -> tuple[float, float]:
        return self.k * self.load_fraction(), self.load_fraction()

    def energy(self) -> float:
        return 0.5 * self.k * self.load_fraction() ** 2

    def _fixed(self, max_iterations=None, secant=False) -> SolveResult:
        return result(not self.fixed_fails or (secant and self.secant_converges))   # u = λ: the solution

    def _unload(self, max_iterations=None, secant=False) -> SolveResult:
        self.set_load(0.0)                      # the trivial solution of a degenerate constraint
        return result(True)

    # hooks
    def accept(self):
        return True, ""

    def commit(self) -> None:
        if self.armed:
            self.k, self.armed, self.fired, self.changed = 0.5 * self.k, False, True, 1
        else:
            self.fixed_fails = False           # only the re-solve right after the change fails

    def post_step(self) -> int:
        n, self.changed = self.changed, 0
        self.fixed_fails = self.fixed_fails or n > 0
        return n

    def force(self) -> int:
        return 0

    # events
    def scale(self) -> float:
        lam = self.load_fraction()
        return ONSET / lam if not self.fired and lam > 0 else float("inf")

    def arm(self) -> None:
        self.armed = True

    def hold(self, on: bool) -> None:
        pass

    # Stateful
    def state(self) -> State:
        return State(values={"u": self.load_fraction(), "k": self.k, "armed": self.armed, "fired": self.fired,
                             "changed": self.changed, "fixed_fails": self.fixed_fails})

    def restore_state(self, state: State) -> None:
        v = state.values
        self.set_load(v["u"])
        self.k, self.armed, self.fired = v["k"], v["armed"], v["fired"]
        self.changed, self.fixed_fails = v["changed"], v["fixed_fails"]


def test_a_settle_that_unloads_to_zero_fails_the_step_instead_of_separating():
    spring = Spring()
    options = StepperOptions(control="dissipation", end_force_fraction=0.01, initial_step=0.1, max_step=0.1,
                             min_step=0.1 / 64)
    report = LoadStepper(spring, options).run(max_steps=20)
    assert report.records, report.failure
    # every cut-back rolls an attempt back; the attempts' time is part of the step's
    assert any(r.cutbacks > 0 for r in report.records)
    for r in report.records:
        assert r.discarded >= r.cutbacks and 0.0 <= r.discarded_s <= r.wall_s
        assert (r.discarded == 0) == (r.discarded_s == 0.0)
    assert all(r.fraction > 0 for r in report.records)
    assert report.end != "separated"
    # the event is reached (λ = λ* exactly), its re-solve fails and the stepper says why
    assert any(abs(r.fraction - ONSET) < 1e-12 for r in report.records)


def test_a_fixed_load_re_solve_of_a_staggered_law_is_retried_with_full_steps():
    """Where the line-searched Newton of the re-solve after an event fails but full (secant) steps
    converge, the event settles at its own load and the run goes on to the full load: one event step at
    λ* exactly, the spring halved."""
    spring = Spring(secant_converges=True)
    options = StepperOptions(control="dissipation", end_force_fraction=0.01, initial_step=0.1, max_step=0.1,
                             min_step=0.1 / 64)
    report = LoadStepper(spring, options).run()
    assert report.completed and report.end == "load", report.failure
    events = [r for r in report.records if r.control == "event"]
    assert len(events) == 1 and abs(events[0].fraction - ONSET) < 1e-12
    assert spring.k == 0.5 and not any(r.unstable for r in report.records)


@dataclass
class SofteningPath:
    """A one-dof implicit law under dissipation control (`stepping.Problem`): the solve from a committed
    state (u_c, λ_c, secant k_c) to the prescribed Δτ lands on u = u_c + Δτ, λ = λ_c − Δτ/10 and the
    secant k that makes the work pair (k λ, λ) dissipate exactly Δτ (½ λ_c λ (k_c − k) = Δτ), wherever
    it starts; but from the committed state itself it stops, undetermined, at the committed states
    listed in `stuck` (by step count): a path that turns through the secant's direction there. With
    `refuse_predicted` a solve that starts anywhere but at the committed state fails."""

    stuck: tuple[int, ...] = (1,)
    refuse_predicted: bool = False
    direct: bool = False                # every solve reports a redo with MUMPS
    k: float = 10.0
    lam: float = 0.5
    amount: float = 0.0
    commits: int = 0
    starts: list = field(default_factory=list)     # (step, u, λ) each solve started from
    key: str = "softening"
    predictable: bool = False
    u: SimpleNamespace = field(default_factory=lambda: SimpleNamespace(
        x=SimpleNamespace(array=np.zeros(1)),
        function_space=SimpleNamespace(dofmap=SimpleNamespace(index_map_bs=1))))

    def __post_init__(self):
        self.committed = (0.0, self.lam, self.k)
        self.solver = SimpleNamespace(solve=lambda max_iterations=None, secant=False: result(False))
        self.path = SimpleNamespace(implicit=True, work=self.work, energy=lambda: 1e6, begin=self._begin,
                                    law_dissipation=lambda: self.amount,
                                    solver=SimpleNamespace(solve=self._solve, undetermined=False))
        self.hooks, self.events, self.stateful = self, None, [self]

    def set_load(self, fraction: float) -> None:
        self.lam = fraction

    def load_fraction(self) -> float:
        return self.lam

    def work(self) -> tuple[float, float]:
        return self.k * self.lam, self.lam

    def _begin(self, amount: float, start) -> None:
        self.amount = amount

    def _solve(self, max_iterations=None, secant=False) -> SolveResult:
        u_c, lam_c, k_c = self.committed
        self.starts.append((self.commits, float(self.u.x.array[0]), self.lam))
        at_start = self.u.x.array[0] == u_c and self.lam == lam_c
        self.path.solver.undetermined = at_start and self.commits in self.stuck
        if self.path.solver.undetermined or (self.refuse_predicted and not at_start):
            return replace(result(False), direct_retry=self.direct)
        self.u.x.array[:] = u_c + self.amount
        self.lam = lam_c - self.amount / 10
        self.k = k_c - 2 * self.amount / (lam_c * self.lam)
        return replace(result(True), direct_retry=self.direct)

    def accept(self):
        return True, ""

    def commit(self) -> None:
        self.committed = (float(self.u.x.array[0]), self.lam, self.k)
        self.commits += 1

    def post_step(self) -> int:
        return 0

    def force(self) -> int:
        return 0

    def state(self) -> State:
        return State(values={"u": float(self.u.x.array[0]), "lam": self.lam, "k": self.k,
                             "committed": list(self.committed), "commits": self.commits})

    def restore_state(self, state: State) -> None:
        v = state.values
        self.u.x.array[:] = v["u"]
        self.lam, self.k, self.committed, self.commits = v["lam"], v["k"], tuple(v["committed"]), v["commits"]


def dissipating(path: SofteningPath, **options) -> LoadStepper:
    """A stepper on `path` already under dissipation control, Δτ = 1/8 J."""
    stepper = LoadStepper(path, StepperOptions(control="dissipation", **options))
    state = stepper.state()
    stepper.restore_state(State(nodes=state.nodes, values={**state.values, "mode": "dissipation",
                                                           "amount": 0.125, "first_amount": 0.125}))
    return stepper


def test_a_dissipation_step_after_a_clean_one_starts_from_the_path_predictor():
    """The second dissipation step starts from (u, λ) moved along the first by Δτ/Δτ_last, here the
    solution itself (the path is straight); where that start fails, the same Δτ is solved from the
    committed state (no cut-back). Exact values (binary fractions and once-rounded terms, to 1e-12)."""
    path = SofteningPath(stuck=())
    report = dissipating(path, adapt=False).run(max_steps=2)
    assert [r.dissipation_step for r in report.records] == pytest.approx([0.125, 0.125], rel=1e-12)
    assert path.starts[0] == (0, 0.0, 0.5)
    assert path.starts[1][1:] == pytest.approx((0.25, 0.475), rel=1e-12)
    assert len(path.starts) == 2

    assert [r.discarded for r in report.records] == [0, 0]

    refusing = SofteningPath(stuck=(), refuse_predicted=True)
    report = dissipating(refusing, adapt=False).run(max_steps=2)
    assert [r.cutbacks for r in report.records] == [0, 0]
    # the refused start is rolled back: one discarded attempt, timed inside the step's own wall time
    assert [r.discarded for r in report.records] == [0, 1]
    assert report.records[0].discarded_s == 0.0
    assert 0.0 < report.records[1].discarded_s <= report.records[1].wall_s
    assert [r.dissipation_step for r in report.records] == pytest.approx([0.125, 0.125], rel=1e-12)
    assert refusing.starts[1][1:] == pytest.approx((0.25, 0.475), rel=1e-12)
    assert refusing.starts[2] == (1, 0.125, 0.4875)


def test_an_undetermined_dissipation_step_starts_from_the_path_predictor():
    """A committed state that does not determine λ after a dissipation step: the step is retried from
    that step's change scaled by Δτ/Δτ_last (the secant predictor), not handed to load control, even
    with the predictor of every step switched off, and the predictor survives a checkpoint. Exact:
    every value is a sum of binary-exact or once-rounded terms, compared to 1e-12."""
    path = SofteningPath()
    stepper = dissipating(path, adapt=False, predictor=False)
    checkpoint = None

    def keep(record):
        nonlocal checkpoint
        if record.step == 1:
            checkpoint = (stepper.state(), path.state())

    stepper.on_step = keep
    report = stepper.run(max_steps=2)
    assert [r.control for r in report.records] == ["dissipation", "dissipation"], report.failure
    assert [r.dissipation_step for r in report.records] == pytest.approx([0.125, 0.125], rel=1e-12)
    # step 2: the committed start (u 0.125, λ 0.4875) stops; the retry starts one Δτ further on
    assert path.starts[1] == (1, 0.125, 0.4875)
    assert path.starts[2][1:] == pytest.approx((0.25, 0.475), rel=1e-12)
    # from the checkpoint of step 1 the retried step starts at the same place
    fresh = SofteningPath()
    resumed = LoadStepper(fresh, StepperOptions(control="dissipation", adapt=False, predictor=False))
    fresh.restore_state(checkpoint[1])
    resumed.restore_state(checkpoint[0])
    resumed.run(max_steps=1)
    assert fresh.starts[-1] == path.starts[2]


def test_a_load_step_that_can_hand_over_gets_the_handover_iterations():
    """Once dissipation has begun, a load step whose failure hands over to dissipation control is solved
    in at most `handover_iterations` Newton iterations and, failing, hands over (one discarded attempt),
    leaving load control the cut-back Δλ for when it resumes;
    before dissipation has begun, and under displacement control, it gets the solver's default (None)
    and a failure cuts the step back."""
    def stepper(control: str, last_dissipation: float) -> tuple[LoadStepper, list]:
        path = SofteningPath(stuck=())
        asked = []

        def load_solve(max_iterations=None, secant=False):
            asked.append(max_iterations)
            return result(len(asked) > 1)            # the first load attempt fails

        path.solver = SimpleNamespace(solve=load_solve)
        s = LoadStepper(path, StepperOptions(control=control, handover_iterations=7, adapt=False))
        state = s.state()
        s.restore_state(State(nodes=state.nodes, values={**state.values, "amount": 0.125,
                                                         "first_amount": 0.125,
                                                         "last_dissipation": last_dissipation}))
        return s, asked

    s, asked = stepper("dissipation", 0.01)
    tried = s.increment
    record = s.run(max_steps=1).records[0]
    assert asked == [7] and record.control == "dissipation" and record.discarded == 1
    assert record.cutbacks == 0
    assert s.increment == tried * s.options.cutback      # load control resumes at the cut-back Δλ ...
    assert s.failed_load == 0.5 + tried                  # ... once λ has passed the load that failed
    for control, last in (("dissipation", 0.0), ("displacement", 0.01)):
        s, asked = stepper(control, last)
        record = s.run(max_steps=1).records[0]
        assert asked == [None, None] and record.control == "load", control
        assert record.cutbacks == 1 and record.discarded == 1


def test_the_solves_redone_with_mumps_are_counted_in_their_step():
    """Every solve of a step that `solve_with_fallback` redid with MUMPS counts, the discarded ones too:
    the refused predicted start of step 2 and its retry from the committed state are two."""
    path = SofteningPath(stuck=(), refuse_predicted=True, direct=True)
    report = dissipating(path, adapt=False).run(max_steps=2)
    assert [r.direct_retries for r in report.records] == [1, 2]
    assert [r.discarded for r in report.records] == [0, 1]
    assert "MUMPS" in report.records[0].note


def test_dissipation_control_is_re_entered_at_the_last_phases_step():
    """A load step that dissipates switch_fraction of its work hands over to dissipation control with
    Δτ = its dissipation on the first switch, and the smaller of that and the Δτ the last dissipation
    phase left on a later one (the values are the rule's, exactly)."""
    stepper = LoadStepper(SofteningPath(), StepperOptions(control="dissipation"))
    load_step = _Step(_Outcome(True, dissipation=0.02, result=result(True)), 0, False, "load", 1)
    stepper._adapt(load_step, 0.01, work=1.0)           # share 0.02 >= switch_fraction 0.01
    assert (stepper.mode, stepper.amount, stepper.first_amount) == ("dissipation", 0.02, 0.02)
    stepper.mode, stepper.amount = "load", 0.005         # a phase left Δτ = 0.005, then reloading
    stepper.failed_load = 0.9                            # ... after a handover's failed load
    stepper._adapt(load_step, 0.01, work=1.0)
    assert (stepper.mode, stepper.amount, stepper.first_amount) == ("dissipation", 0.005, 0.02)
    assert stepper.failed_load is None                   # this phase began without a failure


def test_load_control_resumes_only_past_the_load_that_handed_over():
    """A dissipation step that dissipates under reload_fraction of its work while λ grows returns to
    load control, unless the phase began with a load step that failed at a load λ has not passed yet:
    that step would be asked for the same load again; a cut since (a step that changed cells) voids
    that failure, as does a converged load step. λ 0.55 and 0.61 on either side of 0.6."""
    path = SofteningPath()
    stepper = LoadStepper(path, StepperOptions(control="dissipation", adapt=False))

    def quiet(changes: int = 0, mode: str = "dissipation") -> _Step:
        out = _Outcome(True, dissipation=1e-6, result=result(True), changes=changes)
        return _Step(out, 0, False, mode, 1)

    for failed, lam, changes, mode in ((0.6, 0.55, 0, "dissipation"), (0.6, 0.61, 0, "load"),
                                       (None, 0.55, 0, "load"), (0.6, 0.55, 1, "load")):
        stepper.mode, stepper.amount, stepper.first_amount = "dissipation", 0.1, 0.1
        stepper.failed_load, path.lam = failed, lam
        stepper._adapt(quiet(changes), 0.01, work=1.0)    # share 1e-6 <= reload_fraction 0.001
        assert stepper.mode == mode, (failed, lam, changes)
    assert stepper.failed_load is None
    stepper.failed_load = 0.6
    stepper._adapt(quiet(mode="load"), 0.01, work=1.0)
    assert stepper.failed_load is None


def test_the_progress_line_paces_a_run_by_its_load_up_to_its_peak_only():
    """Up to the peak (the reaction at its largest so far) the ETA extrapolates the load fraction's
    rate to λ = 1; past it λ falls and rises with the saw-teeth of the path and the line says so
    instead of giving a time. The spring's load steps (0.1, 0.2: before its onset at 1/4) raise its
    reaction k λ; resumed from a state whose peak was 10 (a reloading tooth past the peak), the same
    rising steps are past the peak."""
    for peak, paced in ((0.0, True), (10.0, False)):
        lines = []
        stepper = LoadStepper(Spring(), StepperOptions(initial_step=0.1, growth=1.0), log=lines.append)
        stepper.peak_force = peak
        stepper.run(max_steps=2)
        progress = [line for line in lines if "ETA" in line]
        assert len(progress) == 2, lines
        if paced:
            assert all(re.search(r"ETA +\d+\.\d s$", line) for line in progress), lines
        else:
            assert all(line.endswith("ETA — (past the peak)") for line in progress), lines


LIMIT = 0.5      # Brittle: the load beyond which it has no equilibrium until a cell is broken


@dataclass
class Brittle:
    """A one-dof implicit solid driven by its displacement u = λ (reaction k u, stored energy ½ k u²):
    the load solve converges up to λ = LIMIT, beyond only once `force` has broken its cell, and not at
    all after `post_step` has cut it (k → k/4); the dissipation solve lands on the λ its constraint
    ½ (a₀ λ − b₀ k λ) = Δτ fixes for the secant solid k λ, and records Δτ."""

    k: float = 1.0
    lam: float = LIMIT
    direct: bool = False               # every solve reports a redo with MUMPS
    broken: bool = False
    cut: bool = False
    amounts: list = field(default_factory=list)
    start: tuple = (0.0, 0.0)
    key: str = "brittle"
    predictable: bool = False
    u: SimpleNamespace = field(default_factory=lambda: SimpleNamespace(
        x=SimpleNamespace(array=np.full(1, LIMIT)),
        function_space=SimpleNamespace(dofmap=SimpleNamespace(index_map_bs=1))))

    def __post_init__(self):
        self.solver = SimpleNamespace(solve=self._fixed)
        self.path = SimpleNamespace(implicit=True, work=self.work, energy=self.energy, begin=self._begin,
                                    law_dissipation=lambda: 0.0,
                                    solver=SimpleNamespace(solve=self._released, undetermined=False))
        self.hooks, self.events, self.stateful = self, None, [self]

    def set_load(self, fraction: float) -> None:
        self.lam = fraction
        self.u.x.array[:] = fraction

    def load_fraction(self) -> float:
        return self.lam

    def work(self) -> tuple[float, float]:
        return self.k * self.lam, self.lam

    def energy(self) -> float:
        return 0.5 * self.k * self.lam ** 2

    def _fixed(self, max_iterations=None, secant=False) -> SolveResult:
        return replace(result(not self.cut and (self.lam <= LIMIT or self.broken)), direct_retry=self.direct)

    def _begin(self, amount: float, start) -> None:
        self.amounts.append(amount)
        self.start = start

    def _released(self, max_iterations=None, secant=False) -> SolveResult:
        a0, b0 = self.start
        self.set_load(2 * self.amounts[-1] / (a0 - b0 * self.k))
        return replace(result(True), direct_retry=self.direct)

    def accept(self):
        return True, ""

    def commit(self) -> None:
        pass

    def post_step(self) -> int:
        if self.broken and not self.cut:
            self.cut, self.k = True, 0.25 * self.k
            return 1
        return 0

    def force(self) -> int:
        if self.broken:
            return 0
        self.broken = True
        return 1

    def state(self) -> State:
        return State(values={"k": self.k, "lam": self.lam, "broken": self.broken, "cut": self.cut})

    def restore_state(self, state: State) -> None:
        v = state.values
        self.k, self.broken, self.cut = v["k"], v["broken"], v["cut"]
        self.set_load(v["lam"])


def test_the_settle_of_a_forced_step_falls_back_to_the_prescribed_release():
    """Load control fails past the limit at its smallest step; phase 3 breaks the cell and converges at
    λ₁ = 0.6; its cut leaves the fixed load without equilibrium (Newton and full steps fail). With
    dissipation control on, the settle prescribes the cut's release, ½ λ₁² (k − k/4) = 3/8 λ₁², from
    the state before it, and the forced step is kept (unstable) at the λ that release fixes, λ₁ for
    this secant solid (2 · 3/8 λ₁² / (λ₁ − λ₁/4)); under displacement control the step fails as before.
    Once-rounded values, to 1e-12."""
    options = dict(initial_step=0.1, min_step=0.1, max_step=0.1, max_forced_breaks=1)
    for direct in (False, True):       # every solve redone with MUMPS: one more note in each phase
        brittle = Brittle(direct=direct)
        report = LoadStepper(brittle, StepperOptions(control="dissipation", **options)).run(max_steps=1)
        assert report.records, report.failure
        record = report.records[0]
        assert record.unstable and record.changes == 1 and record.control == "load"
        assert brittle.amounts == pytest.approx([3 / 8 * 0.6 ** 2], rel=1e-12)
        assert record.fraction == pytest.approx(0.6, rel=1e-12) and brittle.k == 0.25
        assert "no equilibrium at the load after cutting 1 cells: released 0.135 J" in record.note
        assert record.note.count("broke 1 critical cells explicitly") == 1, record.note

    brittle = Brittle()
    report = LoadStepper(brittle, StepperOptions(control="displacement", **options)).run(max_steps=1)
    assert not report.records and "the re-solve after cutting 1 cells" in report.failure
    assert brittle.amounts == [] and brittle.k == 1.0        # rolled back


@pytest.mark.parametrize("min_step", [0.1, 0.025])
def test_a_dissipation_attempt_that_failed_at_its_floor_is_not_repeated_in_the_step(min_step):
    """Dissipation control fails at its smallest Δτ, then a load attempt past the peak (with the
    handover cap), at its smallest Δλ or above it: both controls have failed, and the step goes to the
    last resort (here the jump, which fails too) at once, without handing back to the dissipation
    attempt that already failed, nor cutting Δλ back."""
    path = SofteningPath(stuck=())
    asked, dissipation_solves = [], []

    def load_solve(max_iterations=None, secant=False):
        asked.append(max_iterations)
        return result(False)

    def dissipation_solve(max_iterations=None, secant=False):
        dissipation_solves.append(max_iterations)
        return result(False)

    path.solver = SimpleNamespace(solve=load_solve)
    path.path.solver = SimpleNamespace(solve=dissipation_solve, undetermined=False)
    s = dissipating(path, min_step=min_step, initial_step=0.1, handover_iterations=7, min_dissipation=1.0,
                    jump_iterations=9)
    s.last_dissipation = 0.125
    report = s.run(max_steps=1)
    assert not report.records and "jump ahead did not converge" in report.failure
    assert len(dissipation_solves) == 1
    assert asked == [7, 9]                  # the capped load attempt, then the jump's secant iterations
