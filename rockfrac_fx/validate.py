"""Parameter checks with messages that name the parameter, the value and the allowed range.

Every scene and the material-point driver check all their inputs before any mesh is built. A bad value
raises `ParameterError`; command-line entry points (`run_cli`) turn it, and argparse's own errors (unknown
options, unparsable values: see rockfrac_fx.cli.Parser), into one line on stderr and exit code 2, printed
by rank 0 only under mpirun. Any other exception is a programming error and keeps its traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

EXIT_BAD_INPUT = 2
EXIT_NOT_CONVERGED = 3


class ParameterError(ValueError):
    """A parameter outside its allowed range (or of the wrong type)."""


def _bound(value) -> str:
    """An interval end as printed: integers as integers (1000000, not 1e+06), reals with %g."""
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    return f"{value:g}"


def interval(low, high, low_open: bool = False, high_open: bool = False) -> str:
    """The allowed range as the checks print it, also for help texts: interval(1, 10**6) == "[1, 1000000]"."""
    lo = "-inf" if low is None else _bound(low)
    hi = "inf" if high is None else _bound(high)
    return f"{'(' if low_open or low is None else '['}{lo}, {hi}{')' if high_open or high is None else ']'}"


def check_finite_range(name: str, value: Any, low: float | None = None, high: float | None = None,
                       low_open: bool = False, high_open: bool = False, hint: str = "") -> float:
    """A finite real number in [low, high] (ends open where asked); returns it as float."""
    allowed = interval(low, high, low_open, high_open)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParameterError(f"{name} = {value!r}: must be a number in {allowed}{hint}")
    v = float(value)
    bad = not math.isfinite(v)
    bad = bad or (low is not None and (v < low or (low_open and v == low)))
    bad = bad or (high is not None and (v > high or (high_open and v == high)))
    if bad:
        raise ParameterError(f"{name} = {value!r}: must be a finite number in {allowed}{hint}")
    return v


def check_int_range(name: str, value: Any, low: int | None = None, high: int | None = None,
                    hint: str = "") -> int:
    """An integer in [low, high]."""
    allowed = interval(low, high)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ParameterError(f"{name} = {value!r}: must be an integer in {allowed}{hint}")
    if (low is not None and value < low) or (high is not None and value > high):
        raise ParameterError(f"{name} = {value!r}: must be an integer in {allowed}{hint}")
    return value


# Physical ranges of material constants and loads [Pa]. Beyond them there is no rock, and the solver's
# arithmetic breaks down: at E = 1e300 the residual norms overflow to inf, at 1e-300 the strains σ/E
# underflow, and both end as NaN or as a solver failure (exit 3) instead of a message.
MODULUS_RANGE = (1e6, 1e13)
MODULUS_WHY = "from soft soil (1 MPa) to ten times diamond (10 TPa)"
STRESS_RANGE = (1e3, 1e10)
STRESS_WHY = "from 1 kPa to twenty times the strongest rock's compressive strength (10 GPa)"


def check_modulus(name: str, value: Any) -> float:
    """A Young's modulus [Pa] in MODULUS_RANGE."""
    return check_finite_range(name, value, *MODULUS_RANGE, hint=f" Pa: {MODULUS_WHY}")


def check_stress(name: str, value: Any) -> float:
    """A strength or a fluid pressure [Pa] in STRESS_RANGE."""
    return check_finite_range(name, value, *STRESS_RANGE, hint=f" Pa: {STRESS_WHY}")


def check_choice(name: str, value: Any, allowed: Iterable[str]) -> str:
    allowed = list(allowed)
    if value not in allowed:
        raise ParameterError(f"{name} = {value!r}: must be one of {', '.join(map(str, allowed))}")
    return value


def check_output_dir(name: str, value: Any) -> str:
    """A directory to write results to: an existing directory we may write to, or a path that can be
    created (nothing in its way is a file), inside the directories shared with the host when bin/fx
    runs in the root filesystem ($ROCKFRAC_SHARED_DIRS). Nothing is created here."""
    if not isinstance(value, str | os.PathLike) or not str(value).strip():
        raise ParameterError(f"{name} = {value!r}: must be a directory path")
    path = Path(value)
    shared = [Path(p) for p in os.environ.get("ROCKFRAC_SHARED_DIRS", "").split(os.pathsep) if p]
    if shared and not any(path.resolve().is_relative_to(d.resolve()) for d in shared):
        raise ParameterError(f"{name} = {str(value)!r}: outside the directories the stack's root filesystem "
                             f"shares with the host ({', '.join(map(str, shared))}); what it wrote would "
                             "stay in the root filesystem")
    if path.exists():
        if not path.is_dir():
            raise ParameterError(f"{name} = {str(value)!r}: exists and is not a directory")
        if not os.access(path, os.W_OK | os.X_OK):
            raise ParameterError(f"{name} = {str(value)!r}: the directory is not writable")
        return str(value)
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise ParameterError(f"{name} = {str(value)!r}: {str(parent)!r} is a file, not a directory")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise ParameterError(f"{name} = {str(value)!r}: cannot create it in {str(parent)!r} "
                                     "(not writable)")
            break
    return str(value)


RUN_OUTPUTS = ("history.csv", "summary.json")


def _same_dir(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    return Path(a).resolve() == Path(b).resolve()


def check_restart_target(name: str, out: Any, restart: Any) -> None:
    """`--restart DIR --out OUT`: the restarted run truncates OUT/history.csv to the checkpoint's step
    and appends to it, and replaces OUT/summary.json. Allowed: OUT is DIR itself, OUT holds no run's
    outputs (new or without history.csv and summary.json), or OUT is an earlier restart from DIR (its
    summary.json names DIR as its restart). Another run's outputs in OUT are refused: they would be
    lost. Reads only; nothing is written."""
    if restart is None or _same_dir(out, restart):
        return
    path = Path(out)
    found = [f for f in RUN_OUTPUTS if (path / f).exists()]
    if not found:
        return
    try:
        earlier = json.loads((path / "summary.json").read_text())["parameters"]["restart"]
    except (OSError, ValueError, KeyError, TypeError):
        earlier = None
    if isinstance(earlier, str) and _same_dir(earlier, restart):
        return
    raise ParameterError(f"{name} = {str(out)!r}: holds another run's outputs ({', '.join(found)}), which "
                         f"a restart from {str(restart)!r} would overwrite; restart into {str(restart)!r} "
                         "itself or into an empty or new directory")


@contextlib.contextmanager
def parameter_errors(name: str | None = None) -> Iterator[None]:
    """Turn a ValueError of a validating helper outside this module (sphere.get_rule, meshes.box, ...)
    into a ParameterError, prefixed with `name` unless the message already names it.

        with parameter_errors("rule"):
            rule = get_rule(args.rule)

    Use it around input checks only: elsewhere a ValueError is a bug and should keep its traceback."""
    try:
        yield
    except ParameterError:
        raise
    except ValueError as err:
        message = str(err)
        if name is not None and name not in message:
            message = f"{name}: {message}"
        raise ParameterError(message) from None


def _world_rank() -> int:
    """This process's rank in MPI_COMM_WORLD (0 without MPI), without initialising MPI here."""
    mpi = sys.modules.get("mpi4py.MPI")
    if mpi is not None and mpi.Is_initialized() and not mpi.Is_finalized():
        return mpi.COMM_WORLD.rank
    for var in ("OMPI_COMM_WORLD_RANK", "PMIX_RANK", "PMI_RANK"):
        if os.environ.get(var, "").isdigit():
            return int(os.environ[var])
    return 0


def bad_input_exit(err: Exception) -> None:
    """One line `error: ...` on stderr (rank 0 only) and exit code 2 on every rank."""
    if _world_rank() == 0:
        message = " ".join(str(err).split())   # one line, whatever the message held
        hint = " (see --help)" if isinstance(err, argparse.ArgumentError) else ""
        print(f"error: {message}{hint}", file=sys.stderr, flush=True)
    sys.exit(EXIT_BAD_INPUT)


def run_cli(main: Callable[[], int | None]) -> None:
    """Run a command-line entry point: bad input -> one line on stderr, exit 2, no traceback.

    Bad input is a ParameterError (our checks) or an argparse.ArgumentError (a
    rockfrac_fx.cli.Parser raises it instead of printing its usage). The checks run on every rank with the
    same arguments, so every rank exits 2; only rank 0 prints."""
    try:
        code = main()
    except (ParameterError, argparse.ArgumentError) as err:
        bad_input_exit(err)
    except Exception:
        # a failure on one rank (e.g. rank-0 file output) would leave the others waiting in a
        # collective forever: show the traceback, then take the whole MPI job down
        import traceback

        traceback.print_exc()
        sys.stderr.flush()
        from mpi4py import MPI

        if MPI.COMM_WORLD.size > 1:
            MPI.COMM_WORLD.Abort(1)
        sys.exit(1)
    sys.exit(code or 0)
