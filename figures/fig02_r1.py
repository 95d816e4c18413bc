"""Fig. 2: reachable set in case r1 (Sec. III-A-1), bounded by the limit cycle, with S_r.

The deflection limit lies outside the limit cycle, so it never binds: R is the interior of the
bang-bang limit cycle, whose peak velocity is eq. (19).
"""

import time

import matplotlib.pyplot as plt
import numpy as np

from figures import common
from reachset.closed_forms import qdot_max_limit_cycle, sqrt_esl_r12
from reachset.manifolds import switching_manifold
from reachset.sets import reachable_boundary

NAME = "fig02_r1"
SQRT_ESL, DAMPING = 4.0, 0.2  # r12(0.2) = 3.19 <= 4: case r1


def main(out_dir="figures"):
    common.require_case(SQRT_ESL, DAMPING, reach="r1")
    cycle = np.asarray(reachable_boundary(SQRT_ESL, DAMPING))
    s_r = switching_manifold(SQRT_ESL, DAMPING, "reach")
    v_max = float(qdot_max_limit_cycle(DAMPING))
    r12 = float(sqrt_esl_r12(DAMPING))

    fig, ax = plt.subplots(figsize=(7.0, 5.6))
    common.fill_polygon(
        ax,
        cycle,
        common.R_FILL,
        common.R_LINE,
        label=r"reachable set $\mathcal{R}$",
        edge_label="limit cycle (boundary of R)",
        lw=1.8,
    )
    common.manifold_lines(
        ax,
        s_r,
        "k",
        lw=0.6,
        alpha=0.7,
        label=f"switching manifold $S_r$ ({s_r.shape[1]} curves/side)",
    )
    common.deflection_limits(
        ax, SQRT_ESL, label=r"deflection limit $|p| = \sqrt{e_{SL}}$ (inactive)"
    )
    for sign in (1.0, -1.0):  # eq. (19) should be tangent to the cycle at its extremes
        ax.axvline(
            sign * v_max,
            color=common.R_LINE,
            ls=":",
            lw=1.0,
            label=rf"$v = \pm\epsilon_{{max}}$ = $\pm${v_max:.3f}, eq. (19)" if sign > 0 else None,
        )
    common.phase_axes(ax)
    ax.set_ylim(-1.25 * SQRT_ESL, 1.25 * SQRT_ESL)
    ax.set_xlim(-1.2 * v_max, 1.2 * v_max)
    ax.set_title(
        common.joint_title(
            SQRT_ESL,
            DAMPING,
            rf"Fig. 2: reachable states, case r1 ($\sqrt{{e_{{SL}}}} \geq r_{{12}}$ = {r12:.3f})",
        ),
        fontsize=10,
    )
    ax.legend(loc="upper left", fontsize=8, framealpha=0.9)
    return common.save(fig, out_dir, NAME)


if __name__ == "__main__":
    t = time.perf_counter()
    print(main(), f"{time.perf_counter() - t:.1f} s")
