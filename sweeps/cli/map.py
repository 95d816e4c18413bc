"""`reachset map`: the design regions of Fig. 10 over a (sqrt(e_SL), D) grid (INTERFACE.md).

`region_map` labels a product grid into an xarray Dataset (dims `sqrt_esl`, `damping`), and
`plot_region_map` draws it in the style of Fig. 10: the eight regions coloured and labelled, the
four boundary curves r12 (25), r23 (27), b12 (28) and rsubb (R subset of B), log sqrt(e_SL) axis.
"""

import click
import numpy as np
import xarray as xr

from reachset.regions import REGION_NAMES
from sweeps.engine import grid
from sweeps.engine import labeller
from sweeps.engine import output
DEFAULT_SQRT_ESL = "0.05:20:400"  # log-spaced when --sqrt-esl is not given
DEFAULT_DAMPING = "0:0.95:300"
MAX_POINTS = 5 * 10**8  # 6 GB of labels; a 1e7-point map needs 120 MB

_POINT_ATTRS = {
    "reach_case": {"long_name": "reaching case (Sec. III-A)", "flag_values": np.int8([1, 2, 3]),
                   "flag_meanings": "r1 r2 r3"},
    "brake_case": {"long_name": "braking case (Sec. III-B)", "flag_values": np.int8([1, 2]),
                   "flag_meanings": "b1 b2"},
    "r_subset_b": {"long_name": "reachable set is a subset of the brakable set (direct "
                   "containment)", "flag_values": np.int8([0, 1]), "flag_meanings": "no yes"},
    "region": {"long_name": "design region of Fig. 10 (numbering of NOTES.md), 0: none of the "
               "eight", "flag_values": np.int8(range(9)), "flag_meanings": " ".join(REGION_NAMES)},
    "eps_max": {"long_name": "maximum velocity increase qdot_max / u_max (eqs. 19 and 22)",
                "units": "1"},
}
_CURVE_ATTRS = {
    "r12": "sqrt(e_SL) of the r1/r2 boundary, eq. (25); inf: none",
    "r23": "sqrt(e_SL) of the r2/r3 boundary, eq. (27)",
    "b12": "sqrt(e_SL) of the b1/b2 boundary, eq. (28); inf: none",
    "rsubb": "smallest sqrt(e_SL) from which R is a subset of B; 0: for every sqrt(e_SL), "
             "inf: for none",
}


def region_map(sqrt_esl, damping, block_per_device: int | None = None,
               progress: bool | None = None) -> xr.Dataset:
    """Labels, eps_max and boundary curves over the product grid (normalized units)."""
    a, d = np.asarray(sqrt_esl, np.float64), np.asarray(damping, np.float64)
    labels = labeller.label_grid(a, d, block_per_device, progress)
    curves = labeller.boundary_curves(d)
    data = {name: (("sqrt_esl", "damping"), labels[name], _POINT_ATTRS[name])
            for name in labeller.POINT_FIELDS}
    data |= {name: (("damping",), curves[name], {"long_name": _CURVE_ATTRS[name]})
             for name in labeller.CURVES}
    coords = {"sqrt_esl": ("sqrt_esl", a, {"long_name": "sqrt(e_SL) = omega phi_max / u_max"}),
              "damping": ("damping", d, {"long_name": "damping ratio D"})}
    return xr.Dataset(data, coords=coords)


# One colour per region 0-8: 0 (none of the eight) dark so that it stands out.
REGION_COLORS = ["#3a3a3a", "#e9a3a0", "#f5cfa0", "#c8b4e3", "#a7c6ea",
                 "#9fd6a4", "#dcedb0", "#8ccfcb", "#f0e09a"]
CURVE_STYLES = {
    "r12": {"color": "black", "ls": "-", "label": r"$r_{12}$, eq. (25)"},
    "r23": {"color": "black", "ls": "--", "label": r"$r_{23}$, eq. (27)"},
    "b12": {"color": "black", "ls": "-.", "label": r"$b_{12}$, eq. (28)"},
    "rsubb": {"color": "#8b1a1a", "ls": ":", "lw": 2.2,
              "label": r"rsubb ($\mathcal{R}\subset\mathcal{B}$ right of it)"},
}


def _label_spots(ds: xr.Dataset, n: int = 240) -> dict:
    """Deepest point of each region in plot coordinates (log sqrt(e_SL), D), for its label."""
    from scipy.ndimage import distance_transform_edt

    a, d = ds.sqrt_esl.values, ds.damping.values
    u = np.linspace(np.log(a[0]), np.log(a[-1]), n) if a.size > 1 else np.log(a)
    v = np.linspace(d[0], d[-1], n) if d.size > 1 else d
    # nearest grid cell of each plot pixel (axes are increasing)
    iu = np.clip(np.searchsorted(0.5 * (np.log(a[1:]) + np.log(a[:-1])), u), 0, a.size - 1)
    iv = np.clip(np.searchsorted(0.5 * (d[1:] + d[:-1]), v), 0, d.size - 1)
    pixels = ds.region.values[np.ix_(iu, iv)]
    spots = {}
    for r in np.unique(pixels):
        depth = distance_transform_edt(np.pad(pixels == r, 1))[1:-1, 1:-1]
        i, j = np.unravel_index(np.argmax(depth), depth.shape)
        spots[int(r)] = (float(np.exp(u[i])), float(v[j]))
    return spots


def _rsubb_line(x, d, x_left):
    """rsubb falls linearly to 0 at some D* (then R subset of B for every sqrt(e_SL)). On a log
    axis that is a drop to the left edge: draw it to x_left at D* extrapolated from the last two
    positive samples (clipped to the grid step where rsubb becomes 0)."""
    xs, ys = [], []
    for k in range(d.size):
        xs.append(x[k])
        ys.append(d[k])
        if 0 < x[k] < np.inf and k + 1 < d.size and x[k + 1] == 0:
            step = (d[k] - d[k - 1]) / (x[k - 1] - x[k]) if k and x[k - 1] > x[k] else 0.0
            xs.append(x_left)
            ys.append(float(np.clip(d[k] + x[k] * step, d[k], d[k + 1])))
    return np.array(xs), np.array(ys)


def plot_region_map(ds: xr.Dataset, ax, legend: bool = True):
    """Fig. 10: regions I-VIII over (sqrt(e_SL), D) with the four boundary curves."""
    from matplotlib import patheffects
    from matplotlib.colors import BoundaryNorm, ListedColormap

    a, d = ds.sqrt_esl.values, ds.damping.values
    ax.pcolormesh(a, d, ds.region.values.T, shading="nearest", rasterized=True,
                  cmap=ListedColormap(REGION_COLORS), norm=BoundaryNorm(np.arange(-0.5, 9.5), 9))
    for name, style in CURVE_STYLES.items():
        x, y = ds[name].values, d
        if name == "rsubb":
            x, y = _rsubb_line(x, d, a[0])
        ok = np.isfinite(x) & (x > 0)  # inf: no boundary; rsubb 0: R subset of B everywhere
        ax.plot(np.where(ok, x, np.nan), y, **({"lw": 1.5} | style))
    halo = [patheffects.withStroke(linewidth=3, foreground="white")]
    for r, (x, y) in _label_spots(ds).items():
        ax.text(x, y, REGION_NAMES[r] if r else "0", ha="center", va="center", fontsize=12,
                fontweight="bold", color="black" if r else "white", path_effects=halo if r else [])
    ax.set_xscale("log")
    ax.set_xlim(a[0], a[-1])
    ax.set_ylim(d[0], d[-1])
    ax.set_xlabel(r"$\sqrt{e_{SL}}$")
    ax.set_ylabel(r"damping ratio $D$")
    if legend:
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncols=4, fontsize=8,
                  frameon=False, handlelength=2.6, columnspacing=1.2)
    return ax


def region_map_figure(ds: xr.Dataset):
    """A stand-alone figure of `plot_region_map` (no pyplot: any backend, no global state)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.8), layout="constrained")
    ax = fig.subplots()
    plot_region_map(ds, ax)
    ax.set_title("Design regions (Fig. 10)", fontsize=11)
    return fig


def _check_distributed(coordinator, num_processes, process_id):
    if num_processes == 1:
        return
    if coordinator is None:
        raise click.UsageError("--num-processes > 1 needs --coordinator HOST:PORT")
    host, _, port = coordinator.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise click.UsageError(f"--coordinator {coordinator!r}: expected HOST:PORT with a port "
                               "from 1 to 65535")
    if process_id >= num_processes:
        raise click.UsageError(f"--process-id {process_id}: must be below --num-processes "
                               f"{num_processes}")


def _check_out(option: str, path):
    from pathlib import Path

    if path is not None and not Path(path).resolve().parent.is_dir():
        raise click.UsageError(f"{option} {path!r}: its directory does not exist")


@click.command("map")
@click.option("--sqrt-esl", "sqrt_esl_spec", metavar="SPEC",
              help=f"sqrt(e_SL) axis: a list 0.1,0.5,2 or MIN:MAX:N, each > 0. "
                   f"[default: {DEFAULT_SQRT_ESL}, log-spaced]")
@click.option("--damping", "damping_spec", metavar="SPEC", default=DEFAULT_DAMPING,
              show_default=True, help="Damping axis: a list or MIN:MAX:N, each in [0, 1).")
@click.option("--log-sqrt-esl", is_flag=True, help="Space a MIN:MAX:N sqrt(e_SL) range "
              "geometrically.")
@click.option("--out", required=True, type=click.Path(dir_okay=False), metavar="FILE.nc",
              help="NetCDF output (written atomically).")
@click.option("--plot", type=click.Path(dir_okay=False), metavar="FILE.png",
              help="Also draw the map in the style of Fig. 10.")
@click.option("--block-per-device", type=click.IntRange(min=1), metavar="N",
              help="Points per device and block: bounds memory; results do not depend on it. "
                   "[default: 65536 on CPU, 2^20 on accelerators]")
@click.option("--coordinator", envvar="REACHSET_COORDINATOR", metavar="HOST:PORT",
              help="Multi-process run: address of process 0 (env REACHSET_COORDINATOR).")
@click.option("--num-processes", envvar="REACHSET_NUM_PROCESSES", type=click.IntRange(min=1),
              default=1, show_default=True, help="Processes in the run (env "
              "REACHSET_NUM_PROCESSES).")
@click.option("--process-id", envvar="REACHSET_PROCESS_ID", type=click.IntRange(min=0),
              default=0, show_default=True, help="This process, 0 to N-1; process 0 writes "
              "(env REACHSET_PROCESS_ID).")
def map_command(sqrt_esl_spec, damping_spec, log_sqrt_esl, out, plot, block_per_device,
                coordinator, num_processes, process_id):
    """Label a (sqrt(e_SL), D) grid: cases, R subset of B, regions I-VIII, eps_max."""
    if sqrt_esl_spec is None:
        sqrt_esl_spec, log_sqrt_esl = DEFAULT_SQRT_ESL, True
    a = grid.parse_axis(sqrt_esl_spec, grid.SQRT_ESL, log=log_sqrt_esl)
    d = grid.parse_axis(damping_spec, grid.DAMPING)
    if a.size * d.size > MAX_POINTS:
        raise click.UsageError(f"--sqrt-esl and --damping give {a.size * d.size} points; at most "
                               f"{MAX_POINTS} are allowed")
    _check_out("--out", out)
    _check_out("--plot", plot)
    _check_distributed(coordinator, num_processes, process_id)
    try:
        labeller.init_distributed(coordinator, num_processes, process_id)
    except (RuntimeError, ValueError) as err:  # a peer that never came, a port in use
        raise click.ClickException(f"--coordinator {coordinator}: could not start process "
                                   f"{process_id} of {num_processes}: {err}") from None

    ds = region_map(a, d, block_per_device)
    if process_id != 0:
        return
    params = {"sqrt_esl": sqrt_esl_spec, "damping": damping_spec, "log_sqrt_esl": log_sqrt_esl,
              "block_per_device": block_per_device or labeller.default_block_per_device(),
              "num_processes": num_processes}
    output.write_netcdf(ds, out, params)
    if plot is not None:
        output.save_figure(region_map_figure(ds), plot, dpi=200)
    counts = np.bincount(ds.region.values.ravel(), minlength=9)
    present = ", ".join(f"{REGION_NAMES[r]}: {c}" for r, c in enumerate(counts) if c)
    click.echo(f"wrote {out} ({a.size} x {d.size} points; {present})")

