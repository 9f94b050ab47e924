"""The hydraulic fractures at the paper's mesh (30 × 44 × 30 nodes, 180,815 tets) under volume control,
2 ranks: how far a run gets, its cost per step, and its crack in the paper's view.

    bin/fx python3 bench/hydraulic_paper.py               # run into results/hydraulic_paper, then analyse
    bin/fx python3 bench/hydraulic_paper.py --runs-dir D --budget 3600   # run into D/run, then analyse
    bin/fx python3 bench/hydraulic_paper.py --analyse D/run              # analyse a run directory only

The run is `cases/hydraulic_fractures.py --control volume --checkpoint-every 10` (the case's defaults
otherwise: discs of radius 0.15 m, 0.2 m apart, 2e-7 m³ per step, 142 steps), stopped at the budget.
The analysis writes bench/results/hydraulic_paper.json (the run's history and summary copied beside it)
and docs/hydraulic_paper.png: the pressure against the injected volume, the first growth and the
breakdown marked, and the crack surface coloured by the step that cut each section (the flaws grey).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np
from case_runs import ROOT, history, run_budgeted

RESULTS = ROOT / "bench" / "results"
RUN_ARGS = ["--control", "volume", "--checkpoint-every", "10"]


def polygons_and_steps(out: Path) -> tuple[list[np.ndarray], np.ndarray]:
    """The sections of the run's last crack file and the step that cut each: its `cut_step` cell data,
    or, in a file written without it, the first crack file whose sections include its centroid."""
    from rockfrac_fx.output import read_crack_polygons, read_crack_sections

    files = sorted((int(p.stem.split("_")[-1]), p) for p in (out / "cracks").glob("crack_*.vtp"))
    polygons, steps = read_crack_polygons(files[-1][1])
    if steps is not None:
        return polygons, steps
    first: dict[tuple, int] = {}
    for step, path in files:
        for key in map(tuple, np.round(read_crack_sections(path)[0], 9)):
            first.setdefault(key, step)
    return polygons, np.array([first[tuple(k)] for k in np.round([p.mean(axis=0) for p in polygons], 9)])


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
    keep = RESULTS / "hydraulic_paper"
    keep.mkdir(exist_ok=True)
    for name in ("history.csv", "summary.json"):
        shutil.copy(out / name, keep / name)
    figure(num, first, peak, *polygons_and_steps(out), docs / "hydraulic_paper.png")
    return result


def figure(num: dict, first: int | None, peak: int, polygons, steps, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(12, 5))
    ax = fig.add_subplot(1, 2, 1)
    ax.plot(1e6 * num["volume_total"], 1e-6 * num["pressure"], "o-", ms=3)
    if first is not None:
        ax.plot(1e6 * num["volume_total"][first], 1e-6 * num["pressure"][first], "s", color="darkorange",
                label=f"first growth (step {int(num['step'][first])})")
    ax.plot(1e6 * num["volume_total"][peak], 1e-6 * num["pressure"][peak], "v", color="crimson",
            label=f"peak pressure (step {int(num['step'][peak])})")
    ax.set(xlabel="injected volume [cm³]", ylabel="fluid pressure [MPa]", title="pressure against volume")
    ax.legend(fontsize=8)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    cmap = plt.get_cmap("viridis")
    grown = steps > 0
    norm = plt.Normalize(*(steps[grown].min(), steps[grown].max()) if grown.any() else (0, 1))
    colours = [(0.8, 0.8, 0.8, 1.0) if s <= 0 else cmap(norm(s)) for s in steps]
    ax3.add_collection3d(Poly3DCollection(polygons, facecolors=colours, edgecolors=(0.4, 0.4, 0.4, 0.3),
                                          linewidths=0.2))
    points = np.concatenate(polygons) if polygons else np.zeros((1, 3))
    lo, hi = points.min(axis=0) - 0.02, points.max(axis=0) + 0.02
    ax3.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(lo[2], hi[2]), xlabel="x [m]",
            ylabel="y (well) [m]", zlabel="z [m]", title=f"crack: flaws grey, {int(grown.sum())} grown "
                                                          "sections by the step that cut them")
    ax3.set_box_aspect(tuple(hi - lo))
    ax3.view_init(elev=15, azim=-25)
    mappable = plt.cm.ScalarMappable(cmap=cmap, norm=norm)
    fig.colorbar(mappable, ax=ax3, shrink=0.6, label="step cut")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    p.add_argument("--runs-dir", default=str(ROOT / "results" / "hydraulic_paper"),
                   help="run into DIR/run (checkpointed; it must not exist yet), then analyse it")
    p.add_argument("--budget", type=float, default=3600.0, help="wall-time budget of the run [s]")
    p.add_argument("--analyse", default=None, help="analyse this run directory only")
    p.add_argument("--docs", default=str(ROOT / "docs"))
    args = p.parse_args(argv)
    out = Path(args.analyse) if args.analyse else Path(args.runs_dir) / "run"
    if args.analyse is None:
        if out.exists():
            p.error(f"--runs-dir: {out} exists (a run writes a fresh directory)")
        code, wall = run_budgeted("hydraulic_fractures.py", RUN_ARGS, out, args.budget)
        print(f"run: exit {code} after {wall:.0f} s", flush=True)
    print(json.dumps(analyse(out, Path(args.docs)), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
