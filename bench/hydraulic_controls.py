"""Pressure, volume and dissipation control of the hydraulic fractures, and the breakdown's mesh
dependence.

    bin/fx python3 bench/hydraulic_controls.py    # writes docs/hydraulic_controls.md, bench/results/*.json
    bin/fx python3 bench/hydraulic_controls.py --report bench/results/hydraulic_controls.json   # md only

cases/hydraulic_fractures.py with fractures of radius 0.3 m, 0.3 m apart, on three meshes; per mesh one
run under pressure control (the paper's; it stops at the breakdown, exit 3), one under volume control
(through the breakdown until the cut cells open a mechanism, which the run flags) and one under
dissipation control (pressure control until a step dissipates, then the energy each step dissipates, for
DISSIPATION_STEPS steps in all). The table gives the initiation pressure (the highest before the first
growth beyond the flaws), the breakdown pressure (the highest of the whole path, which can come after
growth has started), the pressure right after the first growth, where the mechanism came, the steps and
the wall time as a ratio to pressure control on the same mesh (absolute times on shared 2-core machines
are noisy).
"""

import argparse
import json
import tempfile
from pathlib import Path

from case_runs import ROOT, history, run_case, run_end

MESHES = [(8, 12, 8), (10, 16, 10), (12, 18, 12)]
SCENE = ["--radius", "0.3", "--spacing", "0.3"]
PRESSURE = ["--control", "pressure", "--steps", "40", "--pressure-step", "2.5e5"]     # to 10 MPa
VOLUME = ["--control", "volume", "--steps", "40", "--volume-step", "2e-6"]           # to 8e-5 m³
DISSIPATION_STEPS = 120
DISSIPATION = ["--control", "dissipation", "--steps", "40", "--pressure-step", "2.5e5",
               "--max-steps", str(DISSIPATION_STEPS)]
CONTROLS = (PRESSURE, VOLUME, DISSIPATION)


TEXT = ("note", "unstable", "control")   # history.csv's columns that are not numbers


def numbers(out: Path) -> list[dict]:
    """history.csv's rows with the numeric columns as floats."""
    return [{k: v if k in TEXT else float(v) for k, v in row.items()} for row in history(out)]


def measure(nodes: tuple[int, int, int], control: list[str], out: Path) -> dict:
    """Run the scene on `nodes` under `control` (its options) into `out`, serially: its row."""
    _, wall = run_case("hydraulic_fractures.py", [*SCENE, "--nodes", *map(str, nodes), *control], out,
                       exit_codes=(0, 3))
    return run_row(nodes, control[1], out, wall)


def run_row(nodes: tuple[int, int, int], control: str, out: Path, wall: float) -> dict:
    """The row of the run in `out` (its summary and history), `wall` [s] its wall time; a run stopped
    from outside (its summary still `running`) ends "stopped after step N"."""
    summary = json.loads((out / "summary.json").read_text())
    rows = numbers(out)
    initial = rows[0]["cut_cells"] if rows else 0
    grown = [r for r in rows if r["cut_cells"] > initial]
    before = [r for r in rows if r["cut_cells"] <= initial]
    peak = max(range(len(rows)), key=lambda i: rows[i]["pressure"], default=None)
    return {"nodes": list(nodes), "control": control, "completed": summary["completed"],
            "end": run_end(summary), "steps": summary["steps"], "wall_s": wall,
            "peak_pressure": max((r["pressure"] for r in before), default=None),
            "path_peak_pressure": None if peak is None else rows[peak]["pressure"],
            "path_peak_step": None if peak is None else int(rows[peak]["step"]),
            "first_growth_step": int(grown[0]["step"]) if grown else None,
            "pressure_after_growth": grown[0]["pressure"] if grown else None,
            "volume_at_growth": grown[0]["volume_total"] if grown else None,
            "mechanism": summary.get("mechanism"), "failure": summary.get("failure")}


def fmt(value: float | None, scale: float = 1e-6) -> str:
    return "—" if value is None else f"{value * scale:.3g}"


def at_step(value: float | None, step: int | None) -> str:
    return "—" if value is None else f"{fmt(value)} ({step})"


READING = """
Pressure control stops at the breakdown on every mesh (the failure messages are in the JSON): past the
peak pressure there is no equilibrium at a higher pressure. Volume control passes it: the pressure falls
as the cracks grow and rises again between growth steps (saw teeth; the middle fracture, shadowed, does
not grow). Dissipation control passes it too and also follows the steps where the opening volume falls.
The initiation pressure is the highest before the first growth beyond the flaws; the breakdown pressure
the highest of the path, which can come after the growth has started (the fractures then grow stably for
a while). Where the near-void cut cells opened a mechanism (injection compliance above 1e3 × the elastic
one, `mechanism` in summary.json) the table gives the injected volume: the states beyond it are not
physical. Where volume control stopped (exit 3), a post-step cut of many cells at once found no
equilibrium (the `failure` in the JSON). Each run's wall time is to where it stopped; a failed breakdown
under pressure control spends most of it in the stepper's recovery attempts (2026-12-17: another
benchmark's 2-rank runs shared the machine with this one, so its wall ratios are indicative only; the
pressure and volume rows of 2026-12-16, run alone, had volume control at 0.14–0.69 of pressure
control). The pressures depend on the mesh, as the paper warns (the bond law has no length scale): the
coarsest mesh resolves the disc's radius with two cells.
"""


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    p.add_argument("--docs", default=str(ROOT / "docs"))
    p.add_argument("--results", default=str(ROOT / "bench" / "results"))
    p.add_argument("--report", default=None, help="re-render the markdown from this JSON, no runs")
    args = p.parse_args()
    if args.report is not None:
        rows = json.loads(Path(args.report).read_text())
    else:
        rows = []
        with tempfile.TemporaryDirectory() as tmp:
            for nodes in MESHES:
                for control in CONTROLS:
                    out = Path(tmp) / f"{control[1]}-{'x'.join(map(str, nodes))}"
                    rows.append(measure(nodes, control, out))
                    print(rows[-1], flush=True)
        Path(args.results).mkdir(parents=True, exist_ok=True)
        (Path(args.results) / "hydraulic_controls.json").write_text(json.dumps(rows, indent=1))
    lines = ["# Hydraulic fractures: pressure, volume and dissipation control", "",
             "Generated by `bin/fx python3 bench/hydraulic_controls.py` (serial; every number in "
             "`bench/results/hydraulic_controls.json`). Scene: `cases/hydraulic_fractures.py`, fractures of "
             "radius 0.3 m, 0.3 m apart, default rule and contact; pressure control in steps of 0.25 MPa, "
             "volume control in steps of 2 cm³, dissipation control from the first pressure step that "
             f"dissipates, {DISSIPATION_STEPS} steps in all.", "",
             "| nodes | tets | control | steps | end | initiation pressure [MPa] | breakdown pressure "
             "[MPa] (step) | pressure after the first growth [MPa] (step) | mechanism at [cm³] | "
             "wall time / pressure control |",
             "|---|---:|---|---:|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        nx, ny, nz = r["nodes"]
        base = next(b for b in rows if b["nodes"] == r["nodes"] and b["control"] == "pressure")
        mech = r["mechanism"]
        tets = 5 * (nx - 1) * (ny - 1) * (nz - 1)
        lines.append(f"| {nx}×{ny}×{nz} | {tets:,} | {r['control']} | {r['steps']} | "
                     f"{r['end']} | {fmt(r['peak_pressure'])} | "
                     f"{at_step(r['path_peak_pressure'], r['path_peak_step'])} | "
                     f"{at_step(r['pressure_after_growth'], r['first_growth_step'])} | "
                     f"{fmt(mech['volume'] if mech else None, 1e6)} | {r['wall_s'] / base['wall_s']:.2f} |")
    lines += ["", " ".join(READING.split()), ""]
    Path(args.docs).mkdir(exist_ok=True)
    (Path(args.docs) / "hydraulic_controls.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
