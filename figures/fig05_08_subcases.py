"""Figs. 5 and 8: the sub-case areas r3,1-3 of R and b2,1-3 of B, coloured by the structure
that `reachset.time_optimal` returns on a grid of states, with one example trajectory each."""

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.path import Path

from figures.common import joint_title, require_case, save
from reachset.arc_structure import compress, sub_case
from reachset.joint import Joint
from reachset.sets import brakable_boundary, reachable_boundary
from reachset.time_optimal import batched_brake, batched_reach
from reachset.trajectory import sample_arcs

SQRT_ESL, DAMPING = 0.43, 0.21  # case r3 and b2
N = 70


def _areas(problem, poly):
    lo, hi = poly.min(0), poly.max(0)
    v, p = np.meshgrid(np.linspace(lo[0], hi[0], N), np.linspace(lo[1], hi[1], N))
    pts = np.column_stack([v.ravel(), p.ravel()])
    inside = Path(poly).contains_points(pts)
    solver = batched_reach if problem == "reach" else batched_brake
    sol = solver(pts[inside, 0], pts[inside, 1], SQRT_ESL, DAMPING)
    code = np.full(len(pts), np.nan)
    labels = []
    for k, i in enumerate(np.nonzero(inside)[0]):
        arcs = compress(sol.arcs.kind[k], sol.arcs.duration[k])
        name = sub_case(problem, SQRT_ESL, DAMPING, arcs) if bool(sol.feasible[k]) else None
        code[i] = {"1": 0, "2": 1, "3": 2}.get((name or "x,?")[-1], 3)
        labels.append(arcs)
    return v, p, code.reshape(v.shape), pts[inside], labels, code[inside]


def _panel(ax, problem, poly):
    v, p, code, pts, arcs, codes = _areas(problem, poly)
    cmap = ListedColormap(["#c6dbef", "#fdd0a2", "#c7e9c0", "#dddddd"])
    ax.pcolormesh(v, p, code, cmap=cmap, vmin=-0.5, vmax=3.5, shading="auto")
    ax.plot(*poly.T, "k", lw=1)
    joint = Joint.normalized(SQRT_ESL, DAMPING)
    for c, colour in zip(range(3), ["#08519c", "#d94801", "#238b45"], strict=True):
        idx = np.nonzero(codes == c)[0]
        if idx.size:
            k = idx[len(idx) // 2]
            start = np.zeros(2) if problem == "reach" else pts[k]
            _, x, _ = sample_arcs(joint, start, arcs[k])
            ax.plot(x[:, 0], x[:, 1], color=colour, lw=1.4)
            ax.plot(*pts[k], "o", color=colour, ms=3)
    prefix = "r3," if problem == "reach" else "b2,"
    names = [
        prefix + "1 bang-bang",
        prefix + "2 bang-singular-bang",
        prefix
        + ("3 bang-singular-bang-bang" if problem == "reach" else "3 bang-bang-singular-bang"),
        "other",
    ]
    handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(i)) for i in range(4)]
    ax.legend(handles, names, fontsize=7, loc="upper left")
    for s in (1, -1):
        ax.axhline(s * SQRT_ESL, color="k", ls="--", lw=0.6)
    ax.set_xlabel("normalized link velocity v")
    ax.set_ylabel("normalized deflection p")
    ax.set_title(
        joint_title(
            SQRT_ESL,
            DAMPING,
            "reachable set R (Fig. 5)" if problem == "reach" else "brakable set B (Fig. 8)",
        ),
        fontsize=9,
    )


def main(out_dir="figures"):
    require_case(SQRT_ESL, DAMPING, reach="r3", brake="b2")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    _panel(axes[0], "reach", np.asarray(reachable_boundary(SQRT_ESL, DAMPING)))
    _panel(axes[1], "brake", np.asarray(brakable_boundary(SQRT_ESL, DAMPING)))
    fig.tight_layout()
    return save(fig, out_dir, "fig05_08_subcases")


if __name__ == "__main__":
    main()
