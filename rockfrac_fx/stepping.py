"""Load stepping with cut-back and regrowth, and the post-step loop of the element partition method.

One step: set the load, Newton-solve, ask the scene whether the converged state is acceptable (for
instance, not too many bonds broken at once), commit the irreversible history, let the post-step
routine change the discretisation (cut cells) and re-solve at the same load until nothing changes.
A rejected or diverged step is restored and retried with a smaller increment; below `min_step` the run
stops with a report and keeps the last converged state.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from dolfinx import fem

from rockfrac_fx.solver import NewtonSolver, SolveResult


class StepHooks(Protocol):
    """What a scene plugs into the stepper. Every method is collective (called on all ranks)."""

    def accept(self) -> tuple[bool, str]:
        """After a converged solve: is the state acceptable? (False, why) asks for a smaller step."""

    def commit(self) -> None:
        """Make the converged state the new history (bond stretches, damage)."""

    def post_step(self) -> int:
        """Change the discretisation after a committed step (cut cells); number of changes (0 = none)."""

    def restore(self) -> None:
        """Undo trial changes of the state back to the last committed step."""

    def force(self) -> int:
        """No equilibrium near the last state: break the critical cells of the current state (the
        last converged one: deterministic and rank-independent) explicitly; number broken (0: none)."""


def within_limit(count: Callable[[], int], limit: int | None, what: str, name: str) -> tuple[bool, str]:
    """`accept` of a hook that bounds how much changes in one step: (False, why) above `limit`."""
    if limit is None:
        return True, ""
    n = count()
    if n > limit:
        return False, f"{n} cells {what} (limit {name} = {limit})"
    return True, ""


class NoHooks:
    """Hooks of a scene without history or cutting (linear elasticity)."""

    def accept(self) -> tuple[bool, str]:
        return True, ""

    def commit(self) -> None:
        pass

    def post_step(self) -> int:
        return 0

    def restore(self) -> None:
        pass

    def force(self) -> int:
        return 0


@dataclass(frozen=True)
class StepperOptions:
    """Load-increment control. Steps are fractions of the total load (0 < step <= 1)."""

    initial_step: float = 0.1
    min_step: float = 1e-4
    max_step: float = 0.1
    cutback: float = 0.5             # factor applied to the step after a failure
    growth: float = 1.5              # factor applied after an easy step
    easy_iterations: int = 4         # Newton iterations at or below which a step counts as easy
    max_post_step_passes: int = 10   # bound on re-solves at one load after cutting cells
    accept_at_min_step: bool = True  # at min_step, accept a state `accept` rejects (flagged unstable)
    max_forced_breaks: int = 20      # at min_step, passes of explicit breaking of critical cells
    jump_iterations: int = 100       # at min_step, a diverged solve is retried one max_step ahead with
    #                                  this many Newton iterations; the state it reaches is accepted,
    #                                  flagged unstable (snap-back); 0 disables


@dataclass
class StepRecord:
    step: int
    load: float                  # the applied load value at the end of the step
    fraction: float              # load / total load
    increment: float             # fraction increment of this step
    newton_iterations: int
    linear_iterations: int
    cutbacks: int
    post_step_passes: int
    changes: int                 # cells changed by the post-step routine
    unstable: bool               # accepted at the minimum step although `accept` rejected it
    note: str = ""


@dataclass
class StepperReport:
    completed: bool
    final_fraction: float
    records: list[StepRecord] = field(default_factory=list)
    failure: str = ""
    last_result: SolveResult | None = None

    @property
    def unstable_steps(self) -> list[int]:
        return [r.step for r in self.records if r.unstable]


class LoadStepper:
    """Drive `set_load(fraction)` from the current fraction to 1 with adaptive increments."""

    def __init__(
        self,
        solver: NewtonSolver,
        set_load: Callable[[float], None],
        hooks: StepHooks | None = None,
        options: StepperOptions | None = None,
        on_step: Callable[[StepRecord], None] | None = None,
        load_scale: float = 1.0,
        log: Callable[[str], None] | None = None,
    ):
        self.solver = solver
        self.set_load = set_load
        self.hooks = hooks or NoHooks()
        self.options = options or StepperOptions()
        self.on_step = on_step
        self.load_scale = load_scale
        self.log = log or (lambda msg: None)
        self.fraction = 0.0
        self.step = 0
        self.increment: float | None = None   # next increment (None: initial_step); set to resume a run
        self._saved = solver.u.x.array.copy()

    def _save(self) -> None:
        self._saved[:] = self.solver.u.x.array

    def _restore(self, u: fem.Function) -> None:
        u.x.array[:] = self._saved
        self.hooks.restore()

    def _solve(self, max_iterations: int | None = None,
               secant: bool = False) -> tuple[SolveResult, bool, str]:
        result = self.solver.solve(max_iterations, secant)
        if not result.converged:
            return result, False, f"Newton {result.reason_name} (KSP {result.ksp_reason_name})"
        ok, why = self.hooks.accept()
        return result, ok, why

    def _recover(self, u: fem.Function, target: float) -> tuple[SolveResult, float, str] | None:
        """Unstable growth at the minimum step: no equilibrium near the last one at `target`.

        First let the law break its critical cells explicitly (chosen in the current state: the last
        converged one, or the state after the previous pass) and re-solve at the same load, up to
        `max_forced_breaks` times; then jump one `max_step` ahead with secant iterations. Returns
        (result, load fraction, note) or None."""
        o = self.options
        broken = 0
        for attempt in range(o.max_forced_breaks):
            n = self.hooks.force()
            self._restore(u)
            if n == 0:
                break
            broken += n
            self.set_load(target)
            result = self.solver.solve()
            if result.converged:
                return result, target, f"broke {broken} critical cells explicitly ({attempt + 1} passes)"
        self._restore(u)
        if o.jump_iterations > 0:
            jump_target = min(self.fraction + o.max_step, 1.0)
            self.set_load(jump_target)
            result = self.solver.solve(o.jump_iterations, secant=True)
            if result.converged:
                return result, jump_target, (f"jumped to load fraction {jump_target:.6g} "
                                             f"({result.iterations} secant iterations)")
            self._restore(u)
        return None

    def run(self, max_steps: int | None = None) -> StepperReport:
        """Step until the load fraction reaches 1 (or `max_steps`); never raises on divergence."""
        o = self.options
        u = self.solver.u
        report = StepperReport(completed=False, final_fraction=self.fraction)
        dt = min(o.initial_step, o.max_step) if self.increment is None else self.increment
        t_start = time.perf_counter()
        f_start = self.fraction
        while self.fraction < 1.0 - 1e-12:
            if max_steps is not None and len(report.records) >= max_steps:
                break
            dt = min(dt, 1.0 - self.fraction)
            self._save()
            cutbacks, unstable, note = 0, False, ""
            while True:
                target = self.fraction + dt
                self.set_load(target)
                result, ok, why = self._solve()
                report.last_result = result
                at_min = dt <= o.min_step * (1 + 1e-12)
                if ok:
                    break
                if result.converged and at_min and o.accept_at_min_step:
                    unstable, note = True, f"unstable: {why} even at the minimum step"
                    self.log(f"step {self.step + 1}: {note}")
                    break
                self._restore(u)
                if at_min and not result.converged:
                    recovered = self._recover(u, target)
                    if recovered is not None:
                        result, target, note = recovered
                        unstable, dt = True, target - self.fraction
                        self.log(f"step {self.step + 1}: unstable: {why} at the minimum step; {note}")
                        break
                    why += "; breaking the critical cells and the jump ahead did not converge either"
                if at_min:
                    self.set_load(self.fraction)
                    report.failure = (f"step {self.step + 1}: no convergence at load fraction {target:.6g} "
                                      f"with the minimum step {dt:.3g}: {why}")
                    report.final_fraction = self.fraction
                    return report
                cutbacks += 1
                self.log(f"step {self.step + 1}: cut back ({why}); increment {dt:.3g} -> "
                         f"{max(dt * o.cutback, o.min_step):.3g}")
                dt = max(dt * o.cutback, o.min_step)
            iterations, linear = result.iterations, result.linear_iterations
            self.hooks.commit()
            passes = changes = 0
            while passes < o.max_post_step_passes:
                n = self.hooks.post_step()
                if n == 0:
                    break
                passes += 1
                changes += n
                result = self.solver.solve()
                iterations += result.iterations
                linear += result.linear_iterations
                if not result.converged:
                    # cutting released more than the step can carry: unstable growth, or a stop
                    recovered = self._recover(u, target)
                    if recovered is None:
                        self.set_load(self.fraction)
                        report.failure = (f"step {self.step + 1}: the re-solve after cutting {n} cells at "
                                          f"load fraction {target:.6g} did not converge "
                                          f"({result.reason_name}), nor did the recovery")
                        report.final_fraction = self.fraction
                        return report
                    result, target, how = recovered
                    unstable, dt = True, target - self.fraction
                    note = (note + "; " if note else "") + f"unstable after cutting: {how}"
                    self.log(f"step {self.step + 1}: {note}")
                self.hooks.commit()
            else:
                note = (note + "; " if note else "") + (f"post-step loop reached its bound of {passes} "
                                                        "passes: the state may still change at this load")
            if result.at_floor:
                note = (note + "; " if note else "") + "Newton stopped at the round-off floor"
            self.step += 1
            self.fraction = target
            record = StepRecord(self.step, target * self.load_scale, target, dt, iterations, linear,
                                cutbacks, passes, changes, unstable, note)
            report.records.append(record)
            if result.iterations <= o.easy_iterations and cutbacks == 0:
                dt = min(dt * o.growth, o.max_step)
            self.increment = dt
            if self.on_step is not None:
                self.on_step(record)
            elapsed = time.perf_counter() - t_start
            done = self.fraction - f_start
            eta = elapsed * (1.0 - self.fraction) / done if done > 0 else math.nan
            self.log(f"step {self.step:4d}  load {record.load:.5g} ({100 * target:5.1f}%)  "
                     f"Newton {iterations:2d}  KSP {linear:4d}  changed {changes:3d}  ETA {eta:6.1f} s")
        report.completed = self.fraction >= 1.0 - 1e-12
        report.final_fraction = self.fraction
        return report
