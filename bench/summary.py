"""The headline figures of `make bench` in one file: bench/results/summary.json.

    bin/fx python3 bench/summary.py          # measures case 1's step on 1 and 2 ranks (a few minutes)

Measured here on paper case 1's mesh (12 × 24 × 34 nodes, 41,745 tets) with the case's default options
(`--linear-solver auto`, the default VMIB assembly), each figure beside its baseline in the same process,
the solves alternated over REPEATS rounds, medians (`measure_step`):

- `step_vs_linear_ratio`: a converged pre-peak VMIB load step (the second, as the stepper takes it:
  from the first step's state extrapolated along it, the predictor) over one linear-elastic solve
  (Newton on the same mesh, supports and linear solver: one assembly of the tangent, the residuals, one
  solve), CPU times, one rank; `step_vs_linear_ratio_unpredicted` the same step from the first step's
  state itself;
- `speedup_2_ranks`: that VMIB step's wall time on 1 rank over the same on 2 ranks;
- `pc_lag_step_ratio`: that VMIB step with the preconditioner set up once per solve (`--pc-lag 1000`)
  over the same step with it set up at every Newton iteration (`--pc-lag 1`), CPU times, one rank.

Read from the other benchmarks' results: `jacobian_ns_per_cell_direction` (bench/vmib_assembly.py,
the default rule, the default assembly). `paper_case_wall_s` holds what is known of the
displacement-driven cases' whole runs at the paper's mesh, each with `extrapolated` and its basis: its
run of bench/paper_cases.py where there is one (the time it took if it ended, else its rate
extrapolated to its end, else the time it ran as a lower bound), for case 1 without one the pre-peak
cost per step times the paper's step count (a lower bound: the post-peak path takes more steps,
docs/path_following.md). `hydraulic_paper_wall_s` is the time of the paper's 142 steps in
bench/hydraulic_paper.py's runs (`hydraulic_paper`).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
PAPER_STEPS = 120          # case 1: 120 steps of 0.025 ε_t L (the case's defaults)
ONCE_PER_SOLVE = 1000      # a --pc-lag longer than any solve
REPEATS = 5                # rounds of solves per configuration (medians)


def measure_step() -> dict:
    """Pre-peak VMIB load steps and linear-elastic solves on case 1's paper mesh, on the ranks of
    COMM_WORLD (rank 0 prints the JSON): one scene per `--pc-lag` (1 and ONCE_PER_SOLVE) and an elastic
    one on the same mesh, each solved to its first step once (JIT, setup), then REPEATS rounds that
    each solve the second step of every scene from its first step's state, alternately, so that a
    slow spell of the shared machine falls on all of them. Per configuration the medians of the wall
    time and of the CPU time (the largest over the ranks: what the rank did, not what it waited for)."""
    from mpi4py import MPI

    from cases import two_horizontal_cracks as case
    from rockfrac_fx.materials.elastic import Elastic
    from rockfrac_fx.materials.vmib import VMIBParameters
    from rockfrac_fx.scene import Scene

    comm = MPI.COMM_WORLD
    out = ["--out", str(ROOT / "results" / "bench_summary")]
    args = case.parser().parse_args(out)                  # the case's defaults
    default = args.pc_lag
    scenes = {lag: case.build(argparse.Namespace(**vars(args) | {"pc_lag": lag}), comm)
              for lag in (1, ONCE_PER_SOLVE)}
    params = VMIBParameters()
    fixed, driven = case.supports(args, params)
    any_scene = scenes[default]
    scenes["linear"] = Scene(any_scene.domain, Elastic(params.E, params.nu), fixed, driven,
                             solver_options=any_scene.newton.options, name="summary_elastic")
    first = 1.0 / args.steps
    start_state = {}
    for key, scene in scenes.items():
        scene.set_load(first)
        assert scene.solver.solve().converged
        scene.hooks.commit()
        start_state[key] = scene.u.x.array.copy()
    # (the VMIB step as the stepper takes it, from u extrapolated along the first step: 2 u₁, u₀ = 0,
    # equal steps; the same step from u₁ as before the predictor; the elastic baseline from u₁)
    runs = {str(lag): (scenes[lag], 2.0 * start_state[lag]) for lag in (1, ONCE_PER_SOLVE)}
    runs |= {"unpredicted": (scenes[default], start_state[default]),
             "linear": (scenes["linear"], start_state["linear"])}
    wall = {key: [] for key in runs}
    cpu = {key: [] for key in runs}
    results = {}
    for _ in range(REPEATS):
        for key, (scene, start) in runs.items():
            scene.u.x.array[:] = start
            scene.set_load(2 * first)
            comm.barrier()
            t0, c0 = time.perf_counter(), time.process_time()
            results[key] = scene.solver.solve()
            c1, t1 = time.process_time(), time.perf_counter()
            assert results[key].converged
            wall[key].append(comm.allreduce(t1 - t0, op=MPI.MAX))
            cpu[key].append(comm.allreduce(c1 - c0, op=MPI.MAX))
    figures = {str(key): {"wall_s": statistics.median(wall[key]), "cpu_s": statistics.median(cpu[key]),
                          "wall_s_all": wall[key], "cpu_s_all": cpu[key],
                          "newton_iterations": results[key].iterations,
                          "krylov_iterations": results[key].linear_iterations} for key in runs}
    return {"ranks": comm.size, "dofs": any_scene.space.dofmap.index_map.size_global * 3,
            "linear_solver": any_scene.newton.linear, "default_pc_lag": default, "repeats": REPEATS,
            "solves": figures}


def run_measure(ranks: int) -> dict:
    launcher = [] if ranks == 1 else ["mpirun", "-n", str(ranks)]
    done = subprocess.run([*launcher, sys.executable, __file__, "--measure-step"], cwd=ROOT,
                          capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def paper_cases() -> dict:
    """`paper_case_wall_s` of every case with a bench/results/<case>_paper.json (bench/paper_cases.py):
    the run's wall time if it ended, else its extrapolation, else the time it ran (a lower bound)."""
    from paper_cases import CASES

    known = {}
    for name in CASES:
        path = RESULTS / f"{name}_paper.json"
        if not path.exists():
            continue
        run = json.loads(path.read_text())
        if run["end"] == "separated" or run["completed"]:
            known[run["case"]] = {"wall_s": run["wall_s"], "extrapolated": False,
                                  "basis": "the whole run (the sum of its steps' wall times), 2 ranks"}
        elif run["extrapolation"] is not None:
            e = run["extrapolation"]
            stopped = ("" if not run.get("failure") else
                       " and stopped there without converging (exit 3; the rest as if it had gone on)")
            known[run["case"]] = {
                "wall_s": run["wall_s"] + e["wall_s"], "extrapolated": True, "lower_bound": e["lower_bound"],
                "basis": f"the run reached step {run['steps']} in {run['wall_s']:.0f} s (2 ranks){stopped}, "
                         f"then {e['basis']}"}
        else:
            known[run["case"]] = {
                "wall_s": run["wall_s"], "extrapolated": True, "lower_bound": True,
                "basis": f"the run reached step {run['steps']} in {run['wall_s']:.0f} s (2 ranks), not its "
                         "end, past its peak with no rate to extrapolate: the time it took is a lower bound"}
    return known


def hydraulic_paper() -> dict | None:
    """`hydraulic_paper_wall_s` from bench/hydraulic_paper.py's runs (their histories kept in
    bench/results/hydraulic_paper*/), or None where neither has been run. Dissipation control's run
    first, the one that follows the breakdown (docs/hydraulic_paper.md), then volume control's: a run
    that completed gives its wall time; one that took the paper's PAPER_STEPS steps the time of its
    first that many (measured, but past the breakdown a step is not the paper's 75 kPa step); else an
    extrapolated lower bound, its mean step before the first growth × PAPER_STEPS."""
    from case_runs import history
    from hydraulic_paper import PAPER_STEPS, paper_steps_wall

    for suffix, control in (("_dissipation", "dissipation"), ("", "volume")):
        path = RESULTS / f"hydraulic_paper{suffix}.json"
        if not path.exists():
            continue
        run = json.loads(path.read_text())
        if run["completed"]:
            return {"wall_s": run["wall_s"], "extrapolated": False,
                    "basis": f"the whole run, {control} control, 2 ranks"}
        wall = paper_steps_wall(history(RESULTS / f"hydraulic_paper{suffix}"))
        if wall is not None:
            return {"wall_s": wall, "extrapolated": False,
                    "basis": f"the first {PAPER_STEPS} steps of the run under {control} control (2 ranks; "
                             f"it took {run['steps']} in its budget); past the breakdown its steps "
                             "prescribe dissipated energy, not the paper's pressure steps"}
        return {"wall_s": run["pre_growth_s_per_step"] * PAPER_STEPS, "extrapolated": True,
                "basis": f"lower bound: the run's mean step before the first growth × {PAPER_STEPS} "
                         f"steps; the run reached step {run['steps']} of them in {run['wall_s']:.0f} s, "
                         f"past its first growth ({control} control, 2 ranks)"}
    return None


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    p.add_argument("--measure-step", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--known", action="store_true",
                   help="refresh only the figures read from other benchmarks' results in summary.json")
    args = p.parse_args()
    if args.known:
        summary = json.loads((RESULTS / "summary.json").read_text())
        summary["hydraulic_paper_wall_s"] = hydraulic_paper()
        summary["paper_case_wall_s"].update(paper_cases())
        (RESULTS / "summary.json").write_text(json.dumps(summary, indent=1))
        return
    if args.measure_step:
        figures = measure_step()
        from mpi4py import MPI
        if MPI.COMM_WORLD.rank == 0:
            print(json.dumps(figures), flush=True)
        return
    one, two = run_measure(1), run_measure(2)
    lag = str(one["default_pc_lag"])
    solves = one["solves"]
    assembly = json.loads((RESULTS / "vmib_assembly.json").read_text())
    default = next(r for r in assembly["rules"] if r["name"] == assembly["load_step"]["rule"])
    per = default["speed"]["ns_per_cell_direction"]
    summary = {
        "step_vs_linear_ratio": solves[lag]["cpu_s"] / solves["linear"]["cpu_s"],
        "step_vs_linear_ratio_unpredicted": solves["unpredicted"]["cpu_s"] / solves["linear"]["cpu_s"],
        "jacobian_ns_per_cell_direction": per["expression"],
        "jacobian_ns_per_cell_direction_form": per["form"],
        "speedup_2_ranks": solves[lag]["wall_s"] / two["solves"][lag]["wall_s"],
        "pc_lag_step_ratio": solves[str(ONCE_PER_SOLVE)]["cpu_s"] / solves["1"]["cpu_s"],
        "paper_case_wall_s": {"two_horizontal_cracks": {
            "wall_s": two["solves"][lag]["wall_s"] * PAPER_STEPS, "extrapolated": True, "lower_bound": True,
            "basis": f"the pre-peak step on 2 ranks × the paper's {PAPER_STEPS} steps"}, **paper_cases()},
        "hydraulic_paper_wall_s": hydraulic_paper(),
        "measured": {"1_rank": one, "2_ranks": two, "jacobian_rule": default["name"]},
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
