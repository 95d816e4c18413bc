"""`reachset table FILE [--where EXPR] [--sort VAR] [--var V ...] [--limit N]`: print a sweep
(or any output on a grid) as a table, one row per point (docs/cli.md, "table").

Rows and filters are pandas': the variables over the point dims become columns (a variable
with further dims, such as `state` or `controller`, one column per value: `min_time_brake[
state=0]`), the swept axes and coordinates too; `--where` is `DataFrame.query` (e.g.
"r_subset_b == 1 and damping > 0.2"; backticks quote other names), `--sort` a column
(a leading `-` sorts descending)."""

import click
import numpy as np

from sweeps.cli.validate import BoundedInt, DatasetPath, open_dataset


def point_dims(ds, names) -> list[str]:
    """The dims every selected variable has (the points of the table), in the first's order."""
    dims = list(ds[names[0]].dims)
    return [d for d in dims if all(d in ds[n].dims for n in names)]


def _variable_columns(ds, name, base) -> dict:
    """The columns of one variable over the point dims `base`: itself, or one per value of its
    further dims (`min_time_brake[state=0]`)."""
    da = ds[name]
    extra = [d for d in da.dims if d not in base]
    if not extra:
        return {name: da.transpose(*base).values.ravel()}
    stacked = da.transpose(*base, *extra).values.reshape(
        int(np.prod([ds.sizes[d] for d in base], dtype=int)), -1
    )
    labels = [
        ",".join(
            f"{d}={ds[d].values[i] if d in ds.coords else i}"
            for d, i in zip(extra, idx, strict=True)
        )
        for idx in np.ndindex(*[ds.sizes[d] for d in extra])
    ]
    return {f"{name}[{label}]": stacked[:, k] for k, label in enumerate(labels)}


def _coordinate_columns(ds, base) -> dict:
    """The axes, the coordinates along them (zip sweeps) and the scalar coordinates (a fixed
    joint parameter, e.g. u_max: the same value in every row), one column each."""
    grid = np.meshgrid(*[np.arange(ds.sizes[d]) for d in base], indexing="ij")
    rows = int(np.prod([ds.sizes[d] for d in base], dtype=int))
    out = {}
    for d, ix in zip(base, grid, strict=True):
        out[d] = ds[d].values[ix.ravel()] if d in ds.coords else ix.ravel()
    for c in ds.coords:
        if c in base or not set(ds[c].dims) <= set(base):
            continue
        grow = {d: ds.sizes[d] for d in base if d not in ds[c].dims}
        out[c] = ds[c].expand_dims(grow).transpose(*base).values.reshape(rows)
    return out


def columns_of(ds) -> tuple[dict, dict]:
    """(the axis and coordinate columns, {variable: its columns}) of the table of `ds`."""
    if not ds.data_vars:
        raise click.UsageError("the file has no variables to tabulate")
    base = point_dims(ds, list(ds.data_vars))
    per_variable = {name: _variable_columns(ds, name, base) for name in ds.data_vars}
    return _coordinate_columns(ds, base), per_variable


def to_frame(ds, names=None):
    """The table of `ds`: one row per point, one column per axis, coordinate and variable
    (names: only those variables; the rows are the file's points either way)."""
    coords, per_variable = columns_of(ds)
    return _frame(coords, per_variable, names or ds.data_vars)


def _frame(coords: dict, per_variable: dict, names):
    import pandas as pd

    return pd.DataFrame(coords | {c: v for name in names for c, v in per_variable[name].items()})


@click.command("table")
@click.argument("file", type=DatasetPath(), metavar="FILE")
@click.option(
    "--where", "where", metavar="EXPR", help='Keep rows where EXPR holds, e.g. "r_subset_b == 1".'
)
@click.option("--sort", "sort", metavar="VAR", help="Sort by this column (-VAR: descending).")
@click.option(
    "--var", "variables", multiple=True, metavar="V", help="Only these variables (repeatable)."
)
@click.option("--limit", type=BoundedInt(1, 10**9), metavar="N", help="Print at most N rows.")
def table(file, where, sort, variables, limit):
    """Print a sweep (or a map) as a table, filtered and sorted."""
    ds = open_dataset(file)
    missing = [v for v in variables if v not in ds.data_vars]
    if missing:
        raise click.BadParameter(
            f"{', '.join(map(repr, missing))} not in {file} "
            f"(variables: {', '.join(list(ds.data_vars)[:12])})",
            param_hint="--var",
        )
    coords, per_variable = columns_of(ds)
    frame = _frame(coords, per_variable, per_variable)
    if where:  # --where and --sort see every column; --var picks the columns printed
        try:
            frame = frame.query(where)
        except Exception as err:  # noqa: BLE001 (pandas raises many kinds for a bad expression)
            raise click.BadParameter(
                f"{where!r}: {type(err).__name__}: {err}", param_hint="--where"
            ) from None
    if sort:
        column, descending = (sort[1:], True) if sort.startswith("-") else (sort, False)
        if column not in frame.columns:
            raise click.BadParameter(
                f"{column!r} is not a column (columns: {', '.join(map(str, frame.columns[:16]))})",
                param_hint="--sort",
            )
        frame = frame.sort_values(column, ascending=not descending, kind="stable")
    if variables:
        frame = frame[[*coords, *(c for name in variables for c in per_variable[name])]]
    if limit:
        frame = frame.head(limit)
    click.echo(frame.to_string(index=False, float_format=lambda x: f"{x:.6g}"))
