"""A case's scene stepped in-process (no Run, no output), for tests that compare the paths of two
runs: on all ranks against COMM_SELF, or under two settings."""

from dataclasses import replace

from mpi4py import MPI

from rockfrac_fx.cli import stepper_options
from rockfrac_fx.stepping import LoadStepper


def on_all_ranks_and_one(comm, module, argv: list[str], steps: int, record) -> tuple[list, list]:
    """The case `module`'s scene on `comm` and on COMM_SELF (in this process), stepped `steps` times
    under its path options with Δτ not adapted to the Newton iterations (an iteration count can differ
    by one between runs whose residuals differ at round-off, and then so would the steps);
    record(stepper record, scene) per step. Returns (rows on comm, rows on COMM_SELF)."""
    return (stepped(comm, module, argv, steps, record), stepped(MPI.COMM_SELF, module, argv, steps, record))


def stepped(comm, module, argv: list[str], steps: int, record) -> list:
    """The case `module`'s scene of `argv` on `comm`, stepped `steps` times under its path options
    with Δτ not adapted to the Newton iterations; record(stepper record, scene) per step."""
    args = module.parser().parse_args([*argv, "--out", "unused"])
    scene = module.build(args, comm)
    rows = []
    options = replace(stepper_options(args, path=True), adapt=False)
    LoadStepper(scene, options, on_step=lambda r: rows.append(record(r, scene))).run(max_steps=steps)
    return rows
