"""Fig. 13 analog: braking the pushed, undamped LWR4-like arm (Sec. IV-C).

Panels over time for joints 1-4: theta_d - theta_d(0), q - q(0), the deflection phi, and qdot,
with the activation of the braking controller (black line). The run: home configuration, an
end-effector impulse of PUSH N s along (1, 1, 0) over PUSH_DURATION, K_J = 200 Nm/rad, D = 0,
LWR4 velocity limits, controller "decoupled" (paper bounds), the product 1-DOF law
``reachset.feedback.brake_feedback``, simulated by ``nbody.native`` (equal to MJX to 1e-9).

``python -m figures.fig13_braking [FILE.nc]`` draws run 0 of a ``reachset brake --out`` file
instead (use --record-every 1 for the full rate).
"""

import sys

import matplotlib.pyplot as plt
import numpy as np

from figures import common

NAME = "fig13_braking"
PUSH, PUSH_DURATION, ACTIVATION, DURATION = 8.0, 0.1, 0.5, 1.5
CONTROLLER = "decoupled"


def simulate():
    """(t, q, theta_d, qdot, braking_time, controller) of the library's run."""
    import jax

    from nbody import lwr4, metrics, rollout_native, scenario
    from reachset.feedback import brake_feedback

    push = PUSH * np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    sc = jax.tree.map(
        lambda x: x[None],
        scenario(lwr4.HOME, push, activation_time=ACTIVATION, push_duration=PUSH_DURATION),
    )
    n = round(DURATION / lwr4.DT)
    tr = rollout_native(lwr4.model(), sc, controller=CONTROLLER, feedback=brake_feedback, n_steps=n)
    bt = float(metrics(jax.tree.map(lambda x: x[0], tr), ACTIVATION, lwr4.DT).braking_time)
    return np.arange(n) * lwr4.DT, tr.q[0], tr.theta_d[0], tr.qdot[0], bt, CONTROLLER


def from_file(path):
    import json

    import xarray as xr

    ds = xr.open_dataset(path).isel(run=0)
    p = json.loads(ds.attrs["parameters"])
    global ACTIVATION
    ACTIVATION = p["activation_time"]
    return (
        ds.time.values,
        ds.q.values,
        ds.theta_d.values,
        ds.qdot.values,
        float(ds.braking_time),
        p["controller"],
    )


def main(out_dir="figures", data=None):
    t, q, theta_d, qdot, bt, controller = simulate() if data is None else from_file(data)
    phi = theta_d - q
    panels = [
        (theta_d - theta_d[0], r"$\theta_d - \theta_d(0)$ [rad]"),
        (q - q[0], r"$q - q(0)$ [rad]"),
        (phi, r"$\varphi = \theta_d - q$ [rad]"),
        (qdot, r"$\dot q$ [rad/s]"),
    ]
    fig, axes = plt.subplots(4, 1, figsize=(7.5, 9.5), sharex=True)
    colors = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728"]
    for ax, (y, label) in zip(axes, panels, strict=True):
        for j in range(4):
            ax.plot(t, y[:, j], color=colors[j], lw=1.0, label=f"joint {j + 1}")
        ax.axvline(ACTIVATION, color="k", lw=1.2)
        ax.set_ylabel(label)
        ax.grid(True, lw=0.3, alpha=0.5)
    if np.isfinite(bt):
        for ax in axes:
            ax.axvline(ACTIVATION + bt, color="0.4", lw=0.8, ls=":")
    axes[0].legend(loc="upper right", ncol=4, fontsize=8)
    axes[-1].set_xlabel("time t [s]")
    braked = (
        f"braked (1% of peak) {1e3 * bt:.0f} ms after activation"
        if np.isfinite(bt)
        else "not braked within the run"
    )
    axes[0].set_title(
        f"Fig. 13 analog: LWR4-like arm, K = 200 Nm/rad, D = 0, controller "
        f"'{controller}'\nactivation at {ACTIVATION:g} s (black), {braked} (dotted)",
        fontsize=9.5,
    )
    return common.save(fig, out_dir, NAME)


if __name__ == "__main__":
    print(main(data=sys.argv[1] if len(sys.argv) > 1 else None))
