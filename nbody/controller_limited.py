"""Decoupled braking within joint deflection limits (issue 16): "decoupled-limited" and
"decoupled-limited-balanced".

The paper's n-DOF law (Sec. IV, ``nbody.controller``) calls the 1-DOF feedback with
sqrt_esl = inf: it ignores the deflection limit. These controllers keep Fig. 12's structure and
add the deflection analogue of Algorithm 1 (``nbody.bounds``):

1. M(q), K = diag(K_J); decouple (31): Q, omega_j; modal state qdot_Q = Q^-1 qdot,
   phi_Q = Q^-1 phi.
2. Modal input bounds b: the paper box of Algorithm 1 (closed form, ``bounds.modal_input_bounds``).
3. Modal deflection bounds c with sum_j |Q_ij| c_j <= phi_max,i (``bounds.deflection_box``):
   "decoupled-limited" scales the box of shape phi_max (modes and joints paired by index, as
   the paper pairs the input limits); "decoupled-limited-balanced" scales the box of the shape
   each mode needs, (R_j + b_j) / omega_j (``bounds.deflection_need``), taken once at
   activation and carried along the modes by eigenvector overlap (as "decoupled-balanced"
   carries its input bounds), so the box stays fixed while the arm brakes.
4. Per mode, sqrt_esl,j = omega_j c_j / b_j (``bounds.modal_sqrt_esl``) and the 1-DOF braking law
   with that limit, ``reachset.feedback.brake_feedback_limited`` (the time-optimal plan with
   boundary arcs, re-planned every call, its mean input over the step h = omega_j dt); near
   rest the two-step deadbeat inputs of the discrete mode (``controller.deadbeat``) take over
   when they are admissible and keep |p_j| <= sqrt_esl,j.
5. u = Q (b * s).

Guarantee (docs/nbody.md, tests/test_deflection_limits.py): under the decoupled model (M
frozen, modal damping diagonal), if every mode's state lies in its brakable set B(sqrt_esl,j, D_j)
the arm brakes and |phi_i| <= phi_max,i at all times, |u_i| <= u_max,i. A mode outside its B has
no plan; the law then returns the unconstrained law saturated at the limit (its fallback), and
the limit can be exceeded. Sampling adds an O(dt^2) overshoot where a plan enters a boundary arc.

Cost: brake_feedback_limited is two time-optimal solves per mode and step (~3e-4 s of CPU per
call against ~1e-7 s for the closed-form law of "decoupled"); the injected ``feedback`` of
``brake_command`` is not used.
Without ``phi_max`` the limits are the model's valid range ``lwr4.PHI_MAX`` for every joint.
"""

import jax
import jax.numpy as jnp

from nbody import bounds as _bounds
from nbody import lwr4
from nbody.controller import (
    Step,
    _balanced_reference,  # the overlap carry of "decoupled-balanced", reused for c
    deadbeat,
    register_controller,
    step_matrices,
)
from nbody.decouple import decouple, modal_frequencies, modal_inverse

LIMITED = ("decoupled-limited", "decoupled-limited-balanced")


def joint_limits(st: Step):
    """(n,) deflection limits [rad] of a step: st.phi_max, or lwr4.PHI_MAX for every joint."""
    if st.phi_max is None:
        return jnp.full(st.qdot.shape, lwr4.PHI_MAX)
    return jnp.broadcast_to(jnp.asarray(st.phi_max, dtype=float), st.qdot.shape)


def mode_input(v, p, sqrt_esl, damping, h, discretization="euler"):
    """One mode's normalized input s in [-1, 1]: the deadbeat pair where it is admissible and
    stays within |p| <= sqrt_esl over its two steps, else the limited law's mean over h."""
    from reachset.feedback import brake_feedback_limited

    s = brake_feedback_limited(v, p, sqrt_esl, damping, h)
    s0, s1 = deadbeat(v, p, h, discretization)
    ad, bd = step_matrices(h, discretization)
    p1 = (ad @ jnp.stack([v, p]) + bd * s0)[1]
    capture = (jnp.abs(s0) <= 1.0) & (jnp.abs(s1) <= 1.0) & (jnp.abs(p1) <= sqrt_esl)
    return jnp.where(capture, s0, s)


def modal_limits(Q, omega, b, phi_max, ref=None):
    """(c, sqrt_esl) of the modal deflection box of shape ref (None: phi_max) and (***)."""
    c = _bounds.deflection_box(Q, phi_max, ref)
    return c, _bounds.modal_sqrt_esl(c, b, omega)


def _limited_law(balanced: bool):
    def law(st: Step):
        K = jnp.diag(st.stiffness)
        Q, m_q = decouple(st.M, K)
        omega = modal_frequencies(m_q)
        Qinv = modal_inverse(Q, K)
        qdot_q, phi_q = Qinv @ st.qdot, Qinv @ st.phi
        phi_max = joint_limits(st)
        b = _bounds.modal_input_bounds(Q, st.u_max, "paper")
        state, ref = st.state, None
        if balanced:
            need = _bounds.deflection_need(jnp.hypot(qdot_q, omega * phi_q), b, omega)
            ref, state = _balanced_reference(state, Q, K, need)
        _, sqrt_esl = modal_limits(Q, omega, b, phi_max, ref)
        damping = 0.5 * jnp.diagonal(Q.T @ jnp.diag(st.joint_damping) @ Q) * omega
        modes = jax.vmap(mode_input, in_axes=(0, 0, 0, 0, 0, None))
        s = modes(
            qdot_q / b, omega * phi_q / b, sqrt_esl, damping, omega * st.dt, st.discretization
        )
        return Q @ (b * s), state

    return law


register_controller(
    "decoupled-limited",
    _limited_law(False),
    color="#9467bd",
    description="Fig. 12 within joint deflection limits: modal deflection box of shape "
    "phi_max, the 1-DOF limited law per mode",
)
register_controller(
    "decoupled-limited-balanced",
    _limited_law(True),
    color="#e377c2",
    description="decoupled-limited with the modal deflection box shaped by each mode's need, "
    "anchored at activation",
)
