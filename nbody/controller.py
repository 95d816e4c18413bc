"""The braking controller of Fig. 12, as pure functions (model first, no jit inside).

Each control step (period dt):

1. M(q) from the simulator, K = diag(K_J); decouple (31): Q, m_q, omega_j = 1/sqrt(m_q,j).
2. Modal state qdot_Q = Q^-1 qdot, phi_Q = Q^-1 phi with phi = theta_d - q, Q^-1 = Q^T K.
3. Modal input bounds b (Algorithm 1 / closed form, or balanced; ``bounds``).
4. Per mode, the 1-DOF time-optimal braking feedback on the normalized state
   v_j = qdot_Q,j / b_j, p_j = omega_j phi_Q,j / b_j (the normalization of docs/theory.md with
   u_max = b_j):
   s_j = feedback(v_j, p_j, sqrt_esl, D_j), u_Q,j = b_j s_j.
5. Retransform u = Q u_Q; the caller integrates theta_d += u dt and sends theta_d to the joint
   impedance controller tau = K_J (theta_d - q) - D_J qdot (+ gravity compensation).

The feedback is injected (``feedback(v, p, sqrt_esl, damping) -> s`` in [-1, 1], scalar, vmap-able;
the product is ``reachset.feedback.brake_feedback``). It is called with sqrt_esl = inf: no
deflection limit, as in the experiment (a joint-space limit |phi_i| <= phi_max,i has no exact
per-mode counterpart, so deflection limits are not handled here). Modal damping ratios are taken
from the diagonal of Q^T D_J Q (exact for damping proportional to stiffness; D = 0 in the
experiment). Note that the 1-DOF model (7) damps the deflection rate, the impedance law damps
qdot; the feedback sees D_j as if it were (7)'s.

Sampled-data layer (beyond the paper; ``sampled=False`` switches it off). A bang-bang law held
over 1 ms steps switches up to a step late and then chatters along the switching curve and around
the origin (|phi| ~ u_max dt, forever). Two corrections use only the injected law and the
mode's one-step map (``step_matrices``): (a) where the law would switch within the step, the
step's input is cut so that the step ends on the switching surface (``_sampled``); (b) where
the two-step deadbeat inputs of the discrete mode are admissible (|s| <= 1), they are used, which
brings the linear mode exactly to rest. On a linear mode this brakes within about one step of
the continuous minimum time (tests).

Baseline (beyond the paper): "damping-injection" skips steps 1-4 and sends the classical
series-damper law of ``nbody.damping`` (theta_dot_d = -k phi per joint, gain tuned per
stiffness), the reference against which the braking study measures the laws above.

Registry: the controllers are registered laws (``register_controller(name, law, color=...,
description=...)``, ``law(Step) -> (u, BrakeState)``); ``CONTROLLERS`` is a live view of the
names. `reachset brake --controller`, the braking study (``study.controllers`` and its
default), the figures' colours and the benchmarks read the registry, so adding a controller is
one registration. ``brake_command`` applies the safety check and clip below to every law.

Cost of a step (``fast``, default True; docs/performance.md). The same step, cheaper: K is
diagonal, so the decoupling scales M by 1/sqrt(K_i K_j) instead of a Cholesky factor and two
triangular solves, and its eigenvectors are tracked from step to step by one cyclic Jacobi sweep
(``decouple.decouple_tracked``, warm-started from ``BrakeState.basis``, which the engines set
with ``tracked_state`` and update at every step) instead of an eigh; the deadbeat inputs come
from Cramer's rule, and the modes are re-sorted only when some arm of the batch has two of them
out of order (``decouple._ascending``). The sampled-data layer evaluates
``reachset.switching.brake_sign`` where the injected law is ``brake_feedback`` (the same law
with its damping constants computed once per mode and a polynomial atan2; equal up to
rounding, tests/test_switching_fast.py), reads each bisection midpoint's piece of S_b off the
two end states instead of searching it (``_fast_sampled_modes``), and runs on the modes of all
runs of a batch flattened into one axis (``_mode_law``: XLA's CPU loops over a (batch, 7) array
are ~2.4x slower); its inputs then equal the reference layer's to 1e-12
(tests/test_nbody_fast_cut.py). Where every mode of the batch is undamped (D = 0, the paper's
experiment), the layer takes the law's D = 0 branch (a ``lax.cond`` on the flattened batch):
the first piece of S_b is the unit circle about (1, 0), so the spiral's atan2 and exp and the
piece search's log1p / exp / expm1 drop out (``_undamped_sign_located``, bitwise the general
law), and the cut is a root of a quadratic instead of a bisection (``_crossing_undamped``; it
stops 2^-12 short of S_b where the bisection stops anywhere within 2^-11, so the inputs differ
from the reference layer's by up to that bracket; tests/test_nbody_fast_cut_undamped.py).
``fast=False`` is the reference step; the tests compare the two (braking within one control
step).

Safety: |u_i| <= u_max,i holds by construction of the bounds; it is checked at every step
(``Command.excess``, from the command before the final clip) and then enforced by a clip, so no
command ever exceeds the limit, whatever the feedback returns (``Command.ratio``).
"""

import functools
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap

from nbody import bounds as _bounds
from nbody.damping import damping_injection
from nbody.decouple import (
    decouple,
    decouple_diagonal,
    decouple_tracked,
    modal_frequencies,
    modal_inverse,
)
from reachset.feedback import brake_feedback
from reachset.switching import (
    SignedPiece,
    brake_sign,
    brake_sign_in_piece,
    brake_sign_located,
    law_constants,
)

DISCRETIZATIONS = ("euler", "zoh")
_LOOKAHEAD_STEPS = 12  # bisection on s in [-1, 1]: 2^-11; the step ends ~5e-4 h off the curve
# the fast step's bisection (damped modes, and undamped ones the closed form leaves): the same.
# Measured: 8 steps keep every frozen LWR4 mode within one step of the 12-step reference but
# lose one step against the 1-DOF minimum time of some modes (tests/test_nbody_linear.py's
# 2-step tolerance).
_FAST_LOOKAHEAD_STEPS = 12
_CUT_MARGIN = 2.0**-12  # the closed-form cut's stop short of S_b, in units of the input bound


class Command(NamedTuple):
    """One control step's result. u: (n,) commanded theta_dot_d [rad/s], clipped to the limits;
    ratio: max_i |u_i| / u_max,i of that command (<= 1); excess: max_i |u_i| / u_max,i - 1 of
    the command before the clip (<= 0 up to rounding: the bounds guarantee it; checked)."""

    u: jnp.ndarray
    ratio: jnp.ndarray
    excess: jnp.ndarray


def impedance_torque(theta_d, q, qdot, stiffness, joint_damping):
    """Joint impedance law of the position interface: tau = K_J (theta_d - q) - D_J qdot [Nm]."""
    return stiffness * (theta_d - q) - joint_damping * qdot


def step_matrices(h, discretization="euler"):
    """(Ad, Bd) of one normalized mode v' = p, p' = s - v over a step h = omega dt.

    "euler": the simulator's step (semi-implicit Euler, command applied at the step start):
    p+ = p + h s, v' = v + h p+, p' = p+ - h v'. "zoh": exact flow with the motor ramping.
    """
    if discretization == "euler":
        ad = jnp.array([[1.0, h], [-h, 1.0 - h * h]])
        bd = jnp.array([h * h, h - h**3])
    elif discretization == "zoh":
        c, s = jnp.cos(h), jnp.sin(h)
        ad = jnp.array([[c, s], [-s, c]])
        bd = jnp.array([1.0 - c, s])
    else:
        raise ValueError(f"discretization must be one of {DISCRETIZATIONS}, got {discretization!r}")
    return ad, bd


def deadbeat(v, p, h, discretization="euler"):
    """Two-step deadbeat inputs (s0, s1) that bring (v, p) exactly to 0 on the discrete mode."""
    ad, bd = step_matrices(h, discretization)
    ctrb = jnp.stack([bd, ad @ bd], axis=1)
    x = jnp.stack([v, p])
    # x2 = Ad^2 x + Ad Bd s0 + Bd s1 = 0  ->  [Bd, Ad Bd] (s1, s0) = -Ad^2 x
    s1, s0 = jnp.linalg.solve(ctrb, -(ad @ (ad @ x)))
    return s0, s1


def _sampled(feedback, v, p, damping, h, discretization, steps=_LOOKAHEAD_STEPS):
    """The continuous law held over one step, cut where it would switch inside the step.

    If the law asks for s now but for something else at the state the step would end in, the
    switching surface is crossed within the step: the input is then the value in [-s, s] whose
    step ends on the surface (bisection on the affine map s -> Ad x + Bd s), so that the
    discrete trajectory follows the switching curve instead of chattering across it.
    """
    ad, bd = step_matrices(h, discretization)
    x = jnp.stack([v, p])

    def law_after(s):
        x1 = ad @ x + bd * s
        return feedback(x1[0], x1[1], jnp.inf, damping)

    s = feedback(v, p, jnp.inf, damping)
    g_s, g_other = law_after(s), law_after(-s)
    switches = (g_s != s) & (g_other != g_s)

    def bisect(_, bracket):  # invariant: law_after(lo) == g_s, law_after(hi) != g_s
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        same = law_after(mid) == g_s
        return jnp.where(same, mid, lo), jnp.where(same, hi, mid)

    lo, _ = jax.lax.fori_loop(0, steps, bisect, (s, -s))
    return jnp.where(switches, lo, s)


def deadbeat_closed_form(v, p, h, discretization="euler"):
    """``deadbeat`` by Cramer's rule on its 2 x 2 system (no LAPACK call; the fast path)."""
    ad, bd = step_matrices(h, discretization)
    c0, c1 = bd, ad @ bd
    x = jnp.stack([v, p])
    r = -(ad @ (ad @ x))
    det = c0[0] * c1[1] - c1[0] * c0[1]
    s1 = (r[0] * c1[1] - c1[0] * r[1]) / det
    s0 = (c0[0] * r[1] - r[0] * c0[1]) / det
    return s0, s1


def _sampled_law(feedback, damping, fast):
    """The law the sampled-data layer evaluates: on the fast step, the injected
    ``reachset.feedback.brake_feedback`` is replaced by its cheaper twin
    ``reachset.switching.brake_sign`` (the same law, equal up to rounding: tests), with the
    damping's constants computed once per mode; any other injected law is used as given."""
    if not (fast and feedback is brake_feedback):
        return feedback
    law = law_constants(damping)
    return lambda v, p, _sqrt_esl, _damping: brake_sign(v, p, law)


def _mode_inputs(feedback, v, p, damping, h, sampled, discretization, fast=False):
    if not sampled:
        return feedback(v, p, jnp.inf, damping)
    steps = _FAST_LOOKAHEAD_STEPS if fast else _LOOKAHEAD_STEPS
    law = _sampled_law(feedback, damping, fast)
    s = _sampled(law, v, p, damping, h, discretization, steps)
    solve = deadbeat_closed_form if fast else deadbeat
    s0, s1 = solve(v, p, h, discretization)
    capture = (jnp.abs(s0) <= 1.0) & (jnp.abs(s1) <= 1.0)
    return jnp.where(capture, s0, s)


class BrakeState(NamedTuple):
    """Controller memory (used by "decoupled-balanced" only; others pass it through).

    q_ref: (n, n) modal basis at the first active step; b_ref: (n,) balanced bounds there;
    anchored: () whether they are set. ``initial_state(n)`` gives the unset state.
    """

    q_ref: jnp.ndarray
    b_ref: jnp.ndarray
    anchored: jnp.ndarray
    basis: jnp.ndarray | None = None


def initial_state(n):
    return BrakeState(jnp.eye(n), jnp.ones(n), jnp.asarray(False))


def tracked_state(M, stiffness):
    """``initial_state`` with the decoupling basis of M (the fast path then tracks it from step
    to step, ``decouple.decouple_tracked``; the engines update it at every step, active or not)."""
    r = 1.0 / jnp.sqrt(stiffness)
    A = M * r[:, None] * r[None, :]
    _, V = jnp.linalg.eigh(0.5 * (A + A.T))
    return initial_state(M.shape[0])._replace(basis=V)


def keep_active(active, new, old):
    """The memory after a step: the new state where the command was applied (active), the old
    otherwise, except the tracked basis, which follows M at every step."""
    kept = jax.tree.map(
        lambda a, b: jnp.where(active, a, b), new._replace(basis=None), old._replace(basis=None)
    )
    return kept._replace(basis=new.basis)


def _balanced_reference(state, Q, K, b_now):
    """The anchored balanced bounds carried into the current modal basis.

    The modes of M(q) are re-sorted by frequency at every step and may swap order; the anchor
    b_ref is carried by eigenvector overlap, ref_j = sum_i (Q_ref^T K Q)_ij^2 b_ref,i. The
    overlap matrix is orthogonal (both bases are K-orthonormal), so its squares are doubly
    stochastic: a soft, continuous assignment that follows the modes, not their indices.
    """
    W = (state.q_ref.T @ K @ Q) ** 2
    ref = jnp.where(state.anchored, W.T @ state.b_ref, b_now)
    new = state._replace(
        q_ref=jnp.where(state.anchored, state.q_ref, Q),
        b_ref=jnp.where(state.anchored, state.b_ref, b_now),
        anchored=jnp.asarray(True),
    )
    return ref, new


# --- the controller registry -------------------------------------------------------------------


class Step(NamedTuple):
    """What a controller law sees at one control step (see ``brake_command`` for the units)."""

    feedback: Callable
    M: jnp.ndarray
    qdot: jnp.ndarray
    phi: jnp.ndarray
    stiffness: jnp.ndarray
    joint_damping: jnp.ndarray
    u_max: jnp.ndarray
    dt: float
    state: BrakeState
    sampled: bool
    discretization: str
    damping_gain: object
    phi_max: object = None  # (n,) joint deflection limits [rad] ("decoupled-limited"; issue 16)
    fast: bool = True


class Controller(NamedTuple):
    """A registered braking controller: ``law(step: Step) -> (u (n,), BrakeState)`` gives the
    motor velocity command before the safety clip (``brake_command`` checks and clips it);
    ``color`` is its colour in the figures; ``description`` one line for --help and docs."""

    name: str
    law: Callable
    color: str
    description: str


_REGISTRY: dict[str, Controller] = {}


def register_controller(
    name: str, law: Callable, *, color: str = "0.3", description: str = ""
) -> Controller:
    """Add a controller: the one registration that `reachset brake` (its --controller
    choices), the braking study (study.controllers and its default), the figures' colour table
    and the benchmarks pick up. Re-registering a name replaces it."""
    if not isinstance(name, str) or not name or name.strip() != name:
        raise ValueError(f"a controller name must be a non-empty string, got {name!r}")
    spec = Controller(name, law, color, description)
    _REGISTRY[name] = spec
    return spec


def unregister_controller(name: str) -> None:
    """Remove a registered controller (tests that register a dummy one clean up with this)."""
    _REGISTRY.pop(name, None)


def controller(name: str) -> Controller:
    """The registered controller `name` (ValueError naming the registered ones otherwise)."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"controller must be one of {tuple(_REGISTRY)}, got {name!r}") from None


_lookup = controller  # brake_command's argument `controller` shadows the function


class _Names(Sequence):
    """The registered controller names, in registration order (a live view of the registry)."""

    def __getitem__(self, i):
        return tuple(_REGISTRY)[i]

    def __len__(self):
        return len(_REGISTRY)

    def __contains__(self, name):
        return name in _REGISTRY

    def __repr__(self):
        return repr(tuple(_REGISTRY))


CONTROLLERS = _Names()


def _off(st: Step):
    return jnp.zeros_like(st.qdot), st.state


def _damping_injection(st: Step):  # classical baseline: no feedback law, no modes
    return damping_injection(st.M, st.phi, st.stiffness, st.u_max, st.dt, st.damping_gain), st.state


def _prepare_cut(v, p, damping, h, discretization, located=brake_sign_located):
    """One mode's law, end states and pieces for ``_fast_sampled_modes`` (product law;
    located: ``brake_sign_located`` or, for D = 0, ``_undamped_sign_located``)."""
    law = law_constants(damping)
    ad, bd = step_matrices(h, discretization)
    free = ad @ jnp.stack([v, p])
    s = located(v, p, law).bang
    ends = [located(*(free + bd * u), law) for u in (s, -s)]
    g_s, g_other = ends[0].bang, ends[1].bang
    same_half = ends[0].sign == ends[1].sign
    same = same_half & (ends[0].k == ends[1].k)
    # the segment's y = v - 2Dp is monotone in the input; it meets at most one boundary of the
    # pieces (y = 0, or the end u_k = a_k u_1 + b_k of the lower piece) if the ends are adjacent
    across_zero = ~same_half & (ends[0].k == 1) & (ends[1].k == 1)
    across_piece = same_half & (jnp.abs(ends[0].k - ends[1].k) == 1)
    lower = jnp.where(ends[0].k < ends[1].k, 0, 1)
    a_low = jnp.where(lower == 0, ends[0].a, ends[1].a)
    b_low = jnp.where(lower == 0, ends[0].b, ends[1].b)
    boundary = jnp.where(across_zero, 0.0, ends[0].sign * (a_low * law.u1 + b_low))
    y_s = (free + bd * s) @ jnp.array([1.0, -2.0 * damping])
    return {
        "law": law,
        "free": free,
        "bd": bd,
        "s": s,
        "g_s": g_s,
        "switches": (g_s != s) & (g_other != g_s),
        "adjacent": same | across_zero | across_piece,
        "same": same,
        "boundary": boundary,
        "side_s": jnp.sign(y_s - boundary),
        "pieces": [(e.sign, e.a, e.b) for e in ends],
    }


def _bisect(cut, law_at, steps):
    """``_sampled``'s bisection from the prepared cut; law_at(x1) is the law at the state x1."""

    def bisect(_, bracket):  # invariant: law(lo) == g_s, law(hi) != g_s
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        same = law_at(cut["free"] + cut["bd"] * mid) == cut["g_s"]
        return jnp.where(same, mid, lo), jnp.where(same, hi, mid)

    lo, _ = jax.lax.fori_loop(0, steps, bisect, (cut["s"], -cut["s"]))
    return lo


def _bisect_located(cut, steps):
    return _bisect(cut, lambda x1: brake_sign(x1[0], x1[1], cut["law"]), steps)


def _bisect_in_pieces(cut, steps):
    """The bisection with every midpoint's piece read off the two ends' (``_prepare_cut``)."""
    (sign_s, a_s, b_s), (sign_o, a_o, b_o) = cut["pieces"]

    def law_at(x1):
        y = x1[0] - 2.0 * cut["law"].damping * x1[1]
        near_s = cut["same"] | (jnp.sign(y - cut["boundary"]) == cut["side_s"])
        piece = [jnp.where(near_s, u, w) for u, w in ((sign_s, sign_o), (a_s, a_o), (b_s, b_o))]
        return brake_sign_in_piece(x1[0], x1[1], cut["law"], *piece)

    return _bisect(cut, law_at, steps)


def _undamped_piece_bang(v, p, law, sign, b):
    """``reachset.switching.brake_sign_in_piece`` for D = 0, without its angle and exp.

    At D = 0 the piece map has a_k = exp(0) = 1 and wd = sqrt(1 - 0) = 1, and the first piece
    is the unit circle about (1, 0): its radius r_curve = exp((D / wd) angle) / wd is exactly 1
    whatever the angle, so the atan2 and exp that the general law evaluates for it (about half
    of its cost) are left out, and so are the divisions by a_k = 1 and wd = 1 (exact). Every
    other operation is the general law's, in the same order: bitwise the same input at D = 0
    (tests/test_nbody_fast_cut_undamped.py)."""
    y0 = v - 2.0 * law.damping * p
    y1, p1 = sign * y0 - b, sign * p
    z2 = -((y1 - 1.0) + law.damping * p1)
    margin = jnp.where(p1 > 0.0, p1 + 1.0, 1.0 - jnp.hypot(p1, z2))
    bang = jnp.where(margin == 0, jnp.sign(y0), -sign * jnp.sign(margin))
    return jnp.where((v == 0) & (p == 0), 0.0, bang)


def _undamped_sign_located(v, p, law):
    """``reachset.switching.brake_sign_located`` for D = 0: the piece k = floor(y / 2) + 1, its
    map a_k = 1, b_k = 2 (k - 1) (the D = 0 branches of the general expressions, whose D > 0
    branches, a log1p, an exp and an expm1, are left out) and ``_undamped_piece_bang``.
    Bitwise the same at D = 0 (tests/test_nbody_fast_cut_undamped.py)."""
    y0 = v - 2.0 * law.damping * p
    sign = jnp.where(y0 >= 0.0, 1.0, -1.0)
    k = jnp.maximum(jnp.floor(sign * y0 / 2.0) + 1.0, 1.0)
    b = 2.0 * (k - 1.0)
    return SignedPiece(_undamped_piece_bang(v, p, law, sign, b), sign, k, jnp.ones_like(k), b)


def _circle_roots(cut, sign, b):
    """The two inputs u (and whether they are real) at which the step's end state
    x1 = free + bd u meets the circle (sign v - b - 1)^2 + p^2 = 1 of S_b's piece (sign, b)
    at D = 0 (``_undamped_piece_bang``: the law switches there where sign p <= 0): the roots of
    qa u^2 + 2 qb u + qc = 0, in the cancellation-free form q = -(qb + sgn(qb) sqrt(disc)),
    u = q / qa and qc / q."""
    (fv, fp), (bv, bp) = cut["free"], cut["bd"]
    alpha, w = sign * bv, sign * fv - b  # the end state's y1 = w + alpha u, p1 = delta + gamma u
    gamma, delta = sign * bp, sign * fp
    qa = alpha * alpha + gamma * gamma
    qb = alpha * (w - 1.0) + gamma * delta
    qc = w * (w - 2.0) + delta * delta  # (w - 1)^2 + delta^2 - 1 without its cancellation
    disc = qb * qb - qa * qc
    q = -(qb + jnp.where(qb >= 0.0, 1.0, -1.0) * jnp.sqrt(jnp.maximum(disc, 0.0)))
    second = jnp.where(q == 0.0, 0.0, qc / jnp.where(q == 0.0, 1.0, q))
    return (q / qa, second), disc >= 0.0


def _crossing_undamped(cut):
    """The cut of ``_sampled`` for a mode with D = 0, in closed form instead of a bisection.

    At D = 0 the law switches only on the circles of S_b's pieces (``_undamped_piece_bang``:
    on the half sign p <= 0; elsewhere its margin keeps its sign, and it is continuous across
    the pieces' boundaries), and the step's end states x1 = free + bd u are a straight segment,
    so the switches are roots of one quadratic per piece (``_circle_roots``). The cut is the
    root in [-|s|, |s|] nearest to s, on the circle's switching half and on its own piece's
    side of the boundary between the two ends' pieces (``_prepare_cut``), moved _CUT_MARGIN
    towards s: the step then ends just before S_b, as the bisection's does (anywhere within its
    2^-11 bracket), never on it, where the next step's law would be decided by rounding.

    Returns (u, found); found is False for a switching mode whose root was lost to rounding
    (states within ~1e-13 of the origin, which the deadbeat inputs capture), and the caller
    bisects those. Tested against the reference law along the segment
    (tests/cut_reference.py)."""
    (sign_s, _, b_s), (sign_o, _, b_o) = cut["pieces"]
    s = cut["s"]
    best, dist = s, jnp.full_like(s, jnp.inf)
    for sign, b, on_s_side in ((sign_s, b_s, True), (sign_o, b_o, False)):
        roots, real = _circle_roots(cut, sign, b)
        for u in roots:
            x1 = cut["free"] + cut["bd"] * u
            y = x1[0] - 2.0 * cut["law"].damping * x1[1]
            near_s = cut["same"] | (jnp.sign(y - cut["boundary"]) == cut["side_s"])
            ok = real & (jnp.abs(u) <= jnp.abs(s)) & (sign * x1[1] <= 0.0)
            ok = ok & (near_s == on_s_side)
            take = ok & (jnp.abs(u - s) < dist)
            best = jnp.where(take, u, best)
            dist = jnp.where(take, jnp.abs(u - s), dist)
    stop = best + jnp.clip(s - best, -_CUT_MARGIN, _CUT_MARGIN)
    return stop, jnp.isfinite(dist) | (s == 0.0)


def _fast_sampled_modes(v, p, damping, h, discretization, steps):
    """``_mode_inputs`` on the fast step with the product law, for (N,) modes at once.

    The same values as ``_sampled`` with ``brake_sign``, the bisection cheaper: where the two
    end states of every switching mode are in the same or in adjacent pieces (the segment
    crosses at most one piece boundary, at a y computed once), each midpoint's piece is read off
    the ends instead of searched (``brake_sign_in_piece``); if any uncaptured mode of the batch
    has ends farther apart (possible for omega dt > 1), the whole batch takes the searched
    bisection. If every mode of the batch has D = 0, the D = 0 branch of the law
    (``_undamped_sign_located``) is evaluated instead of the general one, and the cut is taken
    in closed form (``_crossing_undamped``); a mode whose ends are far apart or whose root is
    lost to rounding takes the searched bisection, so each mode's input does not depend on the
    rest of the batch."""

    def cut_inputs(undamped):
        located = _undamped_sign_located if undamped else brake_sign_located

        def inputs(v, p, damping, h, capture):
            cut = jax.vmap(
                functools.partial(_prepare_cut, discretization=discretization, located=located)
            )(v, p, damping, h)
            searched = jax.vmap(functools.partial(_bisect_located, steps=steps))
            if undamped:  # closed form, or per mode the searched bisection where it fails
                u, found = jax.vmap(_crossing_undamped)(cut)
                need = cut["switches"] & (~found | ~cut["adjacent"])

                def with_searched(cut):
                    return jnp.where(need, searched(cut), u)

                # a captured mode's cut is never used: it does not make the batch bisect
                lo = jax.lax.cond(jnp.any(need & ~capture), with_searched, lambda _: u, cut)
            else:
                far = jnp.any(cut["switches"] & ~capture & ~cut["adjacent"])
                in_pieces = jax.vmap(functools.partial(_bisect_in_pieces, steps=steps))
                lo = jax.lax.cond(far, searched, in_pieces, cut)
            return jnp.where(cut["switches"], lo, cut["s"])

        return inputs

    s0, s1 = jax.vmap(deadbeat_closed_form, in_axes=(0, 0, 0, None))(v, p, h, discretization)
    capture = (jnp.abs(s0) <= 1.0) & (jnp.abs(s1) <= 1.0)
    # a batch of undamped modes (D = 0, the paper's experiment) takes the law's D = 0 branch
    undamped = jnp.all(damping == 0.0)
    s = jax.lax.cond(undamped, cut_inputs(True), cut_inputs(False), v, p, damping, h, capture)
    return jnp.where(capture, s0, s)


@functools.cache
def _mode_law(feedback, sampled, discretization, fast):
    """The per-mode inputs s (n,) of (v, p, damping, h) (n,) each, for the static settings.

    Batched (the engines vmap the controller over runs), the modes of every run are flattened
    into one axis first (``jax.custom_batching.custom_vmap``): the layer is elementwise, and
    XLA's CPU loops over a (batch, n) array with n = 7 in the minor axis run it about 2.4 times
    slower than over one (batch * n,) axis (measured, docs/nbody.md). Same values either way.
    """

    def plain(v, p, damping, h):
        if fast and sampled and feedback is brake_feedback:
            return _fast_sampled_modes(v, p, damping, h, discretization, _FAST_LOOKAHEAD_STEPS)
        return jax.vmap(_mode_inputs, in_axes=(None, 0, 0, 0, 0, None, None, None))(
            feedback, v, p, damping, h, sampled, discretization, fast
        )

    @custom_vmap
    def modes(v, p, damping, h):
        return plain(v, p, damping, h)

    @modes.def_vmap
    def _flattened(axis_size, in_batched, *args):
        args = [
            x if batched else jnp.broadcast_to(x, (axis_size, *x.shape))
            for x, batched in zip(args, in_batched, strict=True)
        ]
        shape = args[0].shape
        return modes(*(x.reshape(-1) for x in args)).reshape(shape), True

    return modes


def _modes(st: Step, v, p, damping, h):
    law = _mode_law(st.feedback, st.sampled, st.discretization, st.fast)
    return law(v, p, damping, h)


def _per_joint(st: Step):
    m_ii = jnp.diagonal(st.M)
    omega = jnp.sqrt(st.stiffness / m_ii)
    damping = st.joint_damping / (2.0 * jnp.sqrt(st.stiffness * m_ii))
    s = _modes(st, st.qdot / st.u_max, omega * st.phi / st.u_max, damping, omega * st.dt)
    return st.u_max * s, st.state


def _decoupled_law(balanced: bool):
    def law(st: Step):
        K = jnp.diag(st.stiffness)
        state = st.state
        if st.fast and state.basis is not None:
            Q, m_q, V = decouple_tracked(st.M, st.stiffness, state.basis)
            state = state._replace(basis=V)
            Qinv = Q.T * st.stiffness[None, :]  # Q^T K
        elif st.fast:
            Q, m_q = decouple_diagonal(st.M, st.stiffness)
            Qinv = Q.T * st.stiffness[None, :]
        else:
            Q, m_q = decouple(st.M, K)
            Qinv = modal_inverse(Q, K)
        omega = modal_frequencies(m_q)
        qdot_q, phi_q = Qinv @ st.qdot, Qinv @ st.phi
        if not balanced:
            b = _bounds.modal_input_bounds(Q, st.u_max, "paper")
        else:
            amplitude = jnp.hypot(qdot_q, omega * phi_q)
            b_now = _bounds.modal_input_bounds(
                Q,
                st.u_max,
                "balanced",
                amplitude=amplitude,
                omega=omega,
                dt=st.dt if st.sampled else 0.0,
            )
            ref, state = _balanced_reference(state, Q, K, b_now)
            b = _bounds.scaled_box_factor(Q, st.u_max, ref) * ref
        if st.fast:
            c_q = jnp.einsum("ij,i,ij->j", Q, st.joint_damping, Q)
        else:
            c_q = jnp.diagonal(Q.T @ jnp.diag(st.joint_damping) @ Q)
        damping = 0.5 * c_q * omega
        s = _modes(st, qdot_q / b, omega * phi_q / b, damping, omega * st.dt)
        return Q @ (b * s), state

    return law


# Registration order is the order of the CLI's choices and of the study's default list.
register_controller(
    "off", _off, color="0.55", description="no braking: theta_d held (the free oscillation)"
)
register_controller(
    "damping-injection",
    _damping_injection,
    color="#8c564b",
    description="classical baseline: theta_dot_d = -k phi per joint "
    "(nbody.damping, gain tuned per stiffness)",
)
register_controller(
    "per-joint",
    _per_joint,
    color="#ff7f0e",
    description="the 1-DOF law per joint with M_ii (no decoupling)",
)
register_controller(
    "decoupled",
    _decoupled_law(False),
    color="#1f77b4",
    description="Fig. 12: decoupled modes, paper box of Algorithm 1",
)
register_controller(
    "decoupled-balanced",
    _decoupled_law(True),
    color="#2ca02c",
    description="Fig. 12 with balanced modal bounds anchored at activation",
)


def brake_command(
    controller,
    feedback,
    M,
    qdot,
    phi,
    stiffness,
    joint_damping,
    u_max,
    dt,
    state=None,
    *,
    sampled=True,
    discretization="euler",
    damping_gain=None,
    phi_max=None,
    fast=True,
):
    """The controller's motor velocity command for one step (Fig. 12).

    Args:
        controller: a registered controller name (``CONTROLLERS``; static).
        feedback: 1-DOF braking law feedback(v, p, sqrt_esl, damping) -> s (static).
        M: (n, n) mass matrix; qdot, phi: (n,) link velocity [rad/s], deflection theta_d - q [rad].
        stiffness, joint_damping, u_max: (n,) K_J [Nm/rad], D_J [Nms/rad], theta_dot_max [rad/s].
        dt: control period [s].
        state: BrakeState from the previous active step (None: a first step).
        sampled: apply the sampled-data layer; discretization: its one-step map (static).
        damping_gain: zeta of "damping-injection" (``nbody.damping``; may be traced); None:
            the gain tuned for the stiffness. Ignored by the other controllers.
        phi_max: (n,) joint deflection limits [rad] of the "decoupled-limited" controllers
            (``nbody.controller_limited``; may be traced). Ignored by the other controllers.
        fast: the cheaper step (static; see "Cost of a step" in the module docstring); False:
            the reference path (general decoupling, bisection, LAPACK deadbeat solve).
    Returns:
        (Command(u, ratio), new BrakeState). The caller keeps the new state only for steps in
        which the command is applied.

    "decoupled-balanced" anchors its bounds at its first step: the balanced bounds of the state
    then (``bounds.modal_input_bounds``, method "balanced") become the reference of a scaled box,
    b = k(Q) ref with the closed form k of Algorithm 1, ref carried along the modes. Re-balancing
    at every step instead shrinks a mode's bound as its amplitude shrinks, so its normalized
    state never approaches the origin and the modes decay geometrically together (measured: all
    modes settle at the end, later than with the paper box); anchored bounds keep each mode on
    its own time-optimal arc, like the paper's box.
    """
    law = _lookup(controller).law
    n = qdot.shape[0]
    state = initial_state(n) if state is None else state
    u, state = law(
        Step(
            feedback,
            M,
            qdot,
            phi,
            stiffness,
            joint_damping,
            u_max,
            dt,
            state,
            sampled,
            discretization,
            damping_gain,
            phi_max,
            fast,
        )
    )
    excess = jnp.max(jnp.abs(u) / u_max) - 1.0
    u = jnp.clip(u, -u_max, u_max)
    return Command(u, jnp.max(jnp.abs(u) / u_max), excess), state
