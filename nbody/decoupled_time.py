"""The decoupled problem's own optimum: what the Fig. 12 law could achieve at best (issue 7).

Sec. IV replaces the coupled problem (29)-(30) by n modal problems (32) with the shrunk modal
box of Algorithm 1 (``bounds.modal_input_bounds``, "paper"). At the configuration of activation,
with M frozen and D = 0, each mode j then brakes at best in its 1-DOF minimum time
(``reachset.braking.brake_unconstrained``, exact, continuous time), and the arm in

    T_dec = max_j t_f(v_j, p_j) / omega_j,   v_j = qdot_Q,j / b_j,  p_j = omega_j phi_Q,j / b_j.

Against the coupled optimum (``nbody.lp_bound``, exact rest) this splits the gap of the
"decoupled" controller into the price of decoupling (T_dec / T_coupled: the shrunk box and the
per-mode optimization, the paper's first two reasons for suboptimality) and what the real law
loses on top (sampling at 1 kHz, the changing M(q), Coriolis forces, and the braking criterion).
Written for one state; deflection limits are not considered (none in the experiment).
"""

import jax
import jax.numpy as jnp

from nbody import bounds
from nbody.decouple import decouple, modal_frequencies, modal_inverse


def decoupled_braking_time(M, stiffness, u_max, qdot, phi):
    """T_dec [s] (module docstring). M (n, n); stiffness, u_max, qdot, phi (n,)."""
    from reachset.braking import brake_unconstrained

    K = jnp.diag(stiffness)
    Q, m_q = decouple(M, K)
    omega = modal_frequencies(m_q)
    Qinv = modal_inverse(Q, K)
    b = bounds.modal_input_bounds(Q, u_max, "paper")
    v, p = Qinv @ qdot / b, omega * (Qinv @ phi) / b
    t_f = jax.vmap(lambda a, c: brake_unconstrained(a, c, 0.0).t_f)(v, p)
    return jnp.max(t_f / omega)
