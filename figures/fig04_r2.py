"""Fig. 4: reachable set in case r2 (Sec. III-A-2), bounded by the deflection limit.

Upper panel: R, the deflection limits, the charged state x_ch = (u_max, phi_max) and the
maximum-velocity trajectory: from x_ch with u = +u_max up to the peak velocity eps_max (eq. 22),
then on to zero deflection (it runs along the boundary of R). The unconstrained limit cycle is
drawn for reference: in r2 it leaves the slab. Lower panel: the same trajectory over time.
"""

import time

import matplotlib.pyplot as plt
import numpy as np

from figures import common
from reachset.closed_forms import deflection_at_max_velocity, eps_max, sqrt_esl_r12, sqrt_esl_r23
from reachset.flow import time_to_deflection, time_to_velocity_extremum
from reachset.sets import reachable_boundary

NAME = "fig04_r2"
SQRT_ESL, DAMPING = 2.0, 0.2  # r23(0.2) = 0.756 <= 2 < r12(0.2) = 3.19: case r2


def max_velocity_trajectory(sqrt_esl, damping, n=300):
    """Sampled flow from x_ch = (1, A) under s = +1: to the velocity peak, then to p = 0."""
    t_peak = float(time_to_velocity_extremum(1.0, sqrt_esl, 1.0, damping))
    t_zero = float(time_to_deflection(1.0, sqrt_esl, 1.0, 0.0, damping))
    tau, v, p, s = common.sample_pieces(1.0, sqrt_esl, [(1.0, t_zero)], damping, n)
    return t_peak, tau, v, p, s


def main(out_dir="figures"):
    common.require_case(SQRT_ESL, DAMPING, reach="r2")
    reach = np.asarray(reachable_boundary(SQRT_ESL, DAMPING))
    r12 = float(sqrt_esl_r12(DAMPING))
    cycle = np.asarray(reachable_boundary(r12, DAMPING))  # the limit cycle (case r1 at r12)
    v_peak = float(eps_max(SQRT_ESL, DAMPING))
    p_peak = float(deflection_at_max_velocity(SQRT_ESL, DAMPING))
    t_peak, tau, v, p, s = max_velocity_trajectory(SQRT_ESL, DAMPING)
    before = tau <= t_peak

    fig, (ax, ax_t) = plt.subplots(2, 1, figsize=(7.0, 9.0), height_ratios=(2.2, 1.0))
    common.fill_polygon(
        ax,
        reach,
        common.R_FILL,
        common.R_LINE,
        label=r"reachable set $\mathcal{R}$",
        edge_label="boundary of R",
    )
    ax.plot(
        *cycle.T,
        color=common.R_LINE,
        ls="-.",
        lw=0.9,
        alpha=0.7,
        label="unconstrained limit cycle (reference)",
    )
    common.deflection_limits(ax, SQRT_ESL)
    ax.plot(
        v[before],
        p[before],
        color=common.TRAJ,
        lw=2.4,
        label=r"max.-velocity trajectory, $u = +u_{max}$ from $x_{ch}$",
    )
    ax.plot(
        v[~before],
        p[~before],
        color=common.TRAJ,
        lw=1.4,
        ls="--",
        label="continued to zero deflection",
    )
    ax.plot(1.0, SQRT_ESL, "s", color="k", ms=6, zorder=5)
    ax.annotate(
        r"$x_{ch} = (u_{max}, \varphi_{max})$",
        (1.0, SQRT_ESL),
        xytext=(-10, 8),
        textcoords="offset points",
        ha="right",
        fontsize=9,
    )
    ax.plot(v_peak, p_peak, "*", color=common.TRAJ, ms=13, mec="k", mew=0.6, zorder=6)
    ax.annotate(
        rf"$\epsilon_{{max}}$ = {v_peak:.3f}  (eq. 22)",
        (v_peak, p_peak),
        xytext=(-12, -4),
        textcoords="offset points",
        ha="right",
        va="top",
        fontsize=9,
    )
    common.phase_axes(ax)
    lim = 1.15 * float(np.abs(cycle[:, 0]).max())
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-1.12 * r12, 1.12 * r12)
    ax.set_title(
        common.joint_title(
            SQRT_ESL,
            DAMPING,
            rf"Fig. 4: reachable states, case r2 ($r_{{23}}$ = {float(sqrt_esl_r23(DAMPING)):.3f}"
            rf" $\leq \sqrt{{e_{{SL}}}} <$ $r_{{12}}$ = {r12:.3f})",
        ),
        fontsize=10,
    )
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=7.5, framealpha=0.9)

    ax_t.plot(tau, v, color=common.TRAJ, lw=1.6, label=r"link velocity $v$")
    ax_t.plot(tau, s, color="k", lw=1.2, ls="--", label=r"motor velocity $s = u/u_{max}$")
    ax_t.plot(tau, p, color=common.R_LINE, lw=1.2, label=r"deflection $p$")
    ax_t.axvline(t_peak, color="0.5", lw=0.8, ls=":")
    ax_t.plot(t_peak, v_peak, "*", color=common.TRAJ, ms=11, mec="k", mew=0.6)
    ax_t.set_xlabel(r"normalized time since $x_{ch}$, $\tau = \omega t$ [-]")
    ax_t.set_ylabel("normalized value [-]")
    ax_t.grid(True, lw=0.3, alpha=0.5)
    ax_t.legend(loc="center right", fontsize=8, framealpha=0.9)
    ax_t.set_title("time evolution of the max.-velocity trajectory", fontsize=9)
    fig.tight_layout()
    return common.save(fig, out_dir, NAME)


if __name__ == "__main__":
    t = time.perf_counter()
    print(main(), f"{time.perf_counter() - t:.1f} s")
