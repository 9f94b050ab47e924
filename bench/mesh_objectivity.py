"""Mesh objectivity of VMIB softening with and without the crack band (--fracture-energy).

    bin/fx python3 bench/mesh_objectivity.py           # writes docs/mesh_objectivity.{md,png}, bench/results/
    bin/fx python3 bench/mesh_objectivity.py --report bench/results/mesh_objectivity.json   # md, png only
    bin/fx python3 bench/mesh_objectivity.py --scenes bar   # run the bar again, keep the demo's results

Two scenes, each on three meshes whose cells halve, run to separation under dissipation control on 2
ranks, with the paper's law and with a fracture energy G_f:

- the bar with a weak layer (cases/weak_layer_bar.py, 10, 20, 40 and 80 layers; the layer is one cell, one
  cell across the section: refining the section too lets the homogeneous layer localise, and which
  cells it picks is then decided by round-off, so serial and 2-rank runs part, see docs/design.md §3):
  the energy per unit section the whole bar dissipated, less the closed-form share of the rest (what it
  dissipates before the layer peaks; with G_f its oblique bonds pass their own peaks before that and
  follow the band's branch, so the closed form is that of the band's point law too), is the layer's
  energy per unit crack area, beside the layer's closed form (the point law's, `weak_layer_bar.reference`);
- the notched demo block (cases/demo_notched_tension.py, 5×5×9, 9×9×17 and 13×13×25 nodes, the notch
  0.025 m deep: on a node plane of every mesh, so every mesh has the same notch and ligament; a notch
  between node planes is rounded to whole cells, by up to half a cell, which moves the peak by more
  than the law does): its peak force and, with G_f, its dissipated energy over the crack area it grew.
  The paper's law is run only to just past its peak (`--end-force 0.9`): traced cell by cell its
  snap-backs take ~500 steps on 7×7×13 nodes and more on finer meshes, and its energy per area is the
  bar's story (halved with h). Its first peak is its highest: on 9×9×17 nodes, run on over 206 steps
  to 55 % of it, the force never came back above 95 % of it (2026-12-16).

The table gives the peak force, the dissipated energy and the energy per crack area on each mesh and
their spread (max/min − 1) over the meshes; the figure plots them against the cell size.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from case_runs import ROOT, chosen_scenes, history, kept_paper_row, scenes_parser, spread

sys.path.insert(0, str(ROOT))

SCENES = ("bar", "demo")
BAR_LAYERS = (10, 20, 40, 80)      # h halved three times: the spread is given over each three in a row
BAR_ENERGY = 400.0                  # J/m²: every bar mesh accepts it (docs/design.md §3)
DEMO_NODES = ((5, 5, 9), (9, 9, 17), (13, 13, 25))   # the notch on a node plane: 4, 8, 12 cells deep
DEMO_NOTCH = 0.025                  # m
DEMO_ENERGY = 100.0                 # J/m²: three times what the paper's law dissipates at the default mesh


def run(script: str, args: list[str], out: Path) -> tuple[list[dict], dict, float]:
    cmd = ["mpirun", "-n", "2", sys.executable, str(ROOT / "cases" / script), *args, "--out", str(out)]
    start = time.perf_counter()
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
    return history(out), json.loads((out / "summary.json").read_text()), time.perf_counter() - start


def main() -> None:
    p = scenes_parser(__doc__, SCENES)
    args = p.parse_args()
    scenes = chosen_scenes(p, args, SCENES)
    saved = Path(args.results) / "mesh_objectivity.json"
    if args.report is not None:
        results = json.loads(Path(args.report).read_text())
    else:
        kept = json.loads(saved.read_text()) if set(scenes) != set(SCENES) or args.band_only else {}
        results = {scene: [] if scene in scenes else kept[scene] for scene in SCENES}
        (ROOT / "results").mkdir(exist_ok=True)
        with tempfile.TemporaryDirectory(dir=ROOT / "results") as tmp:
            for layers in BAR_LAYERS if "bar" in scenes else ():
                paper = kept_paper_row(args, kept.get("bar", []), "layers", layers)
                for energy in (None, BAR_ENERGY):
                    if energy is None and paper is not None:
                        results["bar"].append(paper)
                        continue
                    extra = [] if energy is None else ["--fracture-energy", str(energy)]
                    out = Path(tmp) / f"bar-{layers}-{energy}"
                    rows, summary, wall = run("weak_layer_bar.py", ["--layers", str(layers), *extra], out)
                    results["bar"].append(measure_bar(layers, energy, rows, summary, wall))
                    print(results["bar"][-1], flush=True)
            for nodes in DEMO_NODES if "demo" in scenes else ():
                paper = kept_paper_row(args, kept.get("demo", []), "nodes", list(nodes))
                for energy in (None, DEMO_ENERGY):
                    if energy is None and paper is not None:
                        results["demo"].append(paper)
                        continue
                    extra = ["--end-force", "0.9"] if energy is None else ["--fracture-energy", str(energy)]
                    out = Path(tmp) / f"demo-{'x'.join(map(str, nodes))}-{energy}"
                    rows, summary, wall = run("demo_notched_tension.py", ["--nodes", *map(str, nodes),
                                              "--notch-depth", str(DEMO_NOTCH), *extra], out)
                    results["demo"].append(measure_demo(nodes, energy, rows, summary, wall))
                    print(results["demo"][-1], flush=True)
        Path(args.results).mkdir(parents=True, exist_ok=True)
        saved.write_text(json.dumps(results, indent=1))
    render(results, Path(args.docs))


def end_of(summary: dict) -> str:
    """How a run ended, with the steps load control forced through (their energy is a jump's)."""
    forced = summary.get("unstable_steps") or []
    end = summary.get("end") or "stopped"
    return end if not forced else f"{end}, forced at {', '.join(map(str, forced))}"


def measure_bar(layers: int, energy: float | None, rows: list[dict], summary: dict, wall: float) -> dict:
    from cases import weak_layer_bar as bar

    extra = [] if energy is None else ["--fracture-energy", str(energy)]
    ref = bar.reference(bar.parser().parse_args(["--layers", str(layers), *extra]))
    area = bar.SIDE**2
    rest = ref.rest_dissipation / area
    total = float(rows[-1]["dissipation_total"]) / area if rows else float("nan")
    layer = (ref.dissipation[-1] - ref.rest_dissipation) / area
    return {"layers": layers, "h": bar.L / layers, "fracture_energy": energy, "end": end_of(summary),
            "steps": len(rows), "wall_s": wall, "peak_force": max(abs(float(r["force"])) for r in rows),
            "dissipation_per_area": total, "rest_per_area": rest, "layer_per_area": total - rest,
            "layer_closed_form": layer}


def measure_demo(nodes, energy: float | None, rows: list[dict], summary: dict, wall: float) -> dict:
    area0 = float(rows[0]["crack_area"]) if rows else 0.0
    grown = float(rows[-1]["crack_area"]) - area0 if rows else float("nan")
    total = float(rows[-1]["dissipation_total"]) if rows else float("nan")
    # the paper's law is stopped just past its peak; a crack band run stopped before separation (exit 3,
    # or killed for time) has no energy per crack area either
    to_separation = energy is not None and summary.get("end") == "separated"
    return {"nodes": list(nodes), "h": 0.2 / (nodes[2] - 1), "fracture_energy": energy,
            "end": end_of(summary) if energy is not None else "past the peak", "steps": len(rows),
            "wall_s": wall,
            "peak_force": max(abs(float(r["force"])) for r in rows) if rows else float("nan"),
            "dissipation": total, "crack_area_grown": grown,
            "dissipation_per_area": total / grown if to_separation and grown > 0 else None}


def per_area(value: float | None) -> str:
    return "—" if value is None else f"{value:.4g}"


def render(results: dict, docs: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = ["# Mesh objectivity: VMIB with and without the crack band", "",
             "Generated by `bin/fx python3 bench/mesh_objectivity.py` (2 ranks, dissipation control; every "
             "number in `bench/results/mesh_objectivity.json`).", ""]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for energy in (None, BAR_ENERGY):
        rows = [r for r in results["bar"] if r["fracture_energy"] == energy]
        label = "paper's law" if energy is None else f"G_f = {energy:g} J/m²"
        axes[0].plot([r["h"] for r in rows], [r["layer_per_area"] for r in rows], "o-", label=label)
    axes[0].set(xlabel="layer height h [m]", ylabel="layer energy per crack area [J/m²]",
                title="bar with a weak layer")
    for energy in (None, DEMO_ENERGY):
        rows = [r for r in results["demo"] if r["fracture_energy"] == energy]
        label = "paper's law" if energy is None else f"G_f = {energy:g} J/m²"
        axes[1].plot([r["h"] for r in rows], [1e-3 * r["peak_force"] for r in rows], "o-", label=label)
        if energy is not None:
            axes[2].plot([r["h"] for r in rows], [r["dissipation_per_area"] for r in rows], "o-", label=label)
    axes[1].set(xlabel="cell height h [m]", ylabel="peak force [kN]", title="notched demo block")
    axes[2].set(xlabel="cell height h [m]", ylabel="dissipated energy / grown crack area [J/m²]",
                title="notched demo block")
    for ax in axes:
        ax.set_ylim(bottom=0.0)            # a spread reads as a ratio, not as a zoomed-in slope
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(docs / "mesh_objectivity.png", dpi=110)
    plt.close(fig)
    lines += ["## Bar with a weak layer", "",
              "| layers | h [m] | G_f [J/m²] | steps | end | peak force [kN] | energy / section [J/m²] | "
              "rest (closed form) | layer per crack area [J/m²] | layer, closed form [J/m²] |",
              "|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|"]
    for r in results["bar"]:
        lines.append(f"| {r['layers']} | {r['h']:.4g} | {r['fracture_energy'] or 'off'} | {r['steps']} | "
                     f"{r['end']} | {1e-3 * r['peak_force']:.4g} | {r['dissipation_per_area']:.4g} | "
                     f"{r['rest_per_area']:.4g} | {r['layer_per_area']:.4g} | {r['layer_closed_form']:.4g} |")
    for energy in (None, BAR_ENERGY):
        rows = sorted((r for r in results["bar"] if r["fracture_energy"] == energy),
                      key=lambda r: r["layers"])
        for first in range(max(len(rows) - 2, 1)):
            three = rows[first:first + 3]
            lines.append(f"\nSpread over {', '.join(str(r['layers']) for r in three)} layers, "
                         f"{'paper' if energy is None else 'G_f'}: layer energy per crack area "
                         f"{100 * spread(r['layer_per_area'] for r in three):.1f} % (closed form "
                         f"{100 * spread(r['layer_closed_form'] for r in three):.1f} %), peak force "
                         f"{100 * spread(r['peak_force'] for r in three):.2f} %.")
    lines += ["", "## Notched demo block", "",
              "| nodes | h [m] | G_f [J/m²] | steps | end | peak force [kN] | dissipated [J] | crack grown "
              "[m²] | per crack area [J/m²] |", "|---|---:|---:|---:|---|---:|---:|---:|---:|"]
    for r in results["demo"]:
        lines.append(f"| {'×'.join(map(str, r['nodes']))} | {r['h']:.4g} | {r['fracture_energy'] or 'off'} | "
                     f"{r['steps']} | {r['end']} | {1e-3 * r['peak_force']:.4g} | {r['dissipation']:.4g} | "
                     f"{r['crack_area_grown']:.4g} | {per_area(r['dissipation_per_area'])} |")
    for energy in (None, DEMO_ENERGY):
        rows = [r for r in results["demo"] if r["fracture_energy"] == energy]
        energies = [r["dissipation_per_area"] for r in rows if r["dissipation_per_area"] is not None]
        lines.append(f"\nSpread over the meshes, {'paper' if energy is None else 'G_f'}: peak force "
                     f"{100 * spread(r['peak_force'] for r in rows):.1f} %"
                     + (f", energy per crack area {100 * spread(energies):.1f} % (over the "
                        f"{len(energies)} run to separation)." if energies else "."))
    lines += ["", "![against the cell size](mesh_objectivity.png)", "",
              "## Reading", "",
              "- With the paper's law the energy a crack dissipates per unit area is proportional to the "
              "cell size (the bar's layer halves with each halving of h; the demo's falls with h), as the "
              "crack band argument says: a band one cell wide dissipates the law's energy density times "
              "its width.",
              "- With G_f the energy per crack area depends much less on the mesh, but it is not exactly "
              "constant: the branch before each bond's onset is the paper's on every mesh, so a band still "
              "dissipates h × that energy density on top of the stretched part, and the mode I paths of "
              "these scenes are not the triaxial tension the stretch is calibrated on, so the energy per "
              "area is G_f times a path factor Π plus a term linear in h (docs/design.md §3: under "
              "uniaxial strain Π = 0.37 and the term nearly cancels, the bar's layer closed form above).",
              "- The stretch starts at the onset m = 4 on each bond's falling branch, past the bond's peak "
              "(docs/design.md §3, `--band-onset`): the bonds of a cell are on the paper's branch until the "
              "cell has peaked, so the bar's peak force is within 3 % of the paper law's and moves little "
              "with the mesh; started at the bonds' peaks, the stretch raised the bar's peak force by "
              "17–20 % and the bulk of the demo dissipated more the finer its mesh.",
              "- A run marked `forced at` went through those steps by the last resort of load control "
              "(explicit breaking or a secant jump, `unstable_steps` in its summary): its dissipated "
              "energy counts the energy a jump released at once and is not comparable. Which paths need "
              "it depends on the Δτ sequence, which adapts to Newton iteration counts: the bar's sharp "
              "snap-back at 40 layers (L/h = 40) passed cleanly before the load steps were predicted "
              "(docs/design.md §7) and needs one forced step since.", ""]
    (docs / "mesh_objectivity.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
