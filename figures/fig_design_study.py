"""Design study (issue 7, item 5): regions I-VIII and the maximum link velocity of realistic
elastic joints, from the sweep `sweeps/examples/design_study.toml` (ranges justified there).

Panels: (a) region over (K_J, phi_max) for one joint family (M, D_J, u_max fixed); (b) qdot_max
over the same plane; (c) share of all swept designs in each region against the stiffness;
(d) every design placed on the normalized (sqrt(e_SL), D) plane of Fig. 10.

`main(data=...)` draws an existing sweep output; without it the example sweep is run into a
temporary folder first (`reachset sweep`, ~10 s). The figure only draws the sweep's results.
"""

import tempfile
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import xarray as xr
from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm

from figures import common
from reachset.regions import REGION_NAMES
from sweeps.plots import REGION_COLORS

NAME = "fig_design_study"
CONFIG = Path(__file__).resolve().parents[1] / "sweeps" / "examples" / "design_study.toml"
SLICE = {"inertia": 1.0, "joint_damping": 2.0, "u_max": 2.0}
CMAP = ListedColormap(REGION_COLORS)
NORM = BoundaryNorm(np.arange(-0.5, 9.5), 9)


def load(data=None) -> xr.Dataset:
    """The sweep output at `data`, or a fresh run of the example config."""
    if data is not None:
        with xr.open_dataset(data) as ds:
            return ds.load()
    from sweeps.engine.runner import run_sweep

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "design_study.nc"
        run_sweep(str(CONFIG), str(out), progress=False)
        with xr.open_dataset(out) as ds:
            return ds.load()


def _plane(ax, ds):
    cut = ds.sel(SLICE)
    k, phi = cut.stiffness.values, cut.phi_max.values
    region = cut.region.transpose("phi_max", "stiffness").values
    ax.pcolormesh(k, phi, region, cmap=CMAP, norm=NORM, shading="nearest")
    for r in np.unique(region):
        rows, cols = np.nonzero(region == r)
        ax.text(
            k[int(np.median(cols))],
            phi[int(np.median(rows))],
            REGION_NAMES[r],
            ha="center",
            va="center",
            fontsize=9,
            weight="bold",
        )
    return k, phi


def _log_axes(ax, ylabel=r"$\varphi_{max}$ [rad]"):
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"stiffness $K_J$ [Nm/rad]")
    ax.set_ylabel(ylabel)


def _slice_title(what):
    s = SLICE
    return (
        f"{what}\n$M$ = {s['inertia']:g} kg m$^2$, $D_J$ = {s['joint_damping']:g} Nms/rad, "
        f"$u_{{max}}$ = {s['u_max']:g} rad/s"
    )


def _shares(ax, ds):
    region = ds.region.transpose("stiffness", ...).values.reshape(ds.sizes["stiffness"], -1)
    k = ds.stiffness.values
    share = np.stack([(region == r).mean(axis=1) for r in range(9)])
    present = [r for r in range(9) if share[r].any()]
    ax.stackplot(
        k,
        share[present],
        colors=[REGION_COLORS[r] for r in present],
        labels=[REGION_NAMES[r] for r in present],
    )
    ax.set_xscale("log")
    ax.set_xlim(k[0], k[-1])
    ax.set_ylim(0, 1)
    ax.set_xlabel(r"stiffness $K_J$ [Nm/rad]")
    ax.set_ylabel("share of designs")
    ax.legend(fontsize=7, ncol=4, loc="lower left", framealpha=0.85)
    ax.set_title("(c) regions over all M, D_J, phi_max, u_max", fontsize=9)


def _normalized(ax, ds):
    a, d, r = (ds[n].values.ravel() for n in ("sqrt_esl", "damping", "region"))
    ax.scatter(a, d, c=r, cmap=CMAP, norm=NORM, s=2, linewidths=0, rasterized=True)
    ax.set_xscale("log")
    ax.set_xlabel(r"$\sqrt{e_{SL}} = \omega\varphi_{max}/u_{max}$")
    ax.set_ylabel("damping ratio $D$")
    ax.set_title(f"(d) all {a.size:,} designs on the plane of Fig. 10", fontsize=9)


def figure(ds: xr.Dataset):
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5), layout="constrained")
    _plane(axes[0, 0], ds)
    _log_axes(axes[0, 0])
    axes[0, 0].set_title(_slice_title("(a) design region"), fontsize=9)
    cut = ds.sel(SLICE)
    qmax = cut.qdot_max.transpose("phi_max", "stiffness").values
    mesh = axes[0, 1].pcolormesh(
        cut.stiffness, cut.phi_max, qmax, shading="nearest", cmap="viridis", norm=LogNorm()
    )
    lines = axes[0, 1].contour(
        cut.stiffness,
        cut.phi_max,
        qmax,
        levels=[2.5, 3, 4, 6, 10, 20],
        colors="white",
        linewidths=0.8,
    )
    axes[0, 1].clabel(lines, fmt="%g", fontsize=7)
    fig.colorbar(mesh, ax=axes[0, 1], label=r"$\dot q_{max}$ [rad/s]")
    _log_axes(axes[0, 1])
    axes[0, 1].set_title(_slice_title(r"(b) maximum link velocity $\dot q_{max}$"), fontsize=9)
    _shares(axes[1, 0], ds)
    _normalized(axes[1, 1], ds)
    fig.suptitle(
        "Design study: realistic elastic joints (sweeps/examples/design_study.toml)", fontsize=11
    )
    return fig


def main(out_dir="figures", data=None):
    return common.save(figure(load(data)), out_dir, NAME)


if __name__ == "__main__":
    t = time.perf_counter()
    print(main(), f"{time.perf_counter() - t:.1f} s")
