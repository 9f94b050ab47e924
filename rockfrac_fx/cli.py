"""Command-line options every case script shares: outputs, sphere rule, steps, solver tolerances.

Each option trades speed for accuracy or robustness; its help says how. Values are checked while the
command line is parsed, before any mesh is built (rockfrac_fx.validate): a bad one exits with code 2 and a
one-line message naming the option, the value and the allowed range (`validate.run_cli`).

Command lines are parsed by `Parser`: no abbreviated options, and argparse's own errors (unknown
options, a value that does not parse) raise instead of printing the usage, so they too reach the user
as one line. Options added with `checked` run their check as soon as they are parsed; checks that
involve several options (`Parser.after_parse`: e.g. --checkpoint-every at most --steps) run once the
whole command line is parsed, still before any mesh is built.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from rockfrac_fx.solver import (
    AUTO_DOFS,
    LINE_SEARCHES,
    LINEAR_SOLVERS,
    MAX_PC_LAG,
    MAX_STALL_WINDOW,
    SolverOptions,
)
from rockfrac_fx.sphere import get_rule
from rockfrac_fx.stepping import StepperOptions
from rockfrac_fx.validate import (
    ParameterError,
    check_finite_range,
    check_int_range,
    check_output_dir,
    check_restart_target,
    interval,
    parameter_errors,
)

MAX_STEPS = 10**6
# argparse (3.13) takes only -12 and -1.5 for negative numbers: `--max-strain -1e-4` would read "-1e-4" as
# an option. Also accept exponents, and -inf / -nan (so that the range check, not the parser, rejects them).
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)


class Parser(argparse.ArgumentParser):
    """An argparse parser for the project's command lines: no abbreviated long options (`--step` is not
    `--steps`); parse errors raise argparse.ArgumentError (run_cli prints one line, exit 2) instead of
    printing the usage; negative numbers in any float notation are values, not options (the parser must
    not define options like -1); and checks that involve several options (`after_parse`) run once the
    whole command line is parsed, still before any mesh is built. Everything argparse needs changed
    for that is here."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", argparse.ArgumentDefaultsHelpFormatter)
        super().__init__(*args, allow_abbrev=False, exit_on_error=False, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER     # argparse's own hook for what looks negative
        self._after_parse: list[Callable[[argparse.Namespace], None]] = []

    def after_parse(self, check: Callable[[argparse.Namespace], None]) -> None:
        """Run `check(args)` at the end of every parse, once all options (and their defaults) are in
        `args`: for a rule that involves several options. It raises ParameterError like the per-option
        checks (run_cli: one line, exit 2). Checks run in the order they were added."""
        self._after_parse.append(check)

    def parse_known_args(self, args=None, namespace=None):
        namespace, extras = super().parse_known_args(args, namespace)
        for check in self._after_parse:
            check(namespace)
        return namespace, extras


class Checked(argparse.Action):
    """Store the parsed value after `check(value)` (a rockfrac_fx.validate check returning the value).
    argparse catches only its own errors, so the check's ParameterError leaves parse_args unchanged and
    run_cli reports it as one line."""

    def __init__(self, option_strings, dest, check: Callable[[Any], Any] | None = None, **kwargs):
        if check is None:
            raise TypeError("Checked needs check=")
        self.check = check
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, self.check(values))


def checked(p: argparse.ArgumentParser | argparse._ArgumentGroup, *flags: str,
            check: Callable[[Any], Any], **kwargs) -> argparse.Action:
    """p.add_argument(*flags, **kwargs) whose value passes `check` when parsed."""
    return p.add_argument(*flags, action=Checked, check=check, **kwargs)


def check_common(args: argparse.Namespace) -> None:
    """The common options' rules across options: a checkpoint interval that is reached, a restart that
    does not overwrite another run's outputs, and the solver settings (SolverOptions validates them:
    the one place their rules live)."""
    solver_options(args)
    check_int_range("checkpoint-every", args.checkpoint_every, 0, args.steps,
                    hint=f" (steps = {args.steps}: a larger K never writes a checkpoint)")
    check_restart_target("out", args.out, args.restart)


def check_rule(name: str) -> str:
    with parameter_errors("rule"):
        get_rule(name)
    return name


def check_restart(value: str) -> str:
    """A previous run's output directory holding a checkpoint (OUT/checkpoint/state.json)."""
    if not (Path(value) / "checkpoint" / "state.json").is_file():
        raise ParameterError(f"restart = {value!r}: no checkpoint/state.json in it "
                             "(write one with --checkpoint-every)")
    return value


def add_common_arguments(p: Parser, out: str, rule: str | None = "bazant-oh-21", steps: int = 100) -> None:
    checked(p, "--out", default=out, check=lambda v: check_output_dir("out", v),
            help="output directory (created if missing)")
    if rule is not None:
        checked(p, "--rule", default=rule, check=check_rule,
                help="VMIB sphere rule (python3 -m rockfrac_fx.point --list-rules); more directions: "
                     "more accurate and isotropic, slower")
    checked(p, "--steps", type=int, default=steps,
            check=lambda v: check_int_range("steps", v, 1, MAX_STEPS),
            help=f"nominal number of load steps (the largest increment is 1/steps of the load), in "
                 f"{interval(1, MAX_STEPS)}")
    checked(p, "--min-step", type=float, default=1 / 64,
            check=lambda v: check_finite_range("min-step", v, low=0.0, high=1.0, low_open=True),
            help="smallest increment as a fraction of the nominal one (cut-back floor), in (0, 1]")
    checked(p, "--max-new-broken", type=int, default=None,
            check=lambda v: check_int_range("max-new-broken", v, low=0),
            help="cells allowed to break in one step before the step is cut back, in [0, inf) (default: no "
                 "bound)")
    p.add_argument("--linear-solver", default="auto",
                   help=f"one of {', '.join(LINEAR_SOLVERS)} (auto: lu below {AUTO_DOFS:,} unknowns, gmres "
                        "above with lu for a solve whose Krylov iterations fail; lu: robust, small meshes; "
                        "gmres: large meshes, indefinite tangents; cg: pre-peak only)")
    p.add_argument("--line-search", default="bt",
                   help=f"Newton line search, one of {', '.join(LINE_SEARCHES)} (bt: backtracking on the "
                        "residual norm; cp: critical point of the residual along the step, can leave a "
                        "stalled backtracking at softening states; l2: minimises the residual norm along the "
                        "step; basic: full steps)")
    checked(p, "--pc-lag", type=int, default=MAX_PC_LAG,
            check=lambda v: check_int_range("pc-lag", v, 1, MAX_PC_LAG),
            help=f"Krylov solvers (gmres, cg): set the GAMG preconditioner up every k-th Newton iteration of "
                 f"a solve and reuse it in between, in [1, {MAX_PC_LAG}] (1: every iteration; {MAX_PC_LAG}: "
                 "once per solve; the tangent is still solved to the Krylov tolerance, so only the Krylov "
                 "iterations change; MUMPS always refactorises; docs/pc_lag.md)")
    checked(p, "--krylov-forcing", type=float, default=0.1,
            check=lambda v: check_finite_range("krylov-forcing", v, low=0.0, high=1.0),
            help="Krylov solvers under dissipation or volume control: solve each Newton correction only "
                 "until its linear error is this share of the Newton tolerance (inexact Newton; the path "
                 "tangent is always solved to 1e-10), in [0, 1] (0: every solve to 1e-10; docs/design.md "
                 "§8)")
    checked(p, "--stall-window", type=int, default=SolverOptions.stall_window,
            check=lambda v: check_int_range("stall-window", v, 0, MAX_STALL_WINDOW),
            help="dissipation control: stop a Newton solve as stalled (then cut back) once, "
                 "from iteration 2w on, its residual merit has not halved over the last w iterations, in "
                 f"{interval(0, MAX_STALL_WINDOW)} (0: off, run to --max-newton; docs/design.md §8)")
    checked(p, "--rtol", type=float, default=1e-9,
            check=lambda v: check_finite_range("rtol", v, low=1e-14, high=1e-2),
            help="Newton relative residual tolerance, in [1e-14, 1e-2]")
    checked(p, "--max-newton", type=int, default=30,
            check=lambda v: check_int_range("max-newton", v, 1, 1000),
            help="Newton iterations before a cut-back, in [1, 1000]")
    checked(p, "--max-steps", type=int, default=None,
            check=lambda v: check_int_range("max-steps", v, low=1),
            help="stop after K steps of this run (exit 0; summary.json: completed false, end 'max-steps'; "
                 "a checkpoint then resumes it), in [1, inf) (default: no bound)")
    checked(p, "--checkpoint-every", type=int, default=0,
            check=lambda v: check_int_range("checkpoint-every", v, low=0),
            help="write the full state to OUT/checkpoint every K steps (0: never), for --restart; in [0, "
                 "steps]")
    checked(p, "--restart", default=None, check=check_restart,
            help="resume from the checkpoint of this previous run's output directory (same options; "
                 "pass the same --out to keep appending to its history.csv; another --out must be new or "
                 "empty: a restart never overwrites another run's history.csv and summary.json)")
    p.after_parse(check_common)


def solver_options(args: argparse.Namespace) -> SolverOptions:
    """The SolverOptions of the common options (they validate the values; an error names the option)."""
    try:
        return SolverOptions(linear_solver=args.linear_solver, rtol=args.rtol, max_iterations=args.max_newton,
                             line_search=args.line_search, preconditioner_lag=args.pc_lag,
                             forcing=args.krylov_forcing, stall_window=args.stall_window)
    except ParameterError as error:
        message = str(error)
        for field, option in (("linear_solver", "linear-solver"), ("line_search", "line-search")):
            message = message.replace(f"{field} = ", f"{option} = ")
        raise ParameterError(message) from None


def stepper_options(args: argparse.Namespace, path: bool = False) -> StepperOptions:
    """The stepper options of the common options; with `path` (a displacement-driven case, whose parser
    has rockfrac_fx.case.add_path_arguments) also --control and --end-force."""
    step = 1.0 / args.steps
    options = StepperOptions(initial_step=step, max_step=step, min_step=step * args.min_step)
    if path:
        options = replace(options, control=args.control, end_force_fraction=args.end_force)
    return options
