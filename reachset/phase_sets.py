"""A joint's phase-plane picture as one result object: R, B and the switching manifolds.

Computing and drawing stay separate: `phase_sets` computes (normalized units inside), the result
holds arrays in physical units (qdot [rad/s], phi [rad]) and `.plot(ax)` draws them (Fig. 9).
"""

from dataclasses import dataclass

import numpy as np
from matplotlib.path import Path

from reachset.joint import JointParams
from reachset.manifolds import switching_manifold
from reachset.sets import N_PER_ARC, brakable_boundary, reachable_boundary


def _physical(joint: JointParams, pts: np.ndarray) -> np.ndarray:
    q, phi = joint.to_physical_state(pts[..., 0], pts[..., 1])
    return np.stack([np.asarray(q), np.asarray(phi)], axis=-1)


@dataclass(frozen=True)
class PhaseSets:
    """R and B as closed CCW polygons (vertex, xy) and S_r, S_b as (sign, curve, point, xy)
    polylines (NaN where clipped), all in physical units."""

    joint: JointParams  # (or a reachset.Joint: the same fields and conversions)
    reachable: np.ndarray
    brakable: np.ndarray
    s_r: np.ndarray
    s_b: np.ndarray

    def plot(self, ax, manifolds: bool = True, resolution: int = 400):
        """Fig. 9 style: R and B overlaid, with R and B, R only and B only coloured."""
        pts = np.concatenate([self.reachable, self.brakable])
        lo, hi = pts.min(0) * 1.05, pts.max(0) * 1.05
        gx, gy = np.meshgrid(
            np.linspace(lo[0], hi[0], resolution), np.linspace(lo[1], hi[1], resolution)
        )
        grid = np.column_stack([gx.ravel(), gy.ravel()])
        in_r = Path(self.reachable).contains_points(grid).reshape(gx.shape)
        in_b = Path(self.brakable).contains_points(grid).reshape(gx.shape)
        code = np.full(gx.shape, np.nan)
        code[in_r & in_b], code[in_r & ~in_b], code[~in_r & in_b] = 0, 1, 2
        from matplotlib.colors import ListedColormap
        from matplotlib.patches import Patch

        colours = ["#6baed6", "#74c476", "#fb6a4a"]
        ax.pcolormesh(
            gx, gy, code, cmap=ListedColormap(colours), vmin=-0.5, vmax=2.5, shading="auto"
        )
        ax.plot(*self.reachable.T, color="#08519c", lw=1.2)
        ax.plot(*self.brakable.T, color="#a50f15", lw=1.2)
        if manifolds:
            for curves, col in ((self.s_r, "#08306b"), (self.s_b, "#67000d")):
                for c in curves.reshape(-1, *curves.shape[-2:]):
                    ax.plot(*c.T, color=col, lw=0.5, alpha=0.6)
        labels = ["R and B", "R only (reachable, not brakable)", "B only (brakable, not reachable)"]
        handles = [Patch(color=c, label=name) for c, name in zip(colours, labels, strict=True)]
        ax.legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.8)
        ax.set_xlabel(r"link velocity $\dot q$ [rad/s]")
        ax.set_ylabel(r"deflection $\varphi$ [rad]")
        a, d = float(self.joint.sqrt_esl), float(self.joint.damping)
        ax.set_title(rf"$\sqrt{{e_{{SL}}}}$ = {a:.3g}, D = {d:.3g}", fontsize=9)
        return ax


def phase_sets(joint: JointParams, n: int = N_PER_ARC) -> PhaseSets:
    """Exact R and B and both switching manifolds of one joint."""
    a, d = float(joint.sqrt_esl), float(joint.damping)
    return PhaseSets(
        joint=joint,
        reachable=_physical(joint, np.asarray(reachable_boundary(a, d, n))),
        brakable=_physical(joint, np.asarray(brakable_boundary(a, d, n))),
        s_r=_physical(joint, switching_manifold(a, d, "reach")),
        s_b=_physical(joint, switching_manifold(a, d, "brake")),
    )
