"""The controller on the linear constant-M model (29)-(30) (M(q) frozen, no Coriolis, D = 0).

RESULTS HERE USE THE TEST DOUBLE (tests/test_nbody_feedback_double.py) for the 1-DOF law, except
test_product_law_gives_the_same_braking, which repeats one check with the product law
(reachset.feedback.brake_feedback) and finds the identical trajectory.

Plant: exact zero-order hold of x = (qdot, phi), qdd = M^-1 K phi, phi' = u - qdot, with u held
over each 1 ms step; the controller uses the matching "zoh" step map. Checks:

* each mode comes to rest at its own 1-DOF minimum time (support-function reference, D = 0)
  within 2-3 steps; for a mode with omega dt near 1 (the LWR4's flange mode, 0.92) the sampled
  law may lose up to one step per switch, and the tolerance grows by that;
* the coupled system's true minimum time, from an LP on the coupled discrete dynamics (HiGHS,
  bisection on the horizon), is a lower bound of the controller's braking time; the ratio is
  reported (printed with -s).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
import scipy.sparse as sp

from nbody import brake_command, decouple, lwr4, modal_input_bounds
from tests.test_nbody_feedback_double import bang_bang_brake_d0, min_time_support_d0
from tests.tiers import slow, tiered

DT = 1e-3
REST = 1e-9  # relative to the initial state's size


def plant(M, K, dt=DT):
    n = M.shape[0]
    A = np.block([[np.zeros((n, n)), np.linalg.solve(M, K)], [-np.eye(n), np.zeros((n, n))]])
    B = np.vstack([np.zeros((n, n)), np.eye(n)])
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((n, 3 * n))]]) * dt)
    return E[: 2 * n, : 2 * n], E[: 2 * n, 2 * n :]


def simulate(controller, M, K, u_max, x0, steps, feedback=bang_bang_brake_d0, fast=True):
    n = M.shape[0]
    Ad, Bd = plant(M, K)
    cmd = jax.jit(
        lambda qd, ph, mem: brake_command(
            controller,
            feedback,
            jnp.asarray(M),
            qd,
            ph,
            jnp.asarray(np.diag(K)),
            jnp.zeros(n),
            jnp.asarray(u_max),
            DT,
            mem,
            discretization="zoh",
            fast=fast,
        )
    )
    xs, us, ratios = [x0], [], []
    x = x0
    mem = None
    for _ in range(steps):
        c, mem = cmd(x[:n], x[n:], mem)
        u, r = np.asarray(c.u), float(c.excess) + 1.0
        x = Ad @ x + Bd @ u
        xs.append(x), us.append(u), ratios.append(float(r))
    return np.array(xs), np.array(us), np.array(ratios)


def rest_step(signal, scale):
    above = np.nonzero(np.abs(signal).max(axis=-1) > REST * scale)[0]
    return 0 if len(above) == 0 else above[-1] + 1


def _linprog(a_eq, bounds):
    """Feasibility LP: HiGHS interior point (no presolve/crossover), dual simplex fallback."""
    import warnings

    c, b_eq = np.zeros(a_eq.shape[1]), np.zeros(a_eq.shape[0])
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Unrecognized options", scipy.optimize.OptimizeWarning)
        res = scipy.optimize.linprog(
            c,
            A_eq=a_eq,
            b_eq=b_eq,
            bounds=bounds,
            method="highs-ipm",
            options={"presolve": False, "run_crossover": "off"},
        )
    if res.status in (0, 2):
        return res
    return scipy.optimize.linprog(c, A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs-ds")


def lp_min_steps(M, K, u_max, x0, n_max):
    """Least N with an input sequence |u_i| <= u_max,i driving x0 exactly to 0 (HiGHS)."""
    Ad, Bd = plant(M, K)
    nx = Ad.shape[0]

    def feasible(N):
        shift = sp.diags([np.ones(N)], [1], shape=(N, N + 1))
        diag = sp.diags([np.ones(N)], [0], shape=(N, N + 1))
        a_x = sp.kron(shift, sp.eye(nx)) - sp.kron(diag, sp.csr_matrix(Ad))
        a_u = sp.kron(sp.eye(N), sp.csr_matrix(-Bd))
        a_eq = sp.hstack([a_x, a_u], format="csr")
        lo = np.concatenate([np.full(nx * (N + 1), -np.inf), np.tile(-u_max, N)])
        hi = -lo
        lo[:nx] = hi[:nx] = x0
        lo[nx * N : nx * (N + 1)] = hi[nx * N : nx * (N + 1)] = 0.0
        res = _linprog(a_eq, np.column_stack([lo, hi]))
        assert res.status in (0, 2), res.message
        return res.status == 0

    assert feasible(n_max)
    lo, hi = 0, n_max
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if feasible(mid) else (mid, hi)
    return hi


def two_dof():
    rng = np.random.default_rng(0)
    U, _ = np.linalg.qr(rng.normal(size=(2, 2)))
    M = U @ np.diag([0.4, 2.0]) @ U.T  # kg m^2: modes at ~10 and ~22 rad/s with K = 200
    K = np.diag([200.0, 200.0])
    u_max = np.array([1.92, 2.23])
    x0 = np.array([1.5, -0.8, 0.0, 0.0])
    return M, K, u_max, x0


def lwr4_home():
    import mujoco

    m = lwr4.model()
    d = mujoco.MjData(m)
    d.qpos[:] = lwr4.HOME
    mujoco.mj_forward(m, d)
    M = np.zeros((7, 7))
    mujoco.mj_fullM(m, d, M)
    x0 = np.concatenate(
        [np.linalg.solve(M, np.array([1.0, 1.5, 0.4, 0.8, 0.05, 0.05, 0.01])), np.zeros(7)]
    )
    return M, np.diag(np.full(7, 200.0)), lwr4.velocity_limits(), x0


def check_modes(M, K, u_max, x0, steps, tol_steps, feedback=bang_bang_brake_d0, fast=True):
    n = M.shape[0]
    xs, _, ratios = simulate("decoupled", M, K, u_max, x0, steps, feedback, fast)
    assert ratios.max() <= 1.0 + 1e-12
    Q, m_q = (np.asarray(a) for a in decouple(jnp.asarray(M), jnp.asarray(K)))
    omega = 1.0 / np.sqrt(m_q)
    b = np.asarray(modal_input_bounds(jnp.asarray(Q), jnp.asarray(u_max)))
    Qinv = Q.T @ K
    z_qd, z_ph = xs[:, :n] @ Qinv.T, xs[:, n:] @ Qinv.T
    scale = np.abs(x0).max()
    for j in range(n):
        v0, p0 = z_qd[0, j] / b[j], omega[j] * z_ph[0, j] / b[j]
        t_min = min_time_support_d0(v0, p0) / omega[j]
        k = rest_step(np.stack([z_qd[:, j], omega[j] * z_ph[:, j]], axis=1), scale)
        assert k < steps, f"mode {j} never came to rest"
        h = omega[j] * DT
        # up to one step per switch (switches are pi apart in normalized time) once the step
        # is a sizeable part of a period (h = omega dt near 1); else tol_steps in all
        tol = tol_steps if h <= 0.25 else tol_steps + np.ceil(t_min * omega[j] / np.pi)
        print(f"mode {j}: omega dt {h:.3f}, rest {k * DT:.4f} s, 1-DOF min {t_min:.4f} s")
        assert t_min - DT <= k * DT <= t_min + tol * DT, (j, k * DT, t_min, h)
    return xs


def test_two_dof_modes_brake_in_their_minimum_time():
    M, K, u_max, x0 = two_dof()
    check_modes(M, K, u_max, x0, 1200, tol_steps=2)


def test_lwr4_frozen_modes_brake_in_their_minimum_time():
    M, K, u_max, x0 = lwr4_home()
    check_modes(M, K, u_max, x0, 1200, tol_steps=2)


@slow  # compiles the product law apart
def test_product_law_gives_the_same_braking():
    """With the product law (reachset.feedback.brake_feedback) instead of the double."""
    from reachset.feedback import brake_feedback

    M, K, u_max, x0 = two_dof()
    # the reference step (bisection, as the double gets): the identical trajectory
    xs = check_modes(M, K, u_max, x0, 1200, tol_steps=2, feedback=brake_feedback, fast=False)
    assert np.array_equal(xs, simulate("decoupled", M, K, u_max, x0, 1200, fast=False)[0])
    # the fast step (root finding on the law's switching function): the same minimum times
    check_modes(M, K, u_max, x0, 1200, tol_steps=2, feedback=brake_feedback)


@pytest.mark.parametrize("controller", tiered(["decoupled", "decoupled-balanced"], []))
@pytest.mark.parametrize("case", ["two_dof", pytest.param("lwr4_home", marks=pytest.mark.slow)])
def test_fast_step_brakes_like_the_reference(controller, case):
    """The fast control step (diagonal decoupling, closed-form deadbeat, root finding on the
    product law's switching function) against the reference step (general decoupling, LAPACK
    solve, 12-step bisection): every mode comes to rest within one control step of the
    reference, and the command stays within the limits."""
    from reachset.feedback import brake_feedback

    M, K, u_max, x0 = two_dof() if case == "two_dof" else lwr4_home()
    n = M.shape[0]
    runs = {
        fast: simulate(controller, M, K, u_max, x0, 1200, brake_feedback, fast)
        for fast in (False, True)
    }
    Q, _ = (np.asarray(a) for a in decouple(jnp.asarray(M), jnp.asarray(K)))
    scale = np.abs(x0).max()
    for j in range(n):
        steps = []
        for xs, _, ratios in runs.values():
            assert ratios.max() <= 1.0 + 1e-12
            z = xs @ np.kron(np.eye(2), Q.T @ K).T
            steps.append(rest_step(np.stack([z[:, j], z[:, n + j]], axis=1), scale))
        assert abs(steps[0] - steps[1]) <= 1, (j, steps)


@pytest.mark.parametrize("controller", ["decoupled", "decoupled-balanced", "per-joint"])
def test_lp_minimum_time_is_a_lower_bound_two_dof(controller):
    M, K, u_max, x0 = two_dof()
    xs, _, ratios = simulate(controller, M, K, u_max, x0, 1500)
    assert ratios.max() <= 1.0 + 1e-9
    k_ctrl = rest_step(xs, np.abs(x0).max())
    if controller == "per-joint":  # no decoupling: coupled modes need not come to rest
        k_ctrl = k_ctrl if k_ctrl < 1500 else np.inf
    k_lp = lp_min_steps(M, K, u_max, x0, 1500)
    print(
        f"\n2-DOF {controller}: controller {k_ctrl * DT:.3f} s, LP minimum {k_lp * DT:.3f} s, "
        f"ratio {k_ctrl / k_lp:.3f}"
    )
    assert k_lp <= k_ctrl


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["decoupled", "decoupled-balanced"])
def test_lp_minimum_time_is_a_lower_bound_lwr4(controller):
    M, K, u_max, x0 = lwr4_home()
    xs, _, _ = simulate(controller, M, K, u_max, x0, 1200)
    k_ctrl = rest_step(xs, np.abs(x0).max())
    k_lp = lp_min_steps(M, K, u_max, x0, 1200)
    print(
        f"\nLWR4 frozen {controller}: controller {k_ctrl * DT:.3f} s, LP {k_lp * DT:.3f} s, "
        f"ratio {k_ctrl / k_lp:.3f}"
    )
    assert k_lp <= k_ctrl
