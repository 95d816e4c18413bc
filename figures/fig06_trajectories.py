"""Fig. 6 (and Fig. 7 lower): time evolution of motor and link velocity and of the deflection for
time-optimal reaching examples in the areas r3,1, r3,2, r3,3 of Fig. 5, and one braking example
in b2,3. The arcs come from `reachset.time_optimal`; this script only samples and draws them."""

import matplotlib.pyplot as plt
import numpy as np

from figures.common import joint_title, require_case, save
from reachset.arc_structure import compress, structure_name, sub_case
from reachset.joint import Joint
from reachset.time_optimal import batched_brake, batched_reach
from reachset.trajectory import sample_arcs

SQRT_ESL, DAMPING = 0.43, 0.21  # r3 / b2, as in Fig. 5
REACH_TARGETS = [(0.05, -0.2), (0.45, 0.0), (1.2, 0.0), (-0.95, 0.3)]
BRAKE_START = (1.6, 0.3)


def _panel(ax, joint, problem, state):
    solve = batched_reach if problem == "reach" else batched_brake
    sol = solve(np.array([state[0]]), np.array([state[1]]), SQRT_ESL, DAMPING)
    arcs = compress(sol.arcs.kind[0], sol.arcs.duration[0])
    start = np.zeros(2) if problem == "reach" else np.asarray(state, float)
    t, x, u = sample_arcs(joint, start, arcs)
    ax.step(t, u, where="post", color="#d94801", lw=1.2, label=r"motor $u=\dot\theta$")
    ax.plot(t, x[:, 0], color="#08519c", lw=1.4, label=r"link $\dot q$")
    ax.plot(t, x[:, 1], color="#238b45", lw=1.0, ls="--", label=r"deflection $\varphi$")
    for s in (1, -1):
        ax.axhline(s * SQRT_ESL, color="#238b45", lw=0.5, ls=":")
    name = sub_case(problem, SQRT_ESL, DAMPING, arcs) or ""
    ax.set_title(f"{problem} {tuple(state)}: {name} {structure_name(arcs)}", fontsize=8)
    ax.set_xlabel("normalized time")


def main(out_dir="figures"):
    require_case(SQRT_ESL, DAMPING, reach="r3", brake="b2")
    joint = Joint.normalized(SQRT_ESL, DAMPING)
    fig, axes = plt.subplots(1, 5, figsize=(17, 3.4), sharey=True)
    for ax, target in zip(axes[:4], REACH_TARGETS, strict=True):
        _panel(ax, joint, "reach", target)
    _panel(axes[4], joint, "brake", BRAKE_START)
    axes[0].set_ylabel("normalized velocity / deflection")
    axes[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(
        joint_title(SQRT_ESL, DAMPING, "time-optimal trajectories (Fig. 6, Fig. 7 lower)"),
        fontsize=9,
    )
    fig.tight_layout()
    return save(fig, out_dir, "fig06_trajectories")


if __name__ == "__main__":
    main()
