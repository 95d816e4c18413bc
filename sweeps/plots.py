"""Plotting shared by the CLI and the figures (`figures/` draws only through this module).

The region map of Fig. 10 (`plot_region_map`, `region_map_figure`, `REGION_COLORS`): the eight
regions coloured and labelled over (sqrt(e_SL), D), the four boundary curves r12 (25), r23 (27),
b12 (28) and rsubb (R subset of B), on a log sqrt(e_SL) axis. Input: a dataset with the
variables of `reachset map` (docs/data.md), e.g. `sweeps.studies.region_map.region_map`.
Matplotlib is imported inside the functions and no pyplot state is used.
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
