"""The headline figures of `make bench` in one file: bench/results/summary.json.

    bin/fx python3 bench/summary.py          # measures case 1's step on 1 and 2 ranks (a few minutes)

Measured here, each beside its baseline in the same run (medians of REPEATS processes), on paper case 1's
mesh (12 × 24 × 34 nodes, 41,745 tets) with the case's default options (`--linear-solver auto`, the
default VMIB assembly):

- `step_vs_linear_ratio`: a converged pre-peak VMIB load step (the second, from the first's state)
  over one linear-elastic solve (Newton on the same mesh, supports and linear solver: one assembly of
  the tangent, the residuals, one solve), one rank;
- `speedup_2_ranks`: that VMIB step on 1 rank over the same on 2 ranks;
- `pc_lag_step_ratio`: that VMIB step with the preconditioner set up once per solve (`--pc-lag 1000`)
  over the same step with it set up at every Newton iteration (`--pc-lag 1`), 1 rank (one of the two
  is the default run above, the other a run of its own).

Read from the other benchmarks' results: `jacobian_ns_per_cell_direction` (bench/vmib_assembly.py,
the default rule, the default assembly). `paper_case_wall_s` and `hydraulic_paper_wall_s` hold what is
known of whole runs at the paper's mesh: none has been run to its end on this machine, so each is a
lower bound, marked `extrapolated: true` with its basis (the pre-peak cost per step times the paper's
step count: the post-peak path takes more steps, docs/path_following.md).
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
REPEATS = 3                # processes per measured configuration (medians)


def measure_step(pc_lag: int | None) -> dict:
    """One pre-peak VMIB load step and one linear-elastic solve on case 1's paper mesh (run on the ranks
    of COMM_WORLD; rank 0 prints the JSON); `pc_lag`: the `--pc-lag` (None: the case's default)."""
    from mpi4py import MPI

    from cases import two_horizontal_cracks as case
    from rockfrac_fx.materials.elastic import Elastic
    from rockfrac_fx.materials.vmib import VMIBParameters
    from rockfrac_fx.scene import Scene

    comm = MPI.COMM_WORLD
    lag = [] if pc_lag is None else ["--pc-lag", str(pc_lag)]
    args = case.parser().parse_args(["--out", str(ROOT / "results" / "bench_summary"), *lag])
    scene = case.build(args, comm)
    first = 1.0 / args.steps
    scene.set_load(first)
    assert scene.solver.solve().converged                 # step 1: JIT, setup
    scene.hooks.commit()
    scene.set_load(2 * first)
    comm.barrier()
    start = time.perf_counter()
    result = scene.solver.solve()
    step = comm.allreduce(time.perf_counter() - start, op=MPI.MAX)
    assert result.converged
    params = VMIBParameters()
    fixed, driven = case.supports(args, params)
    elastic = Scene(scene.domain, Elastic(params.E, params.nu), fixed, driven,
                    solver_options=scene.newton.options, name="summary_elastic")
    elastic.set_load(first)
    assert elastic.solver.solve().converged               # JIT, setup
    elastic.set_load(2 * first)
    comm.barrier()
    start = time.perf_counter()
    linear = elastic.solver.solve()
    linear_s = comm.allreduce(time.perf_counter() - start, op=MPI.MAX)
    return {"ranks": comm.size, "dofs": scene.space.dofmap.index_map.size_global * 3,
            "step_s": step, "newton_iterations": result.iterations,
            "krylov_iterations": result.linear_iterations, "pc_lag": args.pc_lag, "linear_solve_s": linear_s,
            "linear_newton_iterations": linear.iterations, "linear_solver": scene.newton.linear}


def run_measure(ranks: int, pc_lag: int | None = None) -> dict:
    """`measure_step` in REPEATS fresh processes: the median of each time (a single step on a shared
    2-core machine varies by ±20 %), the counts of the first (they are the same in every repeat)."""
    launcher = [] if ranks == 1 else ["mpirun", "-n", str(ranks)]
    lag = [] if pc_lag is None else ["--pc-lag", str(pc_lag)]
    runs = []
    for _ in range(REPEATS):
        done = subprocess.run([*launcher, sys.executable, __file__, "--measure-step", *lag], cwd=ROOT,
                              capture_output=True, text=True, check=True)
        runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
    times = {key: statistics.median(r[key] for r in runs) for key in ("step_s", "linear_solve_s")}
    return runs[0] | times | {"repeats": REPEATS, "step_s_all": [r["step_s"] for r in runs],
                              "linear_solve_s_all": [r["linear_solve_s"] for r in runs]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    p.add_argument("--measure-step", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--pc-lag", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.measure_step:
        figures = measure_step(args.pc_lag)
        from mpi4py import MPI
        if MPI.COMM_WORLD.rank == 0:
            print(json.dumps(figures), flush=True)
        return
    one, two = run_measure(1), run_measure(2)
    lags = {one["pc_lag"]: one}
    for lag in {1, ONCE_PER_SOLVE} - set(lags):
        lags[lag] = run_measure(1, pc_lag=lag)
    assembly = json.loads((RESULTS / "vmib_assembly.json").read_text())
    default = next(r for r in assembly["rules"] if r["name"] == assembly["load_step"]["rule"])
    per = default["speed"]["ns_per_cell_direction"]
    summary = {
        "step_vs_linear_ratio": one["step_s"] / one["linear_solve_s"],
        "jacobian_ns_per_cell_direction": per["expression"],
        "jacobian_ns_per_cell_direction_form": per["form"],
        "speedup_2_ranks": one["step_s"] / two["step_s"],
        "pc_lag_step_ratio": lags[ONCE_PER_SOLVE]["step_s"] / lags[1]["step_s"],
        "paper_case_wall_s": {"two_horizontal_cracks": {
            "wall_s": two["step_s"] * PAPER_STEPS, "extrapolated": True,
            "basis": f"lower bound: the pre-peak step on 2 ranks × the paper's {PAPER_STEPS} steps"}},
        "hydraulic_paper_wall_s": None,
        "measured": {"1_rank": one, "2_ranks": two, "1_rank_pc_lag": {str(k): v for k, v in lags.items()},
                     "jacobian_rule": default["name"]},
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
