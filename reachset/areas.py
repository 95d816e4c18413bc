"""Areas of the reachable set R and the brakable set B (normalized units), from the exact arcs.

Both sets are convex and point-symmetric, and bounded by a right-hand boundary made of two
constant-input arcs plus its point reflection, closed by the edges p = +-A (`reachset.sets`:
the boundary construction of Sec. III-A-2c for R and of Sec. III-B-1 for B). By Green's theorem

    area = 1/2 * (closed integral of v dp - p dv).

The integrand is invariant under the point reflection, so the mirrored half contributes as much
as the right half. Along an arc of constant input s the state is the exact flow of eq. (8), so
v dp - p dv = (v p' - p v') dt with v' = 2D (s - v) + p and p' = s - v: a sum of exponentially
weighted sines and cosines (eq. 17), integrated in closed form (`_arc_integral`; the tests check
it against Gauss-Legendre quadrature of the same integrand and against polygon areas). The
closing edge on p = p_c from the corner (v_c, p_c) to the mirrored start (-v_0, -p_0)
(p_0 = -p_c) adds -p_c (-v_0 - v_c).

B is the mirror p -> -p of the deflection-bounded construction run with damping -D (time
reversal, `reachset.sets.brakable_right`), and a mirror keeps areas.

Written for one joint; jit- and vmap-able. Physical area [rad^2 / s]: multiply by u_max^2 / omega
(qdot = u_max v, phi = u_max p / omega).
"""

import jax.numpy as jnp

from reachset.flow import flow
from reachset.sets import Arcs, deflection_bounded_arcs, reachable_arcs


def _coefficients(y0, dy0, damping):
    """(a, b) with y(t) = exp(-D t) (a cos(wd t) + b sin(wd t)) (eq. 17, corrected)."""
    wd = jnp.sqrt(1.0 - damping * damping)
    return y0, (dy0 + damping * y0) / wd


def _arc_integral(v0, p0, s, duration, damping):
    """Integral of v dp - p dv along the flow of constant input s for `duration`, in closed form.

    With w = v - s: v p' - p v' = -w^2 - s w + 2D w p - p^2. Both w and p are
    exp(-D t) (a cos + b sin)(wd t), so the quadratic terms are exp(-2D t) times constants,
    cos(2 wd t) and sin(2 wd t), and the linear term exp(-D t) cos and sin: all integrate exactly.
    """
    d, t = damping, duration
    wd = jnp.sqrt(1.0 - d * d)
    w0 = v0 - s
    aw, bw = _coefficients(w0, -2.0 * d * w0 + p0, d)
    ap, bp = _coefficients(p0, -w0, d)
    a_q = -aw * aw + 2.0 * d * aw * ap - ap * ap  # cos^2 coefficient of the quadratic part
    b_q = -2.0 * aw * bw + 2.0 * d * (aw * bp + bw * ap) - 2.0 * ap * bp  # sin cos
    c_q = -bw * bw + 2.0 * d * bw * bp - bp * bp  # sin^2
    # int exp(-2Dt) = t (1 - exp(-x)) / x, x = 2 D t; its Taylor series where x is small (to
    # x^3: the rest is below 1e-18 for |x| < 1e-4), so that D = 0 keeps its derivative -t^2
    x = 2.0 * d * t
    small = jnp.abs(x) < 1e-4
    x_safe = jnp.where(small, 1.0, x)
    i0 = jnp.where(small, t * (1.0 - x / 2.0 + x * x / 6.0 - x * x * x / 24.0),
                   -jnp.expm1(-x_safe) / x_safe * t)  # fmt: skip
    lam = -d + 1j * wd  # |lam| = 1: never zero
    i2 = (jnp.exp(2.0 * lam * t) - 1.0) / (2.0 * lam)  # int exp(-2Dt) (cos + i sin)(2 wd t)
    i1 = (jnp.exp(lam * t) - 1.0) / lam  # int exp(-Dt) (cos + i sin)(wd t)
    quadratic = 0.5 * (a_q + c_q) * i0 + 0.5 * (a_q - c_q) * i2.real + 0.5 * b_q * i2.imag
    return quadratic - s * (aw * i1.real + bw * i1.imag)


def arcs_area(arcs: Arcs):
    """Area of the convex, point-symmetric set whose right boundary is `arcs` (Green's theorem).

    The boundary runs clockwise, so the signed integral is negated."""
    v0, p0 = arcs.start[0], arcs.start[1]
    first = _arc_integral(v0, p0, arcs.s1, arcs.t1, arcs.damping)
    v1, p1 = flow(v0, p0, arcs.s1, arcs.t1, arcs.damping)
    second = _arc_integral(v1, p1, -arcs.s1, arcs.t2, arcs.damping)
    vc, pc = flow(v1, p1, -arcs.s1, arcs.t2, arcs.damping)
    edge = -pc * (-v0 - vc)
    return -(first + second + edge)  # 1/2 * (twice the half boundary), clockwise -> negative


def reachable_area(sqrt_esl, damping):
    """Area of R in the normalized (v, p) plane."""
    return arcs_area(reachable_arcs(sqrt_esl, damping))


def brakable_area(sqrt_esl, damping):
    """Area of B in the normalized (v, p) plane (mirror image of the construction with -D)."""
    return arcs_area(deflection_bounded_arcs(sqrt_esl, -jnp.asarray(damping, float)))


def physical_area_factor(omega, u_max):
    """Area in (qdot [rad/s], phi [rad]) per unit normalized area: u_max^2 / omega."""
    return u_max * u_max / omega
