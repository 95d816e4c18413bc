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

from reachset import _programs
from reachset.flow import flow
from reachset.sets import brakable_boundary, reachable_boundary

N_PER_CURVE = 256
MAX_CURVES = 200


@_programs.jit(static_argnames=("n_curves", "n"))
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
    boundary = np.asarray(boundary)
    radius = 1e-9 * float(np.abs(boundary).max())

    def clipped(curves):
        inside = _contains(boundary, curves.reshape(-1, 2), radius).reshape(curves.shape[:-1])
        outside = ~inside | (np.abs(curves[..., 1]) > sqrt_esl * (1 + 1e-12))
        return np.where(outside[..., None], np.nan, curves)

    if n_curves is not None:
        return clipped(pts)
    # the default: curves up to the first stop (`_first_stop`), clipped in growing prefixes
    # (the test of a curve depends on that curve only, so the result is that of clipping all)
    done = np.empty((2, 0, n, 2))
    while True:
        more = clipped(pts[:, done.shape[1] : max(8, 2 * done.shape[1])])
        done = np.concatenate([done, more], axis=1)
        stop = _first_stop(done)
        if stop is not None or done.shape[1] == count:
            return done[:, : done.shape[1] if stop is None else stop]


def _contains(polygon: np.ndarray, points: np.ndarray, radius: float, stride: int = 64):
    """`Path(polygon).contains_points(points, radius=radius)` for a closed CCW polygon of a
    convex set (R and B are convex), with the same result at a fraction of the cost: a point
    outside the polygon's box (widened by 2 radius) is outside, a point inside the polygon of
    every `stride`-th vertex (inscribed, since the set is convex; shrunk by radius) is inside,
    and only the others, near the boundary, take the full test."""
    lo, hi = polygon.min(axis=0) - 2.0 * radius, polygon.max(axis=0) + 2.0 * radius
    near = np.all((points >= lo) & (points <= hi), axis=1)  # False for NaN
    inside = np.zeros(points.shape[0], bool)
    inscribed = np.concatenate([polygon[:-1:stride], polygon[-1:]])
    inside[near] = Path(inscribed).contains_points(points[near], radius=-radius)
    rest = near & ~inside
    inside[rest] = Path(polygon).contains_points(points[rest], radius=radius)
    return inside


def _first_stop(pts: np.ndarray) -> int | None:
    """Curves up to the first that is wholly clipped or no longer moves (limit cycle reached);
    None if no curve of `pts` is such a curve."""
    for k in range(1, pts.shape[1]):
        empty = np.all(np.isnan(pts[:, k, :, 1]))
        if empty:
            return max(k, 1)
        if k >= 2:
            change = np.nanmax(np.abs(pts[:, k] - pts[:, k - 2]), initial=0.0)
            if change < 1e-4:
                return k + 1
    return None


def _curves_needed(pts: np.ndarray) -> int:
    """Curves up to the first that is wholly clipped or no longer moves (limit cycle reached)."""
    stop = _first_stop(pts)
    return pts.shape[1] if stop is None else stop
