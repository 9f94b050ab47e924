"""The hydraulic fractures at the paper's mesh (30 × 44 × 30 nodes, 180,815 tets) under volume and under
dissipation control, 2 ranks: how far each run gets in the same time, its cost per step, and its crack
in the paper's view.

    bin/fx python3 bench/hydraulic_paper.py         # both runs into results/hydraulic_paper/, then analyse
    bin/fx python3 bench/hydraulic_paper.py --runs-dir D --budget 900   # into D/<job>
    bin/fx python3 bench/hydraulic_paper.py --case hydraulic_fractures --analyse D/hydraulic_fractures

The runs are `cases/hydraulic_fractures.py --control volume` (job hydraulic_fractures) and `--control
dissipation` (job hydraulic_dissipation), each with `--checkpoint-every 10` and the case's defaults
otherwise (discs of radius 0.15 m, 0.2 m apart; 2e-7 m³ per step, or the paper's 75 kPa steps until a
step dissipates), stopped at the budget, one after the other. The analysis of a run writes
bench/results/hydraulic_paper<suffix>.json (the run's history and summary copied beside it) and
docs/hydraulic_paper<suffix>.png (suffix "" for volume, "_dissipation"): the pressure against the
injected volume, the first growth and the breakdown marked, and the crack surface coloured by the step
that cut each section (the flaws grey). Once both are analysed, docs/hydraulic_paper.md compares them
at equal wall times.
"""

from __future__ import annotations

import functools
import json
import sys
from pathlib import Path

import numpy as np
import paper_runs
from case_runs import ROOT, history
from paper_runs import keep_run_files, polygons_and_steps

RESULTS = ROOT / "bench" / "results"
JOBS = {"hydraulic_fractures": ("volume", ""), "hydraulic_dissipation": ("dissipation", "_dissipation")}
"""job name -> (control, suffix of its results and figure)"""
CHECKPOINTS = (150.0, 300.0, 600.0)     # the wall times [s] docs/hydraulic_paper.md compares at, and each
#                                         run's stop
PAPER_STEPS = 142                        # the paper's step count (the case's default --steps)


def analyse(out: Path, docs: Path, suffix: str = "") -> dict:
    rows = history(out)
    num = {k: np.array([float(r[k]) for r in rows]) for k in ("step", "pressure", "volume_total", "cut_cells",
                                                             "wall_s", "area_lower", "area_middle",
                                                             "area_upper", "newton_iterations")}
    grown = num["cut_cells"] > num["cut_cells"][0] if len(rows) else np.zeros(0, bool)
    first = int(np.argmax(grown)) if grown.any() else None
    peak = int(np.argmax(num["pressure"]))
    summary = json.loads((out / "summary.json").read_text())
    result = {
        "steps": len(rows), "completed": summary.get("completed", False),
        "wall_s": float(num["wall_s"].sum()),
        "pre_growth_s_per_step": float(num["wall_s"][: first or len(rows)].mean()) if len(rows) else None,
        "first_growth": None if first is None else {
            "step": int(num["step"][first]), "pressure": float(num["pressure"][first]),
            "volume": float(num["volume_total"][first])},
        "peak_pressure": {"step": int(num["step"][peak]), "pressure": float(num["pressure"][peak]),
                          "volume": float(num["volume_total"][peak])},
        "last": {k: float(v[-1]) for k, v in num.items()},
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"hydraulic_paper{suffix}.json").write_text(json.dumps(result, indent=1))
    keep_run_files(out, RESULTS / f"hydraulic_paper{suffix}")
    marks = [(f"first growth (step {int(num['step'][first])})" if first is not None else "first growth",
              first, "s", "darkorange"),
             (f"peak pressure (step {int(num['step'][peak])})", peak, "v", "crimson")]
    paper_runs.figure(docs / f"hydraulic_paper{suffix}.png", 1e6 * num["volume_total"],
                      1e-6 * num["pressure"],
                      ("injected volume [cm³]", "fluid pressure [MPa]", "pressure against volume"), marks,
                      *polygons_and_steps(out), ("x [m]", "y (well) [m]", "z [m]"), (15, -25))
    compare(docs)
    return result


def progress(rows: list[dict], wall: float) -> dict | None:
    """The run's state at `wall` seconds of stepping: its last step done by then (None: it stopped
    before)."""
    done = np.cumsum([float(r["wall_s"]) for r in rows])
    if not len(done) or done[-1] < wall:
        return None
    row = rows[int(np.searchsorted(done, wall, side="right")) - 1]
    return {"step": int(row["step"]), "volume": float(row["volume_total"]),
            "pressure": float(row["pressure"]), "cut_cells": int(float(row["cut_cells"])),
            "outer_area": 0.5 * (float(row["area_lower"]) + float(row["area_upper"]))}


def paper_steps_wall(rows: list[dict]) -> float | None:
    """The wall time [s] of the run's first PAPER_STEPS steps (None: it took fewer)."""
    walls = [float(r["wall_s"]) for r in rows]
    return sum(walls[:PAPER_STEPS]) if len(walls) >= PAPER_STEPS else None


def compare(docs: Path) -> None:
    """docs/hydraulic_paper.md: both controls' runs at CHECKPOINTS and at their stops, and the time of
    the paper's step count, once both are analysed."""
    runs = {name: history(RESULTS / f"hydraulic_paper{suffix}") for name, (_, suffix) in JOBS.items()}
    if not all(runs.values()):
        return
    lines = ["# Hydraulic fractures at the paper's mesh: volume against dissipation control", "",
             "Generated by `bin/fx python3 bench/hydraulic_paper.py` (2 ranks, 30 × 44 × 30 nodes, the "
             "case's defaults, each run alone on the otherwise idle machine; the runs' histories "
             "in `bench/results/hydraulic_paper*/`). Each row is a run's last step done by that wall time "
             "of stepping; the last two, each run's last step.", "",
             "| wall [s] | control | step | injected volume [cm³] | pressure [MPa] | cut cells | "
             "each outer fracture [m²] |", "|---:|---|---:|---:|---:|---:|---:|"]
    stops = {name: sum(float(r["wall_s"]) for r in rows) for name, rows in runs.items()}
    rows_at = [(f"{wall:.0f}", name, wall) for wall in CHECKPOINTS for name in JOBS]
    rows_at += [(f"{stops[name]:.0f} (its stop)", name, stops[name]) for name in JOBS]
    for label, name, wall in rows_at:
        control = JOBS[name][0]
        state = progress(runs[name], wall)
        if state is None:
            lines.append(f"| {label} | {control} | — (stopped before) | | | | |")
            continue
        lines.append(f"| {label} | {control} | {state['step']} | {1e6 * state['volume']:.3f} | "
                     f"{1e-6 * state['pressure']:.3f} | {state['cut_cells']} | {state['outer_area']:.4f} |")
    lines.append("")
    for name, rows in runs.items():
        wall = paper_steps_wall(rows)
        done = (f"the paper's {PAPER_STEPS} steps in {wall:.0f} s of stepping ({wall / 60:.1f} min)"
                if wall is not None else
                f"{len(rows)} of the paper's {PAPER_STEPS} steps in {stops[name]:.0f} s")
        lines.append(f"- {JOBS[name][0]} control: {done}")
    lines += ["", "Figures: `docs/hydraulic_paper.png` (volume control), "
              "`docs/hydraulic_paper_dissipation.png` (dissipation control).", ""]
    (docs / "hydraulic_paper.md").write_text("\n".join(lines))


def main(argv=None) -> int:
    jobs = {name: ("hydraulic_fractures.py", ["--control", control, "--checkpoint-every", "10"],
                   functools.partial(analyse, suffix=suffix))
            for name, (control, suffix) in JOBS.items()}
    return paper_runs.main(argv, __doc__, jobs, ROOT / "results" / "hydraulic_paper")


if __name__ == "__main__":
    sys.exit(main())
