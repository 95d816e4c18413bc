"""Isochrone maps: minimum time to reach a state from rest and to brake it to rest.

The fields are the library's massive exact rollouts (`reachset.rollouts.rollout_raster_jit`,
Sec. III-A forward and III-B backward from the origin): per cell, the smallest time at which an
admissible rollout passed, an upper bound on the minimum time. The exact boundaries of R and B
(`reachset.sets`) are overlaid; cells outside them must stay empty.
"""

import time

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D

from figures import common
from reachset.rollouts import rollout_raster_jit
from reachset.sets import brakable_boundary, reachable_boundary

NAME = "fig_isochrones"
# r23 = 0.756 <= 1 < b12 = 1.44: case r2 (bang-bang) and b2 (boundary arcs); region III
SQRT_ESL, DAMPING = 1.0, 0.2
N_CELLS = (256, 256)
N_SEQUENCES = 200_000


def main(out_dir="figures", n_sequences=N_SEQUENCES, n_cells=N_CELLS):
    common.require_case(SQRT_ESL, DAMPING, reach="r2", brake="b2")
    raster = rollout_raster_jit(
        SQRT_ESL, DAMPING, n_cells=tuple(n_cells), n_sequences=int(n_sequences)
    )
    polygons = {
        "reach": np.asarray(reachable_boundary(SQRT_ESL, DAMPING)),
        "brake": np.asarray(brakable_boundary(SQRT_ESL, DAMPING)),
    }
    names = {"reach": r"$\mathcal{R}$", "brake": r"$\mathcal{B}$"}
    edges = {"reach": common.R_LINE, "brake": common.B_LINE}

    fig, axes = plt.subplots(1, 2, figsize=(12.0, 5.2), sharey=True)
    times = np.stack([raster.min_time_reach, raster.min_time_brake])
    t_max = float(np.nanmax(times))
    # a few boundary cells carry loose bounds: scale the colours to the bulk (extend="max")
    t_colour = float(np.nanpercentile(times, 99.9))
    levels = np.arange(0.5, t_max, 0.5)
    for ax, which in zip(axes, ("reach", "brake"), strict=True):
        mesh = raster.plot(ax, which=which, levels=levels)
        mesh.set_clim(0.0, t_colour)
        ax.plot(
            *polygons[which].T,
            color=edges[which],
            lw=1.6,
            label=f"exact boundary of {names[which]}",
        )
        common.deflection_limits(ax, SQRT_ESL)
        ax.set_xlabel(common.V_LABEL)
        verb = "reach it from rest" if which == "reach" else "brake it to rest"
        ax.set_title(
            f"min. time to {verb} (rollout upper bound)\n"
            f"{int(n_sequences):,} exact rollouts, "
            f"{n_cells[0]}x{n_cells[1]} cells",
            fontsize=9,
        )
        ax.set_ylabel("")
    axes[0].set_ylabel(common.P_LABEL)
    handles = [ln for ax in axes for ln in ax.lines[:2]][:3]  # R edge, limit, B edge
    handles.append(Line2D([], [], color="k", lw=0.6, label=r"isochrone, every $\Delta\tau$ = 0.5"))
    fig.legend(
        handles=handles,
        loc="lower center",
        ncol=4,
        fontsize=8,
        framealpha=0.9,
        bbox_to_anchor=(0.45, -0.06),
    )
    cbar = fig.colorbar(mesh, ax=axes, shrink=0.9, pad=0.02, extend="max")
    cbar.set_label(r"minimum time $\tau = \omega t$ [-] (normalized)")
    fig.suptitle(
        common.joint_title(SQRT_ESL, DAMPING, "Isochrone maps of reaching and braking"),
        fontsize=10,
        y=1.02,
    )
    return common.save(fig, out_dir, NAME)


if __name__ == "__main__":
    t = time.perf_counter()
    print(main(), f"{time.perf_counter() - t:.1f} s")
