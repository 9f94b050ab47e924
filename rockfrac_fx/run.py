"""Drive a scene through its load steps and write what happened.

A case script builds a `Scene`, then `Run(scene, ...).execute()` steps it with the `LoadStepper`,
prints progress on rank 0 (step, load, Newton iterations, ETA), writes the fields, one history row and
the summary every step, and returns the exit code: 0 when the whole load was applied, 3 when the
stepper stopped (the message says where and why; the last converged state is what was written).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from dolfinx import fem

from rockfrac_fx import checkpoint
from rockfrac_fx.output import CrackWriter, RunOutput, gather_crack, json_default
from rockfrac_fx.scene import Scene
from rockfrac_fx.stepping import LoadStepper, StepperOptions, StepRecord
from rockfrac_fx.validate import EXIT_NOT_CONVERGED, ParameterError

# options that may differ between a run and its restart
RESTART_FREE = ("out", "restart", "checkpoint_every", "max_steps")
# Every parameter added after checkpoints had been written is registered here, or a restart from
# such a checkpoint is refused. ADDED_KNOBS: solver knobs, whose value the state does not depend on
# (a restart takes the value given). ADDED_PARAMETERS: scene and law parameters, with the value (in
# JSON form) that reproduces the code before the parameter existed: the only value a checkpoint that
# does not record it resumes with.
ADDED_KNOBS = frozenset({"stall_window"})
ADDED_PARAMETERS: dict[str, str | float | None] = {"platens": "rollers"}
# history.csv column -> StepRecord attribute
STEP_COLUMNS = {"step": "step", "load": "load", "lambda": "fraction", "increment": "increment",
                "control": "control", "newton_iterations": "newton_iterations",
                "linear_iterations": "linear_iterations", "cutbacks": "cutbacks",
                "post_step_passes": "post_step_passes", "changes": "changes", "unstable": "unstable",
                "dissipation_step": "dissipation_step", "dissipation_total": "dissipation_total",
                "wall_s": "wall_s", "note": "note", "discarded": "discarded", "discarded_s": "discarded_s",
                "direct_retries": "direct_retries"}
# the columns that time the step: they differ between two runs of the same steps
TIMING_COLUMNS = ("wall_s", "discarded_s")


def log0(comm, message: str) -> None:
    if comm.rank == 0:
        print(message, flush=True)


def restart_parameters(saved: dict, now: dict, restart: str | Path) -> list[str]:
    """The parameters of a restart newer than its checkpoint (`now`'s keys that `saved` lacks, bar
    RESTART_FREE), once `now` is found to continue `saved`: each recorded parameter present and equal,
    except RESTART_FREE; each newer one an ADDED_KNOB, or in ADDED_PARAMETERS at the value its absence
    stands for. Raises ParameterError naming the parameters otherwise."""
    retired = sorted(k for k in saved if k not in RESTART_FREE and k not in now)
    if retired:
        raise ParameterError(f"restart = {str(restart)!r}: its checkpoint records {', '.join(retired)}, "
                             "which this version does not have")
    differ = sorted(k for k in saved if k not in RESTART_FREE and now[k] != saved[k])
    if differ:
        raise ParameterError(f"restart = {str(restart)!r}: its checkpoint was written with other "
                             f"parameters ({', '.join(differ)})")
    added = sorted(set(now) - set(saved) - set(RESTART_FREE))
    unknown = [k for k in added if k not in ADDED_KNOBS and k not in ADDED_PARAMETERS]
    if unknown:
        raise ParameterError(f"restart = {str(restart)!r}: its checkpoint does not record "
                             f"{', '.join(unknown)}, so what it was computed with is unknown")
    changed = [k for k in added if k in ADDED_PARAMETERS and now[k] != ADDED_PARAMETERS[k]]
    if changed:
        raise ParameterError(f"restart = {str(restart)!r}: its checkpoint predates {', '.join(changed)} "
                             "and was computed with "
                             + ", ".join(f"{k} = {ADDED_PARAMETERS[k]!r} (now {now[k]!r})" for k in changed))
    return added


class Run:
    """One run of a scene: stepping, per-step observables, outputs and the summary."""

    def __init__(
        self,
        scene: Scene,
        out_dir: str | Path,
        stepper_options: StepperOptions,
        fields: list[fem.Function],
        observables: dict[str, Callable[[], float]],
        parameters: dict,
        load_scale: float = 1.0,
        load_name: str = "load",
        on_step: Callable[[StepRecord], None] | None = None,
        checkpoint_every: int = 0,
        restart: str | Path | None = None,
    ):
        """checkpoint_every: write the full state to <out_dir>/checkpoint every K steps (0: never).
        restart: a previous run's output directory: resume from its checkpoint (same parameters)."""
        self.scene = scene
        self.comm = scene.domain.comm
        self.observables = observables
        self.parameters = parameters
        self.load_scale = load_scale
        self.load_name = load_name
        self.on_step = on_step
        self.checkpoint_every = checkpoint_every
        self.stepper = LoadStepper(scene, stepper_options, on_step=self._record, load_scale=load_scale,
                                   log=lambda m: log0(self.comm, m))
        self.parts = scene.stateful + [self.stepper]     # what a checkpoint carries
        resumed = self._load_checkpoint(restart) if restart is not None else None
        self.output = RunOutput(out_dir, self.comm, fields, list(STEP_COLUMNS) + list(observables),
                                resume_step=None if resumed is None else resumed["step"])
        self.cracks = CrackWriter(self.output.dir, self.comm) if scene.epm is not None else None
        self.crack = None
        self.last_crack = (scene.epm.cells.count(), scene.epm.cells.area()) if scene.epm is not None else None
        self.rows: list[dict] = []
        if resumed is not None:
            self._resume(resumed)

    def _record(self, record: StepRecord) -> None:
        if self.on_step is not None:
            self.on_step(record)
        row = {column: getattr(record, name) for column, name in STEP_COLUMNS.items()}
        row |= {name: fn() for name, fn in self.observables.items()}
        self.rows.append(row)
        self.output.write_row(row)
        self.output.write_fields(float(record.step))
        if self.scene.epm is not None:
            self.scene.epm.cells.stamp(record.step)
            self.last_crack = (self.scene.epm.cells.count(), self.scene.epm.cells.area())
        if self.cracks is not None and (record.changes or not self.cracks.entries):
            self.crack = self.cracks.write(self.scene.epm.cells, record.step)
        self.output.write_summary(self._progress())
        if self.checkpoint_every and record.step % self.checkpoint_every == 0:
            self.save_checkpoint()

    # checkpoint and restart (rockfrac_fx.checkpoint) -----------------------------------------------
    def _progress(self) -> dict:
        """summary.json while the run is going: a killed run leaves it readable at its last step."""
        return {"scene": self.scene.name, "completed": False, "running": True,
                "final_fraction": self.stepper.fraction,
                f"final_{self.load_name}": self.stepper.fraction * self.load_scale,
                "steps": self.stepper.step, "ranks": self.comm.size, "parameters": self.parameters,
                "outputs": {"history": "history.csv"}}

    def save_checkpoint(self) -> None:
        checkpoint.save(self.parts, self.scene.space, self.output.dir / "checkpoint",
                        {"rows": self.rows, "cracks": self.cracks.entries if self.cracks is not None else [],
                         "parameters": self.parameters}, step=self.stepper.step)

    def _load_checkpoint(self, restart: str | Path) -> dict:
        """The checkpoint's state, loaded into the scene once its parameters are found to be ours."""
        directory = Path(restart) / "checkpoint"
        try:
            saved = checkpoint.read_state(directory)["parameters"]
        except (OSError, ValueError, KeyError, TypeError) as error:   # JSONDecodeError is a ValueError
            raise ParameterError(f"restart = {str(restart)!r}: unreadable checkpoint ({error})") from None
        now = json.loads(json.dumps(self.parameters, default=json_default))
        added = restart_parameters(saved, now, restart)
        if added:
            log0(self.comm, "restart: parameters newer than the checkpoint, now "
                            + ", ".join(f"{k} = {now[k]!r}" for k in added))
        try:
            return checkpoint.load(self.parts, self.scene.space, directory)
        except KeyError as error:
            raise ParameterError(f"restart = {str(restart)!r}: its checkpoint has no state entry {error} "
                                 "(written by an older version?)") from None
        except (OSError, ValueError, IndexError, TypeError) as error:
            raise ParameterError(f"restart = {str(restart)!r}: unreadable checkpoint ({error})") from None

    def _resume(self, state: dict) -> None:
        self.rows = state["rows"]
        if self.cracks is not None:
            # rank 0 looks at the files and tells the others: whether entries is empty decides collectives
            kept = [(t, f) for t, f in state["cracks"] if (self.output.dir / f).exists()] \
                if self.comm.rank == 0 else None
            self.cracks.entries = self.comm.bcast(kept, root=0)
            self.crack = gather_crack(self.scene.epm.cells, self.comm)
        log0(self.comm, f"restart: step {self.stepper.step}, load fraction {self.stepper.fraction:.6g}")

    def column(self, name: str) -> np.ndarray:
        return np.array([row[name] for row in self.rows], dtype=float)

    def execute(self, max_steps: int | None = None, extra_summary: Callable[[], dict] | None = None) -> int:
        """Step to the full load (or `max_steps` steps of this run: summary.json's end "max-steps");
        write summary.json; return the exit code (0: done or at max_steps, 3: the stepper stopped)."""
        start = time.perf_counter()
        self.output.write_fields(float(self.stepper.step))
        if self.cracks is not None and not self.cracks.entries:
            self.scene.epm.cells.stamp(self.stepper.step)
            self.crack = self.cracks.write(self.scene.epm.cells, self.stepper.step)
        report = self.stepper.run(max_steps=max_steps)
        summary = {
            "scene": self.scene.name,
            "completed": report.completed,
            "end": report.end or ("" if report.failure else "max-steps"),
            "final_fraction": report.final_fraction,
            f"final_{self.load_name}": report.final_fraction * self.load_scale,
            "steps": self.stepper.step,
            "unstable_steps": [row["step"] for row in self.rows if row["unstable"]],
            "failure": report.failure,
            "ranks": self.comm.size,
            "wall_time_s": time.perf_counter() - start,
            "parameters": self.parameters,
            "outputs": {"history": "history.csv", "fields": [p.name for p in self.output.dir.glob("*.bp")]},
        }
        summary["step_notes"] = {row["step"]: row["note"] for row in self.rows if row["note"]}
        if self.scene.epm is not None:
            # the crack of the last recorded step (a stopped step may have cut more, unconverged)
            summary["cut_cells"] = self.last_crack[0]
            summary["crack_area"] = self.last_crack[1]
            summary["outputs"]["cracks"] = "cracks.pvd"
        if report.last_result is not None and not report.completed:
            r = report.last_result
            summary["last_solve"] = {"snes_reason": r.reason_name, "ksp_reason": r.ksp_reason_name,
                                     "iterations": r.iterations, "residual_norm": r.residual_norm}
        if extra_summary is not None:
            summary |= extra_summary()
        self.output.write_summary(summary)
        self.output.close()
        self.summary = summary
        if unstable := summary["unstable_steps"]:
            log0(self.comm, f"unstable growth (snap-back) at steps {unstable}: see history.csv")
        if report.failure:
            if self.comm.rank == 0:
                print(f"error: {report.failure}; last converged state written to {self.output.dir}",
                      file=sys.stderr, flush=True)
            return EXIT_NOT_CONVERGED
        log0(self.comm, f"done: outputs in {self.output.dir}")
        return 0
