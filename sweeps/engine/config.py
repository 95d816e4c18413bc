"""`reachset sweep` configs: TOML (stdlib `tomllib`) checked by declarative pydantic v2 schemas.

Every error is a `ConfigError(key, message)` naming the dotted key, which the CLI prints as one
line, e.g. ``config: axes.sqrt_esl.min: must be > 0 and finite, got -1``, and exits 2. Unknown
keys are rejected in every table (``extra="forbid"``), so a typo never falls back to a default.

Schema tools for the studies (each study checks its own tables):

* `StrictModel`: the base model (unknown keys rejected, no type coercion: ``n = "4"`` is not an
  integer, ``true`` is not a number; an integer is a number);
* `validate(Model, data, prefix)`: the model, or the first error as a `ConfigError` whose key is
  ``prefix`` + the error's location (``axes.damping[1]``);
* `between(lo, hi, why)`, `where(test, why)`: value checks with the message to print;
* `axis(value, bounds, key, seed)` and `parse_axes(table, bounds, prefix, seed)`: swept axes
  (`AxisRange` is the table form ``{min, max, n, log, random}``);
* `check_keys`, `get`, `table_of`: the older helpers, kept (on the same messages) for study code
  that has not moved to models yet.

The `[sweep]` table belongs to the engine (`SweepSection`); all other top-level tables belong to
the study named by `sweep.kind` (`sweeps.studies`).
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
import zlib
from functools import cache
from pathlib import Path
from typing import Annotated, Any, NamedTuple

import numpy as np
import pydantic
from pydantic import AfterValidator, ConfigDict, Field

from reachset.joint import DAMPING_RANGE, SQRT_ESL_RANGE

MAX_POINTS = 10**9
MAX_AXIS = 10**8
DEFAULT_SEED = 0
FORMATS = ("zarr", "netcdf")
RANDOM = ("uniform", "log-uniform")


class ConfigError(Exception):
    """A bad config value: `key` is the dotted path ("axes.sqrt_esl.min"), `message` says why."""

    def __init__(self, key: str, message: str):
        super().__init__(f"config: {key}: {message}")
        self.key, self.message = key, message


def join(prefix: str, key: str) -> str:
    if not prefix:
        return key
    return f"{prefix}{key}" if key.startswith("[") else f"{prefix}.{key}"


def _type_name(value) -> str:
    return {
        bool: "a boolean",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "an array",
        dict: "a table",
    }.get(type(value), type(value).__name__)


# --- schema tools ------------------------------------------------------------------------------


class StrictModel(pydantic.BaseModel):
    """Base of every config table: unknown keys rejected, types as TOML gives them."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


def between(lo, hi, why: str):
    """A check lo <= value <= hi, failing with `why` ("must be from 1 to 10^8")."""
    return where(lambda v: lo <= v <= hi, why)


def where(test, why: str):
    """A check `test(value)`, failing with `why, got VALUE`."""

    def check(value):
        if not test(value):
            raise ValueError(f"{why}, got {value!r}")
        return value

    return AfterValidator(check)


_EXPECTED = {
    "int_type": "an integer",
    "float_type": "a number",
    "bool_type": "a boolean",
    "string_type": "a string",
    "list_type": "an array",
    "dict_type": "a table",
    "model_type": "a table",
    "model_attributes_type": "a table",
    "tuple_type": "an array",
}


def _location(prefix: str, loc) -> str:
    key = prefix
    for part in loc:
        key = join(key, f"[{part}]" if isinstance(part, int) else str(part))
    return key


def _model_at(model, loc):
    """The model whose field `loc` names (for the allowed keys of an unknown-key error)."""
    for part in loc:
        if isinstance(part, int) or model is None:
            continue
        field = getattr(model, "model_fields", {}).get(part)
        if field is None:
            return None
        model = _submodel(field.annotation)
    return model


def _submodel(annotation):
    if isinstance(annotation, type) and issubclass(annotation, pydantic.BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()):
        found = _submodel(arg)
        if found is not None:
            return found
    return None


def config_error(err: pydantic.ValidationError, prefix: str = "", model=None) -> ConfigError:
    """The first error of a pydantic validation as one dotted-key `ConfigError`."""
    first = err.errors()[0]
    loc, kind, value = first["loc"], first["type"], first.get("input")
    key = _location(prefix, loc)
    if kind == "missing":
        return ConfigError(key, "missing (required)")
    if kind == "extra_forbidden":
        parent = _model_at(model, loc[:-1]) if model is not None else None
        allowed = sorted(parent.model_fields) if parent is not None else []
        return ConfigError(
            key, "unknown key" + (f"; allowed here: {', '.join(allowed)}" if allowed else "")
        )
    if kind in _EXPECTED:
        return ConfigError(key, f"must be {_EXPECTED[kind]}, got {_type_name(value)} {value!r}")
    cause = first.get("ctx", {}).get("error")
    return ConfigError(key, str(cause) if cause is not None else first["msg"])


def validate(model, data, prefix: str = ""):
    """`model.model_validate(data)`, errors as one dotted-key `ConfigError`."""
    if not isinstance(data, dict):
        raise ConfigError(prefix or "config", f"must be a table, got {_type_name(data)} {data!r}")
    try:
        return model.model_validate(data)
    except pydantic.ValidationError as err:
        raise config_error(err, prefix, model) from None


@cache
def _adapter(annotation):
    return pydantic.TypeAdapter(annotation, config=ConfigDict(strict=True))


def check_value(annotation, value, key: str):
    """`value` checked against a type annotation (e.g. ``list[Number]``), dotted-key errors."""
    try:
        return _adapter(annotation).validate_python(value)
    except pydantic.ValidationError as err:
        raise config_error(err, key) from None


Number = float  # under StrictModel: an int or a float, never a boolean or a string


# --- older helpers (studies that have not moved to models) ----------------------------------


def check_keys(table: dict, allowed, prefix: str = "") -> None:
    """Reject any key of `table` outside `allowed` (the error lists the allowed ones)."""
    for key in table:
        if key not in allowed:
            raise ConfigError(
                join(prefix, key), f"unknown key; allowed here: {', '.join(sorted(allowed))}"
            )


_KINDS = {int: int, float: float, bool: bool, str: str, list: list, dict: dict}


def _annotation(kind):
    if kind == "number":
        return float
    if isinstance(kind, tuple):
        out = _annotation(kind[0])
        for k in kind[1:]:
            out = out | _annotation(k)
        return out
    return _KINDS.get(kind, kind)


def get(
    table: dict, key: str, kind, prefix: str = "", default: Any = ..., check=None, why: str = ""
):
    """table[key] checked to be of `kind` (a type, tuple of types, or "number"), then by
    `check(value) -> bool` (message `why`). Missing: `default`, or an error if none is given."""
    where_ = join(prefix, key)
    if key not in table:
        if default is ...:
            raise ConfigError(where_, "missing (required)")
        return default
    value = table[key]
    try:
        value = _adapter(_annotation(kind)).validate_python(value)
    except pydantic.ValidationError:
        names = kind if isinstance(kind, tuple) else (kind,)
        expected = " or ".join("a number" if k == "number" else _type_name(k()) for k in names)
        raise ConfigError(
            where_, f"must be {expected}, got {_type_name(table[key])} {table[key]!r}"
        ) from None
    if kind == "number":
        value = float(value)
    if check is not None and not check(value):
        raise ConfigError(where_, f"{why}, got {value!r}")
    return value


def table_of(doc: dict, key: str, prefix: str = "", required: bool = True) -> dict:
    """doc[key] as a table (missing: {} unless required)."""
    if key not in doc and not required:
        return {}
    return get(doc, key, dict, prefix)


# --- axes ------------------------------------------------------------------------------------


class Bounds(NamedTuple):
    """Allowed values of an axis: `valid(x)` and the words for it ("must be > 0")."""

    valid: Any
    why: str


POSITIVE = Bounds(lambda x: 0.0 < x < math.inf, "must be > 0 and finite")
DAMPING = Bounds(lambda x: 0.0 <= x < 1.0, "must be in [0, 1)")
NONNEGATIVE = Bounds(lambda x: 0.0 <= x < math.inf, "must be >= 0 and finite")
# The theory's supported ranges (reachset.joint; docs/guarantees.md), for normalized joints.
_A, _D = SQRT_ESL_RANGE, DAMPING_RANGE
SUPPORTED_SQRT_ESL = Bounds(lambda x: _A[0] <= x <= _A[1], f"must be in [{_A[0]:g}, {_A[1]:g}]")
SUPPORTED_DAMPING = Bounds(lambda x: _D[0] <= x <= _D[1], f"must be in [{_D[0]:g}, {_D[1]:g}]")


class AxisRange(StrictModel):
    """An axis as a table: n points from min to max (both exact), linear or log-spaced, or n
    random samples (zip sweeps only)."""

    min: Number
    max: Number
    n: Annotated[int, between(1, MAX_AXIS, f"must be from 1 to {MAX_AXIS}")]
    log: bool = False
    random: Annotated[
        str | None, where(lambda k: k is None or k in RANDOM, 'must be "uniform" or "log-uniform"')
    ] = None


def _bounded(value: float, bounds: Bounds, key: str) -> float:
    if not bounds.valid(value):
        raise ConfigError(key, f"{bounds.why}, got {value:g}")
    return value


def _random_axis(lo, hi, n, kind, key, seed):
    """n samples drawn from the axis' own stream of `seed` (independent of the other axes)."""
    if seed is None:
        raise ConfigError(join(key, "random"), "needs a seed (sweep.seed)")
    if kind == "log-uniform" and lo <= 0:
        raise ConfigError(join(key, "min"), f"must be > 0 for log-uniform, got {lo:g}")
    rng = np.random.default_rng([seed, zlib.crc32(key.encode())])
    if kind == "uniform":
        return rng.uniform(lo, hi, n)
    return np.exp(rng.uniform(np.log(lo), np.log(hi), n))


def axis(value, bounds: Bounds, key: str, seed: int | None = None) -> np.ndarray:
    """One axis: a number, a list of numbers, an `AxisRange` table (end points exact; log
    spacing needs min > 0), or random samples drawn with `seed`."""
    if isinstance(value, dict):
        r = validate(AxisRange, value, key)
        lo = _bounded(float(r.min), bounds, join(key, "min"))
        hi = _bounded(float(r.max), bounds, join(key, "max"))
        n = r.n
        if r.random is not None:
            if r.log:
                raise ConfigError(join(key, "log"), 'use random = "log-uniform" instead')
            if not lo < hi:
                raise ConfigError(join(key, "max"), f"must be above min = {lo:g}, got {hi:g}")
            return _random_axis(lo, hi, n, r.random, key, seed)
        if n == 1 and lo != hi:
            raise ConfigError(join(key, "n"), f"n = 1 needs min = max, got {lo} and {hi}")
        if n > 1 and not lo < hi:
            raise ConfigError(join(key, "max"), f"must be above min = {lo}, got {hi}")
        if r.log and lo <= 0:
            raise ConfigError(join(key, "min"), f"must be > 0 for log = true, got {lo}")
        values = np.geomspace(lo, hi, n) if r.log else np.linspace(lo, hi, n)
        values[0], values[-1] = lo, hi
        if n > 1 and not np.all(np.diff(values) > 0):
            raise ConfigError(join(key, "n"), f"{n} points in [{lo}, {hi}] are not distinct")
        return values
    if isinstance(value, list):
        if not value:
            raise ConfigError(key, "must not be empty")
        values = np.asarray(check_value(list[Number], value, key), np.float64)
        for i, x in enumerate(values):
            _bounded(float(x), bounds, f"{key}[{i}]")
        return values
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return np.asarray([_bounded(float(value), bounds, key)])
    raise ConfigError(
        key,
        f"must be a number, an array or a table {{min, max, n, log}}, got "
        f"{_type_name(value)} {value!r}",
    )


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

    def coords(self, attrs: dict | None = None) -> dict:
        """xarray coordinates: one dim per axis (product), or all along `point` (zip), each
        with its `attrs[name]` (units, long_name) when given."""
        attrs = attrs or {}
        dim = (lambda n: "point") if self.combine == "zip" else (lambda n: n)
        return {n: (dim(n), self.values[n], dict(attrs.get(n, {}))) for n in self.names}

    def dims(self) -> tuple:
        return ("point",) if self.combine == "zip" else self.names


@cache
def axes_model(names: tuple):
    """The schema of an `[axes]` table whose swept parameters may be `names`."""
    fields = {n: (Any, None) for n in names}
    combine = Annotated[str, where(lambda c: c in ("product", "zip"), 'must be "product" or "zip"')]
    return pydantic.create_model(
        "AxesTable", __base__=StrictModel, combine=(combine, "product"), **fields
    )


def parse_axes(table: dict, bounds: dict, prefix: str = "axes", seed: int | None = None) -> Axes:
    """The axes table: `combine = "product" | "zip"` and one entry per swept name (`axis`).
    `bounds` maps every name allowed here to its `Bounds`; `seed` draws the random axes."""
    model = validate(axes_model(tuple(bounds)), table, prefix)
    combine = model.combine
    names = tuple(n for n in table if n != "combine")
    values = {n: axis(table[n], bounds[n], join(prefix, n), seed) for n in names}
    if combine == "product":
        for n in names:
            if isinstance(table[n], dict) and table[n].get("random") is not None:
                raise ConfigError(
                    join(join(prefix, n), "random"), 'random axes need combine = "zip"'
                )
            if values[n].size > 1 and not np.all(np.diff(values[n]) > 0):
                raise ConfigError(
                    join(prefix, n), "values of a product axis must be strictly increasing"
                )
    else:
        sizes = {values[n].size for n in names}
        if len(sizes) > 1:
            raise ConfigError(
                join(prefix, "combine"),
                "zip needs axes of equal length, got "
                + ", ".join(f"{n}: {values[n].size}" for n in names),
            )
    result = Axes(names, values, combine)
    if result.size() > MAX_POINTS:
        raise ConfigError(prefix, f"{result.size()} points; at most {MAX_POINTS} are allowed")
    return result


# --- the engine's [sweep] table --------------------------------------------------------------


class SweepSection(StrictModel):
    """`[sweep]`: which study, its seed, points per block, the output and its format."""

    kind: str
    seed: Annotated[int, between(0, 2**31 - 1, "must be from 0 to 2^31 - 1")] = DEFAULT_SEED
    chunk_size: Annotated[
        int | None, where(lambda c: c is None or 1 <= c <= 10**8, "must be from 1 to 10^8")
    ] = None
    out: Annotated[str | None, where(lambda s: s is None or bool(s), "must not be empty")] = None
    format: Annotated[
        str | None,
        where(lambda f: f is None or f in FORMATS, f"must be one of {', '.join(FORMATS)}"),
    ] = None


class SweepTable(NamedTuple):
    """The engine's `[sweep]` table."""

    kind: str
    seed: int
    chunk_size: int | None  # None: the study's default
    out: str | None
    format: str | None  # None: from the suffix of the output name


SWEEP_KEYS = tuple(SweepSection.model_fields)


def sweep_table(doc: dict, kinds) -> SweepTable:
    if "sweep" not in doc:
        raise ConfigError("sweep", "missing (required)")
    s = validate(SweepSection, doc["sweep"], "sweep")
    if s.kind not in kinds:
        raise ConfigError("sweep.kind", f"must be one of {', '.join(kinds)}, got {s.kind!r}")
    return SweepTable(s.kind, s.seed, s.chunk_size, s.out, s.format)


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
    sweep.format): a resumed sweep must have the same one. (The package version is checked
    apart, with its own message: `sweeps.engine.runner`.)"""
    content = {k: v for k, v in doc.items() if k != "sweep"}
    content["sweep"] = {k: v for k, v in doc.get("sweep", {}).items() if k not in ("out", "format")}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:16]


__all__ = [
    "SUPPORTED_DAMPING",
    "SUPPORTED_SQRT_ESL",
    "AxisRange",
    "Axes",
    "Bounds",
    "ConfigError",
    "DAMPING",
    "DEFAULT_SEED",
    "Field",
    "NONNEGATIVE",
    "Number",
    "POSITIVE",
    "StrictModel",
    "SweepSection",
    "SweepTable",
    "axes_model",
    "axis",
    "between",
    "check_keys",
    "check_value",
    "config_error",
    "get",
    "parse_axes",
    "read",
    "sweep_table",
    "table_of",
    "validate",
    "where",
]
