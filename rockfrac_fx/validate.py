"""Parameter checks with messages that name the parameter, the value and the allowed range.

Every scene and the material-point driver check all their inputs before any mesh is built. A bad value
raises `ParameterError`; command-line entry points turn it into one line on stderr and exit code 2.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Iterable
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


def run_cli(main: Callable[[], int | None]) -> None:
    """Run a command-line entry point: bad input -> one line on stderr, exit 2, no traceback."""
    try:
        code = main()
    except ParameterError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)
    sys.exit(code or 0)
