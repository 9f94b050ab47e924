"""Run a case script as a subprocess and read its outputs (shared by the benchmark scripts)."""

import argparse
import csv
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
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
    """(exit code, wall time [s]) of `cases/<script>` with `args` on `ranks` ranks, written to `out`,
    its progress log (stdout and stderr) to `out`.log beside it; exit code None: stopped at `budget`
    seconds. The stop kills the whole MPI job: the ranks are not in the launcher's process group (they
    would go on running, orphaned), and every process of the run names its unique output directory."""
    cmd = ["mpirun", "-n", str(ranks), sys.executable, str(ROOT / "cases" / script), *args, "--out", str(out)]
    start = time.perf_counter()
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.with_name(out.name + ".log"), "w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            code = proc.wait(timeout=budget)
        except subprocess.TimeoutExpired:
            subprocess.run(["pkill", "-KILL", "-f", str(out)], check=False)
            proc.wait()
            remove_session_dir(proc.pid)
            code = None
    return code, time.perf_counter() - start


def remove_session_dir(pid: int) -> None:
    """Remove what a killed `mpirun` of process id `pid` left: Open MPI's launcher (PRRTE) keeps its
    session directory, prterun.<host>.<pid>.<uid>, in the temporary directory, and a later mpirun that
    is given the same process id then fails to start (PMIX_ERR_EXISTS)."""
    for stale in Path(tempfile.gettempdir()).glob(f"prterun.*.{pid}.{os.getuid()}"):
        shutil.rmtree(stale, ignore_errors=True)


def history(out: Path) -> list[dict]:
    """The rows of OUT/history.csv as strings ([] if there is none); a row cut short by a kill (no
    wall_s yet) is left out."""
    path = out / "history.csv"
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f) if r.get("wall_s")]


def run_end(summary: dict) -> str:
    """How a run ended: its summary's `end`, "stopped after step N" for a run stopped from outside (its
    summary still `running`), "exit 3" for one the stepper stopped (no `end`)."""
    if summary.get("running"):
        return f"stopped after step {summary['steps']}"
    return summary.get("end") or "exit 3"


def scenes_parser(doc: str, scenes: tuple[str, ...]) -> argparse.ArgumentParser:
    """The command line of a benchmark that runs named scenes and renders docs from its results JSON:
    --docs, --results, --report (re-render only) and --scenes (the others' rows kept)."""
    p = argparse.ArgumentParser(description=doc.split("\n\n")[0], allow_abbrev=False)
    p.add_argument("--docs", default=str(ROOT / "docs"))
    p.add_argument("--results", default=str(ROOT / "bench" / "results"))
    p.add_argument("--report", default=None, help="re-render the docs from this JSON, no runs")
    p.add_argument("--scenes", default=",".join(scenes),
                   help=f"the scenes to run (comma-separated, of {', '.join(scenes)}); the others' rows are "
                        "kept from the results JSON")
    p.add_argument("--band-only", action="store_true",
                   help="run the paper's law only on meshes the results JSON has no row of it for (the "
                        "crack band's options do not change it), the crack band on every mesh")
    return p


def kept_paper_row(args: argparse.Namespace, saved: list[dict], key: str, value) -> dict | None:
    """With --band-only, the paper law's row (fracture_energy None) of `saved` whose `key` is `value`."""
    if not args.band_only:
        return None
    return next((r for r in saved if r["fracture_energy"] is None and r[key] == value), None)


def chosen_scenes(p: argparse.ArgumentParser, args: argparse.Namespace, scenes: tuple[str, ...]) -> list[str]:
    """The --scenes list, each checked against `scenes` (a bad one: the parser's error, exit 2)."""
    chosen = args.scenes.split(",")
    if not set(chosen) <= set(scenes):
        p.error(f"--scenes {args.scenes!r}: each one of {', '.join(scenes)}")
    return chosen


def spread(values) -> float:
    """max/min − 1 of the finite values (nan: none)."""
    v = [float(x) for x in values if math.isfinite(x)]
    return max(v) / min(v) - 1 if v else float("nan")

