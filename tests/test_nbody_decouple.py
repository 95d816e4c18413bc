"""Decoupling (31)-(32): Q^T K Q = I, Q^T M Q diagonal, and modal == coupled linear dynamics.

Tolerances: eigen-decompositions of matrices with condition number <= 1e4 in float64 are exact
to ~1e-12 relative; identities are checked to 1e-10 relative. The coupled and modal linear
simulations use exact zero-order-hold matrices (scipy expm) and agree to 1e-10 relative.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from nbody import decouple, modal_frequencies, modal_inverse


def random_spd(rng, n, cond=1e3):
    U, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return U @ np.diag(np.geomspace(1.0, cond, n) * rng.uniform(0.01, 1.0)) @ U.T


@pytest.mark.parametrize("n", [2, 3, 5, 7])
def test_k_orthonormal_and_diagonalizing(n):
    rng = np.random.default_rng(n)
    for _ in range(5):
        M = random_spd(rng, n)
        K = np.diag(rng.uniform(50.0, 500.0, n)) if n % 2 else random_spd(rng, n, 10.0) * 100
        Q, m_q = (np.asarray(x) for x in decouple(jnp.asarray(M), jnp.asarray(K)))
        assert np.allclose(Q.T @ K @ Q, np.eye(n), atol=1e-10)
        D = Q.T @ M @ Q
        assert np.allclose(D, np.diag(m_q), atol=1e-10 * np.abs(m_q).max())
        assert np.all(np.diff(m_q) >= 0)
        # eq. (31): M Q = K Q M_Q
        assert np.allclose(M @ Q, K @ Q @ np.diag(m_q), atol=1e-10 * np.abs(M @ Q).max())
        assert np.allclose(
            np.asarray(modal_inverse(jnp.asarray(Q), jnp.asarray(K))) @ Q, np.eye(n), atol=1e-10
        )
        # independent reference: scipy's generalized symmetric eigensolver
        assert np.allclose(m_q, scipy.linalg.eigh(M, K, eigvals_only=True), rtol=1e-10)


def test_orthonormal_special_case():
    """K = kappa I: Q = U / sqrt(kappa) with U orthonormal, m_q = eig(M) / kappa."""
    rng = np.random.default_rng(1)
    M, kappa = random_spd(rng, 6), 200.0
    Q, m_q = (np.asarray(x) for x in decouple(jnp.asarray(M), kappa * jnp.eye(6)))
    U = np.sqrt(kappa) * Q
    assert np.allclose(U.T @ U, np.eye(6), atol=1e-12)
    assert np.allclose(m_q, np.linalg.eigvalsh(M) / kappa, rtol=1e-12)


def test_batched_equals_looped():
    rng = np.random.default_rng(2)
    Ms = np.stack([random_spd(rng, 4) for _ in range(6)])
    Ks = np.stack([np.diag(rng.uniform(10, 100, 4)) for _ in range(6)])
    Qb, mb = jax.vmap(decouple)(jnp.asarray(Ms), jnp.asarray(Ks))
    for i in range(6):
        Qi, mi = decouple(jnp.asarray(Ms[i]), jnp.asarray(Ks[i]))
        assert np.allclose(mb[i], mi, rtol=1e-13)
        # eigenvectors up to sign
        assert np.allclose(np.abs(Qb[i]), np.abs(Qi), atol=1e-10)


def _zoh(A, B, dt):
    n, m = A.shape[0], B.shape[1]
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((m, n + m))]]) * dt)
    return E[:n, :n], E[:n, n:]


def test_modal_simulation_equals_coupled():
    """Linear constant-M model (30): simulate coupled (qdot, phi) and the n SISO modes (32)."""
    rng = np.random.default_rng(3)
    n, dt, steps = 5, 1e-3, 400
    M, K = random_spd(rng, n, 50.0), np.diag(rng.uniform(100.0, 300.0, n))
    Q, m_q = (np.asarray(x) for x in decouple(jnp.asarray(M), jnp.asarray(K)))
    Qinv = Q.T @ K
    # coupled: qdd = M^-1 K phi, phi' = u - qdot
    A = np.block([[np.zeros((n, n)), np.linalg.solve(M, K)], [-np.eye(n), np.zeros((n, n))]])
    B = np.vstack([np.zeros((n, n)), np.eye(n)])
    Ad, Bd = _zoh(A, B, dt)
    x = np.concatenate([rng.normal(size=n), rng.normal(size=n) * 0.01])
    z = [np.concatenate([Qinv @ x[:n], Qinv @ x[n:]])]  # modal state
    modal = [
        _zoh(np.array([[0.0, 1.0 / mj], [-1.0, 0.0]]), np.array([[0.0], [1.0]]), dt) for mj in m_q
    ]
    zq = np.stack([z[0][:n], z[0][n:]], axis=1)  # (n, 2): (qdot_Q, phi_Q)
    for _ in range(steps):
        u = rng.uniform(-1, 1, n)
        uq = Qinv @ u
        x = Ad @ x + Bd @ u
        zq = np.stack([a @ zj + b[:, 0] * uj for (a, b), zj, uj in zip(modal, zq, uq, strict=True)])
    back = np.concatenate([Q @ zq[:, 0], Q @ zq[:, 1]])
    assert np.allclose(back, x, rtol=0, atol=1e-10 * np.abs(x).max())
    assert np.allclose(modal_frequencies(jnp.asarray(m_q)) ** 2, 1.0 / m_q)


@pytest.mark.parametrize("n", [1, 2, 7])
def test_decouple_diagonal_against_scipy(n):
    """The fast path for diagonal K (no Cholesky) against scipy's generalized eigensolver, and
    equal to the general ``decouple`` up to the eigenvectors' signs."""
    from nbody.decouple import decouple_diagonal

    rng = np.random.default_rng(10 + n)
    for _ in range(5):
        M = random_spd(rng, n)
        k = rng.uniform(20.0, 800.0, n)
        Q, m_q = (np.asarray(x) for x in decouple_diagonal(jnp.asarray(M), jnp.asarray(k)))
        assert np.allclose(m_q, scipy.linalg.eigh(M, np.diag(k), eigvals_only=True), rtol=1e-10)
        assert np.allclose(Q.T @ np.diag(k) @ Q, np.eye(n), atol=1e-10)
        assert np.allclose(Q.T @ M @ Q, np.diag(m_q), atol=1e-10 * m_q.max())
        Q_ref, _ = (np.asarray(x) for x in decouple(jnp.asarray(M), jnp.asarray(np.diag(k))))
        assert np.allclose(np.abs(Q), np.abs(Q_ref), atol=1e-9 * np.abs(Q_ref).max())


def test_batched_mode_sort_skips_only_batches_in_order():
    """``decouple._ascending`` (batched: argsort only if some member is out of order) gives
    bitwise numpy's stable argsort and gather, on batches in order, with one member out of
    order, with ties and with NaN, batched and unbatched."""
    import importlib

    dec = importlib.import_module("nbody.decouple")  # the module, not the function of that name
    rng = np.random.default_rng(3)
    batched = jax.jit(jax.vmap(dec._ascending))
    in_order = np.sort(rng.uniform(0.1, 2.0, (64, 7)), axis=1)
    one_swapped = in_order.copy()
    one_swapped[17, [2, 3]] = one_swapped[17, [3, 2]]
    ties = in_order.copy()
    ties[5, 4] = ties[5, 3]
    with_nan = in_order.copy()
    with_nan[9, 1] = np.nan
    for m_q in (in_order, one_swapped, ties, with_nan, rng.uniform(0.1, 2.0, (64, 7))):
        V = rng.normal(size=(64, 7, 7))
        order = np.argsort(m_q, axis=1, kind="stable")
        want_m = np.take_along_axis(m_q, order, axis=1)
        want_V = np.take_along_axis(V, order[:, None, :], axis=2)
        got_m, got_V = (np.asarray(x) for x in batched(m_q, V))
        np.testing.assert_array_equal(got_m, want_m)
        np.testing.assert_array_equal(got_V, want_V)
        one_m, one_V = (np.asarray(x) for x in jax.jit(dec._ascending)(m_q[17], V[17]))
        np.testing.assert_array_equal(one_m, want_m[17])
        np.testing.assert_array_equal(one_V, want_V[17])
