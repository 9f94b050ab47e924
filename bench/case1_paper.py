"""Case 1 (two horizontal cracks in tension) at the paper's mesh (12 × 24 × 34 nodes, 41,745 tets) under
dissipation control, 2 ranks: how far a run gets, its cost per step, and its crack in the paper's view.

    bin/fx python3 bench/case1_paper.py               # run into results/case1_paper, then analyse
    bin/fx python3 bench/case1_paper.py --runs-dir D --budget 3600   # run into D/run, then analyse
    bin/fx python3 bench/case1_paper.py --analyse D/run              # analyse a run directory only

The run is `cases/two_horizontal_cracks.py --checkpoint-every 10` (the case's defaults: the paper's
mesh and its 120 load steps of 0.025 ε_t·L, dissipation control once cells soften), stopped at the
budget; a stopped run resumes with `--restart D/run`. The analysis writes
bench/results/case1_paper.json (the run's history and summary copied beside it) and
docs/case_two_horizontal_cracks_paper.png: the reaction against the top displacement with the first
damaged cell, the first growth and the peak marked, and the crack surface coloured by the step that
cut each section (the flaws grey). A run that has not separated gets an extrapolation of the steps and
wall time to separation, marked as such: at its mean rate of crack growth over its last 100 steps, to
a grown area of one section of the specimen (L², what a crack across it must have at least).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import paper_runs
from case_runs import ROOT, history
from paper_runs import keep_run_files, polygons_and_steps

RESULTS = ROOT / "bench" / "results"
RUN_ARGS = ["--checkpoint-every", "10"]
SECTION = 1.0              # m²: the specimen's cross-section (L = 1 m), at least the crack at separation
RATE_WINDOW = 100          # steps over which the growth rate of the extrapolation is taken


def milestone(num: dict, index: int | None) -> dict | None:
    if index is None:
        return None
    return {"step": int(num["step"][index]), "displacement": float(num["displacement"][index]),
            "force": float(num["force"][index])}


def first_where(mask: np.ndarray) -> int | None:
    return int(np.argmax(mask)) if mask.any() else None


def analyse(out: Path, docs: Path) -> dict:
    rows = history(out)
    num = {k: np.array([float(r[k]) for r in rows]) for k in (
        "step", "displacement", "force", "damaged_cells", "cut_cells", "crack_area", "wall_s",
        "newton_iterations", "dissipation_total")}
    num["force"] = np.abs(num["force"])
    dissipating = np.array([r["control"] == "dissipation" for r in rows])
    summary = json.loads((out / "summary.json").read_text())
    peak = int(np.argmax(num["force"]))
    first_damage = first_where(num["damaged_cells"] > 0)
    first_growth = first_where(num["cut_cells"] > num["cut_cells"][0])
    grown = num["crack_area"] - num["crack_area"][0]
    walls = {"all": num["wall_s"], "load": num["wall_s"][~dissipating],
             "dissipation": num["wall_s"][dissipating]}
    result = {
        "steps": len(rows), "completed": summary.get("completed", False), "end": summary.get("end"),
        "wall_s": float(num["wall_s"].sum()),
        "s_per_step": {k: float(v.mean()) if len(v) else None for k, v in walls.items()},
        "first_damage": milestone(num, first_damage), "first_growth": milestone(num, first_growth),
        "peak": milestone(num, peak),
        "last": {"step": int(num["step"][-1]),
                 "force_over_peak": float(num["force"][-1] / num["force"][peak]),
                 "crack_area_grown": float(grown[-1]), "cut_cells": int(num["cut_cells"][-1]),
                 "dissipation": float(num["dissipation_total"][-1])},
        "extrapolation": None,
    }
    if summary.get("end") != "separated" and len(rows) > RATE_WINDOW:
        rate = (grown[-1] - grown[-1 - RATE_WINDOW]) / RATE_WINDOW
        per_step = float(num["wall_s"][-RATE_WINDOW:].mean())
        if rate > 0:
            steps = (SECTION - grown[-1]) / rate
            result["extrapolation"] = {
                "extrapolated": True, "steps_to_separation": float(steps),
                "wall_s": float(steps * per_step),
                "basis": f"the last {RATE_WINDOW} steps' mean crack growth ({rate:.3g} m² per step) and "
                         f"wall time ({per_step:.2f} s per step), to a grown area of one section "
                         f"({SECTION:g} m²), at the present rate (an extrapolation, not a bound)"}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "case1_paper.json").write_text(json.dumps(result, indent=1))
    keep_run_files(out, RESULTS / "case1_paper")
    marks = [(f"{label} (step {int(num['step'][i])})" if i is not None else label, i, marker, colour)
             for label, i, marker, colour in (("first damaged cell", first_damage, "o", "gray"),
                                              ("first growth", first_growth, "s", "darkorange"),
                                              ("peak", peak, "v", "crimson"))]
    paper_runs.figure(docs / "case_two_horizontal_cracks_paper.png", 1e3 * num["displacement"],
                      1e-3 * num["force"], ("top displacement [mm]", "reaction [kN]",
                                            f"reaction against displacement, {len(rows)} steps"),
                      marks, *polygons_and_steps(out), ("x [m]", "y [m]", "z [m]"), (20, -60))
    return result


def main(argv=None) -> int:
    return paper_runs.main(argv, __doc__, "two_horizontal_cracks.py", RUN_ARGS,
                           ROOT / "results" / "case1_paper", analyse)


if __name__ == "__main__":
    sys.exit(main())
