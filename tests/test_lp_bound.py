"""The coupled linearized optimum (nbody.lp_bound) against independent references.

* 1 DOF: the sparse exact-ZOH LP of tests/reference/lp.py (normalized units, its own
  formulation and bisection), which must give the same number of steps, and the exact continuous
  minimum time of reachset.braking.brake_unconstrained, which the discrete optimum exceeds by
  at most the reference's documented 1-2 steps.
* A diagonal (decoupled) arm: the joints are independent with independent input boxes, so the
  coupled minimum time is the largest of the 1-DOF reference times.
* A coupled 2-DOF and the LWR4-like arm at HOME: exact rest against the sparse state-space LP of
  tests/test_nbody_linear.py (another formulation, feasibility bisection).
* The box target: never later than exact rest, and no horizon below the returned one is feasible
  (the monotonicity the search relies on, checked by a full scan).
"""

import math

import numpy as np
import pytest

from nbody import lp_bound
from tests.reference import lp as ref
from tests.test_nbody_linear import lp_min_steps, lwr4_home, two_dof
from tests.tiers import slow, tiered

DT = 1e-3
NO_LIMIT = 1e6  # sqrt(e_SL) far beyond any deflection reached: the limit is inactive


def one_dof_reference_steps(m, k, u_max, qdot, phi, dt=DT, t_max=2.0):
    """Steps of the normalized reference LP (v = qdot/u, p = omega phi/u, tau = omega t)."""
    omega = math.sqrt(k / m)
    t = ref.min_time_brake(
        (qdot / u_max, omega * phi / u_max), NO_LIMIT, 0.0, omega * dt, omega * t_max
    )
    return round(t / (omega * dt))


ONE_DOF = [  # (M [kg m^2], K [Nm/rad], u_max [rad/s], qdot [rad/s], phi [rad])
    (1.0, 200.0, 1.9, 3.0, 0.0),
    (0.4, 100.0, 2.2, -1.0, 0.02),
    (2.5, 400.0, 0.96, 0.5, -0.01),
]


@pytest.mark.parametrize("m, k, u, qdot, phi", tiered(ONE_DOF, ONE_DOF[:1]))
def test_one_dof_matches_reference_lp_and_exact_time(m, k, u, qdot, phi):
    from reachset.braking import brake_unconstrained

    t = lp_bound.braking_bound(
        np.array([[m]]), [k], [0.0], np.array([u]), np.array([qdot]), np.array([phi]), DT, t_max=2.0
    )
    n_ref = one_dof_reference_steps(m, k, u, qdot, phi)
    assert abs(round(t / DT) - n_ref) <= 1, (t, n_ref)  # HiGHS tolerance decides the margin
    omega = math.sqrt(k / m)
    exact = float(brake_unconstrained(qdot / u, omega * phi / u, 0.0).t_f) / omega
    assert exact - 1e-9 <= t <= exact + 2 * DT, (t, exact)


def test_diagonal_arm_is_the_slowest_joint():
    rng = np.random.default_rng(3)
    n = 3
    m = rng.uniform(0.3, 2.0, n)
    k = np.array([100.0, 200.0, 400.0])
    u = np.array([1.9, 2.2, 3.2])
    qdot, phi = rng.normal(size=n), 0.01 * rng.normal(size=n)
    t = lp_bound.braking_bound(np.diag(m), k, np.zeros(n), u, qdot, phi, DT, t_max=2.0)
    per_joint = [one_dof_reference_steps(m[i], k[i], u[i], qdot[i], phi[i]) for i in range(n)]
    assert abs(round(t / DT) - max(per_joint)) <= 1, (t, per_joint)


@pytest.mark.parametrize(
    "case", [two_dof, pytest.param(lwr4_home, marks=pytest.mark.slow)], ids=["2-DOF", "LWR4 home"]
)
def test_coupled_rest_matches_state_space_lp(case):
    M, K, u_max, x0 = case()
    n = M.shape[0]
    t = lp_bound.braking_bound(M, np.diag(K), np.zeros(n), u_max, x0[:n], x0[n:], DT, t_max=1.5)
    n_ref = lp_min_steps(M, K, u_max, x0, 1500)
    assert abs(round(t / DT) - n_ref) <= 1, (t, n_ref)


def test_zoh_plant_is_the_exact_flow():
    """plant() against a fine RK4 integration of (LIN) with the input held (independent)."""
    M, K, _, x0 = two_dof()
    u = np.array([0.7, -1.1])
    Ad, Bd = lp_bound.plant(M, np.diag(K), np.array([0.5, 0.0]), 0.01)
    A, B = lp_bound.linear_model(M, np.diag(K), np.array([0.5, 0.0]))

    def f(x):
        return A @ x + B @ u

    x, h = x0.copy(), 0.01 / 1000
    for _ in range(1000):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(Ad @ x0 + Bd @ u, x, rtol=0, atol=1e-11)
    # and the joint-space model is (29)-(30) with the impedance law: qdd = M^-1 (K phi - D qdot)
    np.testing.assert_allclose(A[:2, 2:], np.linalg.solve(M, K))


def test_box_target_is_earlier_and_its_search_is_exhaustive():
    M, K, u_max, x0 = two_dof()
    n = M.shape[0]
    tol = np.concatenate([np.full(n, 0.01 * np.abs(x0[:n]).max()), np.full(n, 2e-4)])
    Ad, Bd = lp_bound.plant(M, np.diag(K), np.zeros(n), DT)
    n_box = lp_bound.min_steps(Ad, Bd, x0, u_max, tol, 1500)
    n_rest = lp_bound.min_steps(Ad, Bd, x0, u_max, np.zeros(2 * n), 1500)
    assert 0 < n_box <= n_rest
    cond = lp_bound.Condensed(Ad, Bd, x0, n_box)
    assert lp_bound.gauge(cond, n_box, u_max, tol) >= 1.0
    assert all(lp_bound.gauge(cond, N, u_max, tol) < 1.0 for N in range(1, n_box))
    # the hint does not change the answer
    assert lp_bound.min_steps(Ad, Bd, x0, u_max, tol, 1500, n_hint=3 * n_box) == n_box
    assert lp_bound.min_steps(Ad, Bd, x0, u_max, tol, 1500, n_hint=n_box // 3) == n_box


def test_start_inside_the_target_and_out_of_reach():
    M, K, u_max, x0 = two_dof()
    n = M.shape[0]
    assert (
        lp_bound.braking_bound(
            M, np.diag(K), np.zeros(n), u_max, 1e-4 * x0[:n], x0[n:], DT, tol_qdot=1.0, tol_phi=1.0
        )
        == 0.0
    )
    assert (
        lp_bound.braking_bound(M, np.diag(K), np.zeros(n), u_max, x0[:n], x0[n:], DT, t_max=0.05)
        == math.inf
    )


@slow  # the LP over the whole horizon (~9 s)
def test_decoupled_optimum_is_the_decoupled_law_on_the_linear_plant_and_above_the_lp():
    """nbody.decoupled_time against the 1 kHz 'decoupled' controller on the exact-ZOH linear
    2-DOF (it brakes every mode in its own minimum time, tests/test_nbody_linear.py), and
    against the coupled LP: the decoupled problem restricts the coupled one, so its continuous
    optimum is not below the coupled discrete one by more than the LP's 1-2 steps."""
    import jax.numpy as jnp

    from nbody.decoupled_time import decoupled_braking_time
    from tests.test_nbody_linear import rest_step, simulate

    M, K, u_max, x0 = two_dof()
    n = M.shape[0]
    t_dec = float(
        decoupled_braking_time(
            jnp.asarray(M),
            jnp.asarray(np.diag(K)),
            jnp.asarray(u_max),
            jnp.asarray(x0[:n]),
            jnp.asarray(x0[n:]),
        )
    )
    xs, _, _ = simulate("decoupled", M, K, u_max, x0, 1500)
    t_law = rest_step(xs, np.abs(x0).max()) * DT
    assert t_dec - DT <= t_law <= t_dec + 3 * DT, (t_law, t_dec)
    t_lp = lp_bound.braking_bound(M, np.diag(K), np.zeros(n), u_max, x0[:n], x0[n:], DT)
    assert t_dec >= t_lp - 2 * DT, (t_dec, t_lp)


def test_euler_plant_is_the_simulator_step_for_small_motions():
    """plant(..., "euler") against native MuJoCo stepping (replay_native) of the LWR4-like arm
    at HOME for a small state and input over 40 steps: they agree up to the nonlinear terms
    (measured 9e-9 relative at this amplitude, 9e-6 at 1000x it: linear in the amplitude), while
    the exact ZOH is 40 % off (the flange mode, omega dt = 0.93, drifts in phase)."""
    import mujoco

    from nbody import lwr4

    m = lwr4.model()
    M, K, u_max, x0 = lwr4_home()
    x0 = 1e-6 * x0 + 1e-9
    u = 1e-6 * np.sin(np.arange(40)[:, None] * 0.3 + np.arange(7)[None, :]) * u_max
    k = np.diag(K)
    xs = lp_bound.replay_native(m, lwr4.HOME, x0[:7], x0[7:], u, k, np.zeros(7))
    d = mujoco.MjData(m)
    d.qpos[:] = lwr4.HOME
    mujoco.mj_forward(m, d)
    for disc, rel in (("euler", 1e-7), ("zoh", None)):
        Ad, Bd = lp_bound.plant(M, k, np.zeros(7), DT, disc)
        x = x0.copy()
        for u_k in u:
            x = Ad @ x + Bd @ u_k
        err = np.abs(x - xs[-1]).max() / np.abs(xs[-1]).max()
        if rel is not None:
            assert err < rel, (disc, err)
        else:
            assert err > 0.1, err  # the ZOH is not the simulator's step


# --- within joint deflection limits (issue 16, item 3) ----------------------------------------

LIMITED_ONE_DOF = [  # (M, K, u_max, qdot, phi, phi_max): the unconstrained optimum exceeds phi_max
    (1.0, 200.0, 1.9, 4.0, 0.0, 0.15),  # sqrt_esl = 1.12 (case b1 at D = 0)
    (1.0, 200.0, 1.9, 3.0, 0.0, 0.12),  # sqrt_esl = 0.89 (case b2)
    (0.4, 100.0, 2.2, -1.0, 0.02, 0.05),  # sqrt_esl = 0.36 (case b2)
]


def _limited_one_dof(m, k, u, qdot, phi, phi_max):
    args = (np.array([[m]]), [k], [0.0], np.array([u]), np.array([qdot]), np.array([phi]), DT)
    t = lp_bound.braking_bound_limited(*args, np.array([phi_max]), t_max=2.0)
    free = lp_bound.braking_bound(*args, t_max=2.0)
    assert t >= free + 2 * DT  # the limit binds
    omega = math.sqrt(k / m)
    return t, omega, omega * phi_max / u


@pytest.mark.parametrize(
    "m, k, u, qdot, phi, phi_max", tiered(LIMITED_ONE_DOF, LIMITED_ONE_DOF[:1])
)
def test_limited_one_dof_matches_the_reference_lp_with_the_limit(m, k, u, qdot, phi, phi_max):
    """n = 1: the reference LP of tests/reference/lp.py (normalized, its own formulation) with
    the deflection limit sqrt_esl = omega phi_max / u_max gives the same number of steps."""
    t, omega, a = _limited_one_dof(m, k, u, qdot, phi, phi_max)
    t_ref = ref.min_time_brake((qdot / u, omega * phi / u), a, 0.0, omega * DT, omega * 2.0)
    assert abs(round(t / DT) - round(t_ref / (omega * DT))) <= 1, (t, t_ref / omega)


@pytest.mark.slow
@pytest.mark.parametrize(
    "m, k, u, qdot, phi, phi_max", tiered(LIMITED_ONE_DOF, LIMITED_ONE_DOF[:1])
)
def test_limited_one_dof_is_the_exact_constrained_minimum_time(m, k, u, qdot, phi, phi_max):
    """n = 1: reachset's exact 1-DOF time-optimal braking with the limit (boundary arcs); the
    discrete optimum is within 2 steps of the continuous one."""
    from reachset.time_optimal import brake_time_optimal

    t, omega, a = _limited_one_dof(m, k, u, qdot, phi, phi_max)
    exact = float(brake_time_optimal(qdot / u, omega * phi / u, a, 0.0).t_f) / omega
    assert abs(t - exact) <= 2 * DT, (t, exact)


@pytest.mark.slow
def test_limited_bound_is_never_below_the_unconstrained_and_equals_it_without_a_binding_limit():
    M, K, u_max, x0 = two_dof()
    n = M.shape[0]
    args = (M, np.diag(K), np.zeros(n), u_max, x0[:n], x0[n:], DT)
    free = lp_bound.braking_bound(*args, t_max=1.5)
    times = [
        lp_bound.braking_bound_limited(*args, pm, t_max=0.5, t_hint=free)
        for pm in (10.0, 0.1, 0.07)
    ]
    assert times[0] == free  # the limit does not bind: the same optimum
    assert free < times[1] < times[2]  # tighter limits never brake sooner
    N = round(times[2] / DT)
    Ad, Bd = lp_bound.plant(M, np.diag(K), np.zeros(n), DT)
    limits, rest = np.full(n, 0.07), np.zeros(2 * n)
    assert lp_bound.limited_feasible(Ad, Bd, x0, u_max, rest, limits, N)
    assert not lp_bound.limited_feasible(Ad, Bd, x0, u_max, rest, limits, N - 1)


def test_limited_bound_of_a_state_that_cannot_be_held_is_inf():
    """A deflection far past the limit with the motor limit too small to pull it back in one
    step: no admissible braking at all."""
    M, K, u_max, x0 = two_dof()
    n = M.shape[0]
    args = (M, np.diag(K), np.zeros(n), u_max, x0[:n], x0[n:], DT)
    assert lp_bound.braking_bound_limited(*args, 1e-4, t_max=0.2) == math.inf
