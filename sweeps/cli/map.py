"""`reachset map`: the design regions of Fig. 10 over a (sqrt(e_SL), D) grid (docs/cli.md).

The variables are the registered map quantities (`sweeps.studies.joint_quantities`, those with
``in_map=True``), computed by `sweeps.studies.region_map` and drawn by `sweeps.plots`; the file
layout is described in docs/data.md. Every input (axes, output paths, block size, distributed
flags, the size of the map against the memory limit) is checked before any compute, and a bad
one exits 2 with one line and writes nothing.
"""

import click
import numpy as np

from reachset import api_cf
from reachset.regions import REGION_NAMES
from sweeps.cli import validate
from sweeps.cli.options import distributed_options
from sweeps.engine import batching, distributed, grid, output

DEFAULT_SQRT_ESL = "0.05:20:400"  # log-spaced when --sqrt-esl is not given
DEFAULT_DAMPING = "0:0.95:300"
MAX_POINTS = 5 * 10**8  # 6 GB of labels; a 1e7-point map needs 120 MB
MAX_BLOCK_PER_DEVICE = 1 << 24


def _axis(axis: grid.Axis, log_option: str | None = None):
    """A click callback: the SPEC parsed (and checked) while the command line is parsed."""

    def parse(ctx, param, spec):
        if spec is None:
            return None
        log = bool(ctx.params.get(log_option)) if log_option else False
        return spec, grid.parse_axis(spec, axis, log=log)

    return parse


AXIS_UNITS = {"sqrt_esl": "1", "damping": "1"}


def cf_map(ds):
    """The map with CF-1.10 metadata (reachset.api_cf): dimensionless units on the axes and
    labels (which keep their flag_values/flag_meanings), Conventions."""
    ds = ds.copy()
    for name in list(ds.variables):
        attrs = dict(ds[name].attrs)
        if "units" not in attrs and (name in AXIS_UNITS or "flag_values" in attrs):
            attrs["units"] = AXIS_UNITS.get(name, "1")
        ds[name].attrs = attrs
    ds.attrs["Conventions"] = api_cf.CONVENTIONS
    return ds


def _check_size(a: np.ndarray, d: np.ndarray, processes: int) -> None:
    """Bounded grid: the point count and the memory of the result (with the all-gather's copy
    in a multi-process run), named by both axis options."""
    from sweeps.studies import region_map

    n = a.size * d.size
    if n > MAX_POINTS:
        raise click.UsageError(
            f"--sqrt-esl and --damping give {n} points ({a.size} x {d.size}); "
            f"at most {MAX_POINTS} are allowed"
        )
    copies = 2 if processes > 1 else 1
    validate.check_memory(
        n * region_map.bytes_per_point() * copies,
        f"a {a.size} x {d.size} map (--sqrt-esl x --damping)",
    )


@click.command("map")
@click.option(
    "--log-sqrt-esl",
    is_flag=True,
    is_eager=True,
    help="Space a MIN:MAX:N sqrt(e_SL) range geometrically.",
)
@click.option(
    "--sqrt-esl",
    "sqrt_esl",
    metavar="SPEC",
    callback=_axis(grid.SQRT_ESL, "log_sqrt_esl"),
    help=f"sqrt(e_SL) axis: a list 0.1,0.5,2 or MIN:MAX:N, each in [1e-3, 1e3]. "
    f"[default: {DEFAULT_SQRT_ESL}, log-spaced]",
)
@click.option(
    "--damping",
    "damping",
    metavar="SPEC",
    default=DEFAULT_DAMPING,
    show_default=True,
    callback=_axis(grid.DAMPING),
    help="Damping axis: a list or MIN:MAX:N, each in [0, 0.999].",
)
@click.option(
    "--out",
    required=True,
    type=validate.OutputPath((".nc",), "a NetCDF map"),
    metavar="FILE.nc",
    help="NetCDF output (written atomically).",
)
@click.option(
    "--plot",
    type=validate.plot_path(),
    metavar="FILE.png",
    help="Also draw the map in the style of Fig. 10 (png, pdf, svg, ...).",
)
@click.option(
    "--block-per-device",
    type=validate.BoundedInt(1, MAX_BLOCK_PER_DEVICE),
    metavar="N",
    help="Points per device and block: bounds memory; results do not depend on it. "
    "[default: 65536 on CPU, 2^20 on accelerators]",
)
@distributed_options(writer="process 0 writes")
def map_command(
    log_sqrt_esl,
    sqrt_esl,
    damping,
    out,
    plot,
    block_per_device,
    coordinator,
    num_processes,
    process_id,
    init_timeout,
):
    """Label a (sqrt(e_SL), D) grid: cases, R subset of B, regions I-VIII, eps_max."""
    if sqrt_esl is None:
        sqrt_esl = (DEFAULT_SQRT_ESL, grid.parse_axis(DEFAULT_SQRT_ESL, grid.SQRT_ESL, log=True))
        log_sqrt_esl = True
    (a_spec, a), (d_spec, d) = sqrt_esl, damping
    _check_size(a, d, num_processes)
    distributed.check(coordinator, num_processes, process_id)
    distributed.initialize(coordinator, num_processes, process_id, init_timeout)

    import jax

    from sweeps.plots import region_map_figure
    from sweeps.studies.region_map import region_map

    ds = cf_map(region_map(a, d, block_per_device))
    if jax.process_index() != 0:
        return
    params = {
        "sqrt_esl": a_spec,
        "damping": d_spec,
        "log_sqrt_esl": log_sqrt_esl,
        "block_per_device": block_per_device or batching.default_block_per_device(),
        "num_processes": jax.process_count(),
    }
    output.write_netcdf(ds, out, params)
    if plot is not None:
        output.save_figure(region_map_figure(ds), plot, dpi=200)
    counts = np.bincount(ds.region.values.ravel(), minlength=9)
    present = ", ".join(f"{REGION_NAMES[r]}: {c}" for r, c in enumerate(counts) if c)
    click.echo(f"wrote {out} ({a.size} x {d.size} points; {present})")
