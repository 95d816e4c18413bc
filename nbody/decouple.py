"""Dynamics decoupling, eqs. (31)-(32): the generalized eigenproblem M Q = K Q M_Q.

With Q normalized so that Q^T K Q = I and Q^T M Q = diag(m_q) (= M_Q), the coordinates
q_Q = Q^-1 q, theta_Q = Q^-1 theta turn M qdd = K (theta - q) (30) into n decoupled unit-stiffness
oscillators m_q,j qdd_Q,j = theta_Q,j - q_Q,j (32), with eigenfrequencies omega_j = 1/sqrt(m_q,j)
and Q^-1 = Q^T K.

The paper's (31) calls Q orthonormal. It is K-orthonormal (Q^T K Q = I). It is orthonormal up to
a scale only for K = kappa I: then Q = U / sqrt(kappa) with U orthonormal (U^T U = I, the
eigenvectors of M), and m_q = kappa^-1 * eig(M).

Written for one example; callers batch with ``jax.vmap``.
"""

import jax.numpy as jnp
import jax.scipy.linalg as jsl


def decouple(M, K):
    """M (n, n), K (n, n) -> (Q (n, n), m_q (n,)) with Q^T K Q = I and Q^T M Q = diag(m_q),
    m_q ascending (fastest mode first).

    Method: K = L L^T (Cholesky), then the ordinary symmetric eigenproblem
    L^-1 M L^-T = V diag(m_q) V^T (``eigh``) and Q = L^-T V. Both M and K must be symmetric
    positive definite; only their lower triangles are read.
    """
    L = jnp.linalg.cholesky(K)
    Linv_M = jsl.solve_triangular(L, M, lower=True)
    A = jsl.solve_triangular(L, Linv_M.T, lower=True)  # L^-1 M L^-T (M symmetric)
    m_q, V = jnp.linalg.eigh(0.5 * (A + A.T))
    Q = jsl.solve_triangular(L.T, V, lower=False)
    return Q, m_q


def modal_inverse(Q, K):
    """Q^-1 = Q^T K, exact for K-orthonormal Q (no matrix inverse needed)."""
    return Q.T @ K


def modal_frequencies(m_q):
    """omega_j = 1/sqrt(m_q,j) [rad/s] of the unit-stiffness modal oscillators (32)."""
    return 1.0 / jnp.sqrt(m_q)
