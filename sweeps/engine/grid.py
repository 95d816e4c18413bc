"""Axis SPECs of `reachset map` (docs/cli.md): a comma list "0.1,0.5,2" or a range "MIN:MAX:N".

A range is linear, or log-spaced with `log=True` (`--log-sqrt-esl`). The coordinates are exactly
the requested values: list entries are parsed with `float`, and a range has MIN and MAX as its
exact end points (`np.linspace` and `np.geomspace` pin both ends). Every axis is strictly
increasing. Bad input is a `click.UsageError` naming the option and the allowed form and range.
"""

from collections.abc import Callable
from typing import NamedTuple, NoReturn

import click
import numpy as np

from reachset.joint import DAMPING_RANGE, SQRT_ESL_RANGE
from sweeps.engine.numbers import user_float, user_int

_A_LO, _A_HI = SQRT_ESL_RANGE
_D_LO, _D_HI = DAMPING_RANGE

MAX_AXIS_POINTS = 10**8


class Axis(NamedTuple):
    """How one axis is validated: its CLI option, its range as words, a value test."""

    option: str
    allowed: str
    valid: Callable[[float], bool]


# The supported ranges of the theory (reachset.SQRT_ESL_RANGE, DAMPING_RANGE; docs/guarantees.md):
# outside them some constructions lose accuracy, so a grid may not reach beyond them either.
SQRT_ESL = Axis(
    "--sqrt-esl", f"sqrt(e_SL) in [{_A_LO:g}, {_A_HI:g}]", lambda x: _A_LO <= x <= _A_HI
)
DAMPING = Axis("--damping", f"D in [{_D_LO:g}, {_D_HI:g}]", lambda x: _D_LO <= x <= _D_HI)

FORMS = "a comma list like 0.1,0.5,2 or MIN:MAX:N"


def _fail(axis: Axis, spec: str, why: str) -> NoReturn:
    raise click.UsageError(f"{axis.option} {spec!r}: {why}; expected {FORMS} with {axis.allowed}")


def _number(axis: Axis, spec: str, text: str) -> float:
    try:
        value = user_float(text)
    except ValueError:
        _fail(axis, spec, f"{text.strip()!r} is not a number")
    if not axis.valid(value):
        _fail(axis, spec, f"{text.strip()} is out of range")
    return value


def _count(axis: Axis, spec: str, text: str) -> int:
    try:
        n = user_int(text)
    except ValueError:
        _fail(axis, spec, f"N = {text.strip()!r} is not an integer")
    if not 1 <= n <= MAX_AXIS_POINTS:
        _fail(axis, spec, f"N = {n} must be an integer from 1 to {MAX_AXIS_POINTS}")
    return n


def _range(axis: Axis, spec: str, log: bool) -> np.ndarray:
    parts = spec.split(":")
    if len(parts) != 3:
        _fail(axis, spec, "a range has exactly three fields")
    lo, hi = (_number(axis, spec, p) for p in parts[:2])
    n = _count(axis, spec, parts[2])
    if n == 1 and lo != hi:
        _fail(axis, spec, "N = 1 needs MIN = MAX")
    if n > 1 and not lo < hi:
        _fail(axis, spec, "MIN must be below MAX")
    values = np.geomspace(lo, hi, n) if log else np.linspace(lo, hi, n)
    values[0], values[-1] = lo, hi  # both numpy helpers pin the ends; make it explicit
    if n > 1 and not np.all(np.diff(values) > 0):
        _fail(axis, spec, f"{n} points between {lo} and {hi} are not distinct in float64")
    return values


def _list(axis: Axis, spec: str) -> np.ndarray:
    values = np.array([_number(axis, spec, p) for p in spec.split(",")], dtype=np.float64)
    if not np.all(np.diff(values) > 0):
        _fail(axis, spec, "list values must be strictly increasing")
    return values


def parse_axis(spec: str, axis: Axis, log: bool = False) -> np.ndarray:
    """1-D float64 coordinates for SPEC; `log` (range form only) spaces them geometrically."""
    spec = spec.strip()
    if ":" in spec:
        return _range(axis, spec, log)
    if log:
        raise click.UsageError(
            f"--log-sqrt-esl applies to the range form MIN:MAX:N of "
            f"{axis.option}, not to the list {spec!r}"
        )
    return _list(axis, spec)
