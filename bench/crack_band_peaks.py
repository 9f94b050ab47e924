"""Peak loads with and without the crack band across meshes that keep each scene: case 1's peak force and
the hydraulic breakdown pressure.

    bin/fx python3 bench/crack_band_peaks.py          # writes docs/crack_band_peaks.md, bench/results/
    bin/fx python3 bench/crack_band_peaks.py --report bench/results/crack_band_peaks.json   # md only
    bin/fx python3 bench/crack_band_peaks.py --scenes hydraulic   # run one scene, keep the other's rows

- Case 1 (cases/two_horizontal_cracks.py) with flaws 0.375 m long overlapping by 0.25 m (CASE1_SCENE) on
  5×9×11, 8×17×20 and 12×25×31 nodes, 2 ranks, displacement control to just past the peak
  (`--end-force 0.9`: the run ends once the force has fallen to 90 % of its peak, or stops, exit 3,
  where load control has no equilibrium past it): the peak force. These meshes keep the flaws: their
  tips (y = 0.25, 0.375, 0.625, 0.75 m) lie on node planes of all three (8, 16, 24 cells along y), so
  the flaws cut 0.75 m² on each. The crack planes, on the mid-layers nearest to 0.1 m apart
  (summary.json `crack_planes_z`), are 0.100 / 0.105 / 0.100 m apart: 0.1 m needs an odd multiple of
  10 cell layers along z, and none lies between 10 and 30 (nor can a refinement by 2 keep it: a
  mid-layer of a grid is a node plane of its halving). 8×17×20 (ny + nz odd) is not symmetric under the
  case's half-turn; the other two are. The meshes before 2026-12-17 (6×10×14 /
  8×14×20 / 10×18×26, the case's default flaws) held the planes 0.154 / 0.105 / 0.080 m apart and
  rounded the tips differently on each: a different scene on each mesh.
- The hydraulic fractures (cases/hydraulic_fractures.py with the dissipation control of
  bench/hydraulic_controls.py, HYDRAULIC_CONTROL: pressure steps of 0.25 MPa, up to 15 MPa, until a step
  dissipates, then prescribed dissipation, 120 steps in all) with discs of radius 0.3 m, 0.5 m apart
  (HYDRAULIC_SCENE), on 10×16×10 nodes serially and on 14×22×14, 18×28×18 and 22×34×22 on 2 ranks: the
  breakdown pressure, the highest of the path, and the initiation pressure, the highest before the first
  growth beyond the flaws. The fracture planes lie on mid-layers at y = 0.25, 0.75, 1.25 m on each of
  these meshes (15, 21, 27, 33 cell layers), so the spacing is the same on all four. 0.5 m apart is kept
  by every odd multiple of 3 layers; 0.3 m apart (docs/hydraulic_controls.md) only by odd multiples of 5
  (16, 26, 36 nodes along y), and the meshes before 2026-12-24 held it 0.273 / 0.300 / 0.265 / 0.326 m
  apart. With rollers on the y faces, 0.5 m apart makes the scene a periodic row: while the three grow
  alike each sits in a 0.5 m slab whose faces do not move along y.
- Every run stops at BUDGET_S (BUDGETS_S per mesh) seconds; its row then ends "stopped after step N".
  A peak marked ≥ is the highest load of a run that passed none (stopped, or at the end of its load
  range, at its highest load): a lower bound.

Each with the paper's law and with G_f (case 1: 400 J/m², hydraulic: 300 and 400 J/m²; each lets every
mesh's cells dissipate it, docs/design.md §3: 150 J/m², the shorter tail the meshes before 2026-12-17
also ran, is refused on 5×9×11, whose 0.1 m cells are too thick for it). The spread is max/min − 1 over
the meshes (for the hydraulic scene also over the finest three: on the coarsest the disc's radius is
2.7 cells).
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

import hydraulic_controls
import numpy as np
from case_runs import chosen_scenes, history, kept_paper_row, run_budgeted, run_end, scenes_parser, spread

from cases import two_horizontal_cracks
from rockfrac_fx.materials.vmib import VMIBParameters, crack_band_stretch

SCENES = ("case1", "hydraulic")
CASE1_SCENE = ["--length", "0.375", "--overlap", "0.25"]   # the tips on node planes of 8, 16, 24 cells
CASE1_MESHES = ((5, 9, 11), (8, 17, 20), (12, 25, 31))
CASE1_ENERGIES = (400.0,)
HYDRAULIC_ENERGIES = (300.0, 400.0)


def measure_case1(nodes, energy: float | None, out: Path) -> dict:
    extra = [] if energy is None else ["--fracture-energy", str(energy)]
    argv = [*CASE1_SCENE, "--control", "displacement", "--end-force", "0.9", *extra]
    wall = budgeted("two_horizontal_cracks.py", nodes, argv, out, ranks=2)
    return case1_row(nodes, energy, out, wall)


def budgeted(script: str, nodes, argv: list[str], out: Path, ranks: int) -> float:
    """Wall time [s] of `cases/<script>` on `nodes` with `argv` into `out`, stopped at its budget; an exit
    code other than 0 or 3 (the stepper stopped at a limit point) raises."""
    argv = [*argv, "--nodes", *map(str, nodes)]
    code, wall = run_budgeted(script, argv, out, BUDGETS_S.get(tuple(nodes), BUDGET_S), ranks=ranks)
    if code not in (0, 3, None):
        raise RuntimeError(f"cases/{script} {' '.join(argv)}: exit {code} (log: {out}.log)")
    return wall


def case1_row(nodes, energy: float | None, out: Path, wall: float) -> dict:
    """The row of case 1's run in `out` (its summary and history), `wall` [s] its wall time; a run stopped
    from outside ends "stopped after step N" (`case_runs.run_end`). The steps of the peak and of the
    first damage come from the history, which a stopped run has too."""
    summary = json.loads((out / "summary.json").read_text())
    rows = history(out)
    force = [abs(float(r["force"])) for r in rows]
    peak = max(range(len(rows)), key=force.__getitem__, default=None)
    damaged = [int(r["step"]) for r in rows if float(r["damaged_cells"]) > 0]
    return {"nodes": list(nodes), "h": 1.0 / (nodes[2] - 1), "fracture_energy": energy,
            "scene": CASE1_SCENE, "end": run_end(summary), "steps": summary["steps"], "wall_s": wall,
            "peak": float("nan") if peak is None else force[peak],
            "first_damage_step": damaged[0] if damaged else None,
            "flaw_area": float(rows[0]["crack_area"]) if rows else float("nan"),     # cut by the flaws
            "peak_step": None if peak is None else int(rows[peak]["step"]),
            "stiffness": force[0] / abs(float(rows[0]["displacement"])) if rows else float("nan")}


def measure_hydraulic(nodes, energy: float | None, out: Path) -> dict:
    extra = [] if energy is None else ["--fracture-energy", str(energy)]
    argv = [*HYDRAULIC_SCENE, *HYDRAULIC_CONTROL, *extra]
    wall = budgeted("hydraulic_fractures.py", nodes, argv, out, ranks=HYDRAULIC_RANKS.get(tuple(nodes), 1))
    return hydraulic_row(nodes, energy, hydraulic_controls.run_row(nodes, HYDRAULIC_CONTROL[1], out, wall))


def hydraulic_row(nodes, energy: float | None, row: dict) -> dict:
    """This benchmark's row of a hydraulic_controls row."""
    return {"nodes": list(nodes), "h": 1.5 / (nodes[1] - 1), "fracture_energy": energy,
            "scene": HYDRAULIC_SCENE, "end": row["end"], "steps": row["steps"], "wall_s": row["wall_s"],
            "peak": finite(row["path_peak_pressure"]), "peak_step": row["path_peak_step"],
            "initiation": finite(row["peak_pressure"]), "first_growth_step": row["first_growth_step"]}


def finite(value: float | None) -> float:
    return float("nan") if value is None else value


HYDRAULIC_SCENE = ["--radius", "0.3", "--spacing", "0.5"]   # the planes on mid-layers of 3 (2k + 1) layers
# hydraulic_controls.DISSIPATION, its steps of 0.25 MPa to 15 MPa instead of 10: above every breakdown here
HYDRAULIC_CONTROL = [*hydraulic_controls.DISSIPATION]
HYDRAULIC_CONTROL[HYDRAULIC_CONTROL.index("--steps") + 1] = "60"
HYDRAULIC_MESHES = ((10, 16, 10), (14, 22, 14), (18, 28, 18), (22, 34, 22))
HYDRAULIC_RANKS = {(14, 22, 14): 2, (18, 28, 18): 2, (22, 34, 22): 2}      # the coarsest serially
BUDGET_S = 900.0        # per run, BUDGETS_S per mesh
BUDGETS_S = {(12, 25, 31): 1200.0, (18, 28, 18): 1800.0, (22, 34, 22): 1800.0}
SCENE_OPTIONS = {"case1": CASE1_SCENE, "hydraulic": HYDRAULIC_SCENE}   # in each row: its scene
TITLES = {"case1": ("Case 1: two horizontal cracks in tension", "peak force [kN]", 1e-3),
          "hydraulic": ("Hydraulic fractures: breakdown pressure", "breakdown pressure [MPa]", 1e-6)}
"""scene -> (section title, its peak's column head, the scale from SI to that head's unit)"""
MEASURES = {"case1": (measure_case1, CASE1_MESHES, CASE1_ENERGIES),
            "hydraulic": (measure_hydraulic, HYDRAULIC_MESHES, HYDRAULIC_ENERGIES)}


def render(results: dict, docs: Path) -> None:
    second = {"hydraulic": ("initiation", "initiation pressure [MPa]")}
    lines = ["# Peak loads with and without the crack band", "",
             "Generated by `bin/fx python3 bench/crack_band_peaks.py` (every number in "
             "`bench/results/crack_band_peaks.json`; the scenes in the script's docstring).", ""]
    for scene, rows in results.items():
        title, label, scale = TITLES[scene]
        columns = [("peak", label)] + ([second[scene]] if scene in second else [])
        first_key, first = FIRST[scene]
        lines += [f"## {title}", "", "| nodes | h [m] | G_f [J/m²] | steps | end | "
                  + " | ".join(name for _, name in columns) + f" | steps: {first} → the peak |",
                  "|---|---:|---:|---:|---|" + "---:|" * len(columns) + "---|"]
        for r in rows:
            nodes, energy = "×".join(map(str, r["nodes"])), r["fracture_energy"] or "off"
            lines.append(f"| {nodes} | {r['h']:.3g} | {energy} | {r['steps']} | {r['end']} | "
                         + " | ".join(f"{bound(r, key)}{scale * r[key]:.4g}" for key, _ in columns)
                         + f" | {r.get(first_key) or '—'} → {r.get('peak_step') or '—'} |")
        for energy in sorted({r["fracture_energy"] for r in rows}, key=lambda e: e or 0.0):
            law = "paper's law" if energy is None else f"G_f = {energy:g} J/m²"
            chosen = [r for r in rows if r["fracture_energy"] == energy]
            finest = sorted({tuple(r["nodes"]) for r in chosen}, key=lambda n: n[0] * n[1] * n[2])[-3:]
            for name, subset in (("the meshes", chosen),
                                 ("the finest three", [r for r in chosen if tuple(r["nodes"]) in finest])):
                if name != "the meshes" and len(subset) == len(chosen):
                    continue
                spreads = [spread_text(subset, key, head.split(" [")[0]) for key, head in columns]
                lines.append(f"\nSpread over {name}, {law}: {', '.join(spreads)}.")
        stiffness = list({tuple(r["nodes"]): r["stiffness"] for r in rows       # one per mesh: a linear step
                          if r["fracture_energy"] is not None and "stiffness" in r}.values())
        if stiffness:
            lines.append("\nThe elastic stiffness F/u of the first (linear) step on the same meshes, "
                         f"{', '.join(f'{1e-9 * k:.4g}' for k in stiffness)} GN/m, spreads "
                         f"{100 * spread(stiffness):.1f} %: the discretisation error before any softening.")
        lines.append("")
    lines += reading(results.get("case1", []), results.get("hydraulic", []))
    (docs / "crack_band_peaks.md").write_text("\n".join(lines))


def spread_text(rows: list[dict], key: str, name: str) -> str:
    """The spread of `key` over `rows` that hold a value of it, not a lower bound (those are counted)."""
    kept = [r for r in rows if not bound(r, key)]
    left = len(rows) - len(kept)
    return (f"{name} {100 * spread(r[key] for r in kept):.1f} %"
            + (f" (over {len(kept)}: {left} lower bound{'s' * (left > 1)} ≥ left out)" if left else ""))


def bound(row: dict, key: str) -> str:
    """"≥ " where `row`'s `key` is a lower bound: a run that reached the end of its load range or of its
    steps, or was stopped, with its highest load at its last step (no peak passed), or an initiation
    pressure with no growth yet; else "". A run the stepper stopped (exit 3) at its highest load stopped
    at a limit point: its peak."""
    if key == "initiation":         # the highest pressure before a first growth that has not come
        return "≥ " if row.get("first_growth_step") is None else ""
    ended = row["end"] in ("load", "max-steps") or row["end"].startswith("stopped")
    return "≥ " if key == "peak" and ended and row.get("peak_step") == row["steps"] else ""


def reading(case1: list[dict], hydraulic: list[dict]) -> list[str]:
    """What the rows say: case 1's geometry on each mesh and its paper-law peaks against √h; each
    scene's peaks with each G_f against the paper law's, with the band's stretch on each mesh; how the
    band moves a peak; and where the hydraulic peaks came."""
    lines = ["## Reading", ""]
    law = {tuple(r["nodes"]): r for r in case1 if r["fracture_energy"] is None}
    if law:
        nodes = list(law)
        scaled = [law[n]["peak"] / math.sqrt(law[n]["h"]) for n in nodes]
        d = case1_geometry()
        lines.append("- " + " ".join(CASE1_ROOT_H.format(
            spacing=d.spacing, area=2 * d.length * two_horizontal_cracks.L, count=len(nodes),
            spread=100 * spread(law[n]["peak"] for n in nodes),
            values=", ".join(f"{1e-3 * v:.0f}" for v in scaled), scaled_spread=100 * spread(scaled),
            apart=" / ".join(f"{plane_distance(n):.3f}" for n in nodes),
            areas=" / ".join(f"{law[n]['flaw_area']:.4g}" for n in nodes)).split()))
    for scene, rows in (("case1", case1), ("hydraulic", hydraulic)):
        laws = {tuple(r["nodes"]): r for r in rows if r["fracture_energy"] is None}
        lines += [band_reading(scene, energy, [r for r in rows if r["fracture_energy"] == energy], laws)
                  for energy in sorted({r["fracture_energy"] for r in rows} - {None})]
        if scene == "case1" and rows:
            lines.append("- " + " ".join(CASE1_BAND.split()))
    if hydraulic:
        lines.append("- " + " ".join(HYDRAULIC_READING.split()))
    return [*lines, ""]


FIRST = {"case1": ("first_damage_step", "the first damaged cells"),
         "hydraulic": ("first_growth_step", "the first growth beyond the flaws")}


def band_reading(scene: str, energy: float, rows: list[dict], law: dict) -> str:
    """A scene with this G_f: β of a band one cell thick per mesh and the peaks against the paper law's
    on the same mesh."""
    p = VMIBParameters()
    betas = [float(crack_band_stretch(energy, np.array([r["h"]]), p.E, p.nu, p.eps_t, p.c, p.n)[0])
             for r in rows]
    against = [f"{bound(r, 'peak')}{100 * (r['peak'] / law[tuple(r['nodes'])]['peak'] - 1):+.1f} %"
               for r in rows if tuple(r["nodes"]) in law]
    title, label, _ = TITLES[scene]
    name, peak = title.split(":")[0], label.split(" [")[0]
    return (f"- {name}, G_f = {energy:g} J/m²: the stretch past the onset of a band one cell thick is "
            f"β = {' / '.join(f'{b:.3g}' for b in betas)} on the meshes (coarse to fine); the {peak} is "
            f"the paper law's {' / '.join(against)}.")


def case1_geometry() -> argparse.Namespace:
    """Case 1's options with CASE1_SCENE (its flaws' length, overlap and spacing)."""
    return two_horizontal_cracks.parser().parse_args(CASE1_SCENE)


def plane_distance(nodes) -> float:
    """The distance [m] of case 1's crack planes on this mesh with CASE1_SCENE."""
    d = case1_geometry()
    lower, upper = two_horizontal_cracks.crack_planes(nodes, d.length, d.overlap, d.spacing)
    return upper - lower


CASE1_ROOT_H = """
Case 1's geometry on these meshes: the crack planes are {apart} m apart ({spacing:g} m asked; the
mid-layers nearest to it) and the flaws' cut area is {areas} m² ({area:g} m² asked: the tips on node
planes of every mesh). With the paper's law the peaks spread {spread:.0f} % over the {count} meshes
(F_peak / √h = {values} kN/m^½, {scaled_spread:.0f} % apart). A crack tip's cell carries the mean of the
tip's singular stress, K/√(2πr), over its size, so the paper's law, with no length scale, starts a crack
at a force that falls like √h.
"""


CASE1_BAND = """
How the band moves a peak depends on how much stress its tail past the onset carries. The onset is at m =
4 on each bond's branch (the ray force down to 67 % of its peak, docs/design.md §3); before it the branch
is the paper's. With a short tail (β of a few) a peak comes a few load steps after the first cells at the
flaw tips soften: the initiation, the √h above, whatever the stretch. With a long tail the tip cells keep
their stress while their neighbours load: the first damage still comes at the paper law's initiation
load, but the peak comes several load steps later and well above it (the tables' last column). On meshes
that moved the crack planes and rounded the tips differently a longer tail did not close the gap between
them (docs/design.md §3, "What a longer tail does not fix", "It was the geometry"); these keep the
tips, and the planes within 5 %.
"""

HYDRAULIC_READING = """
The hydraulic runs follow the breakdown under dissipation control, so the breakdown pressure is the
highest of the whole path, and the initiation pressure the highest before the first growth beyond the
flaws (at their rims). Where the peak comes after the first growth the fractures first grow stably under
a rising pressure, and the energy a unit of crack area dissipates sets it (G_f with the band, the paper
law's energy density times h without it); where it comes at the first growth it is an initiation, set
by the rim cells' strength and their tail's reach, as case 1's peak: a mesh's first cuts beyond a disc
add a piece of its area at once (on the coarsest a tenth of it, docs/design.md §3), and the pressure
falls past them.
"""


def main() -> None:
    p = scenes_parser(__doc__, SCENES)
    args = p.parse_args()
    saved = Path(args.results) / "crack_band_peaks.json"
    if args.report is not None:
        render(json.loads(Path(args.report).read_text()), Path(args.docs))
        return
    scenes = chosen_scenes(p, args, SCENES)
    results = json.loads(saved.read_text()) if saved.exists() else {}
    for scene in set(results) - set(scenes):      # the others' rows, where measured on today's scene
        results[scene] = [r for r in results[scene] if r.get("scene") == SCENE_OPTIONS[scene]]
    with tempfile.TemporaryDirectory() as tmp:
        for scene in scenes:
            measure, meshes, energies = MEASURES[scene]
            before = [r for r in results.get(scene, []) if r.get("scene") == SCENE_OPTIONS[scene]]
            results[scene] = []
            for nodes in meshes:
                kept = kept_paper_row(args, before, "nodes", list(nodes))
                for energy in (None, *energies):
                    out = Path(tmp) / f"{scene}_{'x'.join(map(str, nodes))}_{energy}"
                    row = kept if energy is None and kept is not None else measure(nodes, energy, out)
                    results[scene].append(row)
                    print(row, flush=True)
                    saved.write_text(json.dumps(results, indent=1))
    render(results, Path(args.docs))


if __name__ == "__main__":
    main()
