"""Eqs. (19)-(28) against brute-force simulation with scipy's DOP853 (tests/reference/ode.py)."""

import numpy as np
import pytest

import reachset as rs
from tests.reference import ode

# Includes D = 0 and values that are not "nice"; (19) needs D > 0.
DAMPINGS = [0.0, 0.013, 0.137, 0.42, 0.777, 0.95]


def _wd(d):
    return np.sqrt(1 - d * d)


@pytest.mark.parametrize("damping", [d for d in DAMPINGS if d >= 0.1])
def test_eq19_limit_cycle_velocity_by_half_period_bang_bang(damping):
    """Switch every pi/wd from the origin until the cycle is periodic; compare the peak v."""
    half = np.pi / _wd(damping)
    x, s, peaks = np.zeros(2), 1.0, []
    for _ in range(400):
        peak, _ = ode.arc_max(x, s, damping, half, key=lambda y: s * y[0])
        peaks.append(peak)
        x = ode.integrate(x, s, half, damping)
        s = -s
        if len(peaks) > 4 and abs(peaks[-1] - peaks[-3]) < 1e-11:
            break
    assert peaks[-1] == pytest.approx(float(rs.qdot_max_limit_cycle(damping)), rel=1e-8)


def test_eq19_diverges_without_damping():
    half = np.pi
    x, s = np.zeros(2), 1.0
    for _ in range(12):
        x = ode.integrate(x, s, half, 0.0)
        s = -s
    # Undamped half-period bang-bang gains 2 u_max per half period: no limit cycle.
    assert abs(x[0]) == pytest.approx(24.0, rel=1e-8)
    assert np.isinf(float(rs.qdot_max_limit_cycle(0.0)))
    assert np.isinf(float(rs.sqrt_esl_r12(0.0)))


@pytest.mark.parametrize("damping", DAMPINGS)
@pytest.mark.parametrize("sqrt_esl", [0.05, 0.61, 3.7])
def test_eq22_eq24_from_the_charged_state(damping, sqrt_esl):
    """From x_ch = (u_max, phi_max) with u = +u_max: peak velocity (22) and its deflection (24)."""
    peak, state = ode.arc_max(
        [1.0, sqrt_esl], 1.0, damping, np.pi / _wd(damping), key=lambda y: y[0]
    )
    assert peak == pytest.approx(float(rs.qdot_max_deflection(sqrt_esl, damping)), rel=1e-9)
    assert state[1] == pytest.approx(
        float(rs.deflection_at_max_velocity(sqrt_esl, damping)), abs=1e-6 * sqrt_esl
    )


@pytest.mark.parametrize("damping", DAMPINGS)
def test_eq27_max_deflection_of_first_forward_arc(damping):
    peak, _ = ode.arc_max([0.0, 0.0], 1.0, damping, np.pi / _wd(damping), key=lambda y: y[1])
    assert peak == pytest.approx(float(rs.sqrt_esl_r23(damping)), rel=1e-9)


@pytest.mark.parametrize("damping", DAMPINGS)
def test_eq28_max_deflection_of_first_backward_arc(damping):
    peak, _ = ode.arc_max(
        [0.0, 0.0], 1.0, damping, -np.pi / _wd(damping), key=lambda y: np.abs(y[1])
    )
    assert peak == pytest.approx(float(rs.sqrt_esl_b12(damping)), rel=1e-9)


def test_f1_is_f3_squared_and_r12_is_where_velocities_meet():
    d = np.linspace(0.01, 0.99, 50)
    np.testing.assert_allclose(rs.f1(d), rs.f3(d) ** 2, rtol=1e-12)
    r12 = rs.sqrt_esl_r12(d)
    np.testing.assert_allclose(
        rs.qdot_max_deflection(r12, d), rs.qdot_max_limit_cycle(d), rtol=1e-12
    )


def test_eps_max_is_the_smaller_bound_and_cases_follow_boundaries():
    d = np.array([0.0, 0.2, 0.2, 0.2, 0.6])
    a = np.array([5.0, 0.3, 1.0, 9.0, 0.6])
    eps = np.asarray(rs.eps_max(a, d))
    np.testing.assert_allclose(eps[0], 6.0)  # D = 0: 1 + sqrt(e_SL)
    np.testing.assert_allclose(eps[3], rs.qdot_max_limit_cycle(0.2))
    assert list(np.asarray(rs.reach_case(a, d))) == [2, 3, 2, 1, 2]
    assert list(np.asarray(rs.brake_case(a, d))) == [1, 2, 2, 1, 2]


def test_limits_have_no_nan():
    d = np.concatenate([[0.0, 1e-12, 1e-6], np.linspace(0, 0.999, 200), [1 - 1e-9, 1 - 1e-15]])
    a = np.geomspace(1e-3, 1e3, d.size)
    for fn in (
        rs.f1,
        rs.f2,
        rs.f3,
        rs.qdot_max_limit_cycle,
        rs.sqrt_esl_r12,
        rs.sqrt_esl_r23,
        rs.sqrt_esl_b12,
    ):
        assert not np.any(np.isnan(fn(d))), fn.__name__
    for fn in (rs.eps_max, rs.qdot_max_deflection, rs.deflection_at_max_velocity):
        assert not np.any(np.isnan(fn(a, d))), fn.__name__
    # D -> 1 limits: F3 -> 1/e, F1 -> 1/e^2, F2 -> 0 (critically damped).
    assert float(rs.f3(1 - 1e-12)) == pytest.approx(np.exp(-1), rel=1e-5)
    assert float(rs.f1(1 - 1e-12)) == pytest.approx(np.exp(-2), rel=1e-5)
    # D -> 0: r12 grows without bound, continuously.
    assert float(rs.sqrt_esl_r12(1e-9)) > 1e8
