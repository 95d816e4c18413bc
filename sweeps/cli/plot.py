"""`reachset plot FILE [--var V] [--out F.png]`: draw any output of the project with the
figure that fits it (docs/cli.md, "plot"; `sweeps.plots.figure_for`): a map (regions and
boundaries, Fig. 10), a sweep (one variable: lines for one swept axis, an image for two,
facets beyond), a sets file (R, B, isochrones), a braking run (Fig. 13-style traces)."""

import click

from sweeps.cli.validate import DatasetPath, open_dataset, plot_path


@click.command("plot")
@click.argument("file", type=DatasetPath(), metavar="FILE")
@click.option(
    "--var",
    metavar="V",
    help="Draw this variable (a sweep's default: region, braking_time or the first one).",
)
@click.option(
    "--out",
    type=plot_path(),
    metavar="F.png",
    help="Figure to write (.png, .pdf, .svg, ...). [default: FILE with the suffix .png]",
)
def plot(file, var, out):
    """Draw a NetCDF or Zarr output of reachset with the figure that fits it."""
    import matplotlib

    matplotlib.use("Agg")
    from sweeps.engine.output import save_figure
    from sweeps.plots import figure_for, file_kind

    ds = open_dataset(file)
    if var is not None and var not in ds.data_vars:
        names = ", ".join(list(ds.data_vars)[:12])
        raise click.BadParameter(
            f"{var!r} is not a variable of {file} ({names})", param_hint="--var"
        )
    if var is None and file_kind(ds) is None and not ds.data_vars:
        raise click.BadParameter(f"{file} has no variables to draw", param_hint="FILE")
    if out is None:
        out = plot_path().convert(str(file.with_suffix(".png")), None, None)
    try:
        fig = figure_for(ds, var)
    except ValueError as err:  # e.g. a variable with a single value
        raise click.UsageError(str(err)) from None
    save_figure(fig, out, dpi=130)
    click.echo(f"wrote {out}")
