"""Unconstrained time-optimal braking (Problem II with the deflection limit inactive).

Pontryagin (Sec. II-D-1): the input is bang-bang with switches pi/wd apart, so the solution from
x0 is a first arc (sign -sign(margin), 0 < tau_1 <= pi/wd) until S_b is met, k - 1 full half
periods, then the final arc along C_1 (see `switching`). tau_1 is the first sign change of the
switching margin along the first arc, found by bisection; the rest is read off the curve in
closed form. The result is exact up to rounding; the deflection limit is not considered here.
Near the origin (braking times up to `near_origin.T_NEAR`) the margin loses its digits, and the
exact two-arc path of `near_origin` is returned instead, in relative precision: t_f -> 0 as
the state does.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from reachset import roots
from reachset.flow import flow
from reachset.near_origin import NearOrigin, near_origin_brake
from reachset.switching import (
    law_constants,
    locate,
    locate_piece,
    piece_margin,
    switching_margin,
)

# Bisection steps for the first switch: 64 (tau_1 to its last bit), and 48 on the fast path
# (the time-optimal solver's inner loop): a bracket of h 2^-48, below 5e-14 for D <= 0.97,
# whatever the margin does there. Not a secant method: 20 steps and 6 of Illinois agreed
# within 3.4e-13 at 400,000 random states, but where the path ends within ~1e-6 of the origin
# along C_1 the margin jumps at the root (p1 = 0, `piece_margin`), Illinois converges
# slowly, and t_f was 4.3e-7 off at (0.0014554, -0.0539329), D = 0.
_STEPS = 64
_FAST_STEPS = 48
_ON_CURVE = 1e-12


class BangBang(NamedTuple):
    """tau_1 with sign s_1, then n_half half periods of alternating sign, then tau_final.

    The final arc's sign is s_1 * (-1)^(n_half + 1) when tau_1 > 0, and s_1 when tau_1 = 0
    (a state on C_1 needs the final arc only): `final_sign`.
    """

    s1: jnp.ndarray
    tau1: jnp.ndarray
    n_half: jnp.ndarray
    tau_final: jnp.ndarray
    t_f: jnp.ndarray


def final_sign(bb: BangBang):
    """The final arc's input of a `BangBang` solution (its docstring's rule)."""
    alternated = bb.s1 * (1.0 - 2.0 * jnp.mod(bb.n_half + 1.0, 2.0))
    return jnp.where(bb.tau1 > 0.0, alternated, bb.s1)


def _margin_fast(v, p, law):
    """`switching_margin` with `locate`'s expressions, but the angle from the polynomial
    `switching.atan2_upper` (as `switching.brake_sign`): equal up to rounding (~1e-15)."""
    sign, _, a, b = locate_piece(v, p, law)
    return sign * piece_margin(v, p, law, sign, a, b)


def _first_switch(v, p, s1, damping, fast: bool = False):
    """First tau in (0, pi/wd] where the margin along the s1-arc from (v, p) changes sign.

    fast: the flow's sin and cos and the margin's angle without libm (`flow.flow`,
    `_margin_fast`), and `_FAST_STEPS` bisection steps, for the time-optimal solver's inner
    loop."""
    h = jnp.pi / jnp.sqrt(1.0 - damping * damping)
    m0 = switching_margin(v, p, damping)
    law = law_constants(damping)

    def margin(v, p):
        return _margin_fast(v, p, law) if fast else switching_margin(v, p, damping)

    def state(tau):
        if not fast:
            return flow(v, p, s1, tau, damping)
        # kept in memory (a conditional on the damping, shared by a batch, never false): XLA's
        # CPU backend would otherwise recompute the flow in each fusion of the margin
        return jax.lax.cond(
            damping < 2.0,
            lambda: flow(v, p, s1, tau, damping, True),
            lambda: (jnp.zeros_like(tau), jnp.zeros_like(tau)),
        )

    def root_above(tau):
        return margin(*state(tau)) * m0 > 0.0

    lo, hi = roots.varying_with((jnp.zeros_like(h), h), v)  # one batching pass (trace time)
    _, hi = roots.bisect(root_above, lo, hi, _FAST_STEPS if fast else _STEPS)
    return hi


def brake_unconstrained(
    v, p, damping, fast: bool = False, near: NearOrigin | None = None
) -> BangBang:
    """Time-optimal bang-bang braking of (v, p) to the origin, deflection limit ignored.

    fast: the first switch's bisection without libm calls (`_first_switch`; equal up to
    rounding). near: the state's `near_origin.near_origin_brake` if the caller has it (the
    time-optimal solver uses it too), computed here if None."""
    near = near_origin_brake(v, p, damping) if near is None else near
    return with_near_origin(by_switching_curve(v, p, damping, fast), near, v, p)


def by_switching_curve(v, p, damping, fast: bool = False) -> BangBang:
    """The solution read off the switching curve (the module docstring), without the
    near-origin path: exact up to rounding where the braking time exceeds
    `near_origin.T_NEAR`, as at every state of `near_origin.far_from_origin`."""
    h = jnp.pi / jnp.sqrt(1.0 - damping * damping)
    here = locate(v, p, damping)
    on_curve = (jnp.abs(here.margin) <= _ON_CURVE) & (here.k == 1)
    s1 = jnp.where(here.sign * here.margin > 0, -1.0, 1.0)
    tau1 = jnp.where(on_curve, 0.0, _first_switch(v, p, s1, damping, fast))
    hit = locate(*flow(v, p, s1, tau1, damping, fast), damping)
    n_half = jnp.where(on_curve, 0.0, hit.k - 1.0)
    tau_final = jnp.where(on_curve, here.tau_final, hit.tau_final)
    s1 = jnp.where(on_curve, here.sign, s1)  # a state on C_1 needs the final arc only
    origin = (v == 0.0) & (p == 0.0)
    t_f = jnp.where(origin, 0.0, tau1 + n_half * h + tau_final)
    return BangBang(s1, tau1, n_half, tau_final, t_f)


def with_near_origin(bb: BangBang, near: NearOrigin, v, p) -> BangBang:
    """bb, replaced by the exact two-arc path `near` where that exists (near the origin the
    curve's margin loses its digits)."""
    origin = (v == 0.0) & (p == 0.0)
    pick = lambda a, b: jnp.where(near.ok & ~origin, a, b)  # noqa: E731
    # the two-arc path (s1 for tau1, then -s1); with tau1 = 0 it is the final arc alone, whose
    # input the docstring's rule reads from s1
    return BangBang(
        pick(jnp.where(near.tau1 > 0.0, near.s1, -near.s1), bb.s1),
        pick(near.tau1, bb.tau1),
        pick(0.0, bb.n_half),
        pick(near.tau2, bb.tau_final),
        pick(near.t_f, bb.t_f),
    )
