"""Unconstrained time-optimal braking and its feedback against the LP minimum time (HiGHS),
replayed with scipy's DOP853, and in a sampled closed loop."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reachset.braking import brake_unconstrained
from reachset.feedback import brake_feedback, sampled_band
from reachset.flow import flow
from reachset.switching import switching_margin
from tests.reference import lp, ode
from tests.tiers import slow, tiered

NO_LIMIT = 1e3  # the LP needs a finite slab; no trajectory here comes near it
DAMPINGS = [0.0, 0.043, 0.31, 0.77, 0.96]


def _states(seed, n, scale):
    return np.random.default_rng(seed).uniform(-scale, scale, size=(n, 2))


def _arcs(sol, damping):
    """[(s, duration)] of a BangBang solution."""
    h = np.pi / np.sqrt(1 - damping**2)
    s, arcs = float(sol.s1), []
    if float(sol.tau1) > 0:
        arcs.append((s, float(sol.tau1)))
        for _ in range(int(sol.n_half)):
            s = -s
            arcs.append((s, h))
        s = -s
    arcs.append((s, float(sol.tau_final)))
    return arcs


# all slow (13 s a damping): the default suite keeps the LP in test_time_optimal.py's
# test_regressions_match_lp and this law's replay in the other tests of this file
@pytest.mark.parametrize("damping", tiered(DAMPINGS, []))
def test_minimum_time_matches_lp_and_replay_lands(damping):
    h = np.pi / np.sqrt(1 - damping**2)
    for x0 in _states(int(1e3 * damping) + 1, 4, 6.0):
        sol = brake_unconstrained(*x0, damping)
        dt = 0.01
        ref = lp.min_time_brake(x0, NO_LIMIT, damping, dt, 60.0)
        t_f = float(sol.t_f)
        # The LP's discrete time is an upper bound within about two steps.
        assert t_f <= ref + 1e-9 and t_f >= ref - 0.01 * ref - 2 * dt, (x0, t_f, ref)
        x = np.array(x0, float)
        arcs = _arcs(sol, damping)
        for s, tau in arcs:
            assert 0.0 <= tau <= h + 1e-12
            x = ode.integrate(x, s, tau, damping)
        assert np.abs(x).max() < 1e-6, (x0, arcs, x)
        # Interior switches are exactly pi/wd apart (eq. 17).
        assert all(abs(tau - h) < 1e-12 for _, tau in arcs[1:-1])


@slow  # an LP per state
def test_first_input_matches_lp_where_the_margin_is_clear():
    """Sign of the synthesized input against the first input of the LP's optimal sequence."""
    damping, dt = 0.31, 0.01
    agree = 0
    for x0 in _states(7, 12, 3.0):
        if abs(float(switching_margin(*x0, damping))) < 0.05:
            continue
        t_min = lp.min_time_brake(x0, NO_LIMIT, damping, dt, 30.0)
        res = lp._solve(NO_LIMIT, damping, dt, int(round(t_min / dt)), x0, [0.0, 0.0])
        s0 = res.x[2 * (int(round(t_min / dt)) + 1)]
        got = float(brake_feedback(*x0, jnp.inf, damping))
        assert got == pytest.approx(np.sign(s0)), (x0, s0)
        agree += 1
    assert agree >= 6


@pytest.mark.parametrize("damping", tiered([0.0, 0.27, 0.9], []))
def test_sampled_closed_loop_reaches_and_stays_in_a_small_ball(damping):
    dt = 0.002
    band = sampled_band(damping, dt)

    @jax.jit
    def rollout(x0):
        def step(x, _):
            s = brake_feedback(x[0], x[1], jnp.inf, damping, band)
            nxt = jnp.stack(flow(x[0], x[1], s, dt, damping))
            return nxt, (nxt, s)

        return jax.lax.scan(step, x0, None, length=int(20.0 / dt))[1]

    radius = 10 * dt * np.sqrt(1 + 4 * damping**2)
    for x0 in _states(3, 5, 3.0):
        xs, us = map(np.asarray, rollout(jnp.asarray(x0)))
        assert np.all(np.abs(us) <= 1.0)
        r = np.linalg.norm(xs, axis=1)
        outside = np.nonzero(r >= radius)[0]
        t_in = (outside[-1] + 1) * dt
        t_f = float(brake_unconstrained(*x0, damping).t_f)
        assert t_in <= t_f + 5 * dt, (x0, t_in, t_f)  # t_f + O(dt), then stays in the ball


def test_feedback_uses_boundary_control_on_the_deflection_limit():
    # On p = -A with the bang input pushing further out, the law holds p (u = qdot).
    a, d = 0.4, 0.2
    assert float(brake_feedback(0.5, -a, a, d)) == pytest.approx(0.5)
    assert float(brake_feedback(-0.3, a, a, d)) == pytest.approx(-0.3)
    assert float(brake_feedback(2.0, -a, a, d)) == pytest.approx(1.0)  # clipped to the motor


@slow  # compiles the batched and the single-state law apart
def test_batched_equals_looped():
    x = _states(11, 16, 4.0)
    d = np.linspace(0, 0.95, 16)
    batched = jax.jit(jax.vmap(brake_unconstrained))(x[:, 0], x[:, 1], d)
    for k in range(16):
        one = brake_unconstrained(x[k, 0], x[k, 1], d[k])
        np.testing.assert_allclose(batched.t_f[k], one.t_f, rtol=1e-12)
        assert float(batched.n_half[k]) == float(one.n_half)
