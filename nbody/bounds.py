"""Control region decoupling (Sec. IV-B, eqs. (33)-(35), Algorithm 1): bounds of the modal inputs.

Joint motor velocities u (the paper's u = theta_dot) live in the box Omega = {|u_i| <= u_max,i}
(33). The modal inputs are u_Q = Q^-1 u, so u = Q u_Q, and the admissible modal region is
Omega_Q = Q^-1(Omega) (34), a parallelepiped. The controller needs a box B(c) = {|u_Q,j| <= c_j}
inside Omega_Q, i.e. with Q B(c) inside Omega, so that each mode can be braked on its own.

Closed form. For u_Q in B(c), |(Q u_Q)_i| = |sum_j Q_ij u_Q,j| <= sum_j |Q_ij| c_j, with equality
at the vertex u_Q,j = c_j sign(Q_ij). Hence Q B(c) is inside Omega iff

    sum_j |Q_ij| c_j <= u_max,i   for every joint i,                                    (*)

which is linear in c. For the paper's scaled box c = k * ref the largest admissible scale is

    k = min_i u_max,i / sum_j |Q_ij| ref_j,

attained (one joint at its limit at one vertex). Algorithm 1 enumerates vertices instead; both
are implemented and agree (tests).

Errata of Algorithm 1 (docs/theory.md), resolved: (i) a box in R^n has 2^n vertices, not 2n;
(ii) the vertices enumerated are those of the candidate *modal* box, and they are mapped to joint
space by u = Q u_Q: "v_i,Q <- Q v_i" is therefore right if read as the joint-space image of a modal
vertex (it is the containment test Q B(c) in Omega, equivalent to B(c) in Q^-1(Omega) = Omega_Q of
(34)); (iii) the binding joint of a vertex is the one with the largest ratio |u_i| / u_max,i, not
the largest difference |u_i| - u_max,i (they differ when the u_max,i differ); (iv) k must start
at +inf, not 1: with K-orthonormal Q the modal inputs carry units of sqrt(stiffness) * rad/s and
k can exceed 1.

What the paper's box is scaled from. Algorithm 1 returns k * u_max: mode j gets the reference
u_max,j of joint j, pairing modes and joints by index. We keep that ("paper" method, modes in
the ascending-m_q order of ``decouple``) because it is the paper's definition and reduces to a
cube for equal u_max, but note the pairing has no physical meaning; the ``balanced`` method
below removes it.

Eq. (35), min(u_max) / ||u_max||_2 * u_max <= u'_Q,max <= u_max, holds only for orthonormal Q
(K = kappa I, expressed in the orthonormal coordinates U = sqrt(kappa) Q): each row of U has unit
2-norm, so sum_j |U_ij| u_max,j <= ||u_max||_2 (Cauchy-Schwarz) gives the lower bound, and for the
joint i* with the smallest limit, sum_j |U_i*j| u_max,j >= min(u_max) ||U_i*||_1 >= min(u_max)
gives k <= 1. For a general K-orthonormal Q neither bound holds (tests show counterexamples).

Balanced bounds (beyond the paper). Mode j with modal state (qdot_Q,j, phi_Q,j), frequency
omega_j and bound b_j starts at normalized radius rho_j = R_j / b_j, R_j = sqrt(qdot_Q,j^2 +
omega_j^2 phi_Q,j^2). For D = 0 and no deflection limit its minimum braking time is at most
tau_max(rho_j) / omega_j, where tau_max(rho) is the worst case over the state's phase angle
(``worst_braking_time``); for large rho it is ~ pi rho / 2, so the time scales ~ 1 / b_j. The
balanced bounds minimize the predicted time of the slowest mode, max_j tau_max(R_j / b_j) /
omega_j, subject to (*). Each prediction is decreasing in its b_j, so for a target time T the
least bounds are b_j(T) = R_j / r_in(omega_j T) with r_in = tau_max^-1 in closed form; T is found
by bisection on the feasibility of (*) (monotone in T), starting from the paper box's own
prediction, which is feasible. The result is then scaled up until a joint is at its limit.
The cost is a fixed number of (n x n) matrix-vector products per control step, and the predicted
time is never above the paper box's (by construction; tested). With dt > 0 the prediction adds
the sampled law's loss of up to one step per switch (switches are pi apart): t_j =
tau_max(rho_j) (1/omega_j + dt/pi) + dt, inverted the same way.

The controller (``controller.brake_command``, "decoupled-balanced") computes these bounds once,
at activation, and then uses them as the reference of a scaled box (closed form above with
ref = those bounds), because re-balancing at every step lets the bounds shrink with the
amplitudes and the modes then decay only geometrically.

Modal deflection bounds (issue 16, beyond the paper: the deflection analogue of Algorithm 1).
Joint deflection limits |phi_i| <= phi_max,i bound the joint deflections phi = Q phi_Q; in modal
coordinates they are the polytope {phi_Q: |(Q phi_Q)_i| <= phi_max,i}, the image of a box under
Q^-1 as Omega_Q is in (34). A modal box {|phi_Q,j| <= c_j} lies inside it iff

    sum_j |Q_ij| c_j <= phi_max,i   for every joint i,                                  (**)

the same condition as (*) with u replaced by phi, so the same closed form gives the largest box
of a given shape ref: c = k ref, k = min_i phi_max,i / sum_j |Q_ij| ref_j (``deflection_box``).
Shapes: "paper" (ref = phi_max, modes and joints paired by index as in Algorithm 1) and
"balanced" (ref = the deflection each mode needs to brake, see ``deflection_need``). In the
normalization of mode j (u_max = b_j, omega = omega_j) the limit is |p_j| <= sqrt_esl,j with

    sqrt_esl,j = omega_j c_j / b_j                                                      (***)

(``modal_sqrt_esl``), and each mode is braked by the 1-DOF law with that limit
(``nbody.controller_limited``). docs/nbody.md proves that this keeps every joint within its
limit under the decoupled model.
"""

import itertools

import jax
import jax.numpy as jnp
import numpy as np

METHODS = ("paper", "balanced")
_BISECTION_STEPS = 40  # halves [0, T_paper]: 2^-40 ~ 1e-12 relative
_AMPLITUDE_FLOOR = 1e-9  # relative to the paper bound: a mode at rest still gets a bound


def scaled_box_factor(Q, u_max, ref):
    """Largest k with Q B(k ref) inside the joint box: min_i u_max,i / sum_j |Q_ij| ref_j."""
    return jnp.min(u_max / (jnp.abs(Q) @ ref))


def joint_load(Q, u_max, c):
    """max_i sum_j |Q_ij| c_j / u_max,i: the worst joint's share of its limit over the box B(c)."""
    return jnp.max((jnp.abs(Q) @ c) / u_max)


def algorithm1(Q, u_max):
    """Algorithm 1, corrected (see module docstring): k by enumerating the 2^n modal vertices.

    Returns k such that the modal box {|u_Q,j| <= k u_max,j} maps inside the joint box.
    Exponential in n; a reference for the closed form, not for the control loop.
    """
    n = Q.shape[-1]
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=n)))  # (2^n, n), static
    vertices = signs * u_max[None, :]  # modal vertices of the reference box k = 1
    joint = vertices @ Q.T  # u = Q u_Q for every vertex
    worst = jnp.max(jnp.abs(joint) / u_max[None, :], axis=1)  # binding joint: largest ratio
    return jnp.min(1.0 / worst)  # k starts at +inf, shrinks to the tightest vertex


def worst_braking_time(rho):
    """Worst-case (over phase angle) minimum braking time tau_max(rho), normalized, D = 0.

    For v' = p, p' = s - v, |s| <= 1, the set brakable within tau has support function
    h(alpha) = int_0^tau |sin(t - alpha)| dt, whose minimum over alpha (the inscribed radius) is
    r_in(tau) = 2 m + 2 (1 - cos(delta / 2)), tau = m pi + delta, 0 <= delta < pi. Every state
    of radius rho is brakable within tau_max(rho) = r_in^-1(rho) = m pi + 2 arccos(1 - r / 2),
    with rho = 2 m + r, 0 <= r < 2, and one state of that radius needs exactly that long.
    """
    m = jnp.floor(rho / 2.0)
    r = rho - 2.0 * m
    return m * jnp.pi + 2.0 * jnp.arccos(jnp.clip(1.0 - r / 2.0, -1.0, 1.0))


def inscribed_radius(tau):
    """r_in(tau): radius of the largest disc brakable within normalized time tau (D = 0)."""
    m = jnp.floor(tau / jnp.pi)
    delta = tau - m * jnp.pi
    return 2.0 * m + 2.0 * (1.0 - jnp.cos(delta / 2.0))


def _seconds_per_unit(omega, dt):
    """Seconds per unit of normalized braking time, sampling included: 1/omega_j, plus dt/pi
    because a law sampled every dt loses up to a step per switch, and switches are pi apart."""
    return 1.0 / omega + dt / jnp.pi


def predicted_braking_time(R, b, omega, dt=0.0):
    """Predicted time [s] for the slowest mode (D = 0): max_j tau_max(R_j / b_j) / omega_j in
    continuous time (dt = 0); for a law sampled every dt, max_j tau_max (1/omega_j + dt/pi) + dt.
    """
    return jnp.max(worst_braking_time(R / b) * _seconds_per_unit(omega, dt)) + dt


def modal_input_bounds(Q, u_max, method="paper", *, amplitude=None, omega=None, dt=0.0):
    """Per-mode bounds b (n,) with sum_j |Q_ij| b_j <= u_max,i (so |Q u_Q| <= u_max on B(b)).

    Args:
        Q: (n, n) modal matrix of ``decouple`` (u = Q u_Q).
        u_max: (n,) joint motor velocity limits theta_dot_max [rad/s].
        method: "paper" (Algorithm 1 / closed form: b = k u_max) or "balanced".
        amplitude: (n,) modal amplitudes R_j = |(qdot_Q,j, omega_j phi_Q,j)| (balanced only).
        omega: (n,) modal frequencies [rad/s] (balanced only).
        dt: control period [s] of the sampled law, for the prediction (balanced only).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    paper = scaled_box_factor(Q, u_max, u_max) * u_max
    if method == "paper":
        return paper
    if amplitude is None or omega is None:
        raise ValueError("method='balanced' needs amplitude and omega")
    R = jnp.maximum(amplitude, _AMPLITUDE_FLOOR * paper)

    per_unit = _seconds_per_unit(omega, dt)

    def bounds_at(T):
        return R / inscribed_radius(jnp.maximum(T - dt, 0.0) / per_unit)

    def bisect(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        ok = joint_load(Q, u_max, bounds_at(mid)) <= 1.0
        return jnp.where(ok, lo, mid), jnp.where(ok, mid, hi)

    t_paper = predicted_braking_time(R, paper, omega, dt)
    _, t_hi = jax.lax.fori_loop(0, _BISECTION_STEPS, bisect, (jnp.zeros_like(t_paper), t_paper))
    b = bounds_at(t_hi)
    return b / joint_load(Q, u_max, b)


DEFLECTION_METHODS = ("paper", "balanced")


def deflection_box(Q, phi_max, ref=None):
    """Modal deflection bounds c (n,) of the largest box of shape ref inside the joint limits:
    c = k ref with k = min_i phi_max,i / sum_j |Q_ij| ref_j, so that (**) holds with one joint
    at its limit (module docstring). ref: (n,) positive; None: phi_max (the "paper" pairing).

    Q: (n, n) modal matrix of ``decouple`` (phi = Q phi_Q); phi_max: (n,) joint limits [rad].
    """
    ref = phi_max if ref is None else ref
    return scaled_box_factor(Q, phi_max, ref) * ref


def deflection_need(amplitude, b, omega):
    """The modal deflection mode j needs to brake without a limit, (R_j + b_j) / omega_j.

    D = 0, normalized: on an arc with input s = +-1 the state (v - s, p) turns on a circle about
    (s, 0), so from radius rho = R_j / b_j the first arc reaches |p| <= rho + 1, and later arcs
    are smaller (each half period shrinks the radius by 2). In modal units phi_Q = b_j p /
    omega_j this is (R_j + b_j) / omega_j: the shape of the "balanced" deflection box.
    """
    return (amplitude + b) / omega


def modal_sqrt_esl(c, b, omega):
    """sqrt_esl,j = omega_j c_j / b_j (***): mode j's deflection limit in its normalization."""
    return omega * c / b
