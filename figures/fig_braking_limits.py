"""Braking within joint deflection limits (issue 16): how far each law goes past the limit, what
respecting it costs in braking time, and how far each law is from the coupled optimum within
the limits (LP), against the limit phi_max.

Reads the output of ``reachset sweep sweeps/examples/braking_limits.toml`` (NetCDF; default
``figures/data/braking_limits.nc``). Per controller and phi_max: (a) max_i,t |phi_i| / phi_max
from activation on (median, 25-75 % band, maximum; the share of runs past the limit is
printed), with the ratio at activation for reference; (b) braking time of the braked runs
(median, band) with the LP bounds without and within the limits; (c) gap to the LP within the
limits, braking time / lp_bound_limited (scenarios without an admissible braking within the
limits, lp_bound_limited = inf and gap 0, are left out). Diverged runs (NaN) are left out, runs
not braked within the horizon count as inf. Colours come from the controller registry.

A second row draws ``braking_limits_controllers.toml``'s output (the deflection-limited
controllers) where it exists. ``python -m figures.fig_braking_limits [FILE.nc [FILE2.nc]]``
"""

import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from figures import common
from figures.fig_braking_study import _flat, colors
from figures.fig_braking_study import _quantiles as _study_quantiles

NAME = "fig_braking_limits"
DEFAULT_DATA = Path(__file__).resolve().parent / "data" / "braking_limits.nc"
DEFAULT_CONTROLLERS = DEFAULT_DATA.with_name("braking_limits_controllers.nc")


def load(path):
    import xarray as xr

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"{path}: run `reachset sweep sweeps/examples/braking_limits.toml --out {path}` first"
        )
    with xr.open_dataset(path) as ds:
        return ds.load()


def _quantiles(x, qs=(0.25, 0.5, 0.75)):
    """The braking study's quantiles (inf as the slowest value), with a quantile interpolated
    between a finite value and inf reported as inf, not as a huge finite number."""
    q = _study_quantiles(x, qs)
    return np.where(q > 1e300, np.inf, q)


def _offsets(n, width=0.06):
    return (np.arange(n) - (n - 1) / 2) * width


def ratios(ax, ds):
    x = ds.phi_max.values
    palette = colors()
    names = [str(c) for c in ds.controller.values]
    for off, c in zip(_offsets(len(names)), names, strict=True):
        r = _flat(ds.max_deflection_ratio.sel(controller=c), "phi_max")
        q = np.array([np.nanquantile(g, (0.25, 0.5, 0.75)) for g in r])
        xs = x * (1 + off)
        ax.plot(xs, q[:, 1], "o-", color=palette.get(c), label=c, lw=1.4, ms=4)
        ax.fill_between(xs, q[:, 0], q[:, 2], color=palette.get(c), alpha=0.15)
        ax.plot(xs, np.nanmax(r, axis=1), "v", color=palette.get(c), ms=4, alpha=0.8)
        for xi, g in zip(xs, r, strict=True):
            share = np.mean(g[~np.isnan(g)] > 1.0)
            if share > 0:
                ax.annotate(
                    f"{100 * share:.0f}%",
                    (xi, np.nanmax(g)),
                    fontsize=6,
                    color=palette.get(c),
                    xytext=(2, 2),
                    textcoords="offset points",
                )
    at = _flat(ds.deflection_ratio_activation, "phi_max")
    ax.plot(x, np.nanmedian(at, axis=1), "k:", lw=1, label="at activation (median)")
    ax.axhline(1.0, color=common.LIMIT, ls="--", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks(x, [f"{v:g}" for v in x])
    ax.minorticks_off()
    ax.set_xlabel(r"deflection limit $\varphi_{max}$ [rad], all joints")
    ax.set_ylabel(r"max$_{i,t}\,|\varphi_i|/\varphi_{max}$ while braking [-]")
    ax.set_title(
        "(a) deflection ratio: median, band 25-75 %, max (v);\n% = runs past the limit",
        fontsize=9,
    )
    ax.grid(True, lw=0.3, alpha=0.5, which="both")


def _horizon(ds) -> float:
    import json

    return float(json.loads(ds.attrs["parameters"])["scenarios"].get("horizon", 1.5))


def times(ax, ds):
    x = ds.phi_max.values
    horizon = _horizon(ds)
    palette = colors()
    names = [str(c) for c in ds.controller.values]
    for off, c in zip(_offsets(len(names)), names, strict=True):
        t = _flat(ds.braking_time.sel(controller=c), "phi_max")
        q = np.array([_quantiles(g[~np.isnan(g)]) for g in t])
        xs = x * (1 + off)
        ax.plot(xs, np.where(np.isfinite(q[:, 1]), q[:, 1], np.nan), "o-", color=palette.get(c))
        ax.fill_between(xs, q[:, 0], np.minimum(q[:, 2], horizon), color=palette.get(c), alpha=0.15)
    ax.axhline(horizon, color=common.LIMIT, ls="--", lw=0.8)
    for name, label, style in (
        ("lp_bound", "LP bound (no limit)", "s--"),
        ("lp_bound_limited", "LP bound within the limits", "D-"),
    ):
        b = _flat(ds[name], "phi_max")
        med = np.array([_quantiles(g[~np.isnan(g)])[1] for g in b])
        ax.plot(x, np.where(np.isfinite(med), med, np.nan), style, color="#d62728", label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks(x, [f"{v:g}" for v in x])
    ax.minorticks_off()
    ax.set_xlabel(r"deflection limit $\varphi_{max}$ [rad], all joints")
    ax.set_ylabel("braking time after activation [s]")
    ax.set_title(
        "(b) braking time: median, band 25-75 % (dashed: horizon;\nnot braked within it: inf, "
        "median not drawn)",
        fontsize=9,
    )
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(fontsize=7)


def gaps(ax, ds):
    x = ds.phi_max.values
    palette = colors()
    names = [str(c) for c in ds.controller.values]
    for off, c in zip(_offsets(len(names)), names, strict=True):
        g = _flat(ds.gap_limited.sel(controller=c), "phi_max")
        q = np.array([_quantiles(v[~np.isnan(v) & (v > 0)]) for v in g])  # 0: no bound (inf)
        xs = x * (1 + off)
        ax.plot(xs, np.where(np.isfinite(q[:, 1]), q[:, 1], np.nan), "o-", color=palette.get(c))
        ax.fill_between(xs, q[:, 0], np.minimum(q[:, 2], 40.0), color=palette.get(c), alpha=0.15)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks(x, [f"{v:g}" for v in x])
    ax.minorticks_off()
    ax.set_xlabel(r"deflection limit $\varphi_{max}$ [rad], all joints")
    ax.set_ylabel("braking time / LP bound within the limits [-]")
    ax.set_title(
        "(c) gap to the constrained optimum (< 1: faster by breaking the limit)", fontsize=9
    )
    ax.grid(True, lw=0.3, alpha=0.5, which="both")


def _row(axes, ds, title):
    ratios(axes[0], ds)
    axes[0].legend(fontsize=6.5, loc="upper right")
    times(axes[1], ds)
    gaps(axes[2], ds)
    n = ds.braking_time.isel(controller=0).size // ds.sizes["phi_max"]
    axes[1].text(
        0.5, 1.13, f"{title}: {n} random configurations and pushes per limit",
        transform=axes[1].transAxes, ha="center", fontsize=9.5, weight="bold",
    )  # fmt: skip


def main(out_dir="figures", data=None, controllers_data=None):
    """Row 1: the study of ``data`` (default figures/data/braking_limits.nc); row 2, if that
    file exists: ``controllers_data`` (default figures/data/braking_limits_controllers.nc)."""
    datasets = [(load(data or DEFAULT_DATA), "paper's law, balanced bounds, damping injection")]
    second = Path(controllers_data) if controllers_data else DEFAULT_CONTROLLERS
    if second.exists():
        datasets.append((load(second), "the deflection-limited controllers"))
    fig, axes = plt.subplots(len(datasets), 3, figsize=(15, 5.2 * len(datasets)), squeeze=False)
    for row, (ds, title) in zip(axes, datasets, strict=True):
        _row(row, ds, title)
    fig.suptitle(
        "Braking within joint deflection limits: LWR4-like arm, K_J = 200 Nm/rad, D = 0 "
        "(sweeps/examples/braking_limits*.toml)",
        fontsize=10,
    )
    fig.tight_layout()
    return common.save(fig, out_dir, NAME)


if __name__ == "__main__":
    print(main(data=sys.argv[1] if len(sys.argv) > 1 else None,
               controllers_data=sys.argv[2] if len(sys.argv) > 2 else None))  # fmt: skip
