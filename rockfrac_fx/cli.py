"""Command-line options every case script shares: outputs, sphere rule, steps, solver tolerances.

Each option trades speed for accuracy or robustness; its help says how. Values are checked before any
mesh is built (rockfrac_fx.validate): a bad one exits with code 2 and a one-line message.
"""

from __future__ import annotations

import argparse

from rockfrac_fx.solver import LINEAR_SOLVERS, SolverOptions
from rockfrac_fx.sphere import get_rule
from rockfrac_fx.stepping import StepperOptions
from rockfrac_fx.validate import ParameterError, check_choice, check_finite_range, check_int_range


def add_common_arguments(p: argparse.ArgumentParser, out: str, rule: str | None = "bazant-oh-21",
                         steps: int = 100) -> None:
    p.add_argument("--out", default=out, help="output directory")
    if rule is not None:
        p.add_argument("--rule", default=rule, help="VMIB sphere rule (python3 -m rockfrac_fx.point "
                       "--list-rules); more directions: more accurate and isotropic, slower")
    p.add_argument("--steps", type=int, default=steps,
                   help="nominal number of load steps (the largest increment is 1/steps of the load)")
    p.add_argument("--min-step", type=float, default=1 / 64,
                   help="smallest increment as a fraction of the nominal one (cut-back floor)")
    p.add_argument("--max-new-broken", type=int, default=None,
                   help="cells allowed to break in one step before the step is cut back (default: no bound)")
    p.add_argument("--linear-solver", default="lu", help=f"one of {', '.join(LINEAR_SOLVERS)} "
                   "(lu: robust, small meshes; gmres: large meshes, indefinite tangents; cg: pre-peak only)")
    p.add_argument("--rtol", type=float, default=1e-9, help="Newton relative residual tolerance")
    p.add_argument("--max-newton", type=int, default=30, help="Newton iterations before a cut-back")


def solver_options(args: argparse.Namespace) -> SolverOptions:
    check_choice("linear-solver", args.linear_solver, LINEAR_SOLVERS)
    check_finite_range("rtol", args.rtol, low=1e-14, high=1e-2)
    check_int_range("max-newton", args.max_newton, low=1, high=1000)
    if getattr(args, "rule", None) is not None:
        try:
            get_rule(args.rule)
        except ValueError as err:
            raise ParameterError(str(err)) from None
    return SolverOptions(linear_solver=args.linear_solver, rtol=args.rtol, max_iterations=args.max_newton)


def stepper_options(args: argparse.Namespace) -> StepperOptions:
    check_int_range("steps", args.steps, low=1, high=10**6)
    check_finite_range("min-step", args.min_step, low=0.0, high=1.0, low_open=True)
    if args.max_new_broken is not None:
        check_int_range("max-new-broken", args.max_new_broken, low=0)
    step = 1.0 / args.steps
    return StepperOptions(initial_step=step, max_step=step, min_step=step * args.min_step)
