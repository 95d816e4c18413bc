"""`reachset sets`: exact R and B, switching manifolds and rollout rasters (docs/cli.md, "sets";
the variables are described in docs/data.md). A thin layer over `reachset.Joint.sets()`
(`reachset.api.Sets`: `.to_xarray()` is the file, `.plot()` the figure)."""

import math

import click

from reachset.api import RASTER_EXTENTS
from reachset.api import sets as compute_sets
from sweeps.cli.options import joint_from_options, joint_options, joint_params
from sweeps.cli.validate import BoundedInt, netcdf_path, plot_path
from sweeps.engine.numbers import user_float
from sweeps.engine.output import save_figure, write_netcdf
from sweeps.engine.prefetch import prefetch


class RasterExtent(click.ParamType):
    """`--extent`: one of RASTER_EXTENTS, or QDOT,PHI: two finite half-widths > 0."""

    name = "extent"

    def convert(self, value, param, ctx):
        if not isinstance(value, str) or value in RASTER_EXTENTS:
            return value
        try:
            pair = tuple(user_float(x) for x in value.split(","))
        except ValueError:
            pair = ()
        if len(pair) != 2 or not all(math.isfinite(x) and x > 0 for x in pair):
            self.fail(
                f"expected {', '.join(RASTER_EXTENTS)} or QDOT,PHI (two finite half-widths "
                f"> 0), got {value!r}",
                param,
                ctx,
            )
        return pair


@click.command("sets")
@joint_options
@click.option(
    "--out", type=netcdf_path(), required=True, metavar="FILE.nc", help="NetCDF file to write."
)
@click.option(
    "--plot",
    "plot_file",
    type=plot_path(),
    metavar="FILE.png",
    help="Plot of Fig. 9 (.png, .pdf, .svg, ...).",
)
@click.option(
    "--cells",
    type=BoundedInt(16, 4096),
    default=256,
    show_default=True,
    help="Raster cells per axis.",
)
@click.option(
    "--method",
    type=click.Choice(["extremal", "random"]),
    default="extremal",
    show_default=True,
    help="extremal: rasters from dense Pontryagin extremal families (every isochrone by "
    "construction); random: random bang-bang rollouts (--sequences, --seed), the "
    "independent check.",
)
@click.option(
    "--sequences",
    type=BoundedInt(1000, 10_000_000),
    default=200_000,
    show_default=True,
    help="With --method random: rollouts (half forward, half backward).",
)
@click.option(
    "--seed",
    type=BoundedInt(0, 2**63 - 1),
    default=0,
    show_default=True,
    help="With --method random: the PRNG seed.",
)
@click.option(
    "--extent",
    type=RasterExtent(),
    default="both",
    show_default=True,
    metavar="both|reachable|brakable|QDOT,PHI",
    help="The raster's grid: the box of R and B together, of one set alone (R at large "
    "sqrt(e_SL) covers only a few cells of the shared box), or half-widths QDOT [rad/s], "
    "PHI [rad] (normalized units in normalized form).",
)
@click.option("--no-raster", is_flag=True, help="Skip the rollout rasters.")
def sets(out, plot_file, cells, method, sequences, seed, extent, no_raster, **joint_kw):
    """Exact reachable and brakable sets, switching manifolds and min-time rasters."""
    ctx = click.get_current_context()
    given = lambda name: ctx.get_parameter_source(name) is not click.core.ParameterSource.DEFAULT  # noqa: E731
    for name in ("sequences", "seed"):
        if given(name) and method != "random":
            raise click.UsageError(f"--{name} applies to --method random only")
    for name in ("cells", "method", "extent"):
        if given(name) and no_raster:
            raise click.UsageError(f"--{name} applies to the rasters only (not with --no-raster)")
    joint = joint_from_options(**joint_kw)
    # the file's modules, imported while the programs load (sweeps.engine.prefetch)
    prefetch("xarray", "dask.array")
    result = compute_sets(
        joint,
        raster=not no_raster,
        cells=cells,
        method=method,
        sequences=sequences,
        seed=seed,
        extent=extent,
    )
    params = joint_params(joint) | result.settings
    write_netcdf(result.to_xarray(), out, params)
    if plot_file:
        save_figure(result.plot(), plot_file, dpi=130)
    click.echo(f"wrote {out}" + (f" and {plot_file}" if plot_file else ""))
