"""Fig. 13-style traces of a braking run (`reachset brake --plot`, `reachset plot` of a brake file).

``braking_figure(ds, run=0, joints=4)``: four panels over time, for the first ``joints`` joints,
of theta_d - theta_d(0), q - q(0), the deflection phi = theta_d - q and qdot, with the
activation of the controller (black line) and the end of braking (dotted, when the run braked).
Input: a dataset with the variables of `reachset brake --out` (docs/data.md). Matplotlib is
imported inside the function and no pyplot state is used.
"""

import numpy as np
import xarray as xr

JOINT_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2")


def _panels(r: xr.Dataset):
    theta_d, q = r.theta_d.values, r.q.values
    return [
        (theta_d - theta_d[0], r"$\theta_d - \theta_d(0)$ [rad]"),
        (q - q[0], r"$q - q(0)$ [rad]"),
        (theta_d - q, r"$\varphi = \theta_d - q$ [rad]"),
        (r.qdot.values, r"$\dot q$ [rad/s]"),
    ]


def braking_figure(ds: xr.Dataset, run: int = 0, joints: int = 4):
    """The Fig. 13-style figure of one run of a braking dataset (matplotlib Figure)."""
    from matplotlib.figure import Figure

    r = ds.isel(run=run)
    t = r.time.values
    n = min(joints, r.sizes["joint"])
    activation = float(ds.attrs.get("activation_time", np.nan))
    bt = float(r.braking_time) if "braking_time" in r else np.nan
    fig = Figure(figsize=(7.5, 9.5), layout="constrained")
    axes = fig.subplots(4, 1, sharex=True)
    names = r.joint_name.values if "joint_name" in r else [f"joint {j}" for j in r.joint.values]
    for ax, (y, label) in zip(axes, _panels(r), strict=True):
        for j in range(n):
            color = JOINT_COLORS[j % len(JOINT_COLORS)]
            ax.plot(t, y[:, j], color=color, lw=1.0, label=str(names[j]))
        if np.isfinite(activation):
            ax.axvline(activation, color="k", lw=1.2)
            if np.isfinite(bt):
                ax.axvline(activation + bt, color="0.4", lw=0.8, ls=":")
        ax.set_ylabel(label)
        ax.grid(True, lw=0.3, alpha=0.5)
    axes[0].legend(loc="upper right", ncol=min(n, 4), fontsize=8)
    axes[-1].set_xlabel("time t [s]")
    braked = (
        f"braked (1% of peak) {1e3 * bt:.0f} ms after activation (dotted)"
        if np.isfinite(bt)
        else "not braked within the run"
    )
    k = np.unique(np.round(r.stiffness.values, 6))
    stiffness = f"{k[0]:g} Nm/rad" if k.size == 1 else "K = " + ",".join(f"{x:g}" for x in k)
    model = str(ds.attrs.get("model", "")).split(",")[0].split(":")[0]
    fig.suptitle(
        f"{model}, run {run}: {stiffness}, controller '{ds.attrs.get('controller', '?')}'\n"
        f"activation at {activation:g} s (black), {braked}",
        fontsize=9.5,
    )
    return fig
