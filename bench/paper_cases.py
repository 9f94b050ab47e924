"""The displacement-driven paper cases at the paper's meshes, 2 ranks: how far a run gets within a budget,
its cost per step, its milestones beside the paper's, and its crack in the paper's view.

    bin/fx python3 bench/paper_cases.py                      # every case, one budget each, then analyse
    bin/fx python3 bench/paper_cases.py --case two_inclined_cracks --budget 1200 --runs-dir D
    bin/fx python3 bench/paper_cases.py --case elliptical_crack --analyse D/elliptical_crack

Each run is `cases/<case>.py --checkpoint-every 10` with the case's defaults (the paper's mesh, its step
count and increment, dissipation or event control once cells soften) and the options `CASES` adds
(cases 1 and 2: `--eps-b-transition 0.1`; case 1: `--platens clamped`, as on rollers the cut halves
slide against the centre pins and stop the run, docs/case_two_horizontal_cracks.md), into --runs-dir/<case>,
stopped at the budget; a stopped run resumes with `--restart` on its directory. The analysis of a case writes
bench/results/<case>_paper.json (the run's history and summary copied to bench/results/<case>_paper/)
and docs/case_<case>_paper.png: |reaction| against |displacement| with the first damaged cell, the
first growth and the peak marked (and the paper's own milestones where its text gives them), beside
the crack surface coloured by the step that cut each section (the flaws grey); where the run wrote
the section the paper shows (the prism's `section_y.png`, at its end) it is copied to
docs/case_<case>_paper_section.png (and an earlier run's copy removed where it did not).

A run that has not ended gets an extrapolation of its steps and wall time, marked as such, at its
rate over its last 100 steps (fewer if it has fewer, and none before its peak if it is past it: a
path past its peak is not paced as the one before it): for case 1, whose end is separation, the later
of a grown area of one section of the specimen (L², what a crack across it must have at least) and a
reaction fallen to 0.01 × its peak, each at its own rate; for the compression cases, whose end is the
paper's last load step, the rate of the load fraction to 1, or past the peak the earlier of that and
the reaction's fall to 0.01 × its peak (pre-peak steps are cheaper than those of growth, so before
growth this is a lower bound on the time, not an estimate of it). See `extrapolate`.
"""

from __future__ import annotations

import functools
import json
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import paper_runs
from case_runs import ROOT, history
from paper_runs import keep_run_files, polygons_and_steps

RESULTS = ROOT / "bench" / "results"
RUN_ARGS = ["--checkpoint-every", "10"]
RATE_WINDOW = 100          # steps over which the rate of an extrapolation is taken
SEPARATION, FULL_LOAD = "separation", "full load"


@dataclass(frozen=True)
class PaperCase:
    """What the run and the analysis of one case need: how its run ends (SEPARATION: a crack across
    `section` m²; FULL_LOAD: λ = 1), the view of its crack panel (elev, azim), the paper's milestones
    its text gives, (label, top displacement [m]), and the options its run adds to the case's defaults
    (each with the reason in the case's docs)."""

    end: str
    view: tuple[float, float]
    section: float = 0.0
    paper: tuple[tuple[str, float], ...] = ()
    options: tuple[str, ...] = ()


CASES = {
    # the paper's ε_b switch stalls Newton: case 1 at step 2,016, case 2 at step 231 (docs/case_*.md,
    # "Paper size")
    "two_horizontal_cracks": PaperCase(SEPARATION, (20, -60), section=1.0,
                                       options=("--eps-b-transition", "0.1", "--platens", "clamped")),
    "two_inclined_cracks": PaperCase(FULL_LOAD, (0, -90), options=("--eps-b-transition", "0.1")),
    "elliptical_crack": PaperCase(FULL_LOAD, (15, -60)),
    "prism_circular_crack": PaperCase(FULL_LOAD, (0, -90)),
    "heterogeneous_cylinder": PaperCase(FULL_LOAD, (15, -60),
                                        paper=(("paper: crack initiated (step 175)", 0.621e-3),)),
}


def milestone(num: dict, index: int | None) -> dict | None:
    if index is None:
        return None
    return {"step": int(num["step"][index]), "displacement": float(num["displacement"][index]),
            "force": float(num["force"][index]), "load_fraction": float(num["lambda"][index])}


def first_where(mask: np.ndarray) -> int | None:
    return int(np.argmax(mask)) if mask.any() else None


def extrapolate(case: PaperCase, num: dict, grown: np.ndarray, peak: int, end_force: float = 0.01
                ) -> dict | None:
    """Steps and wall time from the run's last step to its end at the rate of its last RATE_WINDOW
    steps, none of them before the peak (index `peak`) where the run is past it: a path past its peak
    is not paced as the one before it (None: too few steps, or not moving towards its end). A run that
    ends in separation needs both a grown crack of one section's area and a reaction fallen to
    `end_force` × its peak: each is paced at its own rate and the later one is the estimate. A
    compression run ends at the paper's last load step (λ = 1) or, past its peak, at that fall of the
    reaction, whichever comes first: the earlier one is the estimate. Past a peak the reaction and λ
    rise and fall by saw-teeth many steps long, so their rates are those of the mean over the window's
    second half against its first half's, and their distances are from the second half's mean; and λ
    paces nothing while that mean is still below λ at the peak: the teeth have not climbed since it,
    and the window's rate is that of one reloading tooth (the elliptical crack at the paper's mesh,
    docs/case_elliptical_crack.md)."""
    last = len(num["step"]) - 1
    window = min(RATE_WINDOW, last - peak if peak < last else last)
    if window < 1:
        return None
    per_step = float(num["wall_s"][-window:].mean())
    half = window // 2
    past = peak < last and num["force"][-1] < num["force"][peak]
    candidates = []           # (steps, what is paced, its rate per step, what it is paced to)
    if half >= 1 and (case.end == SEPARATION or past):
        second, change = _halves(num["force"] / num["force"][peak], half)
        if change < 0:
            candidates.append(((second - end_force) / -change, "fall of the reaction", -change,
                               f"a reaction of {end_force:g} × the peak (the run's end)"))
    if case.end == SEPARATION:
        if grown[-1] < case.section:
            rate = (grown[-1] - grown[-1 - window]) / window
            if rate > 0:
                candidates.append(((case.section - grown[-1]) / rate, "crack growth", rate,
                                   f"a grown area of one section ({case.section:g} m²)"))
    elif past:
        if half >= 1:
            second, rate = _halves(num["lambda"], half)
            if rate > 0 and second > num["lambda"][peak]:
                candidates.append(((1.0 - second) / rate, "load-fraction growth (half-window means)", rate,
                                   "the paper's last load step (λ = 1)"))
    else:
        rate = (num["lambda"][-1] - num["lambda"][-1 - window]) / window
        if rate > 0:
            candidates.append(((1.0 - num["lambda"][-1]) / rate, "load-fraction growth", rate,
                               "the paper's last load step (λ = 1)"))
    if not candidates:
        return None
    steps, what, rate, to = max(candidates) if case.end == SEPARATION else min(candidates)
    lower = bool(case.end == FULL_LOAD and grown[-1] <= 0)
    kind = ("a lower bound: no growth yet, and a step of growth costs more than these" if lower else
            "at the present rate: an extrapolation, not a bound")
    return {"extrapolated": True, "lower_bound": lower, "steps_to_end": float(steps),
            "wall_s": float(steps * per_step),
            "basis": f"the last {window} steps' mean {what} ({rate:.3g} per step) and wall time "
                     f"({per_step:.2f} s per step), to {to}, {kind}"}


def _halves(values: np.ndarray, half: int) -> tuple[float, float]:
    """(the mean of the last `half` values, its change per step from the mean of the `half` before)."""
    first, second = values[-2 * half:-half].mean(), values[-half:].mean()
    return float(second), float((second - first) / half)


def discarded_time(rows: list[dict]) -> dict | None:
    """Where the steps' time went besides their converged solves, over the rows that record it (a run
    resumed from a version without the columns has them empty before the restart): the attempts rolled
    back, their wall time and share of those steps' wall time, and the solves redone with MUMPS. None
    where no row records it."""
    kept = [r for r in rows if r.get("discarded_s")]
    if not kept:
        return None
    wall = sum(float(r["wall_s"]) for r in kept)
    spent = sum(float(r["discarded_s"]) for r in kept)
    return {"from_step": int(float(kept[0]["step"])), "steps": len(kept),
            "attempts": sum(int(r["discarded"]) for r in kept), "s": spent,
            "share_of_wall": spent / wall if wall > 0 else 0.0,
            "direct_retries": sum(int(r["direct_retries"]) for r in kept)}


def analyse(name: str, out: Path, docs: Path) -> dict:
    """Read the run in `out`, write the case's results JSON, its copied run files and its figure;
    return the results."""
    case = CASES[name]
    rows = history(out)
    num = {k: np.array([float(r[k]) for r in rows]) for k in (
        "step", "lambda", "displacement", "force", "damaged_cells", "cut_cells", "crack_area", "wall_s",
        "newton_iterations", "linear_iterations")}
    num["force"], num["displacement"] = np.abs(num["force"]), np.abs(num["displacement"])
    control = np.array([r["control"] for r in rows])
    summary = json.loads((out / "summary.json").read_text())
    peak = int(np.argmax(num["force"]))
    first_damage = first_where(num["damaged_cells"] > 0)
    first_growth = first_where(num["cut_cells"] > num["cut_cells"][0])
    grown = num["crack_area"] - num["crack_area"][0]
    result = {
        "case": name, "steps": len(rows), "completed": summary.get("completed", False),
        "end": summary.get("end"), "failure": summary.get("failure"), "wall_s": float(num["wall_s"].sum()),
        "s_per_step": {"all": float(num["wall_s"].mean()),
                       **{k: float(num["wall_s"][control == k].mean()) for k in sorted(set(control))}},
        "newton_per_step": float(num["newton_iterations"].mean()),
        "krylov_per_newton": float(num["linear_iterations"].sum() / max(num["newton_iterations"].sum(), 1)),
        "discarded": discarded_time(rows),
        "first_damage": milestone(num, first_damage), "first_growth": milestone(num, first_growth),
        "peak": milestone(num, peak),
        "last": {"step": int(num["step"][-1]), "load_fraction": float(num["lambda"][-1]),
                 "displacement": float(num["displacement"][-1]),
                 "force_over_peak": float(num["force"][-1] / num["force"][peak]),
                 "crack_area_grown": float(grown[-1]), "cut_cells": int(num["cut_cells"][-1]),
                 "damaged_cells": int(num["damaged_cells"][-1])},
        "paper_milestones": [{"label": label, "displacement": d} for label, d in case.paper],
        "extrapolation": None if summary.get("end") == "separated" or summary.get("completed") else
        extrapolate(case, num, grown, peak, summary["parameters"].get("end_force", 0.01)),
    }
    section, kept = summary.get("section_figure"), docs / f"case_{name}_paper_section.png"
    if section is not None and (out / section).exists():     # written by a run that ended by itself
        shutil.copy(out / section, kept)
        result["section_figure"] = f"docs/{kept.name}"
    else:
        kept.unlink(missing_ok=True)      # an earlier run's section is not this run's
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{name}_paper.json").write_text(json.dumps(result, indent=1))
    keep_run_files(out, RESULTS / f"{name}_paper")
    marks = [(f"{label} (step {int(num['step'][i])})" if i is not None else label, i, marker, colour)
             for label, i, marker, colour in (("first damaged cell", first_damage, "o", "gray"),
                                              ("first growth", first_growth, "s", "darkorange"),
                                              ("peak", peak, "v", "crimson"))]
    paper_runs.figure(docs / f"case_{name}_paper.png", 1e3 * num["displacement"], 1e-3 * num["force"],
                      ("top displacement [mm]", "|reaction| [kN]",
                       f"{name.replace('_', ' ')}: {len(rows)} steps"),
                      marks, *polygons_and_steps(out), ("x [m]", "y [m]", "z [m]"), case.view,
                      verticals=[(label, 1e3 * d) for label, d in case.paper])
    return result


def main(argv=None) -> int:
    jobs = {name: (f"{name}.py", RUN_ARGS + list(case.options), functools.partial(analyse, name))
            for name, case in CASES.items()}
    return paper_runs.main(argv, __doc__, jobs, ROOT / "results" / "paper_cases")


if __name__ == "__main__":
    sys.exit(main())
