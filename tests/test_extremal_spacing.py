"""How the bang family spreads its first switches (`extremals.first_switch_quantile`) and
where the time levels stop and how they are placed (`extremals._levels`, `level_times`; the
placement against a direct loop).

The spacing is checked against rollouts by scipy's DOP853 of eq. (8) run backward in time,
not against the module's own flow: neighbouring extremals at the quantiles of the graded
spread are never further apart than those of an even spread, and at high damping they are
all about equally far apart (the even spread leaves its widest gaps at the smallest tau0)."""

from types import SimpleNamespace

import jax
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
    assert float(ex._last_time(SimpleNamespace(t0=t0), 79.0)) == 24.5
    assert float(ex._last_time(SimpleNamespace(t0=t0[:2] * 10.0), 79.0)) == 79.0


def _level_times_reference(growth, t_coarse, n_levels, share):
    """The same placement, written directly: level k sits where the cumulative weight
    (growth share + even share, linear within each coarse interval) reaches k / (n - 1)."""
    growth = np.asarray(growth, float)
    n_c = growth.size
    frac = growth / growth.sum() if growth.sum() > 0 else np.full(n_c, 1.0 / n_c)
    weight = (1.0 - share) * frac + share / n_c
    out = []
    for k in range(n_levels):
        target, acc = k / (n_levels - 1), 0.0
        for i in range(n_c):
            if acc + weight[i] >= target - 1e-15 or i == n_c - 1:
                f = 0.0 if weight[i] == 0 else min(max((target - acc) / weight[i], 0.0), 1.0)
                out.append(t_coarse[i] + f * (t_coarse[i + 1] - t_coarse[i]))
                break
            acc += weight[i]
    return np.array(out)


@settings(max_examples=40, deadline=None)
@given(
    growth=st.lists(st.floats(0.0, 10.0), min_size=2, max_size=12),
    span=st.floats(0.01, 100.0),
    n_levels=st.integers(2, 64),
    share=st.sampled_from([0.1, 0.25, 0.5, 1.0]),  # > 0: no flat stretch, one answer
)
def test_level_times_follow_the_growth(growth, span, n_levels, share):
    """`level_times` against a direct loop: from 0 to the span, non-decreasing, dense where
    the sets grow, even in time where nothing grows (or with share 1)."""
    t_coarse = np.linspace(0.0, span, len(growth) + 1)
    got = np.asarray(ex.level_times(np.asarray(growth), t_coarse, n_levels, share))
    want = _level_times_reference(growth, t_coarse, n_levels, share)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * span)
    assert got[0] == 0.0 and abs(got[-1] - span) <= 1e-12 * span
    assert np.all(np.diff(got) >= -1e-12 * span)
    if share == 1.0 or sum(growth) == 0.0:
        np.testing.assert_allclose(got, np.linspace(0.0, span, n_levels), atol=1e-9 * span)


def test_levels_are_dense_where_the_sets_grow():
    """R at sqrt_esl = 0.05, D = 0.9 is traced within a few time units of a span of ~60: the
    first level after 0 comes far sooner than an even step (which put the cells next to the
    origin, times 0.01-0.06 by the exact solver, at the first level: 0.24)."""
    import jax.numpy as jnp

    from reachset.rollouts import default_extent, default_horizon

    a, d = 0.05, 0.9
    hz = float(default_horizon(a, d))
    hw = jnp.asarray(default_extent(a, d))
    sizes = ex.leave_sizes(a, (256, 32, 24))
    n_pieces = ex.pieces_needed(a, d, hz)

    @jax.jit  # one compile, not thousands of eager dispatches (40 s -> a few)
    def traced(a, d, hz, hw):
        pieces = ex.extremal_pieces(a, d, 1.0, hz, sizes, n_pieces)
        return ex._levels(pieces, 1.0, a, d, hz, hw, 256), ex._last_time(pieces, hz)

    levels, last = traced(a, d, hz, hw)
    levels = np.asarray(levels)
    even = float(last) / 255
    assert levels[1] < 0.25 * even, (levels[1], even)
    assert np.all(np.diff(levels) > 0.0)
