"""The load stepper on a one-spring problem (no mesh): rules that need a state no scene makes on demand.

The spring is a staggered secant solid driven by its displacement u = λ: reaction k u, stored energy
½ k u², and one event, the onset at λ* = 1/4, which halves k when committed. Its fixed-load re-solve
after the event is made to fail (as contact chattering does in the cylinder's rupture), so the settle
falls back to the dissipation constraint, whose solver here returns what a release small against the
stored energy admits: the unloaded state λ = 0 (every state on the secant through the start dissipates
nothing). That state is no point of the path: it must fail the step, not end the run as `separated`
(the reaction is 0 there), which is what the 7.9k-tet cylinder did before the rule (docs/design.md §8).
Before that fallback, the re-solve is retried with full (secant) steps.
"""

from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from rockfrac_fx.solver import SolveResult
from rockfrac_fx.state import State
from rockfrac_fx.stepping import LoadStepper, StepperOptions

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
