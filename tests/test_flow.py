"""Exact flow and event times against scipy solve_ivp (DOP853), an independent integrator."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reachset import flow, time_to_deflection, time_to_velocity, time_to_velocity_extremum
from tests.reference import ode
from tests.tiers import slow, tiered

DAMPINGS = [0.0, 0.02, 0.3, 0.71, 0.95, 0.99]
# the event checks (scipy's event location, seconds each) in the default suite: D close to 1;
# every damping in the slow suite
EVENT_DAMPINGS = [0.95]


def _random_cases(seed, n):
    rng = np.random.default_rng(seed)
    return [
        (
            rng.uniform(-3, 3),
            rng.uniform(-2, 2),
            rng.choice([-1.0, 1.0, rng.uniform(-1, 1)]),
            rng.uniform(-4, 12),
        )
        for _ in range(n)
    ]


@pytest.mark.parametrize("damping", DAMPINGS)
def test_flow_matches_solve_ivp(damping):
    for v, p, s, t in _random_cases(int(damping * 1000), 8):
        got = np.array(flow(v, p, s, t, damping))
        ref = ode.integrate([v, p], s, t, damping)
        scale = max(1.0, np.abs(ref).max())
        assert np.allclose(got, ref, rtol=0, atol=1e-9 * scale), (v, p, s, t, got, ref)


def test_flow_long_horizon_stays_finite_and_exact():
    for damping in [0.0, 0.5, 0.99]:
        v, p = np.array(flow(0.4, -0.3, 1.0, 400.0, damping))
        assert np.isfinite(v) and np.isfinite(p)
        ref = ode.integrate([0.4, -0.3], 1.0, 400.0, damping)
        assert np.allclose([v, p], ref, atol=1e-8)


def test_flow_vmap_equals_loop():
    cases = np.array(_random_cases(7, 50))
    d = np.linspace(0, 0.99, 50)
    batched = jax.jit(jax.vmap(flow))(*cases.T, d)
    looped = [flow(*c, di) for c, di in zip(cases, d, strict=False)]
    np.testing.assert_allclose(np.stack(batched, 1), np.array(looped), rtol=1e-13, atol=1e-14)


def test_flow_backward_inverts_forward():
    x = flow(0.2, 0.1, -1.0, 3.3, 0.4)
    back = flow(*x, -1.0, -3.3, 0.4)
    np.testing.assert_allclose(back, [0.2, 0.1], atol=1e-13)


@pytest.mark.parametrize("damping", tiered(DAMPINGS, EVENT_DAMPINGS))
def test_time_to_deflection_matches_events(damping):
    rng = np.random.default_rng(11 + int(100 * damping))
    for _ in range(10):
        v, p = rng.uniform(-2, 2), rng.uniform(-1, 1)
        s = rng.choice([-1.0, 1.0])
        level = rng.uniform(-2, 2)
        got = float(time_to_deflection(v, p, s, level, damping))
        horizon = 3 * np.pi / np.sqrt(1 - damping**2)
        ref = ode.first_event([v, p], s, damping, lambda x: x[1] - level, horizon)  # noqa: B023 (called before the loop moves on)
        if np.isinf(ref):
            assert np.isinf(got), (v, p, s, level, got)
        else:
            assert got == pytest.approx(ref, abs=1e-8), (v, p, s, level)


@pytest.mark.parametrize("damping", tiered(DAMPINGS, EVENT_DAMPINGS))
def test_time_to_velocity_matches_events(damping):
    rng = np.random.default_rng(23 + int(100 * damping))
    for _ in range(10):
        v, p = rng.uniform(-2, 2), rng.uniform(-1, 1)
        s = rng.choice([-1.0, 1.0])
        level = rng.uniform(-2, 2)
        got = float(time_to_velocity(v, p, s, level, damping))
        horizon = 3 * np.pi / np.sqrt(1 - damping**2)
        ref = ode.first_event([v, p], s, damping, lambda x: x[0] - level, horizon)  # noqa: B023 (called before the loop moves on)
        if np.isinf(ref):
            assert np.isinf(got), (v, p, s, level, got)
        else:
            assert got == pytest.approx(ref, abs=1e-8), (v, p, s, level)


@pytest.mark.parametrize("damping", tiered(DAMPINGS, EVENT_DAMPINGS))
def test_time_to_velocity_extremum_matches_events(damping):
    rng = np.random.default_rng(5)
    for _ in range(6):
        v, p, s = rng.uniform(-2, 2), rng.uniform(-1, 1), rng.choice([-1.0, 1.0])
        got = float(time_to_velocity_extremum(v, p, s, damping))
        ref = ode.first_event(
            [v, p],
            s,
            damping,
            lambda x: 2 * damping * (s - x[0]) + x[1],  # noqa: B023
            10 * np.pi,
        )
        assert got == pytest.approx(ref, abs=1e-8)


def test_tangent_level_is_found_at_the_extremum():
    # From the charged state (1, A) under s = +1, v peaks at 1 + A F3 (eq. 22); asking for that
    # level is a tangency that sign-change event detection cannot see.
    for damping in [0.0, 0.2, 0.9]:
        a = 0.7
        t_ext = float(time_to_velocity_extremum(1.0, a, 1.0, damping))
        v_peak = float(flow(1.0, a, 1.0, t_ext, damping)[0])
        t_hit = float(time_to_velocity(1.0, a, 1.0, v_peak, damping))
        assert t_hit == pytest.approx(t_ext, abs=1e-6)
        assert np.isinf(float(time_to_velocity(1.0, a, 1.0, v_peak + 1e-6, damping)))


def test_never_events_are_inf():
    # Starting at the peak of p, a damped oscillation never returns to that level.
    assert np.isinf(float(time_to_deflection(1.0, 0.5, 1.0, 0.5, 0.1)))
    # At equilibrium nothing moves.
    assert np.isinf(float(time_to_deflection(1.0, 0.0, 1.0, 0.3, 0.3)))
    assert np.isinf(float(time_to_velocity_extremum(1.0, 0.0, 1.0, 0.3)))
    # Undamped: the same level recurs, one period later.
    t = float(time_to_deflection(1.0, 0.5, 1.0, 0.5, 0.0))
    assert t == pytest.approx(2 * np.pi)


@slow  # compiles every event function apart (~20 s cold); the rasters run them jitted and vmapped
def test_events_are_jittable_and_vmappable():
    rng = np.random.default_rng(3)
    args = rng.uniform(-1, 1, size=(5, 32))
    args[2] = np.sign(args[2])
    args[4] = np.abs(args[4]) * 0.99
    batched = jax.jit(jax.vmap(time_to_deflection))(*map(jnp.asarray, args))
    looped = [time_to_deflection(*a) for a in args.T]
    np.testing.assert_allclose(np.asarray(batched), np.array(looped), rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("damping", tiered(DAMPINGS, EVENT_DAMPINGS))
def test_time_to_deflection_extremum_matches_events(damping):
    from reachset.flow import time_to_deflection_extremum

    rng = np.random.default_rng(9)
    for _ in range(6):
        v, p, s = rng.uniform(-2, 2), rng.uniform(-1, 1), rng.choice([-1.0, 1.0])
        got = float(time_to_deflection_extremum(v, p, s, damping))
        ref = ode.first_event([v, p], s, damping, lambda x: s - x[0], 10 * np.pi)  # noqa: B023 (called before the loop moves on)
        # The reference locates a zero of a signal decaying like exp(-D t) with absolute
        # tolerance ~1e-13, so its time error grows like 1e-13 / slope ~ 1e-12 exp(D t).
        assert got == pytest.approx(ref, abs=1e-8 + 1e-12 * np.exp(damping * ref))
