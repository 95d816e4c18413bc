"""The one validation layer of the CLI: paths, extensions, sizes and strict JSON.

Every check here runs while click parses the command line (as a `click.ParamType`), so a bad
value is refused with one line and exit 2 *before any compute*, and nothing is written. Commands
never re-implement these checks; they declare their options with these types.
"""

import json
import math
import os
from pathlib import Path

import click
import numpy as np

# matplotlib's raster and vector writers that need no extra package (Agg, PDF, PS, SVG).
PLOT_SUFFIXES = (".png", ".pdf", ".svg", ".eps", ".ps", ".jpg", ".jpeg", ".tif", ".tiff", ".webp")


def number(x) -> str:
    """A number as a user reads it: 6 significant digits, no numpy repr."""
    x = float(x)
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:.6g}"


class OutputPath(click.ParamType):
    """A file the command will write: allowed suffix, existing writable folder, not a folder.

    The check runs at parse time, so a typo in `--plot out.pnx` fails before a long solve."""

    name = "path"

    def __init__(self, suffixes: tuple[str, ...], what: str = "file"):
        self.suffixes = tuple(s.lower() for s in suffixes)
        self.what = what

    def convert(self, value, param, ctx):
        if isinstance(value, Path):
            value = str(value)
        path = Path(os.path.expanduser(value))
        check_output_path(path, self.suffixes, self.what, _option_name(param))
        return path


def check_output_path(path: Path, suffixes: tuple[str, ...], what: str, option: str) -> None:
    """Raise click.BadParameter naming `option` unless `path` can be written as `what`."""
    if suffixes and path.suffix.lower() not in suffixes:
        raise click.BadParameter(
            f"{what} must end in {', '.join(suffixes)}, got {str(path)!r}", param_hint=option)
    if path.is_dir():
        raise click.BadParameter(f"{str(path)!r} is a folder; give a file name", param_hint=option)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise click.BadParameter(f"folder {str(parent)!r} does not exist", param_hint=option)
    if not os.access(parent, os.W_OK):
        raise click.BadParameter(f"folder {str(parent)!r} is not writable", param_hint=option)


def plot_path() -> OutputPath:
    return OutputPath(PLOT_SUFFIXES, "a plot file")


class BoundedInt(click.ParamType):
    """An integer in [lo, hi]; the message names the option and the range."""

    name = "integer"

    def __init__(self, lo: int, hi: int):
        self.lo, self.hi = lo, hi

    def convert(self, value, param, ctx):
        try:
            n = int(value)
        except (TypeError, ValueError):
            self.fail(f"must be an integer in [{self.lo}, {self.hi}], got {value!r}", param, ctx)
        if not self.lo <= n <= self.hi:
            self.fail(f"must lie in [{self.lo}, {self.hi}], got {n}", param, ctx)
        return n


class BoundedFloat(click.ParamType):
    """A finite float in [lo, hi] (either bound may be open with `lo_open` / `hi_open`)."""

    name = "number"

    def __init__(self, lo: float = -math.inf, hi: float = math.inf, lo_open=False, hi_open=False):
        self.lo, self.hi, self.lo_open, self.hi_open = lo, hi, lo_open, hi_open

    def _range(self) -> str:
        return (f"{'(' if self.lo_open else '['}{number(self.lo)}, "
                f"{number(self.hi)}{')' if self.hi_open else ']'}")

    def convert(self, value, param, ctx):
        try:
            x = float(value)
        except (TypeError, ValueError):
            self.fail(f"must be a number in {self._range()}, got {value!r}", param, ctx)
        below = x <= self.lo if self.lo_open else x < self.lo
        above = x >= self.hi if self.hi_open else x > self.hi
        if not math.isfinite(x) or below or above:
            self.fail(f"must be finite and lie in {self._range()}, got {number(x)}", param, ctx)
        return x


def _option_name(param) -> str:
    if param is None:
        return "value"
    opts = getattr(param, "opts", None)
    return max(opts, key=len) if opts else param.name


def jsonable(obj):
    """`obj` with numpy scalars/arrays as Python values and NaN/inf as None (JSON null)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        x = float(obj)
        return x if math.isfinite(x) else None
    return obj


def strict_json(obj, **kw) -> str:
    """Strict JSON (RFC 8259): null where a value does not exist, never NaN or Infinity."""
    return json.dumps(jsonable(obj), allow_nan=False, **kw)
