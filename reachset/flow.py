"""Exact flow of eq. (8) under a constant input, and its event times.

In normalized form (docs/theory.md, "Normalization") with constant s, the offset w = v - s and
the deflection p obey w' = -2D w + p, p' = -w. Both w and p (and every linear combination,
e.g. v') therefore solve the damped oscillator y'' + 2D y' + y = 0, whose solution is

    y(t) = exp(-D t) (y0 cos(wd t) + (y0' + D y0) / wd sin(wd t)),   wd = sqrt(1 - D^2)   (17)

(the paper prints eq. (17) with cos twice; one term is a sine). Its zeros are pi / wd apart.
Every set boundary, switching curve and trajectory in the package is built from these bricks.

All functions are written for one example and are jit- and vmap-able; negative t runs the flow
backward in time. An event that never happens is reported as t = +inf.
"""

import jax.numpy as jnp

from reachset import roots

_BISECTION_STEPS = 8  # bracket <= pi/wd shrinks to pi/(256 wd) before Newton takes over
_NEWTON_STEPS = 12  # quadratic from there; linear (halving) only at an exact tangency
_TANGENCY_RTOL = 1e-13  # relative to the signal's size: a few hundred ulps


def _wd(damping):
    return jnp.sqrt(1.0 - damping * damping)


def _sin_cos(x, fast: bool):
    """(sin x, cos x): XLA's (scalar libm calls on CPU) or, with fast, the vectorizable
    `time_optimal.fast_math.sincos` (within 2 ulp; for the solver's inner loops)."""
    if fast:
        from reachset.time_optimal.fast_math import sincos

        return sincos(x)
    return jnp.sin(x), jnp.cos(x)


def _atan2(y, x, fast: bool):
    if fast:
        from reachset.time_optimal.fast_math import atan2

        return atan2(y, x)
    return jnp.arctan2(y, x)


def oscillator(y0, dy0, t, damping, fast: bool = False):
    """y(t) for y'' + 2D y' + y = 0 with y(0) = y0, y'(0) = dy0 (eq. 17, corrected).

    fast: sin and cos without libm (`_sin_cos`); every function below takes it too."""
    wd = _wd(damping)
    sn, cs = _sin_cos(wd * t, fast)
    sinc = sn / wd  # well defined for every D < 1, = t at wd -> 0
    return jnp.exp(-damping * t) * (y0 * cs + (dy0 + damping * y0) * sinc)


def _derivative_initial(y0, dy0, damping):
    """(y'(0), y''(0)): the derivative y' solves the same oscillator."""
    return dy0, -2.0 * damping * dy0 - y0


def flow(v, p, s, t, damping, fast: bool = False):
    """State (v, p) after time t under constant input s: exact solution of eq. (8).

    Args:
        v, p: normalized link velocity and deflection at t = 0.
        s: normalized motor velocity, held constant.
        t: normalized duration (may be negative: backward in time).
        damping: D in [0, 1).
    Returns:
        (v(t), p(t)).
    """
    w0 = v - s
    p_t = oscillator(p, -w0, t, damping, fast)
    w_t = oscillator(w0, -2.0 * damping * w0 + p, t, damping, fast)
    return w_t + s, p_t


def first_zero(y0, dy0, damping, fast: bool = False):
    """First t > 0 with y(t) = 0, in closed form (zeros are pi/wd apart); +inf if y == 0.

    If y(0) = 0 the answer is the next zero, pi / wd.
    """
    wd = _wd(damping)
    b = (dy0 + damping * y0) / wd
    psi = _atan2(b, y0, fast)  # y = R e^{-Dt} cos(wd t - psi)
    phase = jnp.mod(psi + 0.5 * jnp.pi, jnp.pi)
    phase = jnp.where(phase <= 0.0, jnp.pi, phase)
    trivial = (y0 == 0.0) & (dy0 == 0.0)
    return jnp.where(trivial, jnp.inf, phase / wd)


def first_crossing(y0, dy0, level, damping, fast: bool = False):
    """First t > 0 with y(t) = level, for y'' + 2D y' + y = 0; +inf if it never happens.

    y is monotone between consecutive extrema, which are pi/wd apart. The first monotone piece
    runs from 0 to the first extremum t1, the second from t1 to t1 + pi/wd, and (because the
    extrema decay, or stay equal at D = 0) the value ranges of all later pieces are nested in
    that of the second. So a crossing exists iff it is bracketed in one of the first two pieces;
    it is then found by safeguarded Newton on the bracket (bisection whenever Newton would leave
    it), which is robust at tangency (a level equal to an extremum is found at the extremum) and
    for any horizon. A crossing exactly at t = 0 does
    not count, and a constant y never crosses.
    """
    wd = _wd(damping)
    t1 = first_zero(*_derivative_initial(y0, dy0, damping), damping, fast)
    t1 = jnp.where(jnp.isfinite(t1), t1, 0.0)
    t2 = t1 + jnp.pi / wd
    g0 = y0 - level
    # An extremum within rounding of the level is a tangency and counts as reaching it.
    tol = _TANGENCY_RTOL * (jnp.abs(y0) + jnp.abs(dy0) + jnp.abs(level))
    snap = lambda g: jnp.where(jnp.abs(g) <= tol, 0.0, g)  # noqa: E731
    g1 = snap(oscillator(y0, dy0, t1, damping, fast) - level)
    g2 = snap(oscillator(y0, dy0, t2, damping, fast) - level)
    in_first = (g0 != 0.0) & (g0 * g1 <= 0.0)
    in_second = g1 * g2 <= 0.0
    lo = jnp.where(in_first, 0.0, t1)
    hi = jnp.where(in_first, t1, t2)
    g_lo = jnp.where(in_first, g0, g1)
    dy_0, ddy_0 = _derivative_initial(y0, dy0, damping)

    def root_above(t):
        return (oscillator(y0, dy0, t, damping, fast) - level) * g_lo > 0.0

    def newton(t):
        # y is monotone on the bracket: Newton converges quadratically from inside it; a step
        # that would leave the bracket is replaced by bisection (rtsafe).
        g = oscillator(y0, dy0, t, damping, fast) - level
        dg = oscillator(dy_0, ddy_0, t, damping, fast)
        same = g * g_lo > 0.0
        step = t - g / jnp.where(dg == 0.0, 1.0, dg)
        return same, ~same, step, dg != 0.0  # a converged step may sit on a or b

    lo, hi = roots.bisect(root_above, lo, hi, _BISECTION_STEPS)
    _, _, root = roots.safeguarded_newton(newton, lo, hi, 0.5 * (lo + hi), _NEWTON_STEPS)
    constant = (y0 == 0.0) & (dy0 == 0.0)
    found = (in_first | in_second) & ~constant
    return jnp.where(found, root, jnp.inf)


def time_to_zero_deflection(v, p, s, damping, fast: bool = False):
    """First t > 0 at which p = 0 under constant s, in closed form; +inf if p stays 0."""
    return first_zero(p, s - v, damping, fast)


def time_to_deflection(v, p, s, level, damping, fast: bool = False):
    """First t > 0 at which p reaches `level` under constant s; +inf if never."""
    return first_crossing(p, s - v, level, damping, fast)


def time_to_velocity(v, p, s, level, damping):
    """First t > 0 at which v reaches `level` under constant s; +inf if never.

    Under constant s, v - s decays to 0, so levels beyond the first two extrema are never hit.
    """
    w0 = v - s
    return first_crossing(w0, -2.0 * damping * w0 + p, level - s, damping)


def time_to_velocity_extremum(v, p, s, damping):
    """First t > 0 at which v has an extremum (v' = 0) under constant s; +inf if v is constant.

    If v' = 0 already at t = 0, the next extremum (pi/wd later) is returned.
    """
    w0 = v - s
    dw0 = -2.0 * damping * w0 + p
    return first_zero(dw0, -2.0 * damping * dw0 - w0, damping)


def time_to_deflection_extremum(v, p, s, damping, fast: bool = False):
    """First t > 0 at which p has an extremum (p' = s - v = 0) under constant s; +inf if p is
    constant. Closed form; used where a level is met tangentially (ill-conditioned by bisection)."""
    w0 = v - s
    return first_zero(-w0, 2.0 * damping * w0 - p, damping, fast)
