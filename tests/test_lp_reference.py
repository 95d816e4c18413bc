"""Self-checks of the independent LP reference (tests/reference/lp.py).

These tests use only closed-form facts about the model, never the ``reachset``
package.  Tolerances:

* LP tolerance: HiGHS feasibility/optimality ~1e-7..1e-8 -> identities that hold
  exactly for the discrete problem are checked to 1e-6 (absolute/relative).
* Discretization: the ZOH is exact for piecewise-constant inputs; optimal
  continuous inputs are matched to O(dt) in time (minimum times within 2 steps)
  and the support functions, whose switching errors enter only to second order,
  are checked to 1e-3 relative at dt = 0.01 (observed ~5e-6).
"""

import math

import numpy as np
import pytest

from tests.reference.lp import (
    min_time_brake,
    min_time_reach,
    support_brakable,
    support_reachable,
    zoh,
)

MIRROR_P = np.diag([1.0, -1.0])


def _bang_arc_d0(tau):
    """State at time tau from the origin with s = +1 and D = 0 (circle about (1, 0))."""
    return np.array([1.0 - math.cos(tau), math.sin(tau)])


def test_zoh_closed_form_d0():
    # D = 0: (v, p) rotates clockwise about (s, 0) at unit angular speed (exact, 1e-12).
    dt = 0.37
    ad, bd = zoh(0.0, dt)
    c, s = math.cos(dt), math.sin(dt)
    np.testing.assert_allclose(ad, [[c, s], [-s, c]], atol=1e-12)
    np.testing.assert_allclose(bd, [1.0 - c, s], atol=1e-12)


def test_zoh_is_a_semigroup():
    # exp(M (dt1 + dt2)) = exp(M dt1) exp(M dt2)  (exact up to rounding, 1e-12)
    a1, b1 = zoh(0.4, 0.1)
    a2, b2 = zoh(0.4, 0.2)
    np.testing.assert_allclose(a1 @ a1, a2, atol=1e-12)
    np.testing.assert_allclose(a1 @ b1 + b1, b2, atol=1e-12)


@pytest.mark.parametrize("tau", [0.4321, 1.2345, 2.7183])
def test_min_time_single_bang_arc_d0(tau):
    # A single bang arc of length tau < pi is time-optimal; the discrete minimum
    # time is >= tau (discrete set is inside the continuous one for inactive
    # |p| <= A) and within 2 steps of it (discretization tolerance 2 dt).
    dt = 0.01
    target = _bang_arc_d0(tau)
    t_reach = min_time_reach(target, 10.0, 0.0, dt, 5.0)
    assert tau - 1e-6 <= t_reach <= tau + 2 * dt
    # At D = 0 braking from (v, -p) is reaching (v, p) backwards in time.
    t_brake = min_time_brake(MIRROR_P @ target, 10.0, 0.0, dt, 5.0)
    assert tau - 1e-6 <= t_brake <= tau + 2 * dt


def test_min_time_on_grid_is_exact():
    # tau a multiple of dt: s = +1 for N steps reproduces the arc exactly.
    dt = 0.02
    assert min_time_reach(_bang_arc_d0(1.0), 10.0, 0.0, dt, 5.0) == pytest.approx(1.0, abs=1e-9)


def test_min_time_infeasible_is_inf():
    assert min_time_reach((0.0, 0.8), 0.5, 0.1, 0.01, 5.0) == math.inf  # violates |p| <= A
    assert min_time_brake((0.0, -0.8), 0.5, 0.1, 0.01, 5.0) == math.inf
    # |v| <= 1 + A F3 ~ 1.43 for D = 0.1, A = 0.5 (see below): v = 3 is never reachable.
    assert min_time_reach((3.0, 0.0), 0.5, 0.1, 0.02, 4.0) == math.inf
    assert min_time_reach((0.0, 0.0), 0.5, 0.1, 0.02, 4.0) == 0.0


@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.0, 1.0), (0.6, 0.8), (-0.3, 0.95)])
def test_support_point_symmetry(direction):
    # s -> -s maps trajectories to their negatives: R and B are point symmetric (LP tol 1e-6).
    d = np.asarray(direction)
    args = (0.6, 0.3)
    for support in (support_reachable, support_brakable):
        plus = support(*args, d, 3.0, 0.01)
        minus = support(*args, -d, 3.0, 0.01)
        assert plus == pytest.approx(minus, rel=1e-6, abs=1e-6)


@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.0, 1.0), (0.6, 0.8), (-0.3, 0.95)])
def test_brakable_is_mirrored_reachable_d0(direction):
    # At D = 0: diag(1,-1) (-Ac) diag(1,-1) = Ac and -diag(1,-1) Bc = Bc, so the
    # time reversal maps R onto B under p -> -p; exact for the discrete LP too (1e-6).
    d = np.asarray(direction)
    brake = support_brakable(0.7, 0.0, d, 4.0, 0.01)
    reach = support_reachable(0.7, 0.0, MIRROR_P @ d, 4.0, 0.01)
    assert brake == pytest.approx(reach, rel=1e-6, abs=1e-6)


def test_reachable_monotone_in_horizon():
    # the origin is an equilibrium for s = 0, so R_N grows with N (LP tol 1e-7)
    values = [support_reachable(0.5, 0.2, (0.6, 0.8), h, 0.02) for h in (0.5, 1.0, 2.0, 4.0)]
    assert all(b >= a - 1e-7 for a, b in zip(values, values[1:], strict=False))


def _max_velocity_limit_cycle(damping):
    w = math.sqrt(1.0 - damping**2)
    f1 = math.exp(-damping / w * (math.pi - math.atan2(2 * damping * w, 1 - 2 * damping**2)))
    f2 = math.exp(-math.pi * damping / w)
    return 1.0 + 2.0 * f1 / (1.0 - f2)


def _max_velocity_deflection_limited(sqrt_esl, damping):
    w = math.sqrt(1.0 - damping**2)
    return 1.0 + sqrt_esl * math.exp(-math.atan2(w, damping) * damping / w)


def test_max_velocity_unconstrained_limit_cycle():
    # D = 0.3, A = 10 (inactive): horizon 60 ~ 18 half periods, the pumping
    # converges like F2^18 ~ 2e-8; discretization dt = 0.01 -> tolerance 1e-3 rel.
    value = support_reachable(10.0, 0.3, (1.0, 0.0), 60.0, 0.01)
    assert value == pytest.approx(_max_velocity_limit_cycle(0.3), rel=1e-3)


def test_max_velocity_deflection_limited():
    # D = 0.1, A = 0.5: max v = 1 + A F3; dt = 0.01 -> tolerance 1e-3 rel.
    value = support_reachable(0.5, 0.1, (1.0, 0.0), 30.0, 0.01)
    assert value == pytest.approx(_max_velocity_deflection_limited(0.5, 0.1), rel=1e-3)


@pytest.mark.slow
def test_max_velocity_fine_grid_20000_steps():
    # N = 20000 (dt = 0.002, horizon 40): tighter 1e-4 rel for both formulas.
    assert support_reachable(10.0, 0.3, (1.0, 0.0), 40.0, 0.002) == pytest.approx(
        _max_velocity_limit_cycle(0.3), rel=1e-4
    )
    assert support_reachable(0.5, 0.1, (1.0, 0.0), 40.0, 0.002) == pytest.approx(
        _max_velocity_deflection_limited(0.5, 0.1), rel=1e-4
    )
