"""Isochrone maps in physical units: minimum time to reach a state from rest and to brake it to
rest, at light damping (R and B) and at D = 0.7 (B, where random rollouts covered only ~80 %).

The fields are the library's extremal rasters (`reachset.extremals.extremal_raster`, Sec.
III-A forward and III-B backward from the origin): dense families of Pontryagin extremals,
level sets as convex hulls, so every cell of the sets is covered by construction. The exact
boundaries of R and B (`reachset.sets`) are overlaid: the raster fills them up to the line.
"""

import time

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D

from figures import common
from reachset.extremals import extremal_raster
from reachset.joint import Joint
from reachset.sets import brakable_boundary, reachable_boundary

NAME = "fig_isochrones"
# K_J = 100 Nm/rad, M = 1 kg m^2 (omega = 10 rad/s), u_max = 1 rad/s
STIFFNESS, INERTIA, U_MAX = 100.0, 1.0, 1.0
# (sqrt_esl, D): r2/b2 (region III) at D = 0.2; r1/b2 at D = 0.7 (the example)
LIGHT = (1.0, 0.2)
HEAVY = (2.0, 0.7)
N_CELLS = (256, 256)
PANELS = ((LIGHT, "reach"), (LIGHT, "brake"), (HEAVY, "brake"))


def _joint(sqrt_esl, damping):
    omega = np.sqrt(STIFFNESS / INERTIA)
    return Joint.physical(STIFFNESS, INERTIA, sqrt_esl * U_MAX / omega, U_MAX, damping=damping)


def _panel(ax, raster, joint, which, polygon):
    qdot, _ = joint.to_physical_state(np.asarray(raster.v_edges), 0.0)
    _, phi = joint.to_physical_state(0.0, np.asarray(raster.p_edges))
    tau = np.asarray(raster.min_time_reach if which == "reach" else raster.min_time_brake)
    t = np.asarray(joint.to_physical_time(tau))
    qdot, phi = np.asarray(qdot), np.asarray(phi)
    mesh = ax.pcolormesh(qdot, phi, t.T * 1e3, cmap="viridis", shading="flat")
    centres = 0.5 * (qdot[1:] + qdot[:-1]), 0.5 * (phi[1:] + phi[:-1])
    levels = np.arange(50.0, np.nanmax(t) * 1e3, 50.0)
    lines = ax.contour(*centres, t.T * 1e3, levels=levels, colors="k", linewidths=0.6)
    ax.clabel(lines, lines.levels[1::2], fmt="%.0f ms", fontsize=6, inline=True)
    pq, pp = joint.to_physical_state(polygon[:, 0], polygon[:, 1])
    edge = common.R_LINE if which == "reach" else common.B_LINE
    ax.plot(np.asarray(pq), np.asarray(pp), color=edge, lw=1.4)
    limit = float(joint.phi_max)
    for sign in (1.0, -1.0):
        ax.axhline(sign * limit, color=common.LIMIT, ls="--", lw=1.0)
    ax.set_xlabel(r"link velocity $\dot q$ [rad/s]")
    return mesh


def main(out_dir="figures", n_cells=N_CELLS, n_sequences=None):
    """n_sequences: unused (the random-rollout version took it; tests/test_figures.py passes
    it); the extremal rasters need no sample count."""
    common.require_case(*LIGHT, reach="r2", brake="b2")
    common.require_case(*HEAVY, reach="r1", brake="b2")
    rasters = {j: extremal_raster(*j, n_cells=tuple(n_cells)) for j in (LIGHT, HEAVY)}
    fig, axes = plt.subplots(1, 3, figsize=(16.0, 5.0))
    for ax, (j, which) in zip(axes, PANELS, strict=True):
        a, d = j
        joint = _joint(a, d)
        boundary = reachable_boundary if which == "reach" else brakable_boundary
        mesh = _panel(ax, rasters[j], joint, which, np.asarray(boundary(a, d)))
        verb = "reach it from rest" if which == "reach" else "brake it to rest"
        ax.set_title(
            f"min. time to {verb}\n$D$ = {d}, "
            rf"$\varphi_{{max}}$ = {float(joint.phi_max):.2f} rad, "
            f"{n_cells[0]}x{n_cells[1]} cells",
            fontsize=9,
        )
        cbar = fig.colorbar(mesh, ax=ax, shrink=0.85, pad=0.02)
        cbar.set_label("minimum time $t$ [ms]")
    axes[0].set_ylabel(r"deflection $\varphi$ [rad]")
    handles = [
        Line2D([], [], color=common.R_LINE, lw=1.4, label=r"exact boundary of $\mathcal{R}$"),
        Line2D([], [], color=common.B_LINE, lw=1.4, label=r"exact boundary of $\mathcal{B}$"),
        Line2D([], [], color=common.LIMIT, ls="--", lw=1.0, label=r"deflection limit"),
        Line2D([], [], color="k", lw=0.6, label="isochrone, every 50 ms"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8, bbox_to_anchor=(0.5, -0.06))
    fig.suptitle(
        f"Isochrones from Pontryagin extremals, K_J = {STIFFNESS:g} Nm/rad, M = {INERTIA:g} "
        f"kg m^2 (omega = {np.sqrt(STIFFNESS / INERTIA):g} rad/s), u_max = {U_MAX:g} rad/s",
        fontsize=10,
        y=1.02,
    )
    return common.save(fig, out_dir, NAME)


if __name__ == "__main__":
    t = time.perf_counter()
    print(main(), f"{time.perf_counter() - t:.1f} s")
