"""Modal deflection bounds and braking within joint deflection limits (issue 16, items 1-2).

References, none sharing code with the product:
* the largest box: an LP over all 2^n modal vertices (scipy HiGHS), and vertex enumeration;
* the statement of docs/nbody.md (every mode in its modal B -> no joint past its limit): the
  joint-space linear model M qdd = K phi, phi' = u - qdot integrated by scipy's solve_ivp
  (DOP853, 1e-10) under each mode's time-optimal plan, states drawn inside the exact B polygons;
* the counter-check: states outside the modal B's, where every admissible input drives a joint
  past its limit (solve_ivp again);
* the closed loop (slow): the "decoupled-limited" controller sampled at dt on the same linear
  model (exact ZOH by scipy.linalg.expm, sub-sampled), against the paper's "decoupled" law.
"""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.optimize
from hypothesis import given, settings
from hypothesis import strategies as st

from nbody import bounds, decouple, modal_frequencies
from nbody.controller import brake_command, initial_state
from tests.test_nbody_decouple import random_spd


def case(rng, n, cond=30.0):
    M = random_spd(rng, n, cond)
    k = rng.uniform(50.0, 500.0, n)
    Q, m_q = (np.asarray(x) for x in decouple(jnp.asarray(M), jnp.diag(jnp.asarray(k))))
    return M, k, Q, np.asarray(modal_frequencies(m_q))


def signs(n):
    return np.array(list(itertools.product((-1.0, 1.0), repeat=n)))


def lp_largest_scale(Q, phi_max, ref):
    """max t s.t. |Q (t sigma ref)|_i <= phi_max,i at every vertex sigma (HiGHS, 2^n * 2n rows)."""
    rows = (signs(len(ref)) * ref) @ Q.T  # joint deflection of each unit vertex
    A = np.vstack([rows.reshape(-1, 1), -rows.reshape(-1, 1)])
    b = np.concatenate([np.tile(phi_max, len(rows)), np.tile(phi_max, len(rows))])
    res = scipy.optimize.linprog([-1.0], A_ub=A, b_ub=b, bounds=[(0, None)], method="highs")
    assert res.status == 0
    return res.x[0]


@pytest.mark.parametrize("n", [1, 2, 3, 5, 7])
def test_deflection_box_is_the_largest_box_of_its_shape(n):
    rng = np.random.default_rng(160 + n)
    for _ in range(5):
        _, _, Q, _ = case(rng, n)
        phi_max = rng.uniform(0.05, 0.9, n)
        for ref in (None, rng.uniform(0.1, 3.0, n)):
            c = np.asarray(bounds.deflection_box(jnp.asarray(Q), jnp.asarray(phi_max), ref))
            shape = phi_max if ref is None else ref
            t = lp_largest_scale(Q, phi_max, shape)
            np.testing.assert_allclose(c, t * shape, rtol=1e-7)
            worst = np.max(np.abs((signs(n) * c) @ Q.T) / phi_max)  # every vertex, every joint
            assert worst == pytest.approx(1.0, rel=1e-12)  # inside, one joint at its limit


@settings(max_examples=25)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 7),
    scale=st.floats(1e-3, 1e3),
)
def test_every_deflection_in_the_modal_box_is_within_the_joint_limits(seed, n, scale):
    """Random points of the box (not only vertices), any scale of the limits; the normalized
    limit (***) is the same box: |p_j| <= sqrt_esl,j iff |phi_Q,j| <= c_j."""
    rng = np.random.default_rng(seed)
    _, _, Q, omega = case(rng, n, cond=rng.uniform(1.0, 1e3))
    phi_max = scale * rng.uniform(0.1, 1.0, n)
    ref = rng.uniform(0.01, 1.0, n)
    c = np.asarray(bounds.deflection_box(jnp.asarray(Q), jnp.asarray(phi_max), jnp.asarray(ref)))
    phi_q = rng.uniform(-1.0, 1.0, (200, n)) * c
    assert np.all(np.abs(phi_q @ Q.T) <= phi_max * (1 + 1e-12))
    b = rng.uniform(0.1, 5.0, n)
    a = np.asarray(bounds.modal_sqrt_esl(jnp.asarray(c), jnp.asarray(b), jnp.asarray(omega)))
    np.testing.assert_allclose(a * b / omega, c, rtol=1e-14)


def joint_rhs(M, k):
    """x = (qdot, phi): qdd = M^-1 K phi, phi' = u - qdot (D = 0)."""
    MK = np.linalg.solve(M, np.diag(k))
    n = len(k)

    def rhs(x, u):
        return np.concatenate([MK @ x[n:], u - x[:n]])

    return rhs


def test_outside_the_modal_b_some_joint_exceeds_whatever_the_input():
    """Counter-check: at the modal vertex that puts joint i* at its limit, with every modal
    velocity pushing outward faster than the modal input can follow (qdot_Q,j = -2 b_j sign),
    the state is outside every mode's B (p_j = sqrt_esl,j and p_j' > 0), and any admissible input
    (random, bang, or holding the modal box's extreme) drives joint i* past phi_max,i*."""
    rng = np.random.default_rng(16)
    n = 3
    M, k, Q, omega = case(rng, n)
    phi_max = np.array([0.2, 0.1, 0.3])
    u_max = np.array([2.0, 1.5, 2.5])
    b = np.asarray(bounds.modal_input_bounds(jnp.asarray(Q), jnp.asarray(u_max), "paper"))
    c = np.asarray(bounds.deflection_box(jnp.asarray(Q), jnp.asarray(phi_max)))
    i = int(np.argmax(np.abs(Q) @ c / phi_max))  # the binding joint
    sigma = np.sign(Q[i])
    phi = Q @ (sigma * c)
    assert abs(phi[i]) == pytest.approx(phi_max[i], rel=1e-12)
    qdot = Q @ (-2.0 * sigma * b)
    rhs = joint_rhs(M, k)
    for trial in range(6):
        s = rng.uniform(-1.0, 1.0, n) if trial < 4 else np.full(n, (-1.0) ** trial)
        u = Q @ (b * s)  # inside the joint box
        assert np.all(np.abs(u) <= u_max * (1 + 1e-12))
        sol = scipy.integrate.solve_ivp(
            lambda t, x, u=u: rhs(x, u), (0.0, 1e-3), np.concatenate([qdot, phi]), rtol=1e-10
        )
        assert abs(sol.y[n + i, -1]) > phi_max[i] * (1 + 1e-6)


def _b_samples(rng, a, count, edge=0.97):
    """Normalized states inside B(a, D = 0): points of the exact polygon scaled towards the
    origin (B is convex and contains it), half of them at `edge` of the way to the boundary."""
    from reachset.sets import brakable_boundary

    poly = np.asarray(brakable_boundary(float(a), 0.0))
    pts = poly[rng.integers(0, len(poly) - 1, count)]
    r = np.where(np.arange(count) % 2 == 0, edge, rng.uniform(0.0, edge, count))
    return pts * r[:, None]


def _plan_input(kind, start, duration, t, v_now):
    """Mode input of an arc plan at time t: the arc's bang sign, or s = v on a boundary arc."""
    for kd, t0, d in zip(kind, start, duration, strict=True):
        if d > 0 and t0 <= t < t0 + d:
            return v_now if kd == 0 else float(kd)
    return 0.0


@pytest.mark.slow
def test_modes_inside_their_b_brake_the_arm_within_every_joint_limit():
    """The statement of docs/nbody.md, in continuous time: each mode follows its time-optimal
    plan under its own limit sqrt_esl,j (boundary arcs by u_Q = qdot_Q), simulated in joint
    coordinates by solve_ivp; every joint stays within phi_max,i and the arm comes to rest.
    The paper's modal input box, both deflection-box shapes, limits in cases b1 and b2."""
    from reachset.time_optimal import brake_time_optimal

    solve = jax.jit(jax.vmap(lambda v, p, a: brake_time_optimal(v, p, a, 0.0)))
    rng = np.random.default_rng(1616)
    n = 3
    checked = 0
    for trial in range(4):
        M, k, Q, omega = case(rng, n)
        K = np.diag(k)
        u_max = rng.uniform(1.0, 3.0, n)
        b = np.asarray(bounds.modal_input_bounds(jnp.asarray(Q), jnp.asarray(u_max), "paper"))
        # limits that make sqrt_esl,j span b2 (< 1) and b1 (> 1) at D = 0
        phi_max = rng.uniform(0.3, 3.0, n) * (np.abs(Q) @ (b / omega))
        ref = None if trial % 2 == 0 else rng.uniform(0.5, 2.0, n)
        c = np.asarray(bounds.deflection_box(jnp.asarray(Q), jnp.asarray(phi_max), ref))
        a = c * omega / b
        rhs = joint_rhs(M, k)
        for _ in range(3):
            vp = np.stack([_b_samples(rng, a[j], 1)[0] for j in range(n)])  # (n, 2)
            sol = solve(jnp.asarray(vp[:, 0]), jnp.asarray(vp[:, 1]), jnp.asarray(a))
            assert np.all(np.asarray(sol.feasible))
            kind = np.asarray(sol.arcs.kind)
            dur = np.asarray(sol.arcs.duration) / omega[:, None]  # seconds
            start = np.cumsum(dur, axis=1) - dur
            x0 = np.concatenate([Q @ (b * vp[:, 0]), Q @ (b * vp[:, 1] / omega)])

            def f(t, x, kind=kind, start=start, dur=dur, b=b, K=K, Q=Q, rhs=rhs):
                v_now = (Q.T @ K @ x[:n]) / b
                s = np.array(
                    [_plan_input(kind[j], start[j], dur[j], t, v_now[j]) for j in range(n)]
                )
                return rhs(x, Q @ (b * s))

            cuts = np.unique(np.concatenate([[0.0], (start + dur).ravel()]))
            x, peak = x0, np.abs(x0[n:]) / phi_max
            for t0, t1 in itertools.pairwise(cuts):
                if t1 <= t0:
                    continue
                piece = scipy.integrate.solve_ivp(
                    f, (t0, t1), x, method="DOP853", rtol=1e-10, atol=1e-12, dense_output=True
                )
                dense = piece.sol(np.linspace(t0, t1, 64))
                peak = np.maximum(peak, np.abs(dense[n:]).max(axis=1) / phi_max)
                x = piece.y[:, -1]
            assert peak.max() <= 1.0 + 1e-6, peak
            assert np.abs(x).max() <= 1e-5 * np.abs(x0).max()
            checked += 1
    assert checked == 12


def _zoh(M, k, dt):
    n = len(k)
    A = np.block(
        [[np.zeros((n, n)), np.linalg.solve(M, np.diag(k))], [-np.eye(n), np.zeros((n, n))]]
    )
    B = np.vstack([np.zeros((n, n)), np.eye(n)])
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((n, 3 * n))]]) * dt)
    return E[: 2 * n, : 2 * n], E[: 2 * n, 2 * n :]


@pytest.mark.slow
def test_limited_controller_keeps_the_limits_where_the_paper_law_exceeds_them():
    """Closed loop at dt on the frozen linear arm (exact ZOH, 4 sub-steps for the peaks): states
    drawn inside the modal B's. "decoupled-limited" keeps every joint within its limit (up to
    the sampled law's O(h^2) overshoot, 1e-2 relative at h = omega dt <= 0.05) and brakes;
    the paper's "decoupled" law (sqrt_esl = inf) exceeds the limit on some of the same states."""
    from reachset.feedback import brake_feedback

    rng = np.random.default_rng(7)
    n, count, dt = 3, 6, 0.008
    M = random_spd(rng, n, 10.0) * 4.0
    k = np.array([30.0, 60.0, 45.0])
    _, _, Q, omega = (None, None, *case_q(M, k))
    assert omega.max() * dt <= 0.05
    u_max = np.array([1.0, 1.2, 0.8])
    b = np.asarray(bounds.modal_input_bounds(jnp.asarray(Q), jnp.asarray(u_max), "paper"))
    phi_max = 1.5 * (np.abs(Q) @ (b / omega))
    c = np.asarray(bounds.deflection_box(jnp.asarray(Q), jnp.asarray(phi_max)))
    a = c * omega / b
    vp = np.stack([_b_samples(rng, a[j], count, edge=0.95) for j in range(n)], axis=1)  # (S, n, 2)
    x0 = np.concatenate([(b * vp[..., 0]) @ Q.T, (b * vp[..., 1] / omega) @ Q.T], axis=1)

    def law(name):
        def one(x, mem):
            cmd, mem = brake_command(
                name, brake_feedback, jnp.asarray(M), x[:n], x[n:], jnp.asarray(k),
                jnp.zeros(n), jnp.asarray(u_max), dt, mem, phi_max=jnp.asarray(phi_max),
            )  # fmt: skip
            return cmd.u, mem

        return jax.jit(jax.vmap(one))

    Ad, Bd = _zoh(M, k, dt / 4)
    steps = int(np.ceil(12.0 / omega.min() / dt))
    result = {}
    for name in ("decoupled-limited", "decoupled"):
        step = law(name)
        x = x0.copy()
        mem = jax.vmap(lambda _: initial_state(n))(jnp.arange(count))
        peak = np.abs(x[:, n:]) / phi_max
        for _ in range(steps):
            u, mem = step(jnp.asarray(x), mem)
            u = np.asarray(u)
            for _ in range(4):
                x = x @ Ad.T + u @ Bd.T
                peak = np.maximum(peak, np.abs(x[:, n:]) / phi_max)
        result[name] = (peak.max(axis=1), np.abs(x).max(axis=1) / np.abs(x0).max(axis=1))
    limited, final = result["decoupled-limited"]
    assert limited.max() <= 1.0 + 1e-2, limited
    assert final.max() <= 1e-2, final
    assert result["decoupled"][0].max() > 1.0 + 1e-2  # the paper's law leaves the limits


def case_q(M, k):
    Q, m_q = (np.asarray(x) for x in decouple(jnp.asarray(M), jnp.diag(jnp.asarray(k))))
    return Q, np.asarray(modal_frequencies(m_q))
