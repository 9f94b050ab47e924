"""Checkpoint and restart: a run killed (SIGKILL) after a checkpoint and restarted from it ends in the
same state as an uninterrupted run, serially and on 2 ranks; the killed run's outputs stay readable.

The runs are subprocesses of tests/checkpoint_scene.py (damage + Weibull strength + EPM growth, 10 steps),
launched directly or with `mpirun -n 2`, so these tests run only in the serial pass; the last test, a law
the checkpoint module does not know, runs in-process on any number of ranks."""

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import ufl

from rockfrac_fx import checkpoint, compat
from rockfrac_fx.run import TIMING_COLUMNS

SCRIPT = Path(__file__).with_name("checkpoint_scene.py")
ROOT = SCRIPT.parents[1]
EVERY, KILL_AFTER, STEPS = 3, 4, 10   # killed after step 4: restarts from the checkpoint of step 3


def launch(ranks: int, out: Path, *args: str, kill_after: int | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    env.pop("ROCKFRAC_TEST_KILL_AFTER_STEP", None)
    if kill_after is not None:
        env["ROCKFRAC_TEST_KILL_AFTER_STEP"] = str(kill_after)
    launcher = [] if ranks == 1 else [shutil.which("mpirun") or "mpirun", "-n", str(ranks)]
    cmd = [*launcher, sys.executable, str(SCRIPT), "--out", str(out), "--steps", str(STEPS), *args]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


def final_state(out: Path) -> dict[str, np.ndarray]:
    state = checkpoint.read_state(out / "final")
    with np.load(out / "final" / state["arrays"]) as data:
        return {name: data[name] for name in data.files}


def history(out: Path) -> list[dict]:
    with open(out / "history.csv", newline="") as f:
        return list(csv.DictReader(f))


def assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert sorted(a) == sorted(b)
    for name in a:
        x, y = a[name], b[name]
        assert x.shape == y.shape, name
        if x.dtype.kind in "biu":
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            scale = max(float(np.nanmax(np.abs(x), initial=0.0)), 1e-300)
            np.testing.assert_allclose(x, y, rtol=1e-10, atol=1e-10 * scale, err_msg=name)


@pytest.mark.serial
@pytest.mark.parametrize("ranks", [1, 2])
@pytest.mark.parametrize("control", ["displacement", "dissipation"])
def test_killed_and_restarted_run_equals_uninterrupted_run(tmp_path, ranks, control):
    """Under displacement control (10 steps to the full load) and under event control (the damage law's
    dissipation control: a step per onset, then load steps to the full load; as many steps as the
    uninterrupted run takes)."""
    full, killed = tmp_path / "full", tmp_path / "killed"
    path = ["--control", control]
    done = launch(ranks, full, *path)
    assert done.returncode == 0, done.stderr
    steps = len(history(full))
    if control == "dissipation":
        assert {r["control"] for r in history(full)} >= {"event"} and steps > KILL_AFTER

    crash = launch(ranks, killed, "--checkpoint-every", str(EVERY), *path, kill_after=KILL_AFTER)
    if ranks == 1:
        assert crash.returncode == -signal.SIGKILL, crash.stderr
    else:
        assert crash.returncode != 0, crash.stdout
    # the killed run's outputs are readable up to its last step, the checkpoint is the one of step 3
    rows = history(killed)
    assert [int(r["step"]) for r in rows] == list(range(1, KILL_AFTER + 1))
    summary = json.loads((killed / "summary.json").read_text())
    assert summary["steps"] == KILL_AFTER and not summary["completed"]
    state = checkpoint.read_state(killed / "checkpoint")
    assert state["step"] == EVERY and state["ranks"] == ranks
    files = sorted(p.name for p in (killed / "checkpoint").iterdir())
    assert files == [f"state-{EVERY:06d}.npz", "state.json"]

    resumed = launch(ranks, killed, "--checkpoint-every", str(EVERY), *path, "--restart", str(killed))
    assert resumed.returncode == 0, resumed.stderr
    assert "restart: step 3" in resumed.stdout

    reference, restarted = final_state(full), final_state(killed)
    assert np.any(reference["cell.cut.cut"] > 0.5) and np.any(reference["cell.law.D"] > 0)
    assert_same(reference, restarted)
    # history.csv: one header, every step once, the same values as the uninterrupted run
    a, b = history(full), history(killed)
    assert [r["step"] for r in b] == [str(s) for s in range(1, steps + 1)]
    real = ("force", "dissipation_step", "dissipation_total")   # solver round-off
    for ra, rb in zip(a, b, strict=True):
        assert ra.keys() == rb.keys()
        for k in real:
            np.testing.assert_allclose(float(rb[k]), float(ra[k]), rtol=1e-10, atol=1e-10 * abs(float(ra[k])))
        exact = set(ra) - set(real) - set(TIMING_COLUMNS)
        assert {k: ra[k] for k in exact} == {k: rb[k] for k in exact}
    summary = json.loads((killed / "summary.json").read_text())
    assert summary["completed"] and summary["steps"] == steps
    assert steps == STEPS or control == "dissipation"


@pytest.mark.serial
def test_restart_from_another_rank_count(tmp_path):
    """The checkpoint is keyed by original node and cell indices: written on 2 ranks, resumed on 1."""
    full, killed = tmp_path / "full", tmp_path / "killed"
    assert launch(1, full).returncode == 0
    launch(2, killed, "--checkpoint-every", str(EVERY), kill_after=EVERY)
    assert checkpoint.read_state(killed / "checkpoint")["ranks"] == 2
    resumed = launch(1, killed, "--restart", str(killed))
    assert resumed.returncode == 0, resumed.stderr
    a, b = final_state(full), final_state(killed)
    np.testing.assert_array_equal(a["cell.cut.cut"], b["cell.cut.cut"])
    for name in a:   # different partitions: same state up to the solver's round-off
        scale = max(float(np.nanmax(np.abs(a[name]), initial=0.0)), 1e-300)
        np.testing.assert_allclose(b[name], a[name], rtol=1e-6, atol=1e-6 * scale, err_msg=name)


@pytest.mark.serial
def test_restart_with_other_parameters_is_refused(tmp_path):
    out = tmp_path / "run"
    assert launch(1, out, "--checkpoint-every", "5").returncode == 0
    refused = launch(1, out, "--restart", str(out), "--rtol", "1e-8")
    assert refused.returncode == 2 and "rtol" in refused.stderr
    missing = launch(1, tmp_path / "other", "--restart", str(tmp_path / "nowhere"))
    assert missing.returncode == 2 and "checkpoint" in missing.stderr


class TraceLaw:
    """Linear elasticity with a history of another name: the largest trace of the strain each cell saw
    (`peak_volumetric_strain`), a law the checkpoint module has never heard of."""

    name = "trace"

    def build(self, domain, eps, cut_mask=None):
        from dolfinx import fem

        from rockfrac_fx.materials.base import Material
        from rockfrac_fx.materials.elastic import stress
        from rockfrac_fx.state import State

        peak = fem.Function(compat.dg0_space(domain), name="peak_volumetric_strain")
        trace = fem.Function(peak.function_space)
        expr = compat.expression(ufl.tr(eps), peak.function_space)

        class History:
            key = "law"

            def accept(self):
                return True, ""

            def commit(self):
                trace.interpolate(expr)
                np.maximum(peak.x.array, trace.x.array, out=peak.x.array)

            def post_step(self):
                return 0

            def force(self):
                return 0

            def state(self):
                return State(cells={"peak_volumetric_strain": peak.x.array.copy()})

            def restore_state(self, state):
                peak.x.array[:] = state.cells["peak_volumetric_strain"]
                peak.x.scatter_forward()

        history = History()
        self.peak = peak
        return Material(stress(eps, 30e9, 0.2), hooks=history, state=history)


def test_a_new_history_is_checkpointed_without_changing_the_checkpoint(comm, shared_tmp):
    """A law with a history field under a name the checkpoint never saw: after three steps the state
    is saved, the history is overwritten, and loading restores it exactly (a copy of the values: no
    arithmetic), in every cell, with the stepper's and the displacement's state."""
    from meshes.box import box_mesh
    from rockfrac_fx.loading import Displacement, Face, Fixed
    from rockfrac_fx.scene import Scene
    from rockfrac_fx.stepping import LoadStepper, StepperOptions

    law = TraceLaw()
    scene = Scene(box_mesh(comm, (1.0, 1.0, 1.0), (3, 3, 4)), law,
                  [Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))],
                  [Displacement(Face("zmax"), 2, 1e-4)])
    stepper = LoadStepper(scene, StepperOptions(initial_step=0.25, max_step=0.25))
    stepper.run(max_steps=3)
    saved_peak, saved_u = law.peak.x.array.copy(), scene.u.x.array.copy()
    assert np.all(saved_peak > 0)
    parts = scene.stateful + [stepper]
    checkpoint.save(parts, scene.space, Path(shared_tmp) / "ck", {}, step=stepper.step)
    law.peak.x.array[:] = -1.0
    scene.u.x.array[:] = 0.0
    stepper.step, stepper.fraction = 0, 0.0
    checkpoint.load(parts, scene.space, Path(shared_tmp) / "ck")
    np.testing.assert_array_equal(law.peak.x.array, saved_peak)
    np.testing.assert_array_equal(scene.u.x.array, saved_u)
    assert stepper.step == 3 and stepper.fraction == pytest.approx(0.75, abs=1e-15)
    arrays = checkpoint.read_arrays(Path(shared_tmp) / "ck")
    assert "cell.law.peak_volumetric_strain" in arrays


@pytest.mark.serial
def test_a_resumed_history_takes_the_resuming_versions_columns(tmp_path):
    """A run resumed by a version that writes other columns: the rows up to the restart step keep their
    values under the new header (a new column empty, a dropped one gone); the rows past it, and a torn
    last row, are removed."""
    from rockfrac_fx.output import _truncate_history

    path = tmp_path / "history.csv"
    path.write_text("step,wall_s,old\n1,0.5,a\n2,0.25,b\n3,0.125,c\n4,0.0")
    _truncate_history(path, 2, ["step", "wall_s", "discarded"])
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert [list(r) for r in rows] == [["step", "wall_s", "discarded"]] * 2
    assert rows == [{"step": "1", "wall_s": "0.5", "discarded": ""},
                    {"step": "2", "wall_s": "0.25", "discarded": ""}]
