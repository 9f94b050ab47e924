"""The stress tier (`make test-stress`, outside `make test`): runs killed at random moments and resumed,
and a long path on an odd partition. Every run is a subprocess (`cases/*.py`, `mpirun -n N`), so
these tests run only in the serial pass, and only with --stress. The figures they measure go to
results/stress/*.json; docs/reliability.md records them.

Oracles: an uninterrupted run on the same ranks (the solves are reproducible run to run, so a
resumed run must repeat it exactly: same steps, same values to 1e-12), and the 1-rank run of the
same scene (another partition: the same path to Newton's tolerance, amplified by the softening)."""

import csv
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rockfrac_fx.run import TIMING_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results" / "stress"
BAR = ROOT / "cases" / "weak_layer_bar.py"
DEMO = ROOT / "cases" / "demo_notched_tension.py"
KILLS = 6            # random kills per rank count
SEED = 2026

pytestmark = [pytest.mark.stress, pytest.mark.serial]


def command(script: Path, ranks: int, out: Path, *args: str) -> list[str]:
    launcher = [] if ranks == 1 else [shutil.which("mpirun") or "mpirun", "-n", str(ranks)]
    return [*launcher, sys.executable, str(script), "--out", str(out), *args]


def environment() -> dict:
    return dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")


def run(script: Path, ranks: int, out: Path, *args: str, timeout: float = 1800) -> float:
    """Run to completion; the wall time [s]."""
    start = time.perf_counter()
    done = subprocess.run(command(script, ranks, out, *args), cwd=ROOT, env=environment(),
                          capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stderr[-3000:]
    return time.perf_counter() - start


def kill_after(script: Path, ranks: int, out: Path, delay: float, *args: str) -> None:
    """Start the run and SIGKILL every process of it (launcher and ranks) after `delay` seconds; none
    is left afterwards."""
    proc = subprocess.Popen(command(script, ranks, out, *args), cwd=ROOT, env=environment(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        proc.wait(timeout=delay)
    except subprocess.TimeoutExpired:
        # the ranks are not in the launcher's process group (killed with it, they would run on,
        # orphaned, or spin waiting for a dead peer); every process of this run names `out`
        subprocess.run(["pkill", "-KILL", "-f", str(out)], check=False)
        proc.wait()


def history(out: Path) -> list[dict]:
    with open(out / "history.csv", newline="") as f:
        return list(csv.DictReader(f))


def assert_same_path(reference: list[dict], resumed: list[dict], rtol: float) -> None:
    """The same steps with the same integers, and every real column within rtol (the timing columns
    excepted)."""
    assert [r["step"] for r in resumed] == [r["step"] for r in reference]
    for a, b in zip(reference, resumed, strict=True):
        for key in a.keys() - {*TIMING_COLUMNS, "note"}:
            try:
                x, y = float(a[key]), float(b[key])
            except ValueError:
                assert a[key] == b[key], key
                continue
            assert y == pytest.approx(x, rel=rtol, abs=rtol * 1e-300), (a["step"], key)


@pytest.mark.parametrize("ranks", [1, 2, 3])
def test_killed_at_random_and_resumed_runs_repeat_the_uninterrupted_one(tmp_path, ranks):
    """The weak-layer bar under dissipation control (λ, Δτ and the mode are in the checkpoint), a
    checkpoint every step, killed with SIGKILL at random moments and resumed with --restart until it
    completes (a kill in the middle of a checkpoint write leaves a `.tmp`: where none was left, the
    first trial plants a truncated one): every resumed run repeats the uninterrupted one, step by step
    (1e-12: reproducible solves from an exact checkpoint; measured bit-identical)."""
    rng = np.random.default_rng(SEED + ranks)
    reference = tmp_path / "reference"
    run(BAR, ranks, tmp_path / "warm-up", "--checkpoint-every", "1")   # the JIT cache, so `wall` is a rerun's
    wall = run(BAR, ranks, reference, "--checkpoint-every", "1")
    expected = history(reference)
    trials = []
    for trial in range(KILLS):
        out = tmp_path / f"killed_{trial}"
        delay = float(rng.uniform(0.2, 0.9) * wall)
        kill_after(BAR, ranks, out, delay, "--checkpoint-every", "1")
        ck = out / "checkpoint"
        left = sorted(p.name for p in ck.iterdir() if p.name.endswith(".tmp")) if ck.exists() else []
        resumable = (ck / "state.json").exists()
        reached = len(history(out)) if (out / "history.csv").exists() else 0
        if resumable and not left and trial == 0:
            # what a kill in the middle of the next checkpoint's write leaves: a truncated npz under its
            # temporary name, not yet renamed, not named by state.json (which the restart reads)
            latest = ck / json.loads((ck / "state.json").read_text())["arrays"]
            data = latest.read_bytes()
            (ck / "state-999999.npz.tmp").write_bytes(data[: len(data) // 2])
            left = ["state-999999.npz.tmp (planted)"]
        restart = ["--restart", str(out)] if resumable else []
        run(BAR, ranks, out, "--checkpoint-every", "1", *restart)
        assert_same_path(expected, history(out), rtol=1e-12)
        trials.append({"delay_s": delay, "steps_before_kill": reached, "tmp_left": left,
                       "resumed": resumable})
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"kill_restart_{ranks}.json").write_text(json.dumps(
        {"ranks": ranks, "steps": len(expected), "uninterrupted_wall_s": wall, "trials": trials}, indent=1))
    assert any(t["resumed"] for t in trials), "no kill came after a checkpoint: nothing was resumed"


def test_demo_on_three_ranks_follows_the_one_rank_path(tmp_path):
    """The demo under dissipation control to full separation, on 1 and on 3 ranks (an odd partition):
    both end by separation with no unstable step; the peak force agrees to 1e-6 (before the peak the
    step sequence is the same and Newton's rtol 1e-9 fixes the force to far below that) and the total
    dissipated energy to 1e-2 (after the peak the adaptive Δτ follows each run's Newton iteration
    counts, so the two runs take different steps along the same softening branch: the sum over steps
    of ½(R₀Δλ − λ₀ΔR) then differs by its discretisation error, measured on the bar as ~0.3 % of the
    layer's energy)."""
    figures = {}
    for ranks in (1, 3):
        out = tmp_path / f"demo_{ranks}"
        wall = run(DEMO, ranks, out, timeout=3600)
        summary = json.loads((out / "summary.json").read_text())
        rows = history(out)
        assert summary["end"] == "separated", summary.get("end")
        assert summary["unstable_steps"] == [] and not any(r["unstable"] == "True" for r in rows)
        force = np.array([float(r["force"]) for r in rows])
        figures[ranks] = {"wall_s": wall, "steps": len(rows), "peak_force": float(np.abs(force).max()),
                          "dissipation": float(rows[-1]["dissipation_total"])}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "demo_ranks.json").write_text(json.dumps(figures, indent=1))
    assert figures[3]["peak_force"] == pytest.approx(figures[1]["peak_force"], rel=1e-6)
    assert figures[3]["dissipation"] == pytest.approx(figures[1]["dissipation"], rel=1e-2)


CYLINDER = ROOT / "cases" / "heterogeneous_cylinder.py"


def test_cylinder_rupture_under_both_controls(tmp_path):
    """The 2.5k-tet cylinder (`--mesh-size 0.15`, serial) through its rupture to separation:

    - displacement control: the rupture step has no equilibrium near the last one; the recovery's
      secant jump and the secant re-solves of the cells it cuts (the settle of a forced step) carry it
      through — exit 0, the rupture flagged `unstable`, the reaction at the end below 1 % of its peak;
    - event control: no forced step, and no step cuts more than 1 % of the cells (each step starts one
      event — a group of onsets within 1 % of the same load — and settles the cells it pushes past D_c);
    - the two peaks agree to 1 %: both are the same specimen before any localisation, and load
      control overshoots an onset by at most one load step (1/300 of the total, 0.33 %) times the
      stiffness loss of the cells in it."""
    peaks, figures = {}, {}
    for control in ("displacement", "dissipation"):
        out = tmp_path / control
        wall = run(CYLINDER, 1, out, "--mesh-size", "0.15", "--control", control, timeout=1800)
        summary = json.loads((out / "summary.json").read_text())
        rows = history(out)
        force = np.abs([float(r["force"]) for r in rows])
        cut = np.diff([0] + [int(r["cut_cells"]) for r in rows])
        assert summary["end"] == "separated" and force[-1] < 0.01 * force.max()
        cells = 2530
        if control == "displacement":
            assert summary["unstable_steps"], "the rupture went through without a forced step"
        else:
            assert not summary["unstable_steps"] and cut.max() <= 0.01 * cells, cut.max()
            assert {r["control"] for r in rows} == {"load", "event"}
        peaks[control] = force.max()
        figures[control] = {"wall_s": wall, "steps": len(rows), "peak_force": float(force.max()),
                            "max_cut_in_a_step": int(cut.max())}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "cylinder_controls.json").write_text(json.dumps(figures, indent=1))
    assert peaks["dissipation"] == pytest.approx(peaks["displacement"], rel=0.01)
