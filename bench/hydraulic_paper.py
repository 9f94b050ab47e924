"""The hydraulic fractures at the paper's mesh (30 × 44 × 30 nodes, 180,815 tets) under volume control,
2 ranks: how far a run gets, its cost per step, and its crack in the paper's view.

    bin/fx python3 bench/hydraulic_paper.py               # run into results/hydraulic_paper, then analyse
    bin/fx python3 bench/hydraulic_paper.py --runs-dir D --budget 3600   # into D/hydraulic_fractures
    bin/fx python3 bench/hydraulic_paper.py --analyse D/hydraulic_fractures   # analyse a run directory only

The run is `cases/hydraulic_fractures.py --control volume --checkpoint-every 10` (the case's defaults
otherwise: discs of radius 0.15 m, 0.2 m apart, 2e-7 m³ per step, 142 steps), stopped at the budget.
The analysis writes bench/results/hydraulic_paper.json (the run's history and summary copied beside it)
and docs/hydraulic_paper.png: the pressure against the injected volume, the first growth and the
breakdown marked, and the crack surface coloured by the step that cut each section (the flaws grey).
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
RUN_ARGS = ["--control", "volume", "--checkpoint-every", "10"]


def analyse(out: Path, docs: Path) -> dict:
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
    (RESULTS / "hydraulic_paper.json").write_text(json.dumps(result, indent=1))
    keep_run_files(out, RESULTS / "hydraulic_paper")
    marks = [(f"first growth (step {int(num['step'][first])})" if first is not None else "first growth",
              first, "s", "darkorange"),
             (f"peak pressure (step {int(num['step'][peak])})", peak, "v", "crimson")]
    paper_runs.figure(docs / "hydraulic_paper.png", 1e6 * num["volume_total"], 1e-6 * num["pressure"],
                      ("injected volume [cm³]", "fluid pressure [MPa]", "pressure against volume"), marks,
                      *polygons_and_steps(out), ("x [m]", "y (well) [m]", "z [m]"), (15, -25))
    return result


def main(argv=None) -> int:
    jobs = {"hydraulic_fractures": ("hydraulic_fractures.py", RUN_ARGS, analyse)}
    return paper_runs.main(argv, __doc__, jobs, ROOT / "results" / "hydraulic_paper")


if __name__ == "__main__":
    sys.exit(main())
