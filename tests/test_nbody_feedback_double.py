"""TEST DOUBLE for the 1-DOF braking feedback, valid ONLY for D = 0 without deflection limit.

The product law is ``reachset.feedback.brake_feedback(v, p, sqrt_esl, damping)`` (written in
another issue). Until it exists, the n-DOF tests inject this double: the classic time-optimal
bang-bang law of the undamped oscillator. It is not the product and must not be used as one.
Every result obtained with it says so.

Derivation (normalized, D = 0): v' = p, p' = s - v, i.e. x'' + x = s with x = v. Under constant
s the state turns clockwise on circles around (s, 0), one turn per 2 pi. The arcs that reach the
origin are the lower unit semicircle around (+1, 0) (s = +1, v in [0, 2]) and the upper one
around (-1, 0) (s = -1, v in [-2, 0]). Running time backwards, each half turn (pi) maps one arc
of the switching curve to the next: the curve is the union of the lower unit semicircles centred
at (2k + 1, 0), v > 0, and the upper ones centred at -(2k + 1), v < 0, k = 0, 1, ...
Above it s = -1, below it s = +1 (Sec. III-B: "above the switching manifold u = -u_max"); on it,
s = sign(v) (the final arc, or the switch onto the next arc).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest


def switching_curve_d0(v):
    """p on the D = 0 switching curve at link velocity v (normalized)."""
    a = jnp.abs(v)
    centre = 2.0 * jnp.floor(a / 2.0) + 1.0
    height = jnp.sqrt(jnp.clip(1.0 - (a - centre) ** 2, 0.0, None))
    return -jnp.sign(v) * height


def bang_bang_brake_d0(v, p, sqrt_esl, damping):
    """TEST DOUBLE: time-optimal braking feedback for D = 0 and sqrt_esl = inf only.

    The arguments sqrt_esl and damping are accepted for the product's signature and ignored.
    """
    del sqrt_esl, damping
    sigma = p - switching_curve_d0(v)
    return jnp.where(sigma > 0, -1.0, jnp.where(sigma < 0, 1.0, jnp.sign(v)))


def min_time_support_d0(v, p, alphas=4096):
    """Independent minimum braking time (normalized, D = 0, no deflection limit) from the
    support function of the brakable-in-tau set, h(alpha) = int_0^tau |sin(t - alpha)| dt
    (no switching curve involved): the least tau with z . d(alpha) <= h(alpha) for all alpha."""
    z = np.array([v, p])
    al = np.linspace(0.0, 2.0 * np.pi, alphas, endpoint=False)
    d = np.stack([np.cos(al), np.sin(al)], axis=1)

    def prim(x):  # int_0^x |sin u| du for any real x (odd)
        m = np.floor(np.abs(x) / np.pi)
        return np.sign(x) * (2.0 * m + 1.0 - np.cos(np.abs(x) - m * np.pi))

    def inside(tau):
        return np.all(d @ z <= prim(tau - al) - prim(-al) + 1e-12)

    lo, hi = 0.0, np.pi * (np.hypot(v, p) / 2.0 + 2.0)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if inside(mid) else (mid, hi)
    return hi


def simulate_double_d0(v, p, h=1e-3, t_max=None, tol=1e-3):
    """Time for the double's closed loop to reach |(v, p)| <= tol, exact arcs of step h."""
    law = jax.jit(bang_bang_brake_d0)
    t_max = t_max or np.pi * (np.hypot(v, p) / 2.0 + 3.0)
    c, s_ = math.cos(h), math.sin(h)
    x = np.array([v, p], float)
    for k in range(int(t_max / h)):
        if np.hypot(*x) <= tol:
            return k * h
        u = float(law(x[0], x[1], np.inf, 0.0))
        w = x[0] - u
        x = np.array([c * w + s_ * x[1] + u, -s_ * w + c * x[1]])
    return np.inf


CASES = [
    (0.5, 0.3),
    (-1.2, 0.4),
    (2.5, -0.7),
    (-3.3, -2.0),
    (0.1, -1.5),
    (4.0, 3.0),
    (-0.7, 1.8),
    (1.5, -0.9),
]


@pytest.mark.parametrize("v, p", CASES)
def test_double_reaches_origin_in_minimum_time(v, p):
    """DOUBLE self-check: its closed loop reaches the origin at the support-function min time."""
    t_sim = simulate_double_d0(v, p, h=5e-4, tol=2e-3)
    t_ref = min_time_support_d0(v, p)
    assert abs(t_sim - t_ref) < 5e-3, (t_sim, t_ref)


def test_final_arcs_reach_origin():
    """On the switching curve near the origin the law keeps its sign until the origin."""
    for v in [0.3, 1.0, 1.9, -0.3, -1.0, -1.9]:
        p = float(switching_curve_d0(v))
        s = float(bang_bang_brake_d0(v, p, jnp.inf, 0.0))
        assert s == math.copysign(1.0, v)
        # exact arc under s: (v - s, p) turns on a unit circle through the origin
        assert abs((v - s) ** 2 + p**2 - 1.0) < 1e-12


def test_double_against_lp_reference():
    """DOUBLE vs the independent LP minimum time of tests/reference/lp.py (exact ZOH)."""
    from tests.reference.lp import min_time_brake

    for v, p in [(1.2, -0.4), (-2.5, 1.0)]:
        t_lp = min_time_brake([v, p], 1e6, 0.0, 0.02, 20.0)
        assert abs(t_lp - min_time_support_d0(v, p)) <= 0.03


def test_product_law_equals_double_at_d0():
    """The product law reachset.feedback.brake_feedback (band = 0) and this double give the same
    input on 2e5 random states at D = 0 without deflection limit, so results obtained with the
    double carry over to the product for the experiment's case."""
    from reachset.feedback import brake_feedback

    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.uniform(-7.0, 7.0, size=(200_000, 2)))
    product = jax.vmap(lambda v, p: brake_feedback(v, p, jnp.inf, 0.0))(x[:, 0], x[:, 1])
    double = jax.vmap(lambda v, p: bang_bang_brake_d0(v, p, jnp.inf, 0.0))(x[:, 0], x[:, 1])
    assert np.array_equal(np.asarray(product), np.asarray(double))
