"""`reachset sets`: exact R and B, switching manifolds and rollout rasters (docs/cli.md, "sets";
the variables are described in docs/data.md)."""

import click
import numpy as np
import xarray as xr

from reachset.phase_sets import phase_sets
from sweeps.cli.options import joint_from_options, joint_options, joint_params
from sweeps.cli.validate import netcdf_path, plot_path
from sweeps.engine.output import save_figure, write_netcdf


def sets_dataset(result, raster=None) -> xr.Dataset:
    """The NetCDF layout of docs/data.md: polygons over (vertex, xy), manifolds, rasters."""
    xy = ["qdot", "phi"]
    ds = xr.Dataset(
        {
            "reachable_boundary": (("vertex", "xy"), result.reachable),
            "brakable_boundary": (("vertex", "xy"), result.brakable),
            "switching_manifold_reach": (("sign", "curve_r", "point", "xy"), result.s_r),
            "switching_manifold_brake": (("sign", "curve_b", "point", "xy"), result.s_b),
        },
        coords={"xy": xy, "sign": [1, -1]},
    )
    ds["reachable_boundary"].attrs["description"] = "closed CCW polygon of R, physical units"
    ds["brakable_boundary"].attrs["description"] = "closed CCW polygon of B, physical units"
    for name in ("switching_manifold_reach", "switching_manifold_brake"):
        ds[name].attrs["description"] = "polylines (NaN where clipped), physical units"
    if raster is not None:
        ds = ds.merge(raster_dataset(result.joint, raster))
    return ds


def raster_dataset(joint, raster) -> xr.Dataset:
    """Rollout rasters on (qdot, phi) cell centres in physical units; times in s, NaN outside."""
    qdot, _ = joint.to_physical_state(np.asarray(raster.v_centres), 0.0)
    _, phi = joint.to_physical_state(0.0, np.asarray(raster.p_centres))
    to_s = lambda t: np.asarray(joint.to_physical_time(np.asarray(t)))  # noqa: E731
    ds = xr.Dataset(
        {
            "reachable_mask": (("qdot", "phi"), np.asarray(raster.mask_reach, np.int8)),
            "brakable_mask": (("qdot", "phi"), np.asarray(raster.mask_brake, np.int8)),
            "min_time_reach": (("qdot", "phi"), to_s(raster.min_time_reach)),
            "min_time_brake": (("qdot", "phi"), to_s(raster.min_time_brake)),
        },
        coords={"qdot": np.asarray(qdot), "phi": np.asarray(phi)},
    )
    for name in ("min_time_reach", "min_time_brake"):
        ds[name].attrs.update(
            units="s",
            description="upper bound on the minimum time found by rollouts (NaN outside the set)",
        )
    return ds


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
    type=click.IntRange(16, 4096),
    default=256,
    show_default=True,
    help="Raster cells per axis.",
)
@click.option(
    "--sequences",
    type=click.IntRange(1000, 10_000_000),
    default=200_000,
    show_default=True,
    help="Rollouts (half forward, half backward).",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Rollout PRNG seed.")
@click.option("--no-raster", is_flag=True, help="Skip the rollout rasters.")
def sets(out, plot_file, cells, sequences, seed, no_raster, **joint_kw):
    """Exact reachable and brakable sets, switching manifolds and min-time rasters."""
    joint = joint_from_options(**joint_kw)
    result = phase_sets(joint)
    raster = None
    if not no_raster:
        from reachset.rollouts import rollout_raster_jit

        raster = rollout_raster_jit(
            joint.sqrt_esl, joint.damping, n_cells=(cells, cells), n_sequences=sequences, seed=seed
        )
    params = joint_params(joint) | {
        "cells": cells,
        "sequences": sequences,
        "seed": seed,
        "raster": not no_raster,
    }
    write_netcdf(sets_dataset(result, raster), out, params)
    if plot_file:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        ncol = 1 if raster is None else 3
        fig, axes = plt.subplots(1, ncol, figsize=(5 * ncol, 4.2), squeeze=False)
        result.plot(axes[0, 0])
        if raster is not None:
            for ax, which in zip(axes[0, 1:], ("reach", "brake"), strict=True):
                raster.plot(ax, which=which)
        fig.tight_layout()
        save_figure(fig, plot_file, dpi=130)
        plt.close(fig)
    click.echo(f"wrote {out}" + (f" and {plot_file}" if plot_file else ""))
