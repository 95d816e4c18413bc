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

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
from jax.custom_batching import custom_vmap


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


def decouple_diagonal(M, k):
    """``decouple`` for a diagonal K = diag(k) (the elastic joints' stiffnesses, k > 0), without
    the Cholesky factor and triangular solves: L = diag(sqrt k), so L^-1 M L^-T is M scaled by
    1 / sqrt(k_i k_j) and Q = V / sqrt(k) row-wise. Same (Q, m_q) up to rounding (tests)."""
    r = 1.0 / jnp.sqrt(k)
    A = M * r[:, None] * r[None, :]
    m_q, V = jnp.linalg.eigh(0.5 * (A + A.T))
    return V * r[:, None], m_q


JACOBI_SWEEPS = 1  # cyclic sweeps per control step of the tracked decoupling (tests: error)


def _jacobi_sweep(a, v):
    """One cyclic Jacobi sweep (Golub & Van Loan, Alg. 8.5.3) on the symmetric matrix a and the
    accumulated rotations v, both given as nested lists of scalars (so that, batched, every
    operation is elementwise and XLA fuses the sweep into a few loops instead of n(n-1)/2
    scatters): each rotation in the (p, q) plane zeros a_pq."""
    n = len(a)
    for p in range(n - 1):
        for q in range(p + 1, n):
            apq = a[p][q]
            nonzero = apq != 0
            tau = (a[q][q] - a[p][p]) / jnp.where(nonzero, 2.0 * apq, 1.0)
            t = jnp.where(tau >= 0, 1.0, -1.0) / (jnp.abs(tau) + jnp.sqrt(1.0 + tau * tau))
            t = jnp.where(nonzero, t, 0.0)
            c = 1.0 / jnp.sqrt(1.0 + t * t)
            s = t * c
            app, aqq = a[p][p] - t * apq, a[q][q] + t * apq
            for r in range(n):  # columns p, q of a (and rows, by symmetry)
                if r in (p, q):
                    continue
                arp, arq = a[r][p], a[r][q]
                a[r][p] = a[p][r] = c * arp - s * arq
                a[r][q] = a[q][r] = s * arp + c * arq
            a[p][p], a[q][q] = app, aqq
            a[p][q] = a[q][p] = jnp.zeros_like(apq)
            for r in range(n):
                vrp, vrq = v[r][p], v[r][q]
                v[r][p] = c * vrp - s * vrq
                v[r][q] = s * vrp + c * vrq
    return a, v


def _sort_modes(m_q, V):
    """(m_q, V) with the modes sorted by ascending m_q (argsort, then V's columns gathered).

    Batched, the sort runs only if some member of the batch is out of order
    (``_ascending_batch``): a tracked basis was sorted one step earlier and one Jacobi sweep
    rarely swaps two modes, so the batch is nearly always in order already. Skipping is exact:
    argsort is stable, so a non-decreasing m_q sorts to itself."""
    order = jnp.argsort(m_q)
    return m_q[order], V[:, order]


_ascending = custom_vmap(_sort_modes)


@_ascending.def_vmap
def _ascending_batch(axis_size, in_batched, m_q, V):
    m_q, V = (
        x if batched else jnp.broadcast_to(x, (axis_size, *x.shape))
        for x, batched in zip((m_q, V), in_batched, strict=True)
    )
    in_order = jnp.all(m_q[:, 1:] >= m_q[:, :-1])
    out = jax.lax.cond(in_order, lambda *a: a, jax.vmap(_sort_modes), m_q, V)
    return out, (True, True)


def decouple_tracked(M, k, V_prev, sweeps=JACOBI_SWEEPS):
    """``decouple_diagonal`` warm-started from the previous step's eigenvectors V_prev (of
    L^-1 M L^-T, orthogonal): M(q) changes little in one step, so V_prev^T A V_prev is nearly
    diagonal and cyclic Jacobi sweeps, which converge quadratically, restore it (one sweep per
    step: the error stays at the square of one step's change; tests against eigh along a run).
    Returns (Q, m_q ascending, V) with V the new eigenvectors, sorted like m_q, for the next
    step. Replaces the LAPACK eigh of every step by n(n-1)/2 plane rotations."""
    r = 1.0 / jnp.sqrt(k)
    A = M * r[:, None] * r[None, :]
    A = V_prev.T @ (0.5 * (A + A.T)) @ V_prev
    n = A.shape[0]
    a = [[A[i, j] for j in range(n)] for i in range(n)]
    v = [[V_prev[i, j] for j in range(n)] for i in range(n)]
    for _ in range(sweeps):
        a, v = _jacobi_sweep(a, v)
    m_q = jnp.stack([a[i][i] for i in range(n)])
    V = jnp.stack([jnp.stack(row) for row in v])
    m_q, V = _ascending(m_q, V)
    return V * r[:, None], m_q, V


def modal_inverse(Q, K):
    """Q^-1 = Q^T K, exact for K-orthonormal Q (no matrix inverse needed)."""
    return Q.T @ K


def modal_frequencies(m_q):
    """omega_j = 1/sqrt(m_q,j) [rad/s] of the unit-stiffness modal oscillators (32)."""
    return 1.0 / jnp.sqrt(m_q)
