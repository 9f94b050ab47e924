"""Run a case script as a subprocess and read its summary.json (shared by the benchmark scripts)."""

import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_case(script: str, args: list[str], out: Path, ranks: int = 1) -> tuple[dict, float]:
    """(summary, wall time [s]) of `cases/<script>` with `args`, written to `out`."""
    cmd = [sys.executable, str(ROOT / "cases" / script), *args, "--out", str(out)]
    if ranks > 1:
        cmd = ["mpirun", "-n", str(ranks), *cmd]
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return json.loads((out / "summary.json").read_text()), time.perf_counter() - start
