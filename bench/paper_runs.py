"""Shared by the paper-size benchmarks (bench/hydraulic_paper.py, bench/paper_cases.py): their command
line, a run's crack sections with the step that cut each, the crack panel and figure, and the copy of a
run's history and summary kept beside its results."""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np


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


AXIS_VIEWS = {(0.0, -90.0): (0, 2), (0.0, 90.0): (0, 2), (0.0, 0.0): (1, 2), (0.0, 180.0): (1, 2),
              (90.0, -90.0): (0, 1), (-90.0, -90.0): (0, 1)}   # (elev, azim) along an axis: the plane seen
FLAW_OVER = (0.8, 0.8, 0.8, 0.35)      # a flaw's fill in a projection, over the sections grown from it


def crack_panel(fig, position: int, polygons, steps, labels: tuple[str, str, str], view: tuple[float, float]):
    """A panel of the crack in `fig` (subplot 1, 2, `position`): the flaws (cut step ≤ 0) grey, the
    grown sections coloured by the step that cut them; `labels` of the x, y, z axes, `view` (elev,
    azim). A view along a coordinate axis (AXIS_VIEWS, e.g. (0, -90): the x–z plane seen from −y) is
    drawn as the 2D projection onto that plane with equal scales: the later sections over the earlier
    ones, each outlined in its colour (a section that contains the line of sight projects to its
    trace), and the flaws over them all, translucent; any other view as a 3D panel."""
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    cmap = plt.get_cmap("viridis")
    grown = steps > 0
    norm = plt.Normalize(*(steps[grown].min(), steps[grown].max()) if grown.any() else (0, 1))
    colours = [(0.8, 0.8, 0.8, 1.0) if s <= 0 else cmap(norm(s)) for s in steps]
    points = np.concatenate(polygons) if polygons else np.zeros((1, 3))
    lo, hi = points.min(axis=0) - 0.02, points.max(axis=0) + 0.02
    title = f"crack: flaws grey,\n{int(grown.sum())} grown sections by the step that cut them"
    plane = AXIS_VIEWS.get((float(view[0]), float(view[1])))
    if plane is not None:
        ax = fig.add_subplot(1, 2, position)
        order = np.argsort(steps, kind="stable")
        order = np.concatenate([order[steps[order] > 0], order[steps[order] <= 0]])
        ax.add_collection(PolyCollection([polygons[i][:, plane] for i in order],
                                         facecolors=[colours[i] if grown[i] else FLAW_OVER for i in order],
                                         edgecolors=[colours[i] for i in order], linewidths=0.8))
        ax.set(xlim=(lo[plane[0]], hi[plane[0]]), ylim=(lo[plane[1]], hi[plane[1]]),
               xlabel=labels[plane[0]], ylabel=labels[plane[1]], aspect="equal", title=title)
    else:
        ax = fig.add_subplot(1, 2, position, projection="3d")
        ax.add_collection3d(Poly3DCollection(polygons, facecolors=colours, edgecolors=(0.4, 0.4, 0.4, 0.3),
                                             linewidths=0.2))
        ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(lo[2], hi[2]), xlabel=labels[0],
               ylabel=labels[1], zlabel=labels[2], title=title)
        ax.set_box_aspect(tuple(hi - lo))
        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):        # a flat crack's thin axis: few ticks
            axis.set_major_locator(plt.MaxNLocator(4))
        ax.view_init(elev=view[0], azim=view[1])
    fig.colorbar(plt.cm.ScalarMappable(cmap=cmap, norm=norm), ax=ax, shrink=0.6, label="step cut")
    return ax


def figure(path: Path, x: np.ndarray, y: np.ndarray, axes: tuple[str, str, str],
           marks: list[tuple[str, int | None, str, str]], polygons, steps, labels: tuple[str, str, str],
           view: tuple[float, float], verticals: Sequence[tuple[str, float]] = ()) -> None:
    """The figure of a paper-size run: the load curve y(x) (`axes`: its x and y labels and its title)
    with `marks` (label, index or None, marker, colour) at its milestones and dashed lines at
    `verticals` (label, x: the paper's milestones), beside the crack panel (`crack_panel` with `labels`
    and `view`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(12, 5))
    ax = fig.add_subplot(1, 2, 1)
    ax.plot(x, y, "-", lw=0.9)
    for label, index, marker, colour in marks:
        if index is not None:
            ax.plot(x[index], y[index], marker, color=colour, label=label)
    for label, at in verticals:
        ax.axvline(at, ls="--", lw=0.8, color="k", label=label)
    ax.set(xlabel=axes[0], ylabel=axes[1], title=axes[2])
    ax.legend(fontsize=8)
    crack_panel(fig, 2, polygons, steps, labels, view)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def keep_run_files(out: Path, keep: Path) -> None:
    """Copy the run's history.csv and summary.json to `keep` (kept in the repository beside the
    results; the run directory is not)."""
    keep.mkdir(parents=True, exist_ok=True)
    for name in ("history.csv", "summary.json"):
        shutil.copy(out / name, keep / name)


def main(argv, doc: str, jobs: dict, runs_dir: Path) -> int:
    """The command line of a paper-size benchmark. `jobs`: name -> (script, run arguments,
    analyse(run directory, docs directory) -> dict). Runs `cases/<script>` of each --case on 2 ranks into
    --runs-dir/<name> within --budget seconds each (a fresh directory), or takes --analyse DIR for one
    case, then prints what analyse returns."""
    import argparse
    import json

    from case_runs import run_budgeted

    p = argparse.ArgumentParser(description=doc.split("\n\n")[0], allow_abbrev=False)
    if len(jobs) > 1:
        p.add_argument("--case", default=",".join(jobs),
                       help=f"the cases to run (comma-separated, of {', '.join(jobs)})")
    p.add_argument("--runs-dir", default=str(runs_dir),
                   help="run each case into DIR/<case> (checkpointed; a fresh directory), then analyse it")
    p.add_argument("--budget", type=float, default=3600.0, help="wall-time budget of each run [s]")
    p.add_argument("--analyse", default=None, help="analyse this run directory (of one case) only")
    p.add_argument("--docs", default=str(Path(__file__).resolve().parents[1] / "docs"))
    args = p.parse_args(argv)
    names = args.case.split(",") if len(jobs) > 1 else list(jobs)
    unknown = [n for n in names if n not in jobs]
    if unknown:
        p.error(f"--case: {', '.join(unknown)} not of {', '.join(jobs)}")
    if args.analyse is not None and len(names) != 1:
        p.error("--analyse: give the one --case whose run it is")
    for name in names:
        script, run_args, analyse = jobs[name]
        out = Path(args.analyse) if args.analyse else Path(args.runs_dir) / name
        if args.analyse is None:
            if out.exists():
                p.error(f"--runs-dir: {out} exists (a run writes a fresh directory)")
            code, wall = run_budgeted(script, run_args, out, args.budget)
            print(f"{name}: exit {code} after {wall:.0f} s", flush=True)
        print(json.dumps(analyse(out, Path(args.docs)), indent=1), flush=True)
    return 0
