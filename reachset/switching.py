"""Closed-form switching curve of unconstrained time-optimal braking (Sec. III-B, S_b).

In the coordinates y = v - 2D p ("position") and p ("velocity"), eq. (8) is the forced damped
oscillator y' = p, p' = -y - 2D p + s: the input enters as a force only. There, S_b is a graph
p = gamma(y): below it s = +1, above it s = -1 (the paper's rule), and

* piece 1, C_1^+ = origin flown backward under s = +1 for 0 <= tau <= h = pi/wd, spans
  y in [0, u_1], u_1 = (1 + F2) / F2, in p <= 0;
* piece k+1 = (piece k + (1 + F2) e_y) / F2: the half-period map under constant s is
  x -> -F2 x + (1 + F2) s e_y, and C_{k+1}^+ = P_+^{-1}(C_k^-), C_k^- = -C_k^+;
* the y < 0 half is the point reflection.

Piece 1 is a log-spiral about the equilibrium (1, 0): in z = (p, -((y - 1) + D p) / wd) the flow
is a clockwise rotation at rate wd with decay D, so along C_1^+ the radius is
r_c(theta) = exp((D / wd)(theta - pi/2)) / wd for polar angle theta in [pi/2, 3pi/2]. A point is
above piece 1 iff it lies inside that spiral (r < r_c(theta)). Every test is closed form.
"""

from typing import NamedTuple

import jax.numpy as jnp

from reachset.closed_forms import f2


def _half_period(damping):
    wd = jnp.sqrt(1.0 - damping * damping)
    return wd, jnp.pi / wd


def piece_index(y, damping):
    """k >= 1 such that y >= 0 lies in [u_{k-1}, u_k] (u_0 = 0), with u_k the S_b axis crossings."""
    wd, h = _half_period(damping)
    f = f2(damping)
    u1 = (1.0 + f) / f
    # u_k = F2^-(k-1) (u1 + c) - c with c = (1 + F2) / (1 - F2); at D = 0, u_k = 2k.
    c = (1.0 + f) / jnp.where(damping > 0, -jnp.expm1(-damping * h), 1.0)
    # log1p: c ~ 2 / (pi D) dwarfs y and u1 for D -> 0 (the D = 0 limit is k = floor(y/2) + 1)
    grow = jnp.log1p((y - u1) / (u1 + c)) / jnp.where(damping > 0, damping * h, 1.0)
    k = jnp.where(damping > 0, jnp.floor(grow) + 2.0, jnp.floor(y / 2.0) + 1.0)
    return jnp.maximum(k, 1.0)


def piece_map(k, damping):
    """(a_k, b_k) with piece k = a_k * piece 1 + b_k e_y, a_k = F2^-(k-1)."""
    f = f2(damping)
    decay = jnp.pi * damping / jnp.sqrt(1.0 - damping * damping)  # -log F2
    a = jnp.exp((k - 1.0) * decay)
    # (a - 1) / (1 - F2) with expm1: finite, -> k - 1 as D -> 0 (at D = 0: 2 (k - 1))
    ratio = jnp.expm1((k - 1.0) * decay) / jnp.where(damping > 0, -jnp.expm1(-decay), 1.0)
    b = jnp.where(damping > 0, (1.0 + f) * ratio, 2.0 * (k - 1.0))
    return a, b


def spiral_coordinates(y, p, damping):
    """(r, theta) of (y, p) about (1, 0) in the rotating frame, theta in [pi/2, 5pi/2)."""
    wd = jnp.sqrt(1.0 - damping * damping)
    z1 = p
    z2 = -((y - 1.0) + damping * p) / wd
    theta = jnp.arctan2(z2, z1)
    theta = jnp.where(theta < 0.5 * jnp.pi, theta + 2.0 * jnp.pi, theta)
    return jnp.hypot(z1, z2), theta


def above_first_piece(y, p, damping):
    """Signed margin r_c(theta) - r (> 0: above C_1^+) for a point with 0 <= y <= u_1, p <= 0."""
    wd = jnp.sqrt(1.0 - damping * damping)
    r, theta = spiral_coordinates(y, p, damping)
    r_curve = jnp.exp(damping / wd * (theta - 0.5 * jnp.pi)) / wd
    return r_curve - r


class CurvePoint(NamedTuple):
    """Where a state sits relative to S_b, after reflection into y >= 0 (sign = -1 if reflected).

    k: piece index; margin: > 0 above the piece, < 0 below; tau_final: for a state on the curve,
    the duration of the final arc to the origin (its angle on C_1 over wd), so that the optimal
    remainder is k - 1 half periods plus tau_final.
    """

    sign: jnp.ndarray
    k: jnp.ndarray
    margin: jnp.ndarray
    tau_final: jnp.ndarray


def locate(v, p, damping) -> CurvePoint:
    """Reflect (v, p) into y >= 0, find its piece of S_b and its margin to it (closed form)."""
    wd = jnp.sqrt(1.0 - damping * damping)
    y = v - 2.0 * damping * p
    sign = jnp.where(y >= 0.0, 1.0, -1.0)
    y, p = sign * y, sign * p
    k = piece_index(y, damping)
    a, b = piece_map(k, damping)
    y1, p1 = (y - b) / a, p / a
    _, theta = spiral_coordinates(y1, p1, damping)
    margin = jnp.where(p1 > 0.0, p1 + 1.0, above_first_piece(y1, p1, damping))
    tau = jnp.clip((theta - 0.5 * jnp.pi) / wd, 0.0, jnp.pi / wd)
    return CurvePoint(sign, k, margin, tau)


def switching_margin(v, p, damping):
    """Margin of (v, p) to S_b: > 0 above (s = -1), < 0 below (s = +1); odd under x -> -x and
    zero on the curve (up to rounding)."""
    where = locate(v, p, damping)
    return where.sign * where.margin


def brake_switch_sign(v, p, damping):
    """The unconstrained time-optimal braking input: -1 above S_b, +1 below; on S_b the input of
    the curve (+1 for y > 0, -1 for y < 0); 0 at the origin."""
    m = switching_margin(v, p, damping)
    y = v - 2.0 * damping * p
    on_curve_sign = jnp.sign(y)
    return jnp.where(m > 0, -1.0, jnp.where(m < 0, 1.0, on_curve_sign))
