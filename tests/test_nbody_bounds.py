"""Modal input bounds (Sec. IV-B): closed form == corrected Algorithm 1, containment, (35), and
the balanced bounds.

Tolerances: the closed form and vertex enumeration are the same minimum over the same numbers
up to summation order (1e-12 relative). Containment is checked on every vertex to 1e-12.
"""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from nbody import algorithm1, decouple, modal_input_bounds, predicted_braking_time
from nbody.bounds import inscribed_radius, joint_load, worst_braking_time
from tests.test_nbody_decouple import random_spd
from tests.test_nbody_feedback_double import min_time_support_d0
from tests.tiers import slow


def random_case(rng, n, k_spread=True):
    M = random_spd(rng, n, 1e3)
    K = np.diag(rng.uniform(50.0, 500.0, n) if k_spread else np.full(n, 200.0))
    u_max = rng.uniform(1.0, 4.0, n)
    Q, m_q = decouple(jnp.asarray(M), jnp.asarray(K))
    return np.asarray(Q), np.asarray(m_q), u_max, K


def vertices(c):
    return np.array(list(itertools.product((-1.0, 1.0), repeat=len(c)))) * c


@pytest.mark.parametrize("n", range(2, 8))
def test_closed_form_equals_algorithm1(n):
    rng = np.random.default_rng(10 + n)
    for _ in range(10):
        Q, _, u_max, _ = random_case(rng, n)
        b = np.asarray(modal_input_bounds(jnp.asarray(Q), jnp.asarray(u_max), "paper"))
        k_alg = float(algorithm1(jnp.asarray(Q), jnp.asarray(u_max)))
        assert np.allclose(b, k_alg * u_max, rtol=1e-12)
        # the box is inside the joint box at every vertex and touches it at one
        ratios = np.abs(vertices(b) @ Q.T) / u_max
        assert ratios.max() <= 1.0 + 1e-12
        assert ratios.max() >= 1.0 - 1e-12


def _algorithm1_as_printed(Q, u_max):
    """The printed loop (over all 2^n vertices): k <- 1, binding joint by largest difference."""
    k = 1.0
    for v in vertices(u_max):
        vq = Q @ v
        j = np.argmax(np.abs(vq) - u_max)
        if abs(vq[j]) > u_max[j]:
            k = min(k, u_max[j] / abs(vq[j]))
    return k


def test_algorithm1_as_printed_is_wrong():
    """Printed loop: with K-orthonormal Q it caps k at 1 (too small); with orthonormal Q and
    unequal limits the difference rule can pick a non-binding joint (box leaves Omega)."""
    rng = np.random.default_rng(5)
    Q, _, u_max, _ = random_case(rng, 3)
    assert float(algorithm1(jnp.asarray(Q), jnp.asarray(u_max))) > 1.0
    assert _algorithm1_as_printed(Q, u_max) <= 1.0
    unsafe = 0
    for _ in range(200):
        U = np.asarray(decouple(jnp.asarray(random_spd(rng, 3)), jnp.eye(3))[0])
        u_max = rng.uniform(0.2, 5.0, 3)
        k_printed = _algorithm1_as_printed(U, u_max)
        unsafe += (np.abs(vertices(k_printed * u_max) @ U.T) / u_max).max() > 1.0 + 1e-9
    assert unsafe > 0


@pytest.mark.parametrize("n", [2, 4, 7])
def test_eq35_holds_for_orthonormal_q(n):
    """(35): min(u_max)/||u_max|| u_max <= u'_Q,max <= u_max, in the coordinates
    U = sqrt(kappa) Q."""
    rng = np.random.default_rng(20 + n)
    kappa = 200.0
    for _ in range(20):
        Q, _, u_max, _ = random_case(rng, n, k_spread=False)
        k = float(algorithm1(jnp.asarray(np.sqrt(kappa) * Q), jnp.asarray(u_max)))
        assert u_max.min() / np.linalg.norm(u_max) - 1e-12 <= k <= 1.0 + 1e-12


def test_eq35_fails_for_k_orthonormal_q():
    """For K != kappa I, Q with unit-norm columns (the nearest thing to 'orthonormal') breaks
    (35)."""
    rng = np.random.default_rng(7)
    violations = 0
    for _ in range(200):
        M = random_spd(rng, 3, 1e3)
        K = np.diag(rng.uniform(10.0, 1000.0, 3))
        Q = np.asarray(decouple(jnp.asarray(M), jnp.asarray(K))[0])
        Qn = Q / np.linalg.norm(Q, axis=0)
        u_max = rng.uniform(1.0, 4.0, 3)
        k = float(algorithm1(jnp.asarray(Qn), jnp.asarray(u_max)))
        violations += not (u_max.min() / np.linalg.norm(u_max) <= k <= 1.0)
    assert violations > 0


@slow  # the support-function reference (~11 s)
def test_worst_braking_time_against_support_function():
    """tau_max(rho) is the max over phase angles of the exact minimum time (D = 0)."""
    for rho in [0.05, 0.7, 1.99, 2.0, 3.3, 6.1]:
        angles = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        times = [min_time_support_d0(rho * np.cos(a), rho * np.sin(a)) for a in angles]
        tau = float(worst_braking_time(rho))
        assert max(times) <= tau + 1e-6
        assert max(times) >= tau - 0.02  # 48 angles sample the worst one closely
        assert abs(float(inscribed_radius(tau)) - rho) < 1e-12


def _balanced_case(rng, n):
    Q, m_q, u_max, _ = random_case(rng, n)
    omega = 1.0 / np.sqrt(m_q)
    R = rng.uniform(0.0, 3.0, n) * rng.choice([1e-3, 1.0, 10.0], n)
    return Q, omega, u_max, R


@pytest.mark.parametrize("n, dt", [(2, 0.0), (3, 0.0), (7, 0.0), (7, 1e-3)])
def test_balanced_never_worse_and_admissible(n, dt):
    rng = np.random.default_rng(30 + n)
    bal = jax.jit(
        lambda Q, u, R, w: modal_input_bounds(Q, u, "balanced", amplitude=R, omega=w, dt=dt)
    )
    for _ in range(30):
        Q, omega, u_max, R = _balanced_case(rng, n)
        b_p = np.asarray(modal_input_bounds(jnp.asarray(Q), jnp.asarray(u_max)))
        b_b = np.asarray(bal(Q, u_max, R, omega))
        t_p = float(predicted_braking_time(R, b_p, omega, dt))
        t_b = float(predicted_braking_time(R, b_b, omega, dt))
        assert t_b <= t_p * (1 + 1e-12)
        ratios = np.abs(vertices(b_b) @ Q.T) / u_max
        assert 1.0 - 1e-9 <= ratios.max() <= 1.0 + 1e-12


def test_balanced_is_optimal_by_lp():
    """Independent optimality check: at 0.999 T_balanced, no bounds b with every mode's predicted
    time <= T fit the joint box (LP feasibility, scipy HiGHS)."""
    rng = np.random.default_rng(40)
    for _ in range(10):
        Q, omega, u_max, R = _balanced_case(rng, 4)
        R = np.maximum(R, 1e-3)
        b = np.asarray(
            modal_input_bounds(
                jnp.asarray(Q),
                jnp.asarray(u_max),
                "balanced",
                amplitude=jnp.asarray(R),
                omega=jnp.asarray(omega),
            )
        )
        T = float(predicted_braking_time(R, b, omega))

        def feasible(T, Q=Q, R=R, omega=omega, u_max=u_max):
            need = R / np.array([float(inscribed_radius(w * T)) for w in omega])
            res = scipy.optimize.linprog(
                np.zeros(4),
                A_ub=np.abs(Q),
                b_ub=u_max,
                bounds=[(x, None) for x in need],
                method="highs",
            )
            return res.status == 0

        assert feasible(T * 1.0001) and not feasible(T * 0.999)


def test_joint_load_is_vertex_max():
    rng = np.random.default_rng(50)
    Q, _, u_max, _ = random_case(rng, 5)
    c = rng.uniform(0.1, 1.0, 5)
    assert np.isclose(
        float(joint_load(jnp.asarray(Q), jnp.asarray(u_max), jnp.asarray(c))),
        (np.abs(vertices(c) @ Q.T) / u_max).max(),
        rtol=1e-12,
    )


def test_anchor_follows_modes_not_indices():
    """The anchored balanced reference is carried by eigenvector overlap: a permuted (and sign
    flipped) modal basis gets the permuted reference."""
    from nbody.controller import BrakeState, _balanced_reference

    rng = np.random.default_rng(60)
    Q, _, _, K = random_case(rng, 5)
    b_ref = rng.uniform(0.1, 1.0, 5)
    perm, signs = rng.permutation(5), rng.choice([-1.0, 1.0], 5)
    state = BrakeState(jnp.asarray(Q), jnp.asarray(b_ref), jnp.asarray(True))
    ref, new = _balanced_reference(
        state, jnp.asarray(Q[:, perm] * signs), jnp.asarray(K), jnp.zeros(5)
    )
    assert np.allclose(ref, b_ref[perm], rtol=1e-10)
    assert np.array_equal(np.asarray(new.b_ref), b_ref)
    unset = BrakeState(jnp.eye(5), jnp.ones(5), jnp.asarray(False))
    ref0, new0 = _balanced_reference(unset, jnp.asarray(Q), jnp.asarray(K), jnp.full(5, 2.0))
    assert np.allclose(ref0, 2.0) and bool(new0.anchored) and np.allclose(new0.q_ref, Q)
