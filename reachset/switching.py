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


# --- the same law, cheaper, for loops that evaluate it many times per state -------------------
#
# The sampled-data layer of the n-DOF controller (nbody.controller) evaluates the law 15 times
# per mode and control step (its 12-step bisection). There, `locate` costs mostly its float64
# atan2, which XLA's CPU backend leaves to scalar libm (~75 ns an element, against ~5 ns for a
# multiply-add or exp). `brake_sign` is `reachset.feedback.brake_feedback` without a deflection
# limit (band 0), written for that loop: the damping-only quantities are computed once per mode
# (`law_constants`), only the sign of the margin is formed, and the spiral angle comes from
# `atan2_upper`, a polynomial atan2 (max error ~1e-15 rad, tests). Every other operation is
# `locate`'s own, in the same order, so the two laws differ only where the margin to S_b is at
# rounding level (|margin| ~ 1e-15; tests compare them on random and on-curve states).

_TAN_PI_8 = 2.0**0.5 - 1.0  # atan reduction: t > tan(pi/8) -> (t - 1) / (t + 1), + pi/4


def _atan_series():
    """Power coefficients c_i of atan(x) / x = sum_i c_i x^(2i) on |x| <= tan(pi/8): numpy's
    Chebyshev interpolant of degree 10 in u = x^2 (error ~1e-16, tests), in the power basis."""
    import numpy as np
    from numpy.polynomial import chebyshev, polynomial

    top = _TAN_PI_8**2

    def ratio(u):
        x = np.sqrt(u)
        return np.where(u > 0, np.arctan(x) / np.where(u > 0, x, 1.0), 1.0)

    cheb = chebyshev.Chebyshev.interpolate(ratio, 10, domain=[0.0, top])
    return tuple(
        float(c)
        for c in cheb.convert(kind=polynomial.Polynomial, domain=[0.0, top], window=[0.0, top]).coef
    )


_ATAN_COEFFICIENTS = _atan_series()


def atan2_upper(a, b):
    """atan2(a, b) in [0, pi] for a >= 0 (the upper half plane), from a polynomial: octant
    reduction to t = min / max in [0, 1], then t > tan(pi/8) -> (t - 1) / (t + 1), and the odd
    series of `_atan_series`. atan2(0, 0) = 0, atan2(0, b < 0) = pi. Max error against
    numpy.arctan2 ~1e-15 rad (tests), signed zeros included (atan2(0, -0.0) = pi); about a
    third of XLA's float64 atan2 on CPU."""
    ab = jnp.abs(b)
    steep = a > ab
    num, den = jnp.where(steep, ab, a), jnp.where(steep, a, ab)
    t = num / jnp.where(den > 0, den, 1.0)
    reduced = t > _TAN_PI_8
    x = jnp.where(reduced, (t - 1.0) / (t + 1.0), t)
    u = x * x
    series = _ATAN_COEFFICIENTS[-1]
    for c in _ATAN_COEFFICIENTS[-2::-1]:
        series = series * u + c
    angle = x * series + jnp.where(reduced, 0.25 * jnp.pi, 0.0)
    angle = jnp.where(steep, 0.5 * jnp.pi - angle, angle)
    return jnp.where(jnp.signbit(b), jnp.pi - angle, angle)


class LawConstants(NamedTuple):
    """The damping-only quantities of `locate` for one damping ratio D (``law_constants``)."""

    damping: jnp.ndarray
    wd: jnp.ndarray  # sqrt(1 - D^2)
    positive: jnp.ndarray  # D > 0
    u1: jnp.ndarray  # end of piece 1 on the y axis
    u1_plus_c: jnp.ndarray  # u1 + (1 + F2) / (1 - F2) (piece_index)
    grow_scale: jnp.ndarray  # D pi / wd (1 at D = 0; piece_index)
    decay: jnp.ndarray  # pi D / wd = -log F2 (piece_map)
    one_plus_f: jnp.ndarray  # 1 + F2
    ratio_scale: jnp.ndarray  # 1 - F2 (1 at D = 0; piece_map)
    spiral_rate: jnp.ndarray  # D / wd (the spiral's decay per radian)


def law_constants(damping) -> LawConstants:
    """``LawConstants`` of D, with `piece_index` and `piece_map`'s own expressions."""
    damping = jnp.asarray(damping)
    wd, h = _half_period(damping)
    f = f2(damping)
    u1 = (1.0 + f) / f
    positive = damping > 0
    c = (1.0 + f) / jnp.where(positive, -jnp.expm1(-damping * h), 1.0)
    decay = jnp.pi * damping / jnp.sqrt(1.0 - damping * damping)
    return LawConstants(
        damping,
        wd,
        positive,
        u1,
        u1 + c,
        jnp.where(positive, damping * h, 1.0),
        decay,
        1.0 + f,
        jnp.where(positive, -jnp.expm1(-decay), 1.0),
        damping / wd,
    )


class SignedPiece(NamedTuple):
    """``brake_sign``'s input and where it found the state: reflection sign, piece index k and
    the piece's map (a_k, b_k) (``piece_map``)."""

    bang: jnp.ndarray
    sign: jnp.ndarray
    k: jnp.ndarray
    a: jnp.ndarray
    b: jnp.ndarray


def piece_margin(v, p, law, sign, a, b):
    """The signed margin of `switching_margin` at (v, p), its reflection sign and piece (a, b)
    given, with the angle from `atan2_upper` (as `brake_sign`)."""
    y0 = v - 2.0 * law.damping * p
    y1, p1 = (sign * y0 - b) / a, sign * p / a
    z2 = -((y1 - 1.0) + law.damping * p1) / law.wd
    # theta - pi/2 of `spiral_coordinates` for p1 <= 0 (theta in [pi/2, 3pi/2])
    angle = atan2_upper(jnp.abs(p1), z2)
    r_curve = jnp.exp(law.spiral_rate * angle) / law.wd
    return jnp.where(p1 > 0.0, p1 + 1.0, r_curve - jnp.hypot(p1, z2))


def _piece_bang(v, p, law, sign, a, b):
    """The law's input at (v, p), the state's reflection sign and piece (a, b) given."""
    margin = piece_margin(v, p, law, sign, a, b)
    bang = jnp.where(margin == 0, jnp.sign(v - 2.0 * law.damping * p), -sign * jnp.sign(margin))
    return jnp.where((v == 0) & (p == 0), 0.0, bang)


def locate_piece(v, p, law: LawConstants):
    """(sign, k, a, b): the reflection sign of (v, p), its piece k and the piece's map (a_k, b_k)
    (`locate`'s expressions)."""
    y0 = v - 2.0 * law.damping * p
    sign = jnp.where(y0 >= 0.0, 1.0, -1.0)
    y = sign * y0
    grow = jnp.log1p((y - law.u1) / law.u1_plus_c) / law.grow_scale
    k = jnp.where(law.positive, jnp.floor(grow) + 2.0, jnp.floor(y / 2.0) + 1.0)
    k = jnp.maximum(k, 1.0)
    a = jnp.exp((k - 1.0) * law.decay)
    ratio = jnp.expm1((k - 1.0) * law.decay) / law.ratio_scale
    b = jnp.where(law.positive, law.one_plus_f * ratio, 2.0 * (k - 1.0))
    return sign, k, a, b


def brake_sign_located(v, p, law: LawConstants) -> SignedPiece:
    """``brake_sign`` with the reflection sign and piece it used (`locate`'s expressions)."""
    sign, k, a, b = locate_piece(v, p, law)
    return SignedPiece(_piece_bang(v, p, law, sign, a, b), sign, k, a, b)


def brake_sign(v, p, law: LawConstants):
    """``brake_feedback(v, p, inf, D)`` (band 0) with the constants of D precomputed: -1 above
    S_b, +1 below, the curve's input on it, 0 at the origin. Same as `locate` + the law, but the
    margin is only signed and the angle comes from `atan2_upper` (see above)."""
    return brake_sign_located(v, p, law).bang


def brake_sign_in_piece(v, p, law: LawConstants, sign, a, b):
    """``brake_sign`` for a state known to lie in the piece (a, b) of the half `sign` (no piece
    search: about half the cost). A caller that knows the piece of a point between two located
    ones uses it: y = v - 2Dp is monotone along a segment and the pieces are at least 2 wide."""
    return _piece_bang(v, p, law, sign, a, b)
