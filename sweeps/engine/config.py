"""Reading and checking `reachset sweep` configs (TOML, stdlib `tomllib`).

Every error is a `ConfigError(key, message)` naming the dotted key, which the CLI prints as one
line, e.g. ``config: axes.sqrt_esl.min: must be > 0, got -1``, and exits 2. Unknown keys are
rejected in every table (`check_keys`), so a typo never silently falls back to a default.

The `[sweep]` table belongs to the engine (`SWEEP_KEYS`); all other top-level tables belong to the
study named by `sweep.kind` (see `sweeps.engine.runner`). The helpers here (`check_keys`, `get`,
`axis`, `axes`) are shared by the studies so that every study reports errors the same way.
"""

import hashlib
import json
import math
import tomllib
import zlib
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

MAX_POINTS = 10**9
MAX_AXIS = 10**8
DEFAULT_SEED = 0
FORMATS = ("zarr", "netcdf")


class ConfigError(Exception):
    """A bad config value: `key` is the dotted path ("axes.sqrt_esl.min"), `message` says why."""

    def __init__(self, key: str, message: str):
        super().__init__(f"config: {key}: {message}")
        self.key, self.message = key, message


def join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _type_name(value) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(value), type(value).__name__)


def check_keys(table: dict, allowed, prefix: str = "") -> None:
    """Reject any key of `table` outside `allowed` (the error lists the allowed ones)."""
    for key in table:
        if key not in allowed:
            where = join(prefix, key)
            raise ConfigError(where, f"unknown key; allowed here: {', '.join(sorted(allowed))}")


_NUMBER = (int, float)


def get(table: dict, key: str, kind, prefix: str = "", default: Any = ..., check=None,
        why: str = ""):
    """table[key] checked to be of `kind` (a type, tuple of types, or "number"), then by
    `check(value) -> bool` (message `why`). Missing: `default`, or an error if none is given."""
    where = join(prefix, key)
    if key not in table:
        if default is ...:
            raise ConfigError(where, "missing (required)")
        return default
    value = table[key]
    if kind == "number":
        ok = isinstance(value, _NUMBER) and not isinstance(value, bool)
        expected = "a number"
    else:
        ok = isinstance(value, kind) and not (isinstance(value, bool) and kind in (int, float))
        expected = " or ".join(_type_name(k()) for k in (kind if isinstance(kind, tuple)
                                                         else (kind,)))
    if not ok:
        raise ConfigError(where, f"must be {expected}, got {_type_name(value)} {value!r}")
    if kind == "number":
        value = float(value)
    if check is not None and not check(value):
        raise ConfigError(where, f"{why}, got {value!r}")
    return value


def table_of(doc: dict, key: str, prefix: str = "", required: bool = True) -> dict:
    """doc[key] as a table (missing: {} unless required)."""
    if key not in doc and not required:
        return {}
    return get(doc, key, dict, prefix)


class Bounds(NamedTuple):
    """Allowed values of an axis: `valid(x)` and the words for it ("must be > 0")."""

    valid: Any
    why: str


POSITIVE = Bounds(lambda x: 0.0 < x < math.inf, "must be > 0 and finite")
DAMPING = Bounds(lambda x: 0.0 <= x < 1.0, "must be in [0, 1)")
NONNEGATIVE = Bounds(lambda x: 0.0 <= x < math.inf, "must be >= 0 and finite")


def _bounded(value, bounds: Bounds, where: str) -> float:
    if not bounds.valid(value):
        raise ConfigError(where, f"{bounds.why}, got {value:g}")
    return value


RANDOM = ("uniform", "log-uniform")


def _random_axis(lo, hi, n, kind, where, seed):
    """n samples drawn from the axis' own stream of `seed` (independent of the other axes)."""
    if seed is None:
        raise ConfigError(join(where, "random"), "needs a seed (sweep.seed)")
    if kind == "log-uniform" and lo <= 0:
        raise ConfigError(join(where, "min"), f"must be > 0 for log-uniform, got {lo:g}")
    rng = np.random.default_rng([seed, zlib.crc32(where.encode())])
    if kind == "uniform":
        return rng.uniform(lo, hi, n)
    return np.exp(rng.uniform(np.log(lo), np.log(hi), n))


def axis(value, bounds: Bounds, where: str, seed: int | None = None) -> np.ndarray:
    """One axis: a number, a list of numbers, a range {min, max, n[, log]} (end points are
    exact; log spacing needs min > 0), or n random samples {min, max, n, random = "uniform" |
    "log-uniform"} drawn with `seed` (zip sweeps only)."""
    if isinstance(value, dict):
        check_keys(value, ("min", "max", "n", "log", "random"), where)
        lo = _bounded(get(value, "min", "number", where), bounds, join(where, "min"))
        hi = _bounded(get(value, "max", "number", where), bounds, join(where, "max"))
        n = get(value, "n", int, where, check=lambda k: 1 <= k <= MAX_AXIS,
                why=f"must be from 1 to {MAX_AXIS}")
        log = get(value, "log", bool, where, default=False)
        kind = get(value, "random", str, where, default=None, check=lambda k: k in RANDOM,
                   why='must be "uniform" or "log-uniform"')
        if kind is not None:
            if log:
                raise ConfigError(join(where, "log"), 'use random = "log-uniform" instead')
            if not lo < hi:
                raise ConfigError(join(where, "max"), f"must be above min = {lo:g}, got {hi:g}")
            return _random_axis(lo, hi, n, kind, where, seed)
        if n == 1 and lo != hi:
            raise ConfigError(join(where, "n"), f"n = 1 needs min = max, got {lo} and {hi}")
        if n > 1 and not lo < hi:
            raise ConfigError(join(where, "max"), f"must be above min = {lo}, got {hi}")
        if log and lo <= 0:
            raise ConfigError(join(where, "min"), f"must be > 0 for log = true, got {lo}")
        values = np.geomspace(lo, hi, n) if log else np.linspace(lo, hi, n)
        values[0], values[-1] = lo, hi
        if n > 1 and not np.all(np.diff(values) > 0):
            raise ConfigError(join(where, "n"), f"{n} points in [{lo}, {hi}] are not distinct")
        return values
    if isinstance(value, list):
        if not value:
            raise ConfigError(where, "must not be empty")
        for i, x in enumerate(value):
            if not isinstance(x, _NUMBER) or isinstance(x, bool):
                raise ConfigError(f"{where}[{i}]", f"must be a number, got {_type_name(x)} {x!r}")
            _bounded(float(x), bounds, f"{where}[{i}]")
        values = np.asarray(value, np.float64)
        return values
    if isinstance(value, _NUMBER) and not isinstance(value, bool):
        return np.asarray([_bounded(float(value), bounds, where)])
    raise ConfigError(where, f"must be a number, an array or a table {{min, max, n, log}}, got "
                             f"{_type_name(value)} {value!r}")


class SweepTable(NamedTuple):
    """The engine's `[sweep]` table."""

    kind: str
    seed: int
    chunk_size: int | None  # None: the study's default
    out: str | None
    format: str | None  # None: from the suffix of the output name


SWEEP_KEYS = ("kind", "seed", "chunk_size", "out", "format")


def sweep_table(doc: dict, kinds) -> SweepTable:
    table = table_of(doc, "sweep")
    check_keys(table, SWEEP_KEYS, "sweep")
    kind = get(table, "kind", str, "sweep", check=lambda k: k in kinds,
               why=f"must be one of {', '.join(kinds)}")
    seed = get(table, "seed", int, "sweep", default=DEFAULT_SEED,
               check=lambda s: 0 <= s < 2**31, why="must be from 0 to 2^31 - 1")
    chunk = get(table, "chunk_size", int, "sweep", default=None,
                check=lambda c: 1 <= c <= 10**8, why="must be from 1 to 10^8")
    out = get(table, "out", str, "sweep", default=None, check=bool, why="must not be empty")
    fmt = get(table, "format", str, "sweep", default=None, check=lambda f: f in FORMATS,
              why=f"must be one of {', '.join(FORMATS)}")
    return SweepTable(kind, seed, chunk, out, fmt)


def read(path) -> tuple[str, dict]:
    """(text, parsed document) of a TOML file; a syntax error is a ConfigError."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(str(path), f"cannot read: {err}") from None
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(str(path), f"not valid TOML: {err}") from None


def config_hash(doc: dict) -> str:
    """Hash of everything that determines the results (the parsed config without sweep.out and
    sweep.format): a resumed sweep must have the same one."""
    content = {k: v for k, v in doc.items() if k != "sweep"}
    content["sweep"] = {k: v for k, v in doc.get("sweep", {}).items()
                        if k not in ("out", "format")}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:16]


class Axes(NamedTuple):
    """Swept axes: names in table order, their 1-D values, and how they combine."""

    names: tuple
    values: dict  # name -> 1-D float64 array
    combine: str  # "product" (dims = the axes) or "zip" (one dim `point`)

    def size(self) -> int:
        sizes = [self.values[n].size for n in self.names]
        return math.prod(sizes) if self.combine == "product" else (sizes[0] if sizes else 1)

    def points(self, lo: int, hi: int) -> dict:
        """Values of every axis at flat point indices lo..hi-1 (C order for a product)."""
        k = np.arange(lo, hi)
        if self.combine == "zip":
            return {n: self.values[n][k] for n in self.names}
        out = {}
        for name in reversed(self.names):
            size = self.values[name].size
            out[name] = self.values[name][k % size]
            k = k // size
        return {n: out[n] for n in self.names}

    def coords(self) -> dict:
        """xarray coordinates: one dim per axis (product), or all along `point` (zip)."""
        if self.combine == "zip":
            return {n: ("point", self.values[n]) for n in self.names}
        return {n: (n, self.values[n]) for n in self.names}

    def dims(self) -> tuple:
        return ("point",) if self.combine == "zip" else self.names


def parse_axes(table: dict, bounds: dict, prefix: str = "axes", seed: int | None = None) -> Axes:
    """The axes table: `combine = "product" | "zip"` and one entry per swept name (`axis`).
    `bounds` maps every name allowed here to its `Bounds`; `seed` draws the random axes."""
    check_keys(table, (*bounds, "combine"), prefix)
    combine = get(table, "combine", str, prefix, default="product",
                  check=lambda c: c in ("product", "zip"), why='must be "product" or "zip"')
    names = tuple(n for n in table if n != "combine")
    values = {n: axis(table[n], bounds[n], join(prefix, n), seed) for n in names}
    if combine == "product":
        for n in names:
            if isinstance(table[n], dict) and "random" in table[n]:
                raise ConfigError(join(join(prefix, n), "random"), 'random axes need combine = '
                                  '"zip"')
            if values[n].size > 1 and not np.all(np.diff(values[n]) > 0):
                raise ConfigError(join(prefix, n), "values of a product axis must be strictly "
                                                   "increasing")
    else:
        sizes = {values[n].size for n in names}
        if len(sizes) > 1:
            raise ConfigError(join(prefix, "combine"), "zip needs axes of equal length, got "
                              + ", ".join(f"{n}: {values[n].size}" for n in names))
    result = Axes(names, values, combine)
    if result.size() > MAX_POINTS:
        raise ConfigError(prefix, f"{result.size()} points; at most {MAX_POINTS} are allowed")
    return result
