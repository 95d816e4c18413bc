"""The n-DOF step's cheaper law (``reachset.switching.brake_sign``, ``atan2_upper``) against
independent references: numpy's arctan2, the switching curve traced by scipy (DOP853) from the
origin, and the law it replaces (``brake_feedback``, itself checked against the LP in
tests/test_braking.py) on hypothesis-generated states over the whole range."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from reachset.feedback import brake_feedback
from reachset.switching import atan2_upper, brake_sign, law_constants, switching_margin
from tests.reference import ode

ATAN2_MAX_ERROR = 2e-15  # rad; measured 8.9e-16 on 1e6 random points (docs/nbody.md)
DAMPINGS = (0.0, 1e-9, 0.043, 0.31, 0.77, 0.999)

_atan2 = jax.jit(atan2_upper)
_fast = jax.jit(lambda v, p, d: brake_sign(v, p, law_constants(d)))
_reference = jax.jit(lambda v, p, d: brake_feedback(v, p, jnp.inf, d))
_margin = jax.jit(switching_margin)

# XLA's CPU backend flushes subnormals to zero (so does every float64 op there), hence none here
magnitudes = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, allow_subnormal=False)


@settings(max_examples=60, deadline=None)
@given(
    hnp.arrays(np.float64, 64, elements=magnitudes), hnp.arrays(np.float64, 64, elements=magnitudes)
)
def test_atan2_upper_matches_numpy(a, b):
    a = np.abs(a)  # the upper half plane, a = 0 included (b = -0.0, 0.0 and both signs)
    err = np.abs(np.asarray(_atan2(a, b)) - np.arctan2(a, b))
    assert err.max() <= ATAN2_MAX_ERROR, (a[err.argmax()], b[err.argmax()], err.max())


def test_atan2_upper_on_every_angle_and_the_axes():
    theta = np.linspace(0.0, np.pi, 200_001)
    for radius in (1e-300, 1e-8, 1.0, 1e8, 1e300):
        a, b = radius * np.sin(theta), radius * np.cos(theta)
        a[-1] = 0.0  # the negative axis exactly: pi
        err = np.abs(np.asarray(_atan2(a, b)) - np.arctan2(a, b))
        assert err.max() <= ATAN2_MAX_ERROR, (radius, theta[err.argmax()], err.max())
    assert float(_atan2(0.0, 0.0)) == 0.0 and float(_atan2(0.0, -0.0)) == np.pi
    assert float(_atan2(0.0, -1.0)) == np.pi


@settings(max_examples=40, deadline=None)
@given(
    hnp.arrays(np.float64, 256, elements=magnitudes),
    hnp.arrays(np.float64, 256, elements=magnitudes),
    st.sampled_from(DAMPINGS) | st.floats(0.0, 0.999),
    st.sampled_from((1.0, 1e-3, 1e3)),
)
def test_brake_sign_is_brake_feedback(v, p, damping, scale):
    """Same input everywhere except where the margin to S_b is at rounding level (none found)."""
    v, p = v * scale, p * scale
    d = np.full_like(v, damping)
    fast, ref = np.asarray(_fast(v, p, d)), np.asarray(_reference(v, p, d))
    differ = fast != ref
    margin = np.abs(np.asarray(_margin(v, p, d)))
    assert np.all(margin[differ] <= 1e-12 * (1.0 + np.abs(v[differ]) + np.abs(p[differ])))


def _curve(damping, pieces=3, n=40):
    """Points of S_b's y >= 0 half from the ODE alone: piece 1 = the origin flown backward under
    s = +1 for tau in (0, pi/wd); piece k+1 = piece k reflected and flown back half a period."""
    h = np.pi / np.sqrt(1.0 - damping**2)
    taus = np.linspace(0.02, 0.98, n) * h
    piece = [ode.integrate(np.zeros(2), 1.0, -t, damping) for t in taus]
    points = list(piece)
    for _ in range(pieces - 1):
        piece = [ode.integrate(-x, 1.0, -h, damping) for x in piece]
        points += piece
    return np.array(points)


def test_brake_sign_on_both_sides_of_the_traced_curve():
    """Just above S_b (p + eps at fixed y = v - 2Dp) the law brakes with -1, just below with +1,
    and the point reflection flips both; the origin gets 0 (D = 0 and D near 1 included)."""
    for damping in (0.0, 0.043, 0.31, 0.77, 0.95):
        pts = _curve(damping, pieces=3 if damping < 0.5 else 1)
        eps = 1e-7 * (1.0 + np.abs(pts).max(axis=1, keepdims=True))
        up = eps * np.array([2.0 * damping, 1.0])  # +eps in p at fixed y
        d = np.full(len(pts), damping)
        for offset, expected in ((up, -1.0), (-up, 1.0)):
            x = pts + offset
            assert np.all(np.asarray(_fast(x[:, 0], x[:, 1], d)) == expected), damping
            assert np.all(np.asarray(_fast(-x[:, 0], -x[:, 1], d)) == -expected), damping
        assert float(_fast(0.0, 0.0, damping)) == 0.0
