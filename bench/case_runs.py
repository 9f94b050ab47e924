"""Run a case script as a subprocess and read its summary.json (shared by the benchmark scripts)."""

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
