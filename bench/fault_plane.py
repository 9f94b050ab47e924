"""The shear fault of the heterogeneous cylinder (paper case 5) under displacement and dissipation control.

    bin/fx python3 bench/fault_plane.py     # 2 runs on 2 ranks: docs/fault_plane.{md,png}, bench/results/
    bin/fx python3 bench/fault_plane.py --report bench/results/fault_plane.json       # md and png only
    bin/fx python3 bench/fault_plane.py --analyse RUN_DIR --out-dir REPORT_DIR     # existing runs

`cases/heterogeneous_cylinder.py` (uniaxial compression of a Weibull-heterogeneous cylinder H = 2 m,
r = 0.5 m, axis z) runs twice on 2 ranks, `--control displacement` and `--control dissipation`, with
`--mesh-size` (default 0.1: 7,893 tets, 1,797 nodes, mean edge 0.126 m; 0.15: 2,530 tets, 661 nodes,
mean edge 0.181 m) and otherwise its default options (300 steps of 3.55e-3 mm), each as a subprocess
with a wall-time budget (`--budget`, per run): a run that exceeds it is stopped (the whole MPI job:
`pkill -KILL -f <its unique output directory>`, since the ranks are not in the launcher's process group)
and reported as far as it got (history.csv gets a row every step, cracks/ a file at every step that
changed something).

Per run: steps, exit code, wall time, the peak force (and mean axial stress F/πr²), the largest number of
cells cut in one step and its step (from the `cut_cells` column of history.csv; the `changes` column
also counts cells whose damage changed, so it is reported beside it, not used), and the fault: the
total-least-squares plane (`rockfrac_fx.epm.fault.fit_plane`) of the section centroids of the cells cut
by the last step (the largest NNNN of `OUT/cracks/crack_NNNN.vtp`), its dip (Mohr–Coulomb with φ = 30°:
planes at 45° − φ/2 = 30° from the load axis, a dip of 60°), the share of the centroids within
3 cells of it and their count. The cell size of that band is the `--mesh-size` value (the gmsh target
size h; the mesh's mean edge, measured and reported beside it, is 1.21–1.26 h). Because a band of ±3 h
is a large part of a 1 m diameter, the share is set against the share of a uniform scatter through the
cylinder within the same band about the same plane (Monte Carlo, fixed seed): a fault concentrates
the sections well above that baseline, a shattered volume does not.

The figure shows, per control, the section centroids projected on the vertical plane spanned by the
fitted normal's horizontal direction and z (i.e. seen along the fitted plane's strike), coloured by the
step at which each section appeared (the first crack file holding it), with the fitted plane (a line in
this view), its ±3 h band, and the 60° Mohr–Coulomb line through the same centroid.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from case_runs import history, run_budgeted  # noqa: E402

from rockfrac_fx.epm.fault import BAND_CELLS, fit_plane  # noqa: E402  (numpy only)

CASE = "heterogeneous_cylinder.py"
HEIGHT, RADIUS = 2.0, 0.5              # cases/heterogeneous_cylinder.py (paper Table 2) [m]
PHI_DEG = 30.0                         # rockfrac_fx.materials.damage default friction angle
MOHR_COULOMB_DIP = 45.0 + PHI_DEG / 2  # 60°: 30° from the load axis z
CONTROLS = ("displacement", "dissipation")
MESH_SIZE = 0.1
BUDGET = 7200.0                        # s per run: dissipation control takes ~1 step per cell it cuts
RANKS = 2
UNIFORM_SAMPLES = 200_000
EMPTY = b'<Piece NumberOfPoints="0"'   # an empty crack_NNNN.vtp
KEY_DIGITS = 9                         # centroids are matched between crack files rounded to 1e-9 m
CHECKPOINT_EVERY = 100                 # steps: a stopped run can be resumed with --restart


# ---------------------------------------------------------------------------------------------------------
# running


def run(mesh_size: float, control: str, out: Path, budget: float) -> dict:
    """One case run on 2 ranks, checkpointed every CHECKPOINT_EVERY steps; its exit code (None: stopped
    at the budget) and wall time."""
    code, wall = run_budgeted(CASE, ["--mesh-size", str(mesh_size), "--control", control,
                                     "--checkpoint-every", str(CHECKPOINT_EVERY)], out, budget, RANKS)
    return {"exit": code, "wall_s": wall}


# ---------------------------------------------------------------------------------------------------------
# analysis of an output directory (needs pyvista, and DOLFINx for the mesh statistics: run through bin/fx)


def crack_files(out: Path) -> list[tuple[int, Path]]:
    """(step, path) of OUT/cracks/crack_NNNN.vtp, by step."""
    files = [(int(p.stem.split("_")[-1]), p) for p in (out / "cracks").glob("crack_*.vtp")]
    return sorted(files)


def section_steps(files: list[tuple[int, Path]]) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Centroids (k, 3) and normals of the last crack file, the step of the first file holding each
    centroid, and how many centroids of earlier files the last one no longer holds."""
    # imports DOLFINx and MPI: only after the runs
    from rockfrac_fx.output import read_crack_sections

    first: dict[tuple, int] = {}
    centroids = normals = np.zeros((0, 3))
    for step, path in files:
        if EMPTY in path.read_bytes()[:1024]:
            # a step that changed damage but cut nothing rewrites an empty surface (VTK warns on reading it)
            centroids = normals = np.zeros((0, 3))
            continue
        centroids, normals = read_crack_sections(path)
        for key in map(tuple, np.round(centroids, KEY_DIGITS)):
            first.setdefault(key, step)
    last = {tuple(k) for k in np.round(centroids, KEY_DIGITS)}
    steps = np.array([first[tuple(k)] for k in np.round(centroids, KEY_DIGITS)], dtype=int)
    return centroids, normals, steps, sum(1 for k in first if k not in last)


def mesh_stats(mesh_size: float) -> dict:
    """Tets, nodes and mean edge length of the cylinder mesh of `mesh_size` (built serially: the same
    gmsh mesh the runs distribute; cached on disk by meshes.cache)."""
    from mpi4py import MPI

    from meshes.gmsh_shapes import cylinder_mesh

    domain = cylinder_mesh(MPI.COMM_SELF, height=HEIGHT, radius=RADIUS, size=mesh_size)
    x, cells = domain.geometry.x, domain.geometry.dofmap
    pairs = np.sort(cells[:, [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]].reshape(-1, 2), axis=1)
    edges = np.unique(pairs, axis=0)
    return {"tets": int(domain.topology.index_map(3).size_global),
            "nodes": int(domain.topology.index_map(0).size_global),
            "mean_edge": float(np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1).mean())}


def uniform_share(fit: dict, samples: int = UNIFORM_SAMPLES, seed: int = 0) -> float:
    """The share of points uniform in the cylinder within the fit's band about the fit's plane."""
    rng = np.random.default_rng(seed)
    r = RADIUS * np.sqrt(rng.uniform(size=samples))
    t = rng.uniform(0.0, 2 * math.pi, size=samples)
    p = np.stack([r * np.cos(t), r * np.sin(t), rng.uniform(0.0, HEIGHT, size=samples)], axis=1)
    d = np.abs((p - fit["centroid"]) @ np.asarray(fit["normal"]))
    return float(np.mean(d <= fit["band"]))


def exit_from_summary(summary: dict) -> int | None:
    if summary.get("completed"):
        return 0
    return 3 if summary.get("failure") else None


def analyse(out: Path, cell_size: float, launched: dict | None = None) -> dict:
    """Everything the report needs of one run's output directory. `launched`: exit code and wall time
    of a run this script started (else both come from summary.json)."""
    rows = history(out)
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    params = summary.get("parameters", {})
    exit_code = launched["exit"] if launched else exit_from_summary(summary)
    wall = (launched["wall_s"] if launched else
            summary.get("wall_time_s", sum(float(r["wall_s"]) for r in rows)))
    step = [int(r["step"]) for r in rows]
    force = np.abs([float(r["force"]) for r in rows])
    cut = np.array([int(r["cut_cells"]) for r in rows], dtype=int)
    new_cut = np.diff(cut, prepend=0)
    changes = np.array([int(r["changes"]) for r in rows], dtype=int)
    result = {
        "out": str(out), "control": params.get("control"), "mesh_size": params.get("mesh_size"),
        "ranks": summary.get("ranks"), "exit": exit_code,
        "end": summary.get("end", "") if exit_code is not None else "budget",
        "failure": summary.get("failure", ""), "wall_s": wall, "steps": len(rows),
        "unstable": [int(r["step"]) for r in rows if r["unstable"] == "True"],
        "peak_force": float(force.max()) if rows else None,
        "peak_step": step[int(force.argmax())] if rows else None,
        "peak_displacement": abs(float(rows[int(force.argmax())]["displacement"])) if rows else None,
        "final_force": float(force[-1]) if rows else None,
        "cut_final": int(cut[-1]) if rows else 0,
        "cut_max": int(new_cut.max()) if rows else 0,
        "cut_max_step": step[int(new_cut.argmax())] if rows else None,
        "changes_max": int(changes.max()) if rows else 0,
        "changes_max_step": step[int(changes.argmax())] if rows else None,
        "cell_size": cell_size, "fit": None, "fit_error": "", "uniform_share": None,
        "force": force.tolist(), "step": step, "cut_cells": cut.tolist(),
    }
    files = crack_files(out)
    result["crack_files"] = len(files)
    result["last_crack_step"] = files[-1][0] if files else None
    if not files:
        result["fit_error"] = "no crack file"
        return result
    centroids, _, appeared, vanished = section_steps(files)
    result["vanished"] = vanished
    result["sections"] = {"centroids": np.round(centroids, 6).tolist(), "steps": appeared.tolist()}
    try:
        fit = fit_plane(centroids, cell_size).as_dict()
    except ValueError as e:
        result["fit_error"] = str(e)
        return result
    result["fit"] = fit
    result["uniform_share"] = uniform_share(fit)
    return result


# ---------------------------------------------------------------------------------------------------------
# report


def fmt(v, spec: str = ".3g", none: str = "—") -> str:
    return none if v is None else format(v, spec)


def end_of(r: dict) -> str:
    if r["end"]:
        return r["end"]
    return "exit 3" if r["exit"] == 3 else f"exit {r['exit']}"


def render(results: dict, docs: Path, results_dir: Path) -> None:
    docs.mkdir(parents=True, exist_ok=True)
    results_dir.mkdir(parents=True, exist_ok=True)
    saved = results_dir / "fault_plane.json"
    saved.write_text(json.dumps(results, indent=1))
    shown = saved.resolve().relative_to(ROOT) if saved.resolve().is_relative_to(ROOT) else saved.resolve()
    figure(results, docs / "fault_plane.png")
    area = math.pi * RADIUS**2
    mesh = results.get("mesh") or {}
    h = results["cell_size"]
    lines = ["# The heterogeneous cylinder's shear fault: displacement against dissipation control", "",
             f"Generated by `bin/fx python3 bench/fault_plane.py{results.get('command', '')}` "
             f"({results['ranks']} rank(s) per run; every number in `{shown}`). "
             "`cases/heterogeneous_cylinder.py` (paper case 5) with "
             f"`--mesh-size {results['mesh_size']}` ({fmt(mesh.get('tets'), ',')} tets, "
             f"{fmt(mesh.get('nodes'), ',')} nodes, mean edge {fmt(mesh.get('mean_edge'), '.3f')} m) and its "
             "default options but `--control`"
             + (f"; a run stopped by the wall-time budget ({results['budget_s']:.0f} s per run) is marked "
                "`budget` and reported as far as it got." if results.get("budget_s") else "."), "",
             "The fault is the total-least-squares plane of the section centroids of every cell cut by the "
             "last step (`rockfrac_fx.epm.fault.fit_plane`); dip = arccos|n_z| (0° horizontal); Mohr–Coulomb "
             f"with φ = {PHI_DEG:g}° predicts {MOHR_COULOMB_DIP:g}°. The band for the share is "
             f"±{BAND_CELLS:g} cells with the cell size = the `--mesh-size` value h = {h:g} m "
             f"(±{BAND_CELLS * h:g} m); "
             "*uniform* is the share a uniform scatter through the cylinder would have in the same band; "
             "*zone* is the equivalent thickness √12 × the RMS distance to the plane (that of a uniform "
             "slab), in cells h. "
             "*Largest cut* is the largest increase of `cut_cells` in one step (history.csv); *max "
             "changes* is the largest entry of its `changes` column, which also counts cells whose damage "
             "changed.", "",
             "| control | steps | end | wall [s] | peak force [MN] | peak σ [MPa] | peak step (d [mm]) | "
             "cut cells (end) | largest cut (step) | max changes (step) | dip [°] | dip − 60° | share ±3h | "
             "uniform | zone [h] | sections |",
             "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for control, r in results["runs"].items():
        f = r.get("fit")
        peak = r["peak_force"]
        d_peak = r.get("peak_displacement")
        row = (f"| {control} | {r['steps']} | {end_of(r)} | {r['wall_s']:.0f} | "
               f"{fmt(peak and 1e-6 * peak, '.4g')} | {fmt(peak and 1e-6 * peak / area, '.4g')} | "
               f"{fmt(r['peak_step'], 'd')} ({fmt(d_peak and 1e3 * d_peak, '.3f')}) | "
               f"{r['cut_final']} | "
               f"{r['cut_max']} ({fmt(r['cut_max_step'], 'd')}) | "
               f"{r['changes_max']} ({fmt(r['changes_max_step'], 'd')}) | ")
        if f:
            row += (f"{f['dip_deg']:.1f} | {f['dip_deg'] - MOHR_COULOMB_DIP:+.1f} | "
                    f"{f['share_within']:.3f} | {r['uniform_share']:.3f} | "
                    f"{math.sqrt(12.0) * f['rms'] / r['cell_size']:.1f} | {f['count']} |")
        else:
            row += f"— | — | — | — | — | {r['fit_error']} |"
        lines.append(row)
    lines += ["", "![crack sections seen along the fitted strike](fault_plane.png)", "",
              *reading(results), ""]
    (docs / "fault_plane.md").write_text("\n".join(lines))


def reading(results: dict) -> list[str]:
    """What the table says, computed from it (no number typed in)."""
    lines = ["## Reading", ""]
    h = results["cell_size"]
    lines.append(f"- The ±{BAND_CELLS:g}-cell band is {2 * BAND_CELLS * h:.2g} m wide, "
                 f"{BAND_CELLS * h / RADIUS:.0%} of the cylinder's diameter: a share near 1 alone says "
                 "little, the uniform column is the comparison.")
    fits = {}
    for control, r in results["runs"].items():
        f = r.get("fit")
        if r["cut_final"]:
            burst = r["cut_max"] / r["cut_final"]
            pre = sum(1 for s in (r.get("sections") or {}).get("steps", []) if s <= (r["peak_step"] or 0))
            text = (f"- **{control}** ({end_of(r)}, {r['steps']} steps): {r['cut_final']} cells cut by the "
                    f"end, {burst:.0%} of them in one step (step {r['cut_max_step']}, peak at step "
                    f"{r['peak_step']}); {pre} section(s) existed at the peak")
        else:
            text = f"- **{control}** ({end_of(r)}, {r['steps']} steps): no cell cut"
        if f:
            fits[control] = f
            ratio = f["share_within"] / r["uniform_share"] if r["uniform_share"] else math.inf
            zone = math.sqrt(12.0) * f["rms"]
            text += (f". The fitted plane dips {f['dip_deg']:.1f}° ({f['dip_deg'] - MOHR_COULOMB_DIP:+.1f}° "
                     f"from Mohr–Coulomb's {MOHR_COULOMB_DIP:g}°); {f['share_within']:.0%} of the "
                     f"{f['count']} sections lie within ±{BAND_CELLS:g} h of it against "
                     f"{r['uniform_share']:.0%} for a uniform scatter ({ratio:.2f}×). The sections fill a "
                     f"zone {zone:.2f} m thick ({zone / r['cell_size']:.1f} cells, "
                     f"{zone / (2 * RADIUS):.0%} of the diameter), "
                     f"against RMS extents of {f['spread'][0]:.2f} and {f['spread'][1]:.2f} m in the plane")
        elif r.get("fit_error"):
            text += f"; no plane: {r['fit_error']}"
        if r.get("vanished"):
            text += f"; {r['vanished']} section(s) of earlier crack files are not in the last one"
        lines.append(text + ".")
    d, q = results["runs"].get("displacement"), results["runs"].get("dissipation")
    if d and q and d.get("fit") and q.get("fit"):
        cosine = abs(float(np.dot(d["fit"]["normal"], q["fit"]["normal"])))
        between = math.degrees(math.acos(min(1.0, cosine)))
        gap = abs(d["fit"]["dip_deg"] - q["fit"]["dip_deg"])
        lines.append(f"- The two controls' planes differ by {gap:.1f}° in dip; their normals make "
                     f"{between:.0f}° with each other.")
    if d and q and d["peak_force"] and q["peak_force"]:
        gap = abs(q["peak_force"] - d["peak_force"]) / d["peak_force"]
        lines.append(f"- Peaks agree to {gap:.1e}; the largest one-step cut is {d['cut_max']} cells under "
                     f"displacement control and {q['cut_max']} under dissipation control.")
    lines += ["", "Wall times are of a shared 2-core machine; steps, forces, cut counts and fits are exact "
              "for the run."]
    return lines


def figure(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = results["runs"]
    fig, axes = plt.subplots(1, len(runs), figsize=(3.6 * len(runs) + 0.8, 6.4), squeeze=False)
    for ax, (control, r) in zip(axes[0], runs.items(), strict=True):
        ax.set(title=control, xlabel="horizontal, along the fitted dip direction [m]", ylabel="z [m]",
               aspect="equal", xlim=(-RADIUS * 1.05, RADIUS * 1.05), ylim=(-0.05, HEIGHT + 0.05))
        ax.add_patch(plt.Rectangle((-RADIUS, 0.0), 2 * RADIUS, HEIGHT, fill=False, color="0.3", lw=0.8))
        f, sections = r.get("fit"), r.get("sections")
        if not sections or not sections["centroids"]:
            ax.text(0, HEIGHT / 2, "no crack", ha="center")
            continue
        p = np.asarray(sections["centroids"])
        h = np.asarray(f["dip_direction"]) if f else np.array([1.0, 0.0, 0.0])
        s = p @ h
        order = np.argsort(sections["steps"])
        sc = ax.scatter(s[order], p[order, 2], c=np.asarray(sections["steps"])[order], s=6, cmap="viridis",
                        lw=0)
        fig.colorbar(sc, ax=ax, shrink=0.6, label="step the section appeared")
        if f:
            # in the (s, z) view the plane is the line through (c·h, c_z) normal to (n·h, n_z), i.e. along
            # (cos δ, −sin δ); the band is the strip of half-width `band` about it (distances to the plane
            # depend on s and z only); drawn long and clipped by the axes, for any dip
            c, n = np.asarray(f["centroid"]), np.asarray(f["normal"])
            origin = np.array([c @ h, c[2]])
            normal = np.array([n @ h, n[2]])
            span = 2 * HEIGHT
            traces = ((f["dip_deg"], dict(color="crimson", lw=1.4), f"fit {f['dip_deg']:.1f}°"),
                      (MOHR_COULOMB_DIP, dict(color="k", lw=1.0, ls="--"),
                       f"Mohr–Coulomb {MOHR_COULOMB_DIP:g}°"))
            for dip, style, label in traces:
                t = np.array([math.cos(math.radians(dip)), -math.sin(math.radians(dip))])
                ends = origin + np.outer([-span, span], t)
                ax.plot(ends[:, 0], ends[:, 1], label=label, **style)
            t = np.array([normal[1], -normal[0]])
            strip = np.array([origin + a * span * t + b * f["band"] * normal for a, b in
                              ((-1, -1), (1, -1), (1, 1), (-1, 1))])
            ax.fill(strip[:, 0], strip[:, 1], color="crimson", alpha=0.08, lw=0, label=f"±{BAND_CELLS:g} h")
            ax.legend(fontsize=7, loc="lower left")
    fig.suptitle("crack section centroids seen along the fitted plane's strike", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------------------


def print_run(control: str, r: dict) -> None:
    f = r.get("fit") or {}
    print(f"{control}: exit {r['exit']} end {end_of(r)!r} steps {r['steps']} wall {r['wall_s']:.0f} s "
          f"peak {fmt(r['peak_force'] and 1e-6 * r['peak_force'], '.4g')} MN at step {r['peak_step']}; "
          f"cut {r['cut_final']} cells, at most {r['cut_max']} in one step (step {r['cut_max_step']}), "
          f"max changes {r['changes_max']} (step {r['changes_max_step']}); "
          + (f"dip {f['dip_deg']:.2f}°, share ±3h {f['share_within']:.3f} "
             f"(uniform {r['uniform_share']:.3f}), {f['count']} sections, rms {f['rms']:.3f} m"
             if f else f"no fit: {r['fit_error']}"),
          flush=True)


def machine() -> dict:
    return {"node": platform.node(), "cpus": os.cpu_count(), "loadavg": list(os.getloadavg()),
            "date": datetime.datetime.now().isoformat(timespec="seconds")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    p.add_argument("--mesh-size", type=float, default=MESH_SIZE,
                   help="the cylinder's gmsh target size [m], in [0.02, 0.5] (0.1: 7,893 tets); also the "
                        "cell size of the ±3-cell band")
    p.add_argument("--controls", default=",".join(CONTROLS),
                   help="comma-separated subset of: " + ",".join(CONTROLS))
    p.add_argument("--budget", type=float, default=BUDGET, help="wall-time budget per run [s]")
    p.add_argument("--docs", default=str(ROOT / "docs"))
    p.add_argument("--results", default=str(ROOT / "bench" / "results"))
    p.add_argument("--runs-dir", default=None,
                   help="keep the runs' outputs in <runs-dir>/<control> (must not exist; default: a "
                        "temporary directory under results/, removed at the end)")
    p.add_argument("--report", default=None, help="re-render the markdown and figure from this JSON, no runs")
    p.add_argument("--analyse", nargs="+", default=None, metavar="DIR",
                   help="analyse existing case output directories (no runs): print the measurements, and "
                        "with --out-dir write fault_plane.{json,md,png} there; the cell size is each run's "
                        "mesh size")
    p.add_argument("--out-dir", default=None,
                   help="with --analyse: where the report goes (default: print only)")
    args = p.parse_args(argv)
    if os.environ.get("OMPI_COMM_WORLD_SIZE") or os.environ.get("PMI_SIZE"):
        print("bench/fault_plane.py starts its own 2-rank runs: run it without mpirun", file=sys.stderr)
        return 2
    controls = [c.strip() for c in args.controls.split(",") if c.strip()]
    bad = [c for c in controls if c not in CONTROLS]
    if bad or not controls:
        print(f"--controls: {args.controls!r}: each must be one of {', '.join(CONTROLS)}", file=sys.stderr)
        return 2
    if not (math.isfinite(args.mesh_size) and 0.02 <= args.mesh_size <= 0.5):
        print(f"--mesh-size: {args.mesh_size} outside [0.02, 0.5]", file=sys.stderr)
        return 2
    if not (math.isfinite(args.budget) and args.budget > 0):
        print(f"--budget: {args.budget} must be positive", file=sys.stderr)
        return 2

    if args.report is not None:
        results = json.loads(Path(args.report).read_text())
        render(results, Path(args.docs), Path(args.results))
        return 0

    if args.analyse is not None:
        runs = {}
        sizes = set()
        for d in map(Path, args.analyse):
            summary = json.loads((d / "summary.json").read_text()) if (d / "summary.json").exists() else {}
            size = summary.get("parameters", {}).get("mesh_size", args.mesh_size)
            sizes.add(size)
            r = analyse(d, size)
            label = r["control"] or d.name
            label = label if label not in runs else f"{label} ({d.name})"
            runs[label] = r
            print_run(label, r)
        if args.out_dir is not None:
            size = sizes.pop() if len(sizes) == 1 else args.mesh_size
            results = {"mesh_size": size, "cell_size": size, "mesh": mesh_stats(size),
                       "ranks": "/".join(sorted({str(r.get("ranks")) for r in runs.values()})),
                       "budget_s": None,
                       "command": " --analyse " + " ".join(args.analyse), "machine": machine(), "runs": runs}
            render(results, Path(args.out_dir), Path(args.out_dir))
        return 0

    results = {"mesh_size": args.mesh_size, "cell_size": args.mesh_size, "ranks": RANKS,
               "budget_s": args.budget,
               "command": "".join([f" --mesh-size {args.mesh_size:g}" if args.mesh_size != MESH_SIZE else "",
                                   f" --controls {','.join(controls)}" if controls != list(CONTROLS) else "",
                                   f" --budget {args.budget:g}" if args.budget != BUDGET else ""]),
               "machine": machine(), "runs": {}}
    (ROOT / "results").mkdir(exist_ok=True)          # inside the repository: the stack's root filesystem
    if args.runs_dir is not None:
        base = Path(args.runs_dir).resolve()
        taken = [c for c in controls if (base / c).exists()]
        if taken:
            print(f"--runs-dir: {base / taken[0]} exists (a run writes a fresh directory)", file=sys.stderr)
            return 2
        base.mkdir(parents=True, exist_ok=True)
        tmp = None
    else:
        tmp = tempfile.TemporaryDirectory(dir=ROOT / "results", prefix="fault_plane-")
        base = Path(tmp.name)
    ok = False
    try:
        # every run first, then the analysis: it imports DOLFINx and MPI (pyvista reader, mesh statistics),
        # which the process launching mpirun should not have initialised
        launched = {}
        for control in controls:
            out = base / control
            launched[control] = run(args.mesh_size, control, out, args.budget)
            print(control, launched[control], flush=True)
            if launched[control]["exit"] == 2:          # refused its input: nothing to report
                print(f"{control}: the case refused its options (exit 2); run it by hand to see why, e.g. "
                      f"bin/fx mpirun -n {RANKS} python3 cases/{CASE} --mesh-size {args.mesh_size:g} "
                      f"--out {out}", file=sys.stderr)
                return 2
        for control in controls:
            results["runs"][control] = analyse(base / control, args.mesh_size, launched[control])
            print_run(control, results["runs"][control])
        results["mesh"] = mesh_stats(args.mesh_size)
        ok = True
    finally:
        if tmp is not None and ok:
            tmp.cleanup()
        elif tmp is not None:
            print(f"the runs' outputs are kept in {base}", file=sys.stderr)
    render(results, Path(args.docs), Path(args.results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
