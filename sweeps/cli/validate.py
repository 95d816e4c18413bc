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

from sweeps.engine.numbers import user_float, user_int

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

    With `directory=True` the output is itself a folder (a Zarr store): it may exist as a
    folder but not as a plain file. The check runs at parse time, so a typo in
    `--plot out.pnx` fails before a long solve."""

    name = "path"

    def __init__(self, suffixes: tuple[str, ...], what: str = "file", directory: bool = False):
        self.suffixes = tuple(s.lower() for s in suffixes)
        self.what = what
        self.directory = directory

    def convert(self, value, param, ctx):
        if isinstance(value, Path):
            value = str(value)
        if not isinstance(value, str) or not value.strip():
            raise click.BadParameter(
                "needs a file name, got an empty value", param_hint=_option_name(param)
            )
        path = Path(os.path.expanduser(value))
        check_output_path(
            path, self.suffixes, self.what, _option_name(param), directory=self.directory
        )
        return path


def check_output_path(
    path: Path, suffixes: tuple[str, ...], what: str, option: str, directory: bool = False
) -> None:
    """Raise click.BadParameter naming `option` unless `path` can be written as `what`.

    Also usable outside click (e.g. for a path read from a config file: pass the key as
    `option`)."""
    path = Path(path)
    if not directory and path.is_dir():
        raise click.BadParameter(f"{str(path)!r} is a folder; give a file name", param_hint=option)
    if suffixes and path.suffix.lower() not in suffixes:
        raise click.BadParameter(
            f"{what} must end in {', '.join(suffixes)}, got {str(path)!r}", param_hint=option
        )
    if directory:
        if path.exists() and not path.is_dir():
            raise click.BadParameter(f"{str(path)!r} exists and is not a folder", param_hint=option)
    elif path.is_dir():
        raise click.BadParameter(f"{str(path)!r} is a folder; give a file name", param_hint=option)
    elif path.exists() and not os.access(path, os.W_OK):
        raise click.BadParameter(f"{str(path)!r} exists and is not writable", param_hint=option)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise click.BadParameter(f"folder {str(parent)!r} does not exist", param_hint=option)
    if not os.access(parent, os.W_OK):
        raise click.BadParameter(f"folder {str(parent)!r} is not writable", param_hint=option)


def plot_path() -> OutputPath:
    return OutputPath(PLOT_SUFFIXES, "a plot file")


NETCDF_SUFFIXES = (".nc", ".nc4", ".cdf", ".netcdf")


def netcdf_path() -> OutputPath:
    return OutputPath(NETCDF_SUFFIXES, "a NetCDF file")


def jsonl_path() -> OutputPath:
    return OutputPath((".jsonl", ".json", ".ndjson"), "a JSON Lines file")


def json_path() -> OutputPath:
    return OutputPath((".json",), "a JSON file")


class InputPath(click.ParamType):
    """A file the command will read: exists, is a file, readable, at most `max_bytes` long
    (the memory bound: a larger file is refused with the limit, before it is read).
    `max_bytes` may be a function, called at parse time (e.g. from `memory_limit`)."""

    name = "path"

    def __init__(self, suffixes: tuple[str, ...] = (), what: str = "file", max_bytes=None):
        self.suffixes = tuple(s.lower() for s in suffixes)
        self.what = what
        self.max_bytes = max_bytes

    def convert(self, value, param, ctx):
        if isinstance(value, Path):
            value = str(value)
        option = _option_name(param)
        if not isinstance(value, str) or not value.strip():
            raise click.BadParameter("needs a file name, got an empty value", param_hint=option)
        path = Path(os.path.expanduser(value))
        limit = self.max_bytes() if callable(self.max_bytes) else self.max_bytes
        check_input_path(path, self.suffixes, self.what, option, limit)
        return path


def check_input_path(
    path: Path, suffixes: tuple[str, ...], what: str, option: str, max_bytes: int | None = None
) -> None:
    """Raise click.BadParameter naming `option` unless `path` is a readable `what`."""
    path = Path(path)
    if suffixes and path.suffix.lower() not in suffixes:
        raise click.BadParameter(
            f"{what} must end in {', '.join(suffixes)}, got {str(path)!r}", param_hint=option
        )
    if not path.exists():
        raise click.BadParameter(f"{str(path)!r} does not exist", param_hint=option)
    if path.is_dir():
        raise click.BadParameter(f"{str(path)!r} is a folder; give a file", param_hint=option)
    if not os.access(path, os.R_OK):
        raise click.BadParameter(f"{str(path)!r} is not readable", param_hint=option)
    if max_bytes is not None:
        size = path.stat().st_size
        if size > max_bytes:
            raise click.BadParameter(
                f"{str(path)!r} is {format_bytes(size)}; the limit is {format_bytes(max_bytes)} "
                f"(split the file)",
                param_hint=option,
            )


def format_bytes(n: float) -> str:
    """1536 -> '1.5 KiB'."""
    n = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} TiB"


def memory_limit() -> int:
    """Bytes one command may plan to hold: REACHSET_MEMORY_LIMIT (bytes, or with a K/M/G/T
    suffix) if set, else half the memory available now (at least 256 MiB)."""
    env = os.environ.get("REACHSET_MEMORY_LIMIT")
    if env:
        try:
            return parse_bytes(env)
        except ValueError:
            raise click.UsageError(
                f"REACHSET_MEMORY_LIMIT must be a size such as 4G, got {env!r}"
            ) from None
    available = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    available = int(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    if available is None:
        try:
            available = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            available = 8 << 30
    return max(available // 2, 256 << 20)


def parse_bytes(text: str) -> int:
    """'4G' -> 4 * 2**30; a plain number is bytes. ValueError if it is not a positive size."""
    t = str(text).strip().upper().removesuffix("IB").removesuffix("B")
    scale = 1
    if t and t[-1] in "KMGT":
        scale = 1024 ** ("KMGT".index(t[-1]) + 1)
        t = t[:-1]
    x = user_float(t) * scale
    if not math.isfinite(x) or x <= 0:
        raise ValueError(text)
    return int(x)


def check_memory(
    nbytes: float, what: str, option: str | None = None, limit: int | None = None
) -> None:
    """Refuse, before any compute, a plan that would hold more than `limit` bytes (default
    `memory_limit()`); the message names the option, the estimate and the limit."""
    limit = memory_limit() if limit is None else limit
    if not math.isfinite(float(nbytes)) or nbytes > limit:
        msg = (
            f"{what} would need about {format_bytes(nbytes)} of memory; the limit is "
            f"{format_bytes(limit)} (set REACHSET_MEMORY_LIMIT to change it)"
        )
        if option:
            raise click.BadParameter(msg, param_hint=option)
        raise click.UsageError(msg)


class BoundedInt(click.ParamType):
    """An integer in [lo, hi]; the message names the option and the range."""

    name = "integer"

    def __init__(self, lo: int, hi: int):
        self.lo, self.hi = lo, hi

    def convert(self, value, param, ctx):
        try:
            n = user_int(value)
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

    def range_text(self) -> str:
        """'[0, 0.999]', '(0, inf)': the interval as messages print it."""
        return self._range()

    def contains(self, x) -> bool:
        """Whether `x` is a finite number in the interval."""
        x = float(x)
        below = x <= self.lo if self.lo_open else x < self.lo
        above = x >= self.hi if self.hi_open else x > self.hi
        return math.isfinite(x) and not below and not above

    def _range(self) -> str:
        lo = "(" if self.lo_open or math.isinf(self.lo) else "["
        hi = ")" if self.hi_open or math.isinf(self.hi) else "]"
        return f"{lo}{number(self.lo)}, {number(self.hi)}{hi}"

    def convert(self, value, param, ctx):
        try:
            x = user_float(value)
        except (TypeError, ValueError):
            self.fail(f"must be a number in {self._range()}, got {value!r}", param, ctx)
        below = x <= self.lo if self.lo_open else x < self.lo
        above = x >= self.hi if self.hi_open else x > self.hi
        if not math.isfinite(x) or below or above:
            self.fail(f"must be finite and lie in {self._range()}, got {number(x)}", param, ctx)
        return x


def one_line(message: str) -> str:
    """A message as one line (newlines and runs of spaces collapsed)."""
    return " ".join(str(message).split())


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


class DatasetPath(click.ParamType):
    """An output of the project to read: a NetCDF file (NETCDF_SUFFIXES) or a Zarr store (a
    folder ending in .zarr). Checked at parse time (exists, readable, the right kind)."""

    name = "path"

    def convert(self, value, param, ctx):
        if isinstance(value, Path):
            value = str(value)
        option = _option_name(param)
        if not isinstance(value, str) or not value.strip():
            raise click.BadParameter("needs a file name, got an empty value", param_hint=option)
        path = Path(os.path.expanduser(value))
        if path.suffix.lower() == ".zarr":
            if not path.is_dir():
                raise click.BadParameter(
                    f"{str(path)!r} is not a Zarr store (a folder)", param_hint=option
                )
            return path
        check_input_path(path, NETCDF_SUFFIXES, "a NetCDF file or Zarr store", option)
        return path


def open_dataset(path: Path, option: str = "FILE"):
    """Open a NetCDF file or Zarr store read-only; a file xarray cannot read is a usage error
    naming it (one line)."""
    import xarray as xr

    try:
        if Path(path).suffix.lower() == ".zarr":
            return xr.open_zarr(path)
        return xr.open_dataset(path)
    except Exception as err:  # noqa: BLE001 (any reader error is the file's fault)
        raise click.BadParameter(
            f"{str(path)!r} cannot be read as a dataset: "
            f"{one_line(str(err)) or type(err).__name__}",
            param_hint=option,
        ) from None
