"""Switching manifolds S_r (Sec. III-A-1) and S_b (Sec. III-B) as families of curves.

Curve 1 of S_r is the forward flow from the origin under s = +-1 for 0 <= t <= pi/wd (the
switching-function zeros are pi/wd apart, eq. 17); curve k+1 is curve k flown a further half
period pi/wd under the opposite input. S_b is the same construction backward in time. Points
outside the deflection slab |p| <= sqrt(e_SL) are clipped (NaN): there the bang-bang synthesis is
replaced by boundary arcs (cases r3 and b2). Points outside the set itself (R for S_r, B for
S_b) are clipped too: no optimal trajectory passes there.
"""

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.path import Path

from reachset.flow import flow
from reachset.sets import brakable_boundary, reachable_boundary

N_PER_CURVE = 256
MAX_CURVES = 200


def _curves(damping, direction, n_curves: int, n: int):
    """(2, n_curves, n, 2): both sign families; direction = +1 forward (S_r), -1 backward (S_b)."""
    half = jnp.pi / jnp.sqrt(1.0 - damping * damping)
    tau = jnp.linspace(0.0, 1.0, n) * half * direction

    def family(sign):
        first = jnp.stack(flow(0.0, 0.0, sign, tau, damping), axis=-1)

        def next_curve(pts, k):
            s = sign * (-1.0) ** k
            moved = jnp.stack(flow(pts[:, 0], pts[:, 1], s, direction * half, damping), axis=-1)
            return moved, moved

        _, rest = jax.lax.scan(next_curve, first, jnp.arange(1, n_curves))
        return jnp.concatenate([first[None], rest])

    return jnp.stack([family(1.0), family(-1.0)])


def switching_manifold(
    sqrt_esl, damping, kind: str = "reach", n_curves: int | None = None, n: int = N_PER_CURVE
) -> np.ndarray:
    """S_r (kind="reach") or S_b (kind="brake") as an array (sign, curve, point, xy) in
    normalized (v, p), NaN where |p| > sqrt(e_SL). By default it holds as many curves as it takes
    to cover the set: until a curve lies wholly outside it, or S_r's curves come within 1e-4 of
    the limit cycle (they converge to it geometrically, by F2 per half period)."""
    if kind not in ("reach", "brake"):
        raise ValueError(f"kind must be 'reach' or 'brake', got {kind!r}")
    direction = 1.0 if kind == "reach" else -1.0
    count = MAX_CURVES if n_curves is None else n_curves
    pts = np.asarray(_curves(jnp.asarray(damping, float), direction, count, n))
    boundary = (reachable_boundary if kind == "reach" else brakable_boundary)(sqrt_esl, damping)
    scale = float(np.abs(boundary).max())
    inside = Path(np.asarray(boundary)).contains_points(pts.reshape(-1, 2), radius=1e-9 * scale)
    outside = ~inside.reshape(pts.shape[:-1]) | (np.abs(pts[..., 1]) > sqrt_esl * (1 + 1e-12))
    pts = np.where(outside[..., None], np.nan, pts)
    if n_curves is None:
        pts = pts[:, : _curves_needed(pts)]
    return pts


def _curves_needed(pts: np.ndarray) -> int:
    """Curves up to the first that is wholly clipped or no longer moves (limit cycle reached)."""
    for k in range(1, pts.shape[1]):
        empty = np.all(np.isnan(pts[:, k, :, 1]))
        if empty:
            return max(k, 1)
        if k >= 2:
            change = np.nanmax(np.abs(pts[:, k] - pts[:, k - 2]), initial=0.0)
            if change < 1e-4:
                return k + 1
    return pts.shape[1]
