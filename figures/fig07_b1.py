"""Fig. 7: brakable set in case b1 (Sec. III-B-1) with S_b and an exemplary braking trajectory.

Upper panel: B, the deflection limits, the switching manifold S_b, x_ch^- = (u_max, -phi_max)
and the time-optimal bang-bang braking trajectory from a state inside B
(`reachset.braking.brake_unconstrained`, drawn by sampling its arcs with the exact flow). Its
deflection is checked to stay within |p| <= sqrt(e_SL). Lower panel: the same over time.
"""

import time

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.path import Path

from figures import common
from reachset.braking import brake_unconstrained
from reachset.closed_forms import sqrt_esl_b12
from reachset.manifolds import switching_manifold
from reachset.sets import brakable_boundary

NAME = "fig07_b1"
SQRT_ESL, DAMPING = 2.5, 0.3  # b12(0.3) = 1.80 <= 2.5: case b1
START = (5.0, 2.0)  # inside B; its unconstrained braking keeps |p| <= 2.21 < 2.5


def braking_trajectory(v0, p0, damping, n=300):
    """Sampled time-optimal braking from (v0, p0) and the library's arcs and final time."""
    bb = brake_unconstrained(v0, p0, damping)
    pieces = common.bang_bang_pieces(bb, damping)
    return bb, pieces, common.sample_pieces(v0, p0, pieces, damping, n)


def main(out_dir="figures"):
    common.require_case(SQRT_ESL, DAMPING, brake="b1")
    brake = np.asarray(brakable_boundary(SQRT_ESL, DAMPING))
    s_b = switching_manifold(SQRT_ESL, DAMPING, "brake")
    if not Path(brake).contains_point(START):
        raise ValueError(f"start state {START} is not in B")
    bb, pieces, (tau, v, p, s) = braking_trajectory(*START, DAMPING)
    peak = float(np.abs(p).max())
    if peak > SQRT_ESL:
        raise ValueError(f"braking from {START} reaches |p| = {peak:.4f} > sqrt(e_SL)")

    fig, (ax, ax_t) = plt.subplots(2, 1, figsize=(7.0, 9.0), height_ratios=(2.2, 1.0))
    common.fill_polygon(
        ax,
        brake,
        common.B_FILL,
        common.B_LINE,
        label=r"brakable set $\mathcal{B}$",
        edge_label="boundary of B",
    )
    common.manifold_lines(
        ax,
        s_b,
        "k",
        lw=0.6,
        alpha=0.7,
        label=f"switching manifold $S_b$ ({s_b.shape[1]} curves/side)",
    )
    common.deflection_limits(ax, SQRT_ESL)
    switches = np.cumsum([d for _, d in pieces])[:-1]
    i_sw = np.searchsorted(tau, switches)
    ax.plot(
        v,
        p,
        color=common.TRAJ,
        lw=2.0,
        label=f"time-optimal braking ({len(pieces)} bang-bang arcs)",
    )
    ax.plot(v[i_sw], p[i_sw], "o", color=common.TRAJ, mec="k", mew=0.6, ms=5, label="switches")
    ax.plot(*START, "D", color="w", mec="k", ms=6, zorder=6, label=rf"start $x_0$ = {START}")
    ax.plot(1.0, -SQRT_ESL, "s", color="k", ms=6, zorder=5)
    ax.annotate(
        r"$x_{ch}^- = (u_{max}, -\varphi_{max})$",
        (1.0, -SQRT_ESL),
        xytext=(8, -14),
        textcoords="offset points",
        fontsize=9,
    )
    common.phase_axes(ax)
    ax.set_ylim(-1.2 * SQRT_ESL, 1.2 * SQRT_ESL)
    b12 = float(sqrt_esl_b12(DAMPING))
    ax.set_title(
        common.joint_title(
            SQRT_ESL,
            DAMPING,
            rf"Fig. 7: brakable states, case b1 ($\sqrt{{e_{{SL}}}} \geq b_{{12}}$ = {b12:.3f})",
        ),
        fontsize=10,
    )
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=7.5, framealpha=0.9)

    ax_t.plot(tau, v, color=common.TRAJ, lw=1.6, label=r"link velocity $v$")
    ax_t.plot(tau, s, color="k", lw=1.2, ls="--", label=r"motor velocity $s = u/u_{max}$")
    ax_t.plot(tau, p, color=common.R_LINE, lw=1.2, label=r"deflection $p$")
    for lim in (SQRT_ESL, -SQRT_ESL):
        ax_t.axhline(
            lim,
            color=common.LIMIT,
            ls="--",
            lw=0.8,
            label=r"$|p| = \sqrt{e_{SL}}$" if lim > 0 else None,
        )
    ax_t.set_xlabel(common.TAU_LABEL)
    ax_t.set_ylabel("normalized value [-]")
    ax_t.grid(True, lw=0.3, alpha=0.5)
    ax_t.set_ylim(-1.15 * SQRT_ESL, 1.1 * max(float(v.max()), SQRT_ESL))
    ax_t.legend(loc="upper right", fontsize=7.5, framealpha=0.9, ncol=2)
    ax_t.set_title(
        rf"time evolution: at rest after $\tau_f$ = {float(bb.t_f):.3f},"
        rf" max $|p|$ = {peak:.3f}",
        fontsize=9,
    )
    fig.tight_layout()
    return common.save(fig, out_dir, NAME)


if __name__ == "__main__":
    t = time.perf_counter()
    print(main(), f"{time.perf_counter() - t:.1f} s")
