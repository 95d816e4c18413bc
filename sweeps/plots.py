"""Plotting shared by the CLI and the figures (`figures/` draws only through this module).

The region map of Fig. 10 (`plot_region_map`, `region_map_figure`, `REGION_COLORS`): the eight
regions coloured and labelled over (sqrt(e_SL), D), the four boundary curves r12 (25), r23 (27),
b12 (28) and rsubb (R subset of B), on a log sqrt(e_SL) axis. Input: a dataset with the
variables of `reachset map` (docs/data.md), e.g. `sweeps.studies.region_map.region_map`.
Matplotlib is imported inside the functions and no pyplot state is used (but for xarray's
facet grids, which make their own pyplot figure).

`figure_for(ds, var)` draws any output of the project with the figure that fits it (the
`reachset plot` command): a map (`plot_region_map`), a sets file (`sets_figure`), a braking
run (`sweeps.plots_braking.braking_figure` where that module exists, else the minimal
`braking_run_figure`), a sweep (`sweep_figure`: lines for one swept axis, an image for two,
facets beyond).
"""

import numpy as np
import xarray as xr

from reachset.regions import REGION_NAMES

# One colour per region 0-8: 0 (none of the eight) dark so that it stands out.
REGION_COLORS = [
    "#3a3a3a",
    "#e9a3a0",
    "#f5cfa0",
    "#c8b4e3",
    "#a7c6ea",
    "#9fd6a4",
    "#dcedb0",
    "#8ccfcb",
    "#f0e09a",
]
CURVE_STYLES = {
    "r12": {"color": "black", "ls": "-", "label": r"$r_{12}$, eq. (25)"},
    "r23": {"color": "black", "ls": "--", "label": r"$r_{23}$, eq. (27)"},
    "b12": {"color": "black", "ls": "-.", "label": r"$b_{12}$, eq. (28)"},
    "rsubb": {
        "color": "#8b1a1a",
        "ls": ":",
        "lw": 2.2,
        "label": r"rsubb ($\mathcal{R}\subset\mathcal{B}$ right of it)",
    },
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
    ax.pcolormesh(
        a,
        d,
        ds.region.values.T,
        shading="nearest",
        rasterized=True,
        cmap=ListedColormap(REGION_COLORS),
        norm=BoundaryNorm(np.arange(-0.5, 9.5), 9),
    )
    for name, style in CURVE_STYLES.items():
        x, y = ds[name].values, d
        if name == "rsubb":
            x, y = _rsubb_line(x, d, a[0])
        ok = np.isfinite(x) & (x > 0)  # inf: no boundary; rsubb 0: R subset of B everywhere
        ax.plot(np.where(ok, x, np.nan), y, **({"lw": 1.5} | style))
    halo = [patheffects.withStroke(linewidth=3, foreground="white")]
    for r, (x, y) in _label_spots(ds).items():
        ax.text(
            x,
            y,
            REGION_NAMES[r] if r else "0",
            ha="center",
            va="center",
            fontsize=12,
            fontweight="bold",
            color="black" if r else "white",
            path_effects=halo if r else [],
        )
    ax.set_xscale("log")
    ax.set_xlim(a[0], a[-1])
    ax.set_ylim(d[0], d[-1])
    ax.set_xlabel(r"$\sqrt{e_{SL}}$")
    ax.set_ylabel(r"damping ratio $D$")
    if legend:
        ax.legend(
            loc="upper center",
            bbox_to_anchor=(0.5, -0.13),
            ncols=4,
            fontsize=8,
            frameon=False,
            handlelength=2.6,
            columnspacing=1.2,
        )
    return ax


def region_map_figure(ds: xr.Dataset):
    """A stand-alone figure of `plot_region_map` (no pyplot: any backend, no global state)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.8), layout="constrained")
    ax = fig.subplots()
    plot_region_map(ds, ax)
    ax.set_title("Design regions (Fig. 10)", fontsize=11)
    return fig


# --- any output: `reachset plot` ------------------------------------------------------------
FILE_KINDS = ("map", "sets", "braking_run", "sweep")


def file_kind(ds: xr.Dataset) -> str | None:
    """Which output of the project `ds` is (one of FILE_KINDS), None if none."""
    if ds.attrs.get("study") in ("joint", "braking"):
        return "sweep"
    if "reachable_qdot" in ds or "reachable_boundary" in ds:
        return "sets"
    if {"region", "r12"} <= set(ds.data_vars) and {"sqrt_esl", "damping"} <= set(ds.dims):
        return "map"
    if "run" in ds.dims and "qdot" in ds and "time" in ds.dims:
        return "braking_run"
    return None


def _label(da: xr.DataArray) -> str:
    name = da.attrs.get("long_name", da.name)
    units = da.attrs.get("units")
    return f"{name} [{units}]" if units and units != "1" else str(name)


def sets_figure(ds: xr.Dataset):
    """A `reachset sets` file: R and B with the switching manifolds and, if the file has the
    rasters, the two minimum-time fields with colour bars and labelled isochrones."""
    from matplotlib.figure import Figure

    from reachset.api import plot_isochrones

    raster = "min_time_reach" in ds
    fig = Figure(figsize=(5.2 * (3 if raster else 1), 4.3), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, 3 if raster else 1))
    polys = {}
    for name, colour in (("reachable", "#08519c"), ("brakable", "#a50f15")):
        polys[name] = np.stack([ds[f"{name}_qdot"].values, ds[f"{name}_phi"].values], 1)
        axes[0].fill(*polys[name].T, color=colour, alpha=0.25, label=name[0].upper())
        axes[0].plot(*polys[name].T, color=colour, lw=1.2)
    for name, colour in (("switching_reach", "#08306b"), ("switching_brake", "#67000d")):
        if f"{name}_qdot" in ds:
            q, p = ds[f"{name}_qdot"].values, ds[f"{name}_phi"].values
            for qq, pp in zip(q.reshape(-1, q.shape[-1]), p.reshape(-1, p.shape[-1]), strict=True):
                axes[0].plot(qq, pp, color=colour, lw=0.5, alpha=0.6)
    axes[0].legend(fontsize=8)
    axes[0].set_xlabel(r"link velocity $\dot q$ [rad/s]")
    axes[0].set_ylabel(r"deflection $\varphi$ [rad]")
    axes[0].set_title("reachable R and brakable B", fontsize=9)
    if raster:
        q, p = ds.qdot.values, ds.phi.values
        for ax, which, poly in zip(
            axes[1:], ("reach", "brake"), (polys["reachable"], polys["brakable"]), strict=True
        ):
            plot_isochrones(ax, q, p, ds[f"min_time_{which}"].values, poly, which)
    return fig


def braking_run_figure(ds: xr.Dataset, run: int = 0):
    """A `reachset brake --out` file, in the manner of Fig. 13: link velocities, deflections
    and motor commands of one run over time, one line per joint."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 7.0), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    one = ds.isel(run=run)
    t = one.time.values
    for ax, name in zip(axes, ("qdot", "phi", "u"), strict=True):
        if name not in one:
            continue
        values = one[name].values
        for k in range(values.shape[-1]):
            ax.plot(t, values[:, k], lw=0.9, label=f"joint {k + 1}")
        ax.set_ylabel(_label(one[name]))
    axes[0].legend(fontsize=7, ncols=4)
    axes[-1].set_xlabel(_label(one.time))
    status = ""
    if "status" in one:
        meanings = str(one.status.attrs.get("flag_meanings", "")).split()
        code = int(one.status)
        status = f", {meanings[code]}" if code < len(meanings) else ""
    axes[0].set_title(f"braking run {run}{status}", fontsize=10)
    return fig


def default_variable(ds: xr.Dataset) -> str:
    """The variable `reachset plot` draws of a sweep when --var is not given."""
    for name in ("region", "braking_time", "eps_max"):
        if name in ds.data_vars:
            return name
    return next(iter(ds.data_vars))


def _is_log(values) -> bool:
    """A log axis: positive values in geometric progression (3 or more), or two positive values
    whose linear cell edges would reach 0 or below (v1 >= 3 v0: a stiffness or a deflection
    limit drawn from a negative value)."""
    if np.asarray(values).dtype.kind not in "iuf":  # labels (strings), times: no log axis
        return False
    v = np.asarray(values, dtype=float)
    if v.size < 2 or np.any(v <= 0) or not np.all(np.isfinite(v)):
        return False
    if v.size == 2:
        lo, hi = np.sort(v)
        return bool(lo - (hi - lo) / 2 <= 0)  # the lower cell edge of a linear axis
    r = v[1:] / v[:-1]
    return bool(np.allclose(r, r[0], rtol=1e-6) and abs(r[0] - 1) > 1e-3)


def _scales(da: xr.DataArray, dims) -> dict:
    """xscale / yscale of the first two dims: log where `_is_log`."""
    return {
        k: "log" if d in da.coords and _is_log(da[d].values) else "linear"
        for k, d in zip(("xscale", "yscale"), dims, strict=False)
    }


def _flag_levels(da: xr.DataArray) -> dict:
    """Discrete colours for a label (one per flag value)."""
    values = da.attrs.get("flag_values")
    if values is None:
        return {}
    v = np.sort(np.atleast_1d(values).astype(float))
    return {"levels": np.concatenate([v - 0.5, [v[-1] + 0.5]]), "cmap": "tab10"}


def _flag_ticks(da: xr.DataArray, bar) -> None:
    """A label's colour bar ticks at its flag values, named by its flag meanings."""
    values, meanings = da.attrs.get("flag_values"), str(da.attrs.get("flag_meanings", "")).split()
    if values is None or bar is None or len(meanings) != len(np.atleast_1d(values)):
        return
    order = np.argsort(np.atleast_1d(values))
    bar.set_ticks(np.atleast_1d(values)[order].astype(float))
    bar.set_ticklabels([meanings[i] for i in order])


def sweep_figure(ds: xr.Dataset, var: str):
    """One variable of a sweep: a line over one swept dim, an image over two, facets (columns,
    then rows) for a third and fourth; further dims are taken at their first value."""
    da = ds[var].squeeze(drop=True)
    dims = [d for d in da.dims if da.sizes[d] > 1]
    fixed = dims[4:]
    if fixed:
        da = da.isel({d: 0 for d in fixed})
        dims = dims[:4]
    note = "" if not fixed else " (at the first " + ", ".join(fixed) + ")"
    if not dims:
        raise ValueError(f"{var} has a single value ({float(da):.6g}): nothing to plot")
    if len(dims) <= 2:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(6.4, 4.6), layout="constrained")
        ax = fig.subplots()
        scale = _scales(da, dims)
        labels = [d for d in dims if d in da.coords and da[d].dtype.kind in "OUS"]
        if len(dims) == 2 and len(labels) == 1:  # e.g. a polygon's (vertex, xy): a line per label
            x = next(d for d in dims if d not in labels)
            da.plot.line(ax=ax, x=x, hue=labels[0])
        elif len(dims) == 1:
            da.plot.line(ax=ax, x=dims[0], marker="." if da.sizes[dims[0]] < 40 else None)
            ax.set_xscale(scale["xscale"])
        else:
            mesh = da.plot(ax=ax, x=dims[0], y=dims[1], **scale, **_flag_levels(da))
            _flag_ticks(da, getattr(mesh, "colorbar", None))
        from matplotlib.ticker import NullFormatter

        for axis in (ax.xaxis, ax.yaxis):
            axis.set_minor_formatter(NullFormatter())
        ax.set_title(f"{var}{note}", fontsize=10)
        return fig
    kw = {"x": dims[0], "y": dims[1], "col": dims[2]}
    if len(dims) == 4:
        kw["row"] = dims[3]
    else:
        kw["col_wrap"] = min(4, da.sizes[dims[2]])
    grid = da.plot(**kw, **_scales(da, dims), **_flag_levels(da))
    _flag_ticks(da, grid.cbar)
    grid.fig.suptitle(f"{var}{note}", fontsize=10)
    return grid.fig


def figure_for(ds: xr.Dataset, var: str | None = None):
    """The figure that fits the output `ds` (see `file_kind`); `var` picks a sweep's variable
    (or, for any file, draws that one variable with `sweep_figure`)."""
    kind = file_kind(ds)
    if var is not None:
        if var not in ds.data_vars:
            raise KeyError(var)
        return sweep_figure(ds, var)
    if kind == "map":
        return region_map_figure(ds)
    if kind == "sets":
        return sets_figure(ds)
    if kind == "braking_run":
        try:
            from sweeps.plots_braking import braking_figure
        except ImportError:
            return braking_run_figure(ds)
        return braking_figure(ds)
    return sweep_figure(ds, default_variable(ds))
