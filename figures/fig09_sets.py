"""Fig. 9 a) and b): R and B of one joint design overlaid (Sec. III-C), in physical units.

a) low damping: neither set contains the other (R only and B only are both non-empty);
b) the same joint with higher damping: R is a subset of B. The containment is the library's
exact test (`reachset.regions.r_subset_b`); the colouring is `PhaseSets.plot`.
"""

import time

import matplotlib.pyplot as plt

from figures import common
from reachset.joint import Joint
from reachset.phase_sets import phase_sets
from reachset.regions import REGION_NAMES, label

NAME = "fig09_sets"
# K_J [Nm/rad], M [kg m^2], phi_max [rad], u_max [rad/s]: omega = 10 rad/s, sqrt(e_SL) = 2
STIFFNESS, INERTIA, PHI_MAX, U_MAX = 100.0, 1.0, 0.4, 2.0
PANELS = (("a", 0.02, False), ("b", 0.3, True))  # (panel, D, expected R subset of B)


def _panel(ax, letter, damping, expect_subset):
    joint = Joint.physical(STIFFNESS, INERTIA, PHI_MAX, U_MAX, damping=damping)
    a, d = float(joint.sqrt_esl), float(joint.damping)
    _, _, subset, region = (int(x) for x in label(a, d))
    if bool(subset) != expect_subset:
        raise ValueError(
            f"panel {letter}: R subset of B is {bool(subset)}, expected {expect_subset}"
        )
    phase_sets(joint).plot(ax, manifolds=False)
    # PhaseSets.plot draws R's then B's outline first; name them for the shared legend
    ax.lines[0].set_label(r"boundary of $\mathcal{R}$")
    ax.lines[1].set_label(r"boundary of $\mathcal{B}$")
    legend = ax.get_legend()
    handles = list(legend.legend_handles) + ax.lines[:2]
    labels = [t.get_text() for t in legend.get_texts()] + [ln.get_label() for ln in ax.lines[:2]]
    legend.remove()
    rel = "R is a subset of B" if subset else "neither set contains the other"
    ax.set_title(
        f"{letter}) D = {d:g}: {rel} (region {REGION_NAMES[region]})\n" + common.joint_title(a, d),
        fontsize=9,
    )
    ax.grid(True, lw=0.3, alpha=0.5)
    return handles, labels


def main(out_dir="figures"):
    fig, axes = plt.subplots(1, 2, figsize=(12.0, 5.4), sharey=True)
    for ax, (letter, damping, expect) in zip(axes, PANELS, strict=True):
        handles, labels = _panel(ax, letter, damping, expect)
    axes[1].set_ylabel("")
    axes[1].tick_params(labelleft=True)
    fig.suptitle(
        rf"Fig. 9: reachable and brakable sets, $K_J$ = {STIFFNESS:g} Nm/rad, "
        rf"$M$ = {INERTIA:g} kg m$^2$, $\varphi_{{max}}$ = {PHI_MAX:g} rad, "
        rf"$u_{{max}}$ = {U_MAX:g} rad/s",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.legend(handles, labels, loc="lower center", ncol=5, fontsize=8, framealpha=0.9)
    return common.save(fig, out_dir, NAME)


if __name__ == "__main__":
    t = time.perf_counter()
    print(main(), f"{time.perf_counter() - t:.1f} s")
