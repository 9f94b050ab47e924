"""Parameter checks with messages that name the parameter, the value and the allowed range.

Every scene and the material-point driver check all their inputs before any mesh is built. A bad value
raises `ParameterError`; command-line entry points (`run_cli`) turn it, and argparse's own errors (unknown
options, unparsable values: see rockfrac_fx.cli.strict), into one line on stderr and exit code 2, printed
by rank 0 only under mpirun. Any other exception is a programming error and keeps its traceback.
"""

from __future__ import annotations

import argparse
import contextlib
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


def _interval(low, high, low_open, high_open) -> str:
    lo = "-inf" if low is None else f"{low:g}"
    hi = "inf" if high is None else f"{high:g}"
    return f"{'(' if low_open or low is None else '['}{lo}, {hi}{')' if high_open or high is None else ']'}"


def check_finite_range(name: str, value: Any, low: float | None = None, high: float | None = None,
                       low_open: bool = False, high_open: bool = False, hint: str = "") -> float:
    """A finite real number in [low, high] (ends open where asked); returns it as float."""
    allowed = _interval(low, high, low_open, high_open)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParameterError(f"{name} = {value!r}: must be a number in {allowed}{hint}")
    v = float(value)
    bad = not math.isfinite(v)
    bad = bad or (low is not None and (v < low or (low_open and v == low)))
    bad = bad or (high is not None and (v > high or (high_open and v == high)))
    if bad:
        raise ParameterError(f"{name} = {value!r}: must be a finite number in {allowed}{hint}")
    return v


def check_int_range(name: str, value: Any, low: int | None = None, high: int | None = None) -> int:
    """An integer in [low, high]."""
    allowed = _interval(low, high, False, False)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ParameterError(f"{name} = {value!r}: must be an integer in {allowed}")
    if (low is not None and value < low) or (high is not None and value > high):
        raise ParameterError(f"{name} = {value!r}: must be an integer in {allowed}")
    return value


def check_choice(name: str, value: Any, allowed: Iterable[str]) -> str:
    allowed = list(allowed)
    if value not in allowed:
        raise ParameterError(f"{name} = {value!r}: must be one of {', '.join(map(str, allowed))}")
    return value


def check_output_dir(name: str, value: Any) -> str:
    """A directory to write results to: an existing directory we may write to, or a path that can be
    created (nothing in its way is a file). Nothing is created here."""
    if not isinstance(value, str | os.PathLike) or not str(value).strip():
        raise ParameterError(f"{name} = {value!r}: must be a directory path")
    path = Path(value)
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

    Bad input is a ParameterError (our checks) or an argparse.ArgumentError (a parser made strict by
    rockfrac_fx.cli.strict raises instead of printing its usage). The checks run on every rank with the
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
