"""The braking study (issue 7): braking-time distributions per controller, and the suboptimality
gap (controller time / coupled linearized LP optimum) against stiffness and velocity limits.

Reads the output of ``reachset sweep sweeps/examples/braking_study.toml`` (NetCDF; default
``figures/data/braking_study.nc``, the run docs/data.md describes). Runs not braked within the
study's horizon are drawn at the horizon and counted above the boxes; diverged runs (status
"diverged", NaN braking time) are left out of the boxes and counted below them. Colours come
from the controller registry.

``python -m figures.fig_braking_study [FILE.nc]``
"""

import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from figures import common

NAME = "fig_braking_study"
DEFAULT_DATA = Path(__file__).resolve().parent / "data" / "braking_study.nc"
EXTRA_COLORS = {"LP bound": "#d62728", "decoupled optimum": "#9ecae1"}


def colors() -> dict:
    """Colour of every registered controller (``nbody.controller.register_controller``) and of
    the two optima."""
    from nbody.controller import CONTROLLERS, controller

    return {name: controller(name).color for name in CONTROLLERS} | EXTRA_COLORS


def load(path):
    import json

    import xarray as xr

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"{path}: run `reachset sweep sweeps/examples/braking_study.toml --out {path}` first"
        )
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    horizon = json.loads(ds.attrs["parameters"])["scenarios"].get("horizon", 1.5)
    return ds, float(horizon)


GAP_TOP = 40.0  # upper end of the gap axes; a median above it (or inf) is not drawn


def _flat(da, keep):
    """Values of `da` with `keep` first and every other dim flattened after it."""
    rest = [d for d in da.dims if d != keep]
    return da.transpose(keep, *rest).values.reshape(da.sizes[keep], -1)


def _quantiles(x, qs=(0.25, 0.5, 0.75)):
    """Quantiles with inf (never braked) as the slowest value, not as missing."""
    big = np.finfo(float).max / 4
    q = np.quantile(np.minimum(np.nan_to_num(x, nan=np.inf), big), qs)
    return np.where(q >= big, np.inf, q)


def distributions(ax, ds, horizon):
    names = [str(c) for c in ds.controller.values]
    series = [ds.braking_time.sel(controller=c).values.ravel() for c in names]
    if "decoupled_optimum" in ds and np.isfinite(ds.decoupled_optimum.values).any():
        names.append("decoupled optimum")
        series.append(ds.decoupled_optimum.values.ravel())
    if "lp_bound" in ds and np.isfinite(ds.lp_bound.values).any():
        names.append("LP bound")
        series.append(ds.lp_bound.values.ravel())
    n_ctrl = ds.sizes["controller"]
    # a controller's NaN is a diverged run: left out; an optimum's NaN (not computed) as before
    clipped = [
        np.minimum(s[~np.isnan(s)] if i < n_ctrl else np.nan_to_num(s, nan=np.inf), horizon)
        for i, s in enumerate(series)
    ]
    clipped = [c if c.size else np.array([np.nan]) for c in clipped]
    palette = colors()
    box = ax.boxplot(
        clipped,
        whis=(5, 95),
        showfliers=True,
        patch_artist=True,
        flierprops={"markersize": 2, "alpha": 0.4},
        medianprops={"color": "k"},
    )
    for patch, name in zip(box["boxes"], names, strict=True):
        patch.set_facecolor(palette.get(name, "0.8"))
        patch.set_alpha(0.8)
    for i, s in enumerate(series, start=1):
        diverged = np.mean(np.isnan(s)) if i <= n_ctrl else 0.0
        if diverged > 0:
            ax.text(
                i,
                -0.02 * horizon,
                f"{100 * diverged:.1f}% diverged",
                ha="center",
                va="top",
                fontsize=6.5,
                color="#d62728",
            )
        never = np.mean(np.isposinf(s)) if i <= n_ctrl else np.mean(~np.isfinite(s))
        if never > 0:
            share = f"{100 * never:.0f}" if never >= 0.01 else f"{100 * never:.1f}"
            ax.text(
                i, horizon * 1.04, f"{share}%\nnot braked", ha="center", va="bottom", fontsize=7
            )
    ax.axhline(horizon, color=common.LIMIT, ls="--", lw=0.8)
    ax.set_xticks(range(1, len(names) + 1), names, rotation=20, fontsize=8)
    ax.set_ylabel("braking time after activation [s]")
    ax.set_ylim(0, horizon * 1.22)
    ax.set_title(
        f"(a) distributions over {ds.braking_time[..., 0].size} scenarios "
        "(box 25-75 %, whiskers 5-95 %)",
        fontsize=9,
    )
    ax.grid(True, axis="y", lw=0.3, alpha=0.5)


def gap_against(ax, ds, dim, label, log=True):
    palette = colors()
    for c in ds.controller.values:
        c = str(c)
        gaps = _flat(ds.gap.sel(controller=c), dim)
        if not np.isfinite(gaps).any():
            continue
        q = np.array([_quantiles(g) for g in gaps])
        x = ds[dim].values
        shown = np.where(np.isfinite(q[:, 1]), q[:, 1], np.nan)  # inf median: not braked
        ax.plot(x, shown, "o-", color=palette.get(c), label=c, lw=1.4, ms=4)
        ax.fill_between(
            x,
            np.minimum(q[:, 0], GAP_TOP),
            np.minimum(q[:, 2], GAP_TOP),
            color=palette.get(c),
            alpha=0.15,
        )
    if "decoupled_optimum" in ds and np.isfinite(ds.decoupled_optimum.values).any():
        price = _flat(ds.decoupled_optimum / ds.lp_bound, dim)
        ax.plot(
            ds[dim].values,
            [_quantiles(g)[1] for g in price],
            "s--",
            color="#6baed6",
            lw=1.2,
            ms=4,
            label="decoupled optimum (price of decoupling)",
        )
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_ylim(0.9, GAP_TOP)
    if log:
        ax.set_xscale("log")
    ax.set_xticks(ds[dim].values, [f"{v:g}" for v in ds[dim].values])
    ax.minorticks_off()
    ax.set_yscale("log")
    ax.set_xlabel(label)
    ax.set_ylabel("gap = braking time / LP bound [-]")
    ax.grid(True, lw=0.3, alpha=0.5, which="both")


def main(out_dir="figures", data=None):
    ds, horizon = load(data or DEFAULT_DATA)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8), gridspec_kw={"width_ratios": [1.4, 1, 1]})
    distributions(axes[0], ds, horizon)
    if "stiffness" in ds.gap.dims:
        gap_against(axes[1], ds, "stiffness", r"joint stiffness $K_J$ [Nm/rad]")
        axes[1].set_title("(b) gap against stiffness: median, band 25-75 %", fontsize=9)
    if "velocity_limit_scale" in ds.gap.dims:
        gap_against(axes[2], ds, "velocity_limit_scale", "velocity limits [x LWR4]")
        axes[2].set_title("(c) gap against velocity limits: median, band 25-75 %", fontsize=9)
    axes[1].legend(
        fontsize=7, loc="upper right", title="(median not drawn where inf)", title_fontsize=6.5
    )
    fig.suptitle(
        "Braking study: LWR4-like arm, random configurations and pushes, D = 0; "
        "gap against the coupled linearized optimum (exact-ZOH LP at activation)",
        fontsize=10,
    )
    fig.tight_layout()
    return common.save(fig, out_dir, NAME)


if __name__ == "__main__":
    print(main(data=sys.argv[1] if len(sys.argv) > 1 else None))
