"""`reachset info`: a summary of one joint (docs/cli.md, "info"), a thin layer over
`reachset.Joint.info()` (`reachset.api.Info`)."""

import click

import reachset as rs
from reachset.api import summary_text
from sweeps.cli.options import joint_from_options, joint_options, joint_params
from sweeps.cli.validate import netcdf_path, strict_json

__all__ = ["info", "joint_summary", "summary_text"]


def joint_summary(joint: rs.Joint) -> dict:
    """The `info --json` record of a single joint (None where a value does not exist)."""
    return joint.info().to_dict()


@click.command("info")
@joint_options
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.option(
    "--out",
    type=netcdf_path(),
    metavar="FILE.nc",
    help="Also write the summary as NetCDF (Info.to_xarray, CF metadata; docs/data.md).",
)
def info(as_json, out, **joint_kw):
    """Summarize a joint: cases, region in words, maximum velocity, and every boundary as the
    physical value of each parameter at which the joint would cross it."""
    joint = joint_from_options(**joint_kw)
    result = joint.info()
    summary = result.to_dict()
    if out:
        from sweeps.engine.output import write_netcdf

        write_netcdf(result.to_xarray(), out, joint_params(joint))
    click.echo(strict_json(summary, indent=2) if as_json else summary_text(summary))
