"""How the bang family spreads its first switches (`extremals.first_switch_quantile`) and
where the time levels stop (`extremals._levels`).

The spacing is checked against rollouts by scipy's DOP853 of eq. (8) run backward in time,
not against the module's own flow: neighbouring extremals at the quantiles of the graded
spread are never further apart than those of an even spread, and at high damping they are
all about equally far apart (the even spread leaves its widest gaps at the smallest tau0)."""

from types import SimpleNamespace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from reachset import extremals as ex

N = 32  # extremals of one input sign
QUANTILES = (np.arange(N) + 0.5) / N


def _backward_state(tau0, t, d, s0=1.0):
    """State at rollout time t of the bang-bang extremal with first switch tau0, then switches
    pi/wd apart, integrated backward in time from rest: x' = -(A x + b s) with
    v' = -2D v + p + 2D s, p' = s - v (eq. 8)."""
    h = np.pi / np.sqrt(1.0 - d * d)

    def rhs(_, x, s):
        v, p = x
        return [2.0 * d * v - p - 2.0 * d * s, v - s]

    x, t_now, s, t_switch = np.zeros(2), 0.0, s0, tau0
    while t_now < t:
        t_next = min(t_switch, t)
        if t_next > t_now:
            sol = solve_ivp(rhs, (t_now, t_next), x, args=(s,), method="DOP853", rtol=1e-11)
            x = sol.y[:, -1]
        t_now, s, t_switch = t_next, -s, t_switch + h
    return x


def _gaps(tau0, t, d):
    states = np.array([_backward_state(tau, t, d) for tau in tau0])
    return np.hypot(*np.diff(states, axis=0).T)


def test_even_spread_forward_and_without_damping():
    h = np.pi / np.sqrt(1.0 - 0.6**2)
    forward = np.asarray(ex.first_switch_quantile(QUANTILES, 0.6, 1.0))
    np.testing.assert_allclose(forward, QUANTILES * h, rtol=1e-15)
    undamped = np.asarray(ex.first_switch_quantile(QUANTILES, 0.0, -1.0))
    np.testing.assert_allclose(undamped, QUANTILES * np.pi, rtol=1e-15)


@settings(max_examples=8, deadline=None)
@given(
    st.floats(0.0, 0.95),
    st.floats(1.05, 1.6),
)
def test_graded_spread_is_never_coarser(d, periods):
    """Backward, at any D and any time past every first switch: the widest gap between
    neighbours is no wider than with tau0 spread evenly, and it is monotone in q on [0, h]."""
    h = np.pi / np.sqrt(1.0 - d * d)
    graded = np.asarray(ex.first_switch_quantile(QUANTILES, d, -1.0))
    assert np.all(np.diff(graded) > 0.0) and 0.0 < graded[0] and graded[-1] < h
    t = periods * h
    assert _gaps(graded, t, d).max() <= _gaps(QUANTILES * h, t, d).max() * (1.0 + 1e-6)


def test_graded_spread_evens_the_gaps_at_high_damping():
    """D = 0.9: the even spread's widest gap is ~60 times its median, the graded one's ~1."""
    d = 0.9
    h = np.pi / np.sqrt(1.0 - d * d)
    graded = _gaps(np.asarray(ex.first_switch_quantile(QUANTILES, d, -1.0)), 1.2 * h, d)
    even = _gaps(QUANTILES * h, 1.2 * h, d)
    assert graded.max() / np.median(graded) < 1.5
    assert even.max() / np.median(even) > 10.0
    assert graded.max() < 0.25 * even.max()


def test_levels_stop_at_the_last_end_of_a_reached_extremal():
    """Extremals whose start was never reached (t0 = inf) do not stretch the levels."""
    t0 = np.array([[0.0, 3.0, 5.0], [0.0, 2.0, 24.5], [np.inf, np.inf, np.inf]])
    levels = np.asarray(ex._levels(SimpleNamespace(t0=t0), 79.0, 8))
    np.testing.assert_allclose(levels, np.linspace(0.0, 24.5, 8))
    capped = np.asarray(ex._levels(SimpleNamespace(t0=t0[:2] * 10.0), 79.0, 8))
    np.testing.assert_allclose(capped, np.linspace(0.0, 79.0, 8))
