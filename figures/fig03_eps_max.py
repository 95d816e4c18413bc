"""Fig. 3: maximum velocity increase eps_max = qdot_max / u_max against sqrt(e_SL) for several D,
with the case boundaries r12 (eq. 25) and r23 (eq. 27) as curves over D.

eps_max is the smaller of the limit-cycle bound (19) and the deflection bound (22): it rises
linearly with sqrt(e_SL) in cases r3 and r2 and is flat in case r1. Every number comes from
`reachset.closed_forms`; this script only draws.
"""

import time

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import patheffects

from figures import common
from reachset.closed_forms import eps_max, sqrt_esl_r12, sqrt_esl_r23

NAME = "fig03_eps_max"
DAMPINGS = [0.0, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 0.9]
SQRT_ESL = np.geomspace(0.05, 50.0, 600)
X_LIM, Y_LIM = (0.05, 50.0), (1.0, 51.0)


def _boundary(ax, sqrt_esl_of_d, damping, **style):
    """A case boundary in the (sqrt(e_SL), eps_max) plane: the points (b(D), eps_max(b(D), D))."""
    x = np.asarray(sqrt_esl_of_d(damping))
    y = np.asarray(eps_max(x, damping))
    ok = np.isfinite(x)
    ax.plot(x[ok], y[ok], **style)


def main(out_dir="figures"):
    fig, ax = plt.subplots(figsize=(6.4, 4.8), layout="constrained")
    colors = plt.cm.viridis(np.linspace(0.0, 0.9, len(DAMPINGS)))
    for damping, color in zip(DAMPINGS, colors, strict=True):
        ax.plot(
            SQRT_ESL,
            np.asarray(eps_max(SQRT_ESL, damping)),
            color=color,
            lw=1.6,
            label=f"D = {damping:g}",
        )
    d = np.linspace(1e-3, 0.995, 800)
    _boundary(
        ax, sqrt_esl_r12, d, color="black", lw=1.4, ls="-", label=r"$r_{12}$: r1 | r2, eq. (25)"
    )
    _boundary(
        ax, sqrt_esl_r23, d, color="black", lw=1.4, ls="--", label=r"$r_{23}$: r2 | r3, eq. (27)"
    )
    halo = [patheffects.withStroke(linewidth=3, foreground="white")]
    text = {
        "fontsize": 13,
        "fontweight": "bold",
        "ha": "center",
        "va": "center",
        "path_effects": halo,
    }
    ax.text(0.2, 1.32, "r3", **text)  # left of r23
    ax.text(1.75, 2.3, "r2", **text)  # between r23 and r12
    ax.text(25.0, 2.9, "r1", **text)  # beyond r12: eps_max is the limit cycle's, eq. (19)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(*X_LIM)
    ax.set_ylim(*Y_LIM)
    ax.set_xlabel(r"energy ratio $\sqrt{e_{SL}}$ [-]")
    ax.set_ylabel(r"$\epsilon_{max} = \dot q_{max} / u_{max}$ [-]")
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.legend(loc="upper left", fontsize=8, ncols=2, framealpha=0.9)
    ax.set_title("Fig. 3: maximum velocity increase, cases r1, r2, r3", fontsize=10)
    return common.save(fig, out_dir, NAME)


if __name__ == "__main__":
    t = time.perf_counter()
    print(main(), f"{time.perf_counter() - t:.1f} s")
