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
from reachset.near_origin import near_origin_brake
from reachset.switching import (
    law_constants,
    locate,
    locate_piece,
    piece_margin,
    switching_margin,
)

_STEPS = 64
# The fast path (the time-optimal solver's inner loop, `_first_switch`): bisection down to a
# bracket of h 2^-20 (~3e-6: the margin is smooth there, next to S_b, except within that of a
# jump of its magnitude), then Illinois, superlinear from there: 28 margin evaluations (with
# the bracket ends') instead of 64. tau_1 within 3.4e-13 of the libm path's 64 bisection steps
# at 400,000 states (|x| up to 30, D 0-0.97; 6.0e-13 with 4 Illinois steps), t_f within
# 6.7e-13 (tests/test_time_optimal.py checks 1e-12).
_FAST_BISECT = 20
_FAST_ILLINOIS = 6
_ON_CURVE = 1e-12


class BangBang(NamedTuple):
    """tau_1 with sign s_1, then n_half half periods of alternating sign, then tau_final.

    The final arc's sign is s_1 * (-1)^(n_half + 1) when tau_1 > 0.
    """

    s1: jnp.ndarray
    tau1: jnp.ndarray
    n_half: jnp.ndarray
    tau_final: jnp.ndarray
    t_f: jnp.ndarray


def _margin_fast(v, p, law):
    """`switching_margin` with `locate`'s expressions, but the angle from the polynomial
    `switching.atan2_upper` (as `switching.brake_sign`): equal up to rounding (~1e-15)."""
    sign, _, a, b = locate_piece(v, p, law)
    return sign * piece_margin(v, p, law, sign, a, b)


def _first_switch(v, p, s1, damping, fast: bool = False):
    """First tau in (0, pi/wd] where the margin along the s1-arc from (v, p) changes sign.

    fast: the flow's sin and cos and the margin's angle without libm (`flow.flow`,
    `_margin_fast`), and fewer steps (`_FAST_BISECT` of bisection, then `_FAST_ILLINOIS` of
    Illinois), for the time-optimal solver's inner loop."""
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

    if not fast:
        return roots.bisect(root_above, jnp.zeros_like(h), h, _STEPS)[1]
    lo, hi = roots.bisect(root_above, jnp.zeros_like(h), h, _FAST_BISECT)

    def signed(tau):  # > 0 on lo's side
        return margin(*state(tau)) * m0

    g_lo, g_hi = signed(lo), signed(hi)
    refined = roots.illinois(signed, lo, hi, g_lo, g_hi, _FAST_ILLINOIS)
    return jnp.where(g_lo * g_hi <= 0.0, refined, hi)  # no sign change: hi, as bisection's


def brake_unconstrained(v, p, damping, fast: bool = False) -> BangBang:
    """Time-optimal bang-bang braking of (v, p) to the origin, deflection limit ignored.

    fast: the first switch's bisection without libm calls (`_first_switch`; equal up to
    rounding)."""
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
    # near the origin the curve's margin loses its digits: the exact two-arc path instead
    near = near_origin_brake(v, p, damping)
    pick = lambda a, b: jnp.where(near.ok & ~origin, a, b)  # noqa: E731
    return BangBang(
        pick(near.s1, s1),
        pick(near.tau1, tau1),
        pick(0.0, n_half),
        pick(near.tau2, tau_final),
        pick(near.t_f, t_f),
    )
