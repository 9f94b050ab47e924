"""Load stepping: displacement (load-fraction) control with cut-back, dissipation control past the peak,
and the post-step loop of the element partition method.

A step, in named phases:

1. **advance** — set the step's target and solve: under load control the load fraction λ₀ + Δλ
   (the `Problem`'s `solver`, from the displacement extrapolated along the last step where that was a
   load step that changed nothing: the predictor), under dissipation control the energy Δτ dissipated
   in the step, with λ an unknown (the `Problem`'s `path`, rockfrac_fx.path); then ask the hooks
   whether the state is
   acceptable (e.g. not too many bonds broken at once);
2. **settle** — commit the history, let the post-step routine change the discretisation (cut cells)
   and re-solve under the same control until nothing changes;
3. **recover** (load control at the minimum step only) — break the critical cells explicitly, or jump
   ahead with secant iterations: the last resort of load control at a snap-back, flagged `unstable`.

Every step starts from a snapshot of the problem's state (`rockfrac_fx.state`); a step that fails in
any phase is rolled back whole — displacement, history, cut cells, the load — and retried with a
smaller increment (Δλ or Δτ). Below the smallest increment the run stops with a report and keeps the
last converged state.

Dissipation control (`StepperOptions.control = "dissipation"`) starts in load control, switches to
dissipation control when a step dissipates `switch_fraction` of its work or, once dissipation has begun,
a load step fails (such a load step gets `handover_iterations` Newton iterations, not the solver's
default: past the peak the load steps that converge need few); back when λ grows while a step dissipates
under `reload_fraction` of its work (after a handover: only once λ has passed the load that load control
failed to reach), or the state is elastic (elastic reloading dissipates nothing, so
dissipation control cannot run there; a committed state that only looks elastic after a dissipation
step, where the path turns through the secant's direction, is first retried from the path predictor,
`_predict_path`, from which every dissipation step after a clean one starts too); and falls back to the
recovery of phase 3 only where both controls fail at their smallest steps (docs/design.md §8). Δτ adapts
to the Newton iterations: Δτ ← Δτ · min(0.5^((n − n_opt)/4), 2). The run ends when λ reaches 1 or the
reaction has fallen below `end_force_fraction` of its peak (full separation).

A staggered law with brittle onsets (`Problem.events`, the damage law) has no dissipation to prescribe
in a solve; its dissipation control is **event control**: each step scales the load to the next
cell's onset and starts that cell alone (sequentially linear analysis; docs/design.md §8).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from dolfinx import fem

from rockfrac_fx.solver import Solver, SolveResult
from rockfrac_fx.state import State, Stateful, rollback, snapshot
from rockfrac_fx.validate import check_choice, check_finite_range, check_int_range

CONTROLS = ("displacement", "dissipation")
COLLAPSED = 1e-6    # a re-solve under the dissipation constraint that takes λ below this × its start
#                     has found the unloaded state, not the path
LOAD, DISSIPATION, EVENT = "load", "dissipation", "event"   # how a step is controlled (history's `control`)
# stepper values added after checkpoints had been written, with the value that reproduces the code
# before them: what a checkpoint that lacks one resumes with (docs/design.md §9)
ADDED_STATE = {"failed_load": None}


class StepHooks(Protocol):
    """What a scene plugs into the stepper. Every method is collective (called on all ranks)."""

    def accept(self) -> tuple[bool, str]:
        """After a converged solve: is the state acceptable? (False, why) asks for a smaller step."""

    def commit(self) -> None:
        """Make the converged state the new history (bond stretches, damage)."""

    def post_step(self) -> int:
        """Change the discretisation after a committed step (cut cells); number of changes (0 = none)."""

    def force(self) -> int:
        """No equilibrium near the last state: break the critical cells of the current state (the
        last converged one: deterministic and rank-independent) explicitly; number broken (0: none)."""


class NoHooks:
    """Hooks that do nothing; a base for parts that need only some of them."""

    def accept(self) -> tuple[bool, str]:
        return True, ""

    def commit(self) -> None:
        pass

    def post_step(self) -> int:
        return 0

    def force(self) -> int:
        return 0


def within_limit(count: Callable[[], int], limit: int | None, what: str, name: str) -> tuple[bool, str]:
    """`accept` of a hook that bounds how much changes in one step: (False, why) above `limit`."""
    if limit is None:
        return True, ""
    n = count()
    if n > limit:
        return False, f"{n} cells {what} (limit {name} = {limit})"
    return True, ""


class PathControl(Protocol):
    """Dissipation control of a problem (rockfrac_fx.path.DissipationControl)."""

    solver: Solver
    implicit: bool        # the law's history follows the strain inside a solve (VMIB); False: it is
    #                       updated between solves (the staggered damage law), so a solve at fixed
    #                       history dissipates nothing and a step advances under load control

    def fraction(self) -> float:
        """The load fraction λ at the current state (an unknown of the path's solves)."""

    def work(self) -> tuple[float, float]:
        """The work-conjugate pair (a, b) [force-like, displacement-like] at the current state."""

    def energy(self) -> float:
        """The stored (recoverable) energy at the current state [J]."""

    def begin(self, amount: float, start: tuple[float, float]) -> None:
        """Prescribe the dissipation `amount` [J] from the state whose work pair is `start`."""

    def law_dissipation(self) -> float:
        """The dissipation the law's history changes in the current trial state [J] (0: not known)."""


class Events(Protocol):
    """A staggered law whose history starts in discrete events (the damage law's onsets), for event
    control. Both methods are collective."""

    def scale(self) -> float:
        """The smallest factor by which the current strain field, scaled, starts the next event (inf:
        none can)."""

    def arm(self) -> None:
        """The current state is an event (scale 1): the next commit starts it."""

    def hold(self, on: bool) -> None:
        """While on, a commit starts no event but an armed one (the history already started follows the
        strain as always)."""


class Problem(Protocol):
    """What the load stepper drives (a rockfrac_fx.scene.Scene)."""

    u: fem.Function                     # the displacement
    solver: Solver                      # Newton at a prescribed load fraction
    hooks: StepHooks
    path: PathControl | None            # dissipation control (driven displacements or a pressure)
    events: Events | None               # event control of a staggered law (None: the law has none)
    stateful: list[Stateful]            # what a step rollback restores
    predictable: bool                   # the load solver's unknowns are u alone: a load step may start
    #                                     from u extrapolated along the last one (the predictor)

    def set_load(self, fraction: float) -> None: ...

    def load_fraction(self) -> float: ...

    def work(self) -> tuple[float, float] | None:
        """The work-conjugate pair (a, b) of the load at the current state, or None."""


def dissipated(start: tuple[float, float], end: tuple[float, float]) -> float:
    """½ (a₀ b − b₀ a): the energy a secant-unloading solid dissipates between two equilibrium states of
    work pairs (a₀, b₀) and (a, b) (stored energy ½ a b, trapezoidal work ½ (a₀ + a)(b − b₀))."""
    (a0, b0), (a, b) = start, end
    return 0.5 * (a0 * b - b0 * a)


@dataclass(frozen=True)
class StepperOptions:
    """Increment control. Load steps are fractions of the total load (0 < step <= 1)."""

    initial_step: float = 0.1
    min_step: float = 1e-4
    max_step: float = 0.1
    cutback: float = 0.5             # factor applied to the step after a failure
    growth: float = 1.5              # factor applied after an easy load step
    easy_iterations: int = 4         # Newton iterations at or below which a load step counts as easy
    predictor: bool = True           # start a step's Newton from the state extrapolated along the last
    #                                  step where that was a step of the same control that changed
    #                                  nothing: u for a load step, (u, λ) for a dissipation step
    max_post_step_passes: int = 10   # bound on re-solves at one load after cutting cells
    accept_at_min_step: bool = True  # at min_step, accept a state `accept` rejects (flagged unstable)
    max_forced_breaks: int = 20      # at min_step, passes of explicit breaking of critical cells
    jump_iterations: int = 100       # at min_step, a diverged solve is retried one max_step ahead with
    #                                  this many Newton iterations; the state it reaches is accepted,
    #                                  flagged unstable (snap-back); 0 disables
    control: str = "displacement"    # "dissipation": switch to dissipation control past the peak
    switch_fraction: float = 0.01    # ... when a step dissipates this share of its work
    reload_fraction: float = 0.001   # back to load control when λ grows and a step dissipates this share
    optimal_iterations: int = 5      # Newton iterations Δτ adapts to
    adapt: bool = True               # False: Δτ changes only by cut-backs (steps that depend on no
    #                                  iteration count: the same on any number of ranks)
    min_dissipation: float = 1 / 4096  # smallest Δτ, as a fraction of the first one
    max_dissipation_ratio: float = 4.0   # reject a step whose law dissipates more than this × Δτ
    max_stored_share: float = 0.5    # Δτ at most this share of the committed state's stored energy
    #                                  (the tail to separation: the trapezoidal dissipation of a step
    #                                  is only as good as the force path is straight across it)
    end_force_fraction: float = 0.0  # end (separated) once |reaction| < this × its peak (0: never)
    event_tolerance: float = 1e-6    # event control: the load of an event is settled when the next
    #                                  event's scale is 1 to this (contact changes make it iterate)
    event_iterations: int = 8        # ... in at most this many solves
    handover_iterations: int = 12    # Newton iterations of a load step that can hand over to dissipation
    #                                  control: past the peak a load step that converges takes at most
    #                                  9 (cases 1 and 2 at the paper's mesh, docs/performance.md); one
    #                                  that needs more is at a snap-back, where the handover is the remedy

    def __post_init__(self):
        check_finite_range("max_step", self.max_step, low=0.0, high=1.0, low_open=True)
        check_finite_range("min_step", self.min_step, low=0.0, high=self.max_step, low_open=True)
        check_finite_range("initial_step", self.initial_step, low=0.0, high=1.0, low_open=True)
        check_finite_range("cutback", self.cutback, low=0.0, high=1.0, low_open=True, high_open=True)
        check_finite_range("growth", self.growth, low=1.0, high=10.0)
        check_int_range("max_post_step_passes", self.max_post_step_passes, low=0)
        check_choice("control", self.control, CONTROLS)
        check_finite_range("switch_fraction", self.switch_fraction, low=0.0, high=1.0, low_open=True)
        check_finite_range("reload_fraction", self.reload_fraction, low=0.0, high=0.5)
        check_int_range("optimal_iterations", self.optimal_iterations, low=1)
        check_finite_range("min_dissipation", self.min_dissipation, low=0.0, high=1.0, low_open=True)
        check_finite_range("max_dissipation_ratio", self.max_dissipation_ratio, low=1.0)
        check_finite_range("max_stored_share", self.max_stored_share, low=0.0, high=1.0, low_open=True)
        check_finite_range("end_force_fraction", self.end_force_fraction, low=0.0, high=1.0, high_open=True)
        check_finite_range("event_tolerance", self.event_tolerance, low=0.0, high=0.1, low_open=True)
        check_int_range("event_iterations", self.event_iterations, low=1)
        check_int_range("handover_iterations", self.handover_iterations, low=1)


@dataclass
class StepRecord:
    step: int
    load: float                  # the applied load value at the end of the step
    fraction: float              # λ: load / total load (volume control: the injected volume fraction)
    increment: float             # Δλ of this step (negative where the load falls past a snap-back)
    newton_iterations: int
    linear_iterations: int
    cutbacks: int
    post_step_passes: int
    changes: int                 # cells changed by the post-step routine
    unstable: bool               # load control at the minimum step broke or jumped its way through
    control: str = LOAD          # "load", "dissipation" or "event": how the step was controlled
    dissipation_step: float = math.nan   # energy dissipated in the step [J] (nan: no work pair)
    dissipation_total: float = math.nan  # ... since the start
    wall_s: float = 0.0          # the step's wall time [s]
    note: str = ""
    discarded: int = 0           # attempts of the step rolled back: cut-backs, switches, predictor retries
    discarded_s: float = 0.0     # ... their share of wall_s [s]
    direct_retries: int = 0      # solves of the step redone with MUMPS (their first Krylov solve failed)


@dataclass
class StepperReport:
    completed: bool
    final_fraction: float
    records: list[StepRecord] = field(default_factory=list)
    failure: str = ""
    end: str = ""                # "load": λ reached 1; "separated": the reaction fell (end_force_fraction)
    last_result: SolveResult | None = None

    @property
    def unstable_steps(self) -> list[int]:
        return [r.step for r in self.records if r.unstable]


@dataclass
class _Outcome:
    """What a phase returns: converged or not, why not, and its counts."""

    ok: bool
    why: str = ""
    result: SolveResult | None = None
    iterations: int = 0
    linear: int = 0
    passes: int = 0
    changes: int = 0
    dissipation: float = 0.0     # of the phase, where the problem has a work pair [J]
    notes: list[str] = field(default_factory=list)

    def then(self, later: _Outcome) -> _Outcome:
        """This phase followed by `later`: the later verdict, the counts summed."""
        return _Outcome(later.ok, later.why, later.result or self.result, self.iterations + later.iterations,
                        self.linear + later.linear, self.passes + later.passes, self.changes + later.changes,
                        self.dissipation + later.dissipation, self.notes + later.notes)


@dataclass
class _Tally:
    """Where one step's time went besides its converged solves: the attempts rolled back and their
    wall time, and the solves redone with MUMPS (`NewtonSolver.solve_with_fallback`)."""

    discarded: int = 0
    discarded_s: float = 0.0
    direct_retries: int = 0

    def discard(self, began: float) -> None:
        """An attempt begun at `began` (time.perf_counter) has been rolled back."""
        self.discarded += 1
        self.discarded_s += time.perf_counter() - began


@dataclass
class _Step:
    """A converged step: its outcome, cutbacks, whether load control forced its way, the control, and
    the Newton iterations of its advance (the re-solves after cuts are not counted: a step size says
    nothing about how hard a cut is to settle)."""

    out: _Outcome
    cutbacks: int
    unstable: bool
    mode: str
    advance_iterations: int


class LoadStepper:
    """Drive a `Problem` from its current load to the full load (or to separation). Stateful: the load
    fraction, the step count, the next increments, the control mode and the dissipation so far go into
    checkpoints."""

    key = "stepper"

    def __init__(
        self,
        problem: Problem,
        options: StepperOptions | None = None,
        on_step: Callable[[StepRecord], None] | None = None,
        load_scale: float = 1.0,
        log: Callable[[str], None] | None = None,
    ):
        self.problem = problem
        self.options = options or StepperOptions()
        if self.options.control == "dissipation" and problem.path is None:
            raise ValueError("control = 'dissipation' needs a problem with driven displacements")
        self.on_step = on_step
        self.load_scale = load_scale
        self.log = log or (lambda msg: None)
        self.fraction = problem.load_fraction()
        self.step = 0
        self.increment = min(self.options.initial_step, self.options.max_step)   # next Δλ
        self.mode = LOAD
        self.amount: float | None = None      # next Δτ [J] (dissipation control)
        self.first_amount: float | None = None
        self.dissipated = 0.0                 # total [J]
        self.last_dissipation = 0.0           # of the last step [J]
        self.peak_force = 0.0                 # largest |a| of the work pair so far
        self.last_result: SolveResult | None = None
        self.tally = _Tally()                 # of the step under way
        self.direction: np.ndarray | None = None   # the predictor: u's change over the last step ...
        self.direction_step = 0.0                  # ... and that step's Δλ
        self.path_direction: np.ndarray | None = None   # the path predictor: u's change over the last
        self.path_step = 0.0                            # dissipation step, its Δλ ...
        self.path_amount = 0.0                          # ... and its Δτ
        self.failed_load: float | None = None   # under dissipation control, the λ a load step failed
        #                                         to reach when it handed over, while nothing has been cut
        #                                         since (None: no such failure)

    # Stateful -----------------------------------------------------------------------------------
    def state(self) -> State:
        u = self.problem.u
        bs = u.function_space.dofmap.index_map_bs
        direction = np.zeros_like(u.x.array) if self.direction is None else self.direction
        path = np.zeros_like(u.x.array) if self.path_direction is None else self.path_direction
        return State(nodes={"predictor": direction.reshape(-1, bs), "path_predictor": path.reshape(-1, bs)},
                     values={"fraction": self.fraction, "step": self.step, "increment": self.increment,
                             "mode": self.mode, "amount": self.amount, "first_amount": self.first_amount,
                             "dissipated": self.dissipated, "last_dissipation": self.last_dissipation,
                             "peak_force": self.peak_force, "failed_load": self.failed_load,
                             "predictor_step": self.direction_step if self.direction is not None else None,
                             "path_predictor": None if self.path_direction is None else
                             [self.path_step, self.path_amount]})

    def restore_state(self, state: State) -> None:
        v = ADDED_STATE | state.values
        self.fraction, self.step, self.increment = float(v["fraction"]), int(v["step"]), float(v["increment"])
        self.mode, self.amount, self.first_amount = v["mode"], v["amount"], v["first_amount"]
        self.dissipated, self.peak_force = float(v["dissipated"]), float(v["peak_force"])
        self.last_dissipation = float(v["last_dissipation"])
        self.failed_load = None if v["failed_load"] is None else float(v["failed_load"])
        self.direction = None
        if v["predictor_step"] is not None:
            self.direction = state.nodes["predictor"].reshape(-1).copy()
            self.direction_step = float(v["predictor_step"])
        self.path_direction = None
        if v["path_predictor"] is not None:
            self.path_direction = state.nodes["path_predictor"].reshape(-1).copy()
            self.path_step, self.path_amount = (float(x) for x in v["path_predictor"])

    # the predictor ------------------------------------------------------------------------------
    def _predict(self, size: float) -> None:
        """Before a load step of Δλ = `size` from the committed u: u ← u + (size/Δλ_last) Δu_last, the
        displacement extrapolated along the last step (its Dirichlet values are the target's: they are
        linear in λ). Newton then starts at second order in Δλ from the solution instead of at first."""
        if self.options.predictor and self.problem.predictable and self.direction is not None:
            self.problem.u.x.array[:] += (size / self.direction_step) * self.direction

    def _predict_path(self, amount: float) -> None:
        """Before a dissipation step of Δτ = `amount` from the committed state: (u, λ) moved along the
        last dissipation step, scaled by Δτ/Δτ_last (the secant predictor of arc-length methods): the
        first attempt of every dissipation step that follows a clean one (`StepperOptions.predictor`;
        Newton then starts at second order in Δτ from the solution), and, whatever that option, the
        retry where the committed state does not determine λ (`BorderedNewton.undetermined`): on a
        path that turns through the secant's direction, dτ/dλ vanishes at a state that is dissipating,
        and the linearisation there has no bound; a state along the path a step on has one."""
        scale = amount / self.path_amount
        self.problem.set_load(self.fraction + scale * self.path_step)
        self.problem.u.x.array[:] += scale * self.path_direction

    def _remember(self, step: _Step, start: np.ndarray, increment: float) -> None:
        """After a converged step from the displacement `start`: its change is the next predictor if it
        was a load step (no event, nothing changed by its settle, not forced) of positive Δλ, and the
        next path predictor if it was such a dissipation step (of Δλ ≠ 0 and positive dissipation);
        a step of either kind clears the other's (a predictor extrapolates from the step before)."""
        self.direction = self.path_direction = None
        if step.unstable or step.out.changes != 0:
            return
        if step.mode == LOAD and increment > 0.0:
            self.direction = self.problem.u.x.array - start
            self.direction_step = increment
        elif step.mode == DISSIPATION and increment != 0.0 and step.out.dissipation > 0.0:
            self.path_direction = self.problem.u.x.array - start
            self.path_step, self.path_amount = increment, step.out.dissipation

    # phases ---------------------------------------------------------------------------------------
    def _solve(self, solver: Solver, max_iterations: int | None = None, secant: bool = False) -> _Outcome:
        result = self.last_result = solver.solve(max_iterations, secant)
        why = "" if result.converged else f"Newton {result.reason_name} (KSP {result.ksp_reason_name})"
        notes = []
        if result.direct_retry:
            self.tally.direct_retries += 1
            redo = "MUMPS: the Krylov solve of the first iteration had failed"
            if why:
                why += f" with {redo}"
            else:
                notes.append(f"solved with {redo}")
        return _Outcome(result.converged, why, result, result.iterations, result.linear_iterations,
                        notes=notes)

    def _advance(self, kind: str, size: float, start, predicted: bool = False, handover: bool = False
                 ) -> tuple[_Outcome, str] | None:
        """Phase 1: solve the step of `size` (Δτ under dissipation control, Δλ under load control; event
        control has none) from the committed state, whose work pair is `start`; accept it. Returns the
        outcome and how the step was controlled in the end (a load step that passes an onset of a law
        with events becomes that event), or None: event control has no event before the full load.
        `predicted`: a dissipation step starts from the path predictor (`_predict_path`). `handover`: a
        load step whose failure hands over to dissipation control, solved in at most
        `handover_iterations` Newton iterations (the rest of the default's would be spent at a
        snap-back)."""
        p, o = self.problem, self.options
        if kind == EVENT:
            out = self._advance_event()
            if out is None:
                return None
        elif kind == DISSIPATION:
            p.path.begin(size, start)
            if predicted:
                self._predict_path(size)
            out = self._solve(p.path.solver)
            if out.ok:
                lam = p.load_fraction()
                law = p.path.law_dissipation()
                if not lam > 0.0:
                    out.ok, out.why = False, f"the load fraction fell to {lam:.4g}"
                elif law > o.max_dissipation_ratio * size:
                    out.ok, out.why = False, (f"the law dissipated {law:.4g} J for Δτ = {size:.4g} J: Newton "
                                              "found a far state on the path (e.g. full separation)")
        else:
            p.set_load(self.fraction + size)
            self._predict(size)
            out = self._solve(p.solver, o.handover_iterations if handover else None)
            scale = p.events.scale() if out.ok and self._events() is not None else math.inf
            if scale < 1.0 - o.event_tolerance:
                event = self._advance_event(scale)   # an onset inside the step: go back to it
                if event is not None:
                    kind, out = EVENT, out.then(event)
        if out.ok:
            out.ok, out.why = p.hooks.accept()
        return out, kind

    def _events(self) -> Events | None:
        """The problem's events where event control is on (dissipation control of a law with events)."""
        return self.problem.events if self.options.control == "dissipation" else None

    def _advance_event(self, scale: float | None = None) -> _Outcome | None:
        """Event control (sequentially linear analysis: Rots & Invernizzi 2004): between events a
        staggered law is a secant solid, positively homogeneous of degree 1 in the load, so scaling the
        load by the next event's scale s reaches that event exactly; contact changes on the way make it
        iterate, λ ← λ s, until s = 1 to `event_tolerance`. The load may fall (s < 1: cells past their
        onset after the last event's release) or rise. `scale`: the next event's, if known at the
        current state. None: no event before the full load."""
        p, o = self.problem, self.options
        out = _Outcome(True)
        lam = p.load_fraction()
        for _ in range(o.event_iterations):
            scale = p.events.scale() if scale is None else scale
            if abs(scale - 1.0) <= o.event_tolerance:
                p.events.arm()
                return out
            if not math.isfinite(scale) or lam * scale >= 1.0:
                return None
            lam *= scale
            p.set_load(lam)
            out = out.then(self._solve(p.solver))
            if not out.ok:
                return out
            scale = None                         # the state moved: ask again
        scale = p.events.scale()
        p.events.arm()                           # the state reached: its cells past their onset start
        out.notes.append(f"event load settled to {abs(scale - 1.0):.2g} in {o.event_iterations} solves")
        return out

    def _settle(self, mode: str, pair, last_resort: bool = False) -> _Outcome:
        """Phase 2: commit, then cut and re-solve under the same control until nothing changes.

        Under dissipation control a change (a cut, a damage jump) releases at once the energy the
        changed cells stored; the re-solve prescribes that release as the dissipation from the state
        before the change, so the load stays where the changed solid can carry it (re-solving at a
        fixed load diverges past a snap-back; prescribing nothing would unload it). The change is no
        motion: where it moves the displacement-like member b of the work pair at fixed u (a cut that
        joins a pressurised crack adds its opening to V), the load does no work across that jump, and
        the dissipation is measured from (a₀, b after the change) (docs/design.md §8). A staggered law
        (`PathControl.implicit` False) changes its history only between solves: its re-solves keep the
        load (the release at fixed displacement underestimates what an event at that load releases,
        and prescribing it would lower the load at every event) and fall back to the prescribed release
        only where the fixed load has no equilibrium. A fixed-load re-solve that diverges is retried,
        from the state before it, with the secant iterations of the jump (full steps: where a line search
        stalls on the kinks of penalty contact they go through) for a staggered law and under
        `last_resort` (the settle of a load step that phase 3 forced through, as the jump itself was).
        Under `last_resort` with dissipation control on, a fixed-load re-solve that fails that way too
        falls back to the prescribed release, as under dissipation control: the forced step is at a
        snap-back, where the fixed load the cut weakened may have no equilibrium (the elliptical crack
        at the paper's mesh stopped so, docs/design.md §8)."""
        p, o = self.problem, self.options
        out = _Outcome(True)
        by_dissipation = mode in (DISSIPATION, EVENT)
        staggered = by_dissipation and not p.path.implicit
        releases = by_dissipation or (last_resort and o.control == "dissipation" and pair is not None)
        while True:
            stored = p.path.energy() if releases else 0.0
            p.hooks.commit()
            if out.passes == o.max_post_step_passes:
                out.notes.append(f"post-step loop reached its bound of {out.passes} passes: the state may "
                                 "still change at this load")
                return out
            n = p.hooks.post_step()
            if n == 0:
                return out
            out.passes += 1
            out.changes += n
            lam = p.load_fraction()
            # the committed pair with b after the change, and the work the secant formula would count
            # across b's jump at fixed u (none is done): 0 where b is the load fraction
            shifted = None if pair is None else (pair[0], p.work()[1])
            jump = 0.0 if pair is None else 0.5 * pair[0] * (shifted[1] - pair[1])
            solved = None
            if staggered or not by_dissipation:
                before = p.u.x.array.copy()
                solved = self._solve(p.solver)
                if not solved.ok and (last_resort or staggered) and o.jump_iterations > 0:
                    p.u.x.array[:] = before
                    solved = solved.then(self._solve(p.solver, o.jump_iterations, secant=True))
            if releases and (solved is None or not solved.ok):
                if solved is not None:              # back to the state before the fixed-load re-solve
                    p.u.x.array[:] = before
                    p.set_load(lam)
                release = max(stored - p.path.energy() + jump, 0.0)
                p.path.begin(release, shifted)
                retry = self._solve(p.path.solver)
                if solved is not None and retry.ok:
                    retry.notes.append(f"no equilibrium at the load after cutting {n} cells: released "
                                       f"{release:.4g} J, λ {lam:.6g} -> {p.load_fraction():.6g}")
                solved = retry if solved is None else solved.then(retry)
                if solved.ok and not p.load_fraction() > COLLAPSED * lam:
                    # a release small against the stored energy leaves the constraint satisfied by
                    # every state on the secant through the start, the unloaded one included
                    solved.ok = False
                    solved.why = (f"the load fell from {lam:.4g} to {p.load_fraction():.4g} (the unloaded "
                                  "state: no equilibrium at this load)")
            out.iterations += solved.iterations
            out.linear += solved.linear
            out.result = solved.result
            if not solved.ok:
                out.ok, out.why = False, f"the re-solve after cutting {n} cells: {solved.why}"
                return out
            out.notes += solved.notes
            if pair is not None:
                new = p.work()
                out.dissipation += dissipated(shifted, new) - jump
                pair = new

    def _recover(self, target: float, saved) -> tuple[_Outcome, float] | None:
        """Phase 3, load control at the minimum step with no equilibrium near the last one at `target`.

        First let the law break its critical cells explicitly (chosen in the current state: the last
        converged one, or the state after the previous pass) and re-solve at the same load, up to
        `max_forced_breaks` times; then jump one `max_step` ahead with secant iterations. Returns
        (outcome, load fraction reached) or None (the problem rolled back)."""
        p, o = self.problem, self.options
        broken = 0
        committed = p.u.x.array.copy()
        for attempt in range(o.max_forced_breaks):
            p.u.x.array[:] = committed        # the cells are chosen in the last converged state
            n = p.hooks.force()
            if n == 0:
                break
            broken += n
            p.set_load(target)
            out = self._solve(p.solver)
            if out.ok:
                out.notes.append(f"broke {broken} critical cells explicitly ({attempt + 1} passes)")
                return out, target
        rollback(p.stateful, saved)
        if o.jump_iterations > 0:
            jump = min(self.fraction + o.max_step, 1.0)
            p.set_load(jump)
            out = self._solve(p.solver, o.jump_iterations, secant=True)
            if out.ok:
                out.notes.append(f"jumped to load fraction {jump:.6g} ({out.iterations} secant iterations)")
                return out, jump
            rollback(p.stateful, saved)
        return None

    # the step -------------------------------------------------------------------------------------
    def _size(self) -> tuple[str, float, bool]:
        """(how the advance is controlled: LOAD, DISSIPATION or EVENT; its size: Δλ or Δτ (EVENT: none);
        whether it is the smallest allowed (an event always is: it has no size to cut back))."""
        o, p = self.options, self.problem
        if self.mode == DISSIPATION and p.path.implicit:
            smallest = o.min_dissipation * self.first_amount * (1 + 1e-12)
            return DISSIPATION, self.amount, self.amount <= smallest
        if self.mode == DISSIPATION and self._events() is not None:
            return EVENT, 0.0, True
        size = min(self.increment, 1.0 - self.fraction)
        return LOAD, size, size <= o.min_step * (1 + 1e-12)

    def _step(self, start) -> _Step | str:
        """One converged step from the committed state (work pair `start`), or the failure message
        (the problem rolled back to the committed state)."""
        p, o = self.problem, self.options
        saved = snapshot(p.stateful)
        cutbacks, switched = 0, set()
        # a dissipation step that follows a clean one starts from the path predictor; once that has
        # been tried (and failed) the step goes on from the committed state
        predicted = o.predictor and self.path_direction is not None
        tried_predictor = False
        began = None
        while True:
            if began is not None:
                self.tally.discard(began)           # the last pass of this loop was rolled back
            began = time.perf_counter()
            mode = self.mode
            kind, size, at_min = self._size()
            if p.events is not None:
                p.events.hold(self._events() is not None)
            handover = self._hands_over(mode, switched)
            advanced = self._advance(kind, size, start, predicted, handover)
            if advanced is None:                      # no event before the full load: load control
                rollback(p.stateful, saved)
                self.mode, self.increment = LOAD, min(self.increment, 1.0 - self.fraction)
                continue
            out, kind = advanced
            if kind == EVENT:
                mode = self.mode = DISSIPATION        # event control from the first event on
            by_dissipation = kind == DISSIPATION
            unstable = False
            if (not out.ok and mode == LOAD and at_min and o.accept_at_min_step and out.result is not None
                    and out.result.converged):
                unstable = True                       # accepted although `accept` rejected it
                out.notes.append(f"unstable: {out.why} even at the minimum step")
                self.log(f"step {self.step + 1}: {out.notes[-1]}")
                out.ok = True
            if out.ok and by_dissipation and p.load_fraction() > 1.0:
                # the full load lies inside this step: finish it under load control
                rollback(p.stateful, saved)
                self.mode, self.increment = LOAD, 1.0 - self.fraction
                continue
            if out.ok:
                pair = p.work() if start is not None else None
                if pair is not None:
                    out.dissipation = dissipated(start, pair)
                advance = out.iterations
                out = out.then(self._settle(kind if kind == EVENT else mode, pair))
                if out.ok:
                    return _Step(out, cutbacks, unstable, kind if kind == EVENT else mode, advance)
            rollback(p.stateful, saved)
            if by_dissipation and predicted:
                # the predicted start did not lead to the path: the same Δτ from the committed state
                predicted, tried_predictor = False, True
                self.log(f"step {self.step + 1}: from the path predictor: {out.why}; from the committed "
                         "state")
                continue
            undetermined = by_dissipation and p.path.solver.undetermined
            if undetermined and not tried_predictor and self.path_direction is not None:
                # the last step dissipated: the state is on a path that turns through the secant
                predicted = True
                self.log(f"step {self.step + 1}: the committed state does not determine λ; from the path "
                         "predictor")
                continue
            if undetermined:
                # an elastic state (e.g. unloaded by a cut), or one the path predictor did not get past
                # either: it must reload before it dissipates again
                self.mode = LOAD
                self.log(f"step {self.step + 1}: load control (the state is elastic: no dissipation to "
                         "prescribe)")
                continue
            hands_back = handover and DISSIPATION not in switched
            if hands_back or (mode == DISSIPATION and at_min and mode not in switched):
                if hands_back:
                    # the failed Δλ is too large from here: load control resumes at the cut-back one,
                    # and not before the path has passed the load it failed to reach
                    self.increment = max(size * o.cutback, o.min_step)
                    self.failed_load = self.fraction + size
                self._switch(mode, out.why)
                switched.add(mode)
                continue
            if mode == LOAD and at_min:
                self.tally.discard(began)
                return self._recover_or_fail(size, out.why, saved, cutbacks, start)
            if at_min or handover:
                # both controls failed: dissipation control at its smallest Δτ, and load control at its
                # smallest Δλ or past the peak (a handover would repeat the failed dissipation attempt):
                # the last resort of load control
                self.mode = LOAD
                self.tally.discard(began)
                return self._recover_or_fail(min(o.min_step, 1.0 - self.fraction), out.why, saved, cutbacks,
                                             start)
            cutbacks += 1
            if by_dissipation:
                self.amount = max(size * o.cutback, o.min_dissipation * self.first_amount)
                self.log(f"step {self.step + 1}: cut back after {time.perf_counter() - began:.1f} s "
                         f"({out.why}); Δτ {size:.3g} -> {self.amount:.3g} J")
            else:
                self.increment = max(size * o.cutback, o.min_step)
                self.log(f"step {self.step + 1}: cut back after {time.perf_counter() - began:.1f} s "
                         f"({out.why}); Δλ {size:.3g} -> {self.increment:.3g}")

    def _recover_or_fail(self, size: float, why: str, saved, cutbacks: int, start) -> _Step | str:
        """Load control at its minimum step failed: the recovery of phase 3, or the failure message."""
        recovered = self._recover(self.fraction + size, saved)
        head = (f"step {self.step + 1}: no convergence at load fraction {self.fraction + size:.6g} with the "
                f"minimum step {size:.3g}: {why}; ")
        if recovered is None:
            return head + "breaking the critical cells and the jump ahead did not converge either"
        rec, reached = recovered
        pair = self.problem.work() if start is not None else None
        if pair is not None:
            rec.dissipation = dissipated(start, pair)
        out = rec.then(self._settle(LOAD, pair, last_resort=True))
        if out.ok:
            out.notes = ([f"unstable: {why} at the minimum step; " + "; ".join(rec.notes)]
                         + out.notes[len(rec.notes):])
            self.log(f"step {self.step + 1}: {out.notes[0]}")
            return _Step(out, cutbacks, True, LOAD, rec.iterations)
        rollback(self.problem.stateful, saved)
        done = "; ".join(rec.notes)
        return head + f"the recovery reached load fraction {reached:.6g} ({done}), but {out.why}"

    def _hands_over(self, mode: str, switched: set[str]) -> bool:
        """Whether a load attempt of this step is past the peak, where a failure would hand over to
        dissipation control: once dissipation has begun, at most once a step. Such an attempt gets
        `handover_iterations`; failing, it hands over unless dissipation control has already failed at
        its smallest Δτ in this step (`_step`: that attempt would be repeated as it was): then both
        controls have failed, and the step goes to the last resort at the smallest Δλ."""
        return (self.options.control == "dissipation" and mode == LOAD and LOAD not in switched
                and self.last_dissipation > 0.0)

    def _switch(self, mode: str, why: str) -> None:
        """Dissipation control: the other mode after a failed attempt, at most once each way a step: a
        load attempt where it `_hands_over` and dissipation control has not failed in the step, a
        dissipation attempt at its smallest Δτ."""
        if mode == LOAD:
            self._to_dissipation(self.amount or self.last_dissipation, f"a load step failed: {why}")
        else:
            self.mode = LOAD
            self.log(f"step {self.step + 1}: dissipation control failed at its smallest Δτ ({why}); "
                     "back to load control")

    def _to_dissipation(self, amount: float, why: str) -> None:
        self.mode = DISSIPATION
        self.amount = amount
        if self.first_amount is None:
            self.first_amount = amount
        self.log(f"step {self.step + 1}: dissipation control ({why}); Δτ = {amount:.4g} J")

    def _adapt(self, step: _Step, increment: float, work: float) -> None:
        """After a converged step: the next increment and mode. The mode switches on the share of the
        step's work it dissipated, ΔD/ΔW = ½ (1 − tangent/secant stiffness) for a secant-unloading
        structure: to dissipation control at `switch_fraction`, back at `reload_fraction` (and λ
        growing; after a handover, λ past the load that failed: `_passed_failed_load`): a hysteresis,
        so that the modes do not alternate; on the switch Δτ is the step's
        dissipation, or the Δτ the last dissipation phase left where that is smaller. Event control
        has no increment and follows reloading too: it keeps the load step for when it hands over, and
        its mode. A converged load step or a cut clears the load a handover failed at: load control
        has reached a load since, or the solid has changed."""
        if step.mode == LOAD or step.out.changes > 0:
            self.failed_load = None
        if step.mode == EVENT:
            return
        o, out = self.options, step.out
        dissipation = out.dissipation
        share = dissipation / work if work > 0 else math.inf
        if step.mode == LOAD or not self.problem.path.implicit:
            if out.result is not None and out.result.iterations <= o.easy_iterations and step.cutbacks == 0:
                self.increment = min(max(increment, o.min_step) * o.growth, o.max_step)
            else:
                self.increment = min(max(increment, o.min_step), o.max_step)
        if step.mode == LOAD:
            if o.control == "dissipation" and dissipation > 0 and share >= o.switch_fraction:
                # back in dissipation control, Δτ resumes where the last dissipation phase left it
                amount = dissipation if self.amount is None else min(dissipation, self.amount)
                self._to_dissipation(amount, f"the step dissipated {dissipation:.4g} J, {share:.2g} of "
                                             "its work")
            return
        factor = min(0.5 ** ((step.advance_iterations - o.optimal_iterations) / 4), 2.0) if o.adapt else 1.0
        if abs(increment) > o.max_step:     # no larger load steps than load control would take
            factor = min(factor, o.max_step / abs(increment))
        amount = min(self.amount * factor, o.max_stored_share * self.problem.path.energy())
        self.amount = max(amount, o.min_dissipation * self.first_amount)
        if increment > 0.0 and share <= o.reload_fraction and self._passed_failed_load():
            self.mode = LOAD
            self.log(f"step {self.step}: back to load control (λ grows and the step dissipated {share:.2g} "
                     "of its work: elastic reloading)")

    def _passed_failed_load(self) -> bool:
        """Whether λ has passed the load that load control failed to reach when it handed over to this
        dissipation phase (or no such failure stands: the phase began by the switch_fraction rule, or
        a cut has changed the solid since). Before, a step that dissipates little is no sign that load
        control can go on: it would be asked for that load again (the elliptical crack at the paper's
        mesh: load steps failing at the smallest Δλ, one a step, between dissipation steps of 1e-7 J
        that each found 'elastic reloading', docs/design.md §8)."""
        return self.failed_load is None or self.problem.load_fraction() > self.failed_load

    def _separated(self, pair: tuple[float, float]) -> bool:
        """Whether the reaction of the work pair has fallen below end_force_fraction of its peak."""
        fraction = self.options.end_force_fraction
        return fraction > 0 and self.peak_force > 0 and abs(pair[0]) < fraction * self.peak_force

    def run(self, max_steps: int | None = None) -> StepperReport:
        """Step until the load fraction reaches 1, the reaction falls below `end_force_fraction` of its
        peak, or `max_steps`; never raises on divergence."""
        p = self.problem
        report = StepperReport(completed=False, final_fraction=self.fraction)
        t_start = time.perf_counter()
        f_start = self.fraction
        pair = p.work()
        while self.fraction < 1.0 - 1e-12:
            # checked before a step, so that a run resumed from the checkpoint of its last step ends too
            if pair is not None and self._separated(pair):
                report.completed, report.end = True, "separated"
                report.final_fraction = self.fraction
                self.log(f"separated: the reaction is {abs(pair[0]) / self.peak_force:.2g} of its peak")
                return report
            if max_steps is not None and len(report.records) >= max_steps:
                break
            t_step = time.perf_counter()
            self.tally = _Tally()
            lam0 = self.fraction
            start = self.problem.u.x.array.copy()
            step = self._step(pair)
            if isinstance(step, str):
                report.failure = step
                report.final_fraction = self.fraction
                report.last_result = self.last_result
                return report
            out = step.out
            report.last_result = out.result
            if out.result is not None and out.result.at_floor:
                out.notes.append("Newton stopped at the round-off floor")
            self.fraction = p.load_fraction()
            self.step += 1
            new = p.work()
            work = math.nan
            if new is not None:
                work = 0.5 * (pair[0] + new[0]) * (new[1] - pair[1])
                self.dissipated += out.dissipation
                self.last_dissipation = out.dissipation
                self.peak_force = max(self.peak_force, abs(new[0]))
            pair = new
            increment = self.fraction - lam0
            record = StepRecord(self.step, self.fraction * self.load_scale, self.fraction, increment,
                                out.iterations, out.linear, step.cutbacks, out.passes, out.changes,
                                step.unstable,
                                control=step.mode,
                                dissipation_step=out.dissipation if new is not None else math.nan,
                                dissipation_total=self.dissipated if new is not None else math.nan,
                                wall_s=time.perf_counter() - t_step, note="; ".join(out.notes),
                                discarded=self.tally.discarded, discarded_s=self.tally.discarded_s,
                                direct_retries=self.tally.direct_retries)
            report.records.append(record)
            self._remember(step, start, increment)
            self._adapt(step, increment, work)
            if self.on_step is not None:
                self.on_step(record)
            elapsed = time.perf_counter() - t_start
            done = self.fraction - f_start
            # the load fraction paces a run up to its peak only: past it λ falls and rises by the teeth
            # of a saw-tooth path, and the reaction (F/F_peak) is the progress towards separation
            past_peak = new is not None and abs(new[0]) < (1.0 - 1e-9) * self.peak_force
            if past_peak:
                eta = "ETA — (past the peak)"
            else:
                eta = f"ETA {elapsed * (1.0 - self.fraction) / done:6.1f} s" if done > 0 else "ETA —"
            energy = ""
            if new is not None:
                share = abs(new[0]) / max(self.peak_force, 1e-300)
                energy = f"  D {self.dissipated:.4g} J  F/F_peak {share:.3f}"
            self.log(f"step {self.step:4d}  {step.mode:11s} λ {self.fraction:.5g} ({record.load:.4g})  "
                     f"Newton {out.iterations:2d}  KSP {out.linear:4d}  changed {out.changes:3d}{energy}  "
                     f"{eta}")
        report.completed = self.fraction >= 1.0 - 1e-12
        report.end = "load" if report.completed else ""
        report.final_fraction = self.fraction
        return report
