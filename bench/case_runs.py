"""Run a case script as a subprocess and read its outputs (shared by the benchmark scripts)."""

import csv
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_case(script: str, args: list[str], out: Path, ranks: int = 1,
             exit_codes: tuple[int, ...] = (0,)) -> tuple[dict, float]:
    """(summary, wall time [s]) of `cases/<script>` with `args`, written to `out`; an exit code outside
    `exit_codes` (e.g. 3, the stepper stopped, where a benchmark measures how far a run gets) raises."""
    cmd = [sys.executable, str(ROOT / "cases" / script), *args, "--out", str(out)]
    if ranks > 1:
        cmd = ["mpirun", "-n", str(ranks), *cmd]
    start = time.perf_counter()
    code = subprocess.run(cmd, stdout=subprocess.DEVNULL).returncode
    if code not in exit_codes:
        raise subprocess.CalledProcessError(code, cmd)
    return json.loads((out / "summary.json").read_text()), time.perf_counter() - start


def run_budgeted(script: str, args: list[str], out: Path, budget: float, ranks: int = 2
                 ) -> tuple[int | None, float]:
    """(exit code, wall time [s]) of `cases/<script>` with `args` on `ranks` ranks, written to `out`;
    exit code None: stopped at `budget` seconds. The stop kills the whole MPI job: the ranks are not in
    the launcher's process group (they would go on running, orphaned), and every process of the run
    names its unique output directory."""
    cmd = ["mpirun", "-n", str(ranks), sys.executable, str(ROOT / "cases" / script), *args, "--out", str(out)]
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        code = proc.wait(timeout=budget)
    except subprocess.TimeoutExpired:
        subprocess.run(["pkill", "-KILL", "-f", str(out)], check=False)
        proc.wait()
        code = None
    return code, time.perf_counter() - start


def history(out: Path) -> list[dict]:
    """The rows of OUT/history.csv as strings ([] if there is none); a row cut short by a kill (no
    wall_s yet) is left out."""
    path = out / "history.csv"
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f) if r.get("wall_s")]
