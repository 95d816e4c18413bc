"""Shared drawing helpers for the figure scripts: backend, labels, titles, saving.

Figures only draw what the library computes. The one numerical thing done here is
evaluating the library's exact flow (`reachset.flow.flow`, eq. 17 corrected) at sample times
along arcs that the library returned, to draw them as polylines.
"""

import os
from pathlib import Path

import matplotlib

if "MPLBACKEND" not in os.environ:
    matplotlib.use("Agg")  # scripts render files; no display needed

import matplotlib.pyplot as plt
import numpy as np

import reachset  # noqa: F401  (enables float64 before any jax array is made)
from reachset.braking import BangBang
from reachset.closed_forms import brake_case, reach_case
from reachset.flow import flow

DPI = 150
V_LABEL = r"normalized link velocity $v = \dot q\,/\,u_{max}$ [-]"
P_LABEL = r"normalized deflection $p = \omega\varphi\,/\,u_{max}$ [-]"
TAU_LABEL = r"normalized time $\tau = \omega t$ [-]"

# colours shared by the figures (R blue, B red, as in the paper's Fig. 9)
R_FILL, R_LINE = "#c6dbef", "#08519c"
B_FILL, B_LINE = "#fcbba1", "#a50f15"
TRAJ = "#d62728"
LIMIT = "0.35"


def cases(sqrt_esl: float, damping: float) -> tuple[str, str]:
    """("r1"|"r2"|"r3", "b1"|"b2") from the library's boundaries (25), (27), (28)."""
    return f"r{int(reach_case(sqrt_esl, damping))}", f"b{int(brake_case(sqrt_esl, damping))}"


def joint_title(sqrt_esl: float, damping: float, what: str = "") -> str:
    """Title line 'sqrt(e_SL) = 2, D = 0.2 (cases r2, b1)', below `what` if given."""
    r, b = cases(sqrt_esl, damping)
    joint = rf"$\sqrt{{e_{{SL}}}}$ = {sqrt_esl:g}, D = {damping:g}  (cases {r}, {b})"
    return f"{what}\n{joint}" if what else joint


def require_case(
    sqrt_esl: float, damping: float, reach: str | None = None, brake: str | None = None
) -> None:
    """Fail loudly if the chosen joint does not show the case the figure is about."""
    r, b = cases(sqrt_esl, damping)
    if (reach and r != reach) or (brake and b != brake):
        want = ", ".join(c for c in (reach, brake) if c)
        raise ValueError(
            f"joint (sqrt_esl={sqrt_esl}, D={damping}) is in {r}, {b}; the figure needs {want}"
        )


def sample_pieces(v0: float, p0: float, pieces, damping: float, n: int = 200):
    """Exact states along consecutive constant-input arcs [(s, duration), ...] from (v0, p0).

    Returns (tau, v, p, s) arrays, normalized; each arc is sampled at n times by the library's
    closed-form flow from the arc's start (no integration, no accumulation of error).
    """
    taus, vs, ps, ss = [], [], [], []
    t0, v, p = 0.0, float(v0), float(p0)
    for s, duration in pieces:
        duration = float(duration)
        if duration <= 0.0:
            continue
        t = np.linspace(0.0, duration, n)
        vt, pt = (np.asarray(x) for x in flow(v, p, float(s), t, damping))
        taus.append(t0 + t)
        vs.append(vt)
        ps.append(pt)
        ss.append(np.full(n, float(s)))
        t0, v, p = t0 + duration, float(vt[-1]), float(pt[-1])
    return tuple(np.concatenate(x) for x in (taus, vs, ps, ss))


def bang_bang_pieces(bb: BangBang, damping: float) -> list[tuple[float, float]]:
    """Arcs of a `reachset.braking.BangBang` as [(s, duration), ...], per its docstring:
    s1 for tau1, n_half half periods pi/wd of alternating sign, then the final arc."""
    half = np.pi / np.sqrt(1.0 - damping**2)
    s1, n_half = float(bb.s1), round(float(bb.n_half))
    if float(bb.tau1) <= 0.0:  # the state is on C_1: final arc only, with sign s1
        return [(s1, float(bb.tau_final))]
    pieces = [(s1, float(bb.tau1))]
    pieces += [(s1 * (-1.0) ** k, half) for k in range(1, n_half + 1)]
    pieces.append((s1 * (-1.0) ** (n_half + 1), float(bb.tau_final)))
    return pieces


def fill_polygon(ax, polygon, face, edge, label=None, edge_label=None, lw=1.4, **kw):
    """Fill a closed polygon (vertex, xy) and draw its outline."""
    pts = np.asarray(polygon)
    ax.fill(pts[:, 0], pts[:, 1], color=face, lw=0, label=label, **kw)
    ax.plot(pts[:, 0], pts[:, 1], color=edge, lw=lw, label=edge_label)


def deflection_limits(
    ax, sqrt_esl: float, label: str | None = r"deflection limit $|p| = \sqrt{e_{SL}}$"
):
    """Dashed horizontal lines at p = +-sqrt(e_SL)."""
    ax.axhline(sqrt_esl, color=LIMIT, ls="--", lw=1.0, label=label)
    ax.axhline(-sqrt_esl, color=LIMIT, ls="--", lw=1.0)


def manifold_lines(ax, curves, color, label=None, lw=0.6, alpha=0.8):
    """Draw a switching manifold (sign, curve, point, xy), NaN-clipped, as thin polylines."""
    pts = np.asarray(curves)
    flat = pts.reshape(-1, pts.shape[-2], 2)
    first = True
    for c in flat:
        if np.all(np.isnan(c[:, 0])):
            continue
        ax.plot(c[:, 0], c[:, 1], color=color, lw=lw, alpha=alpha, label=label if first else None)
        first = False


def phase_axes(ax, normalized: bool = True):
    """Axis labels, origin cross-hairs and a light grid for a phase-plane panel."""
    if normalized:
        ax.set_xlabel(V_LABEL)
        ax.set_ylabel(P_LABEL)
    ax.axhline(0.0, color="0.8", lw=0.6, zorder=0)
    ax.axvline(0.0, color="0.8", lw=0.6, zorder=0)
    ax.grid(True, lw=0.3, alpha=0.5)


def save(fig, out_dir, name: str) -> Path:
    """Write `name`.png into out_dir (created if needed), close the figure, return the path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.png"
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path
