"""Geometry of the time-optimal paths: half-period chains, arc peaks, and the spiral test of
whether a state lies on a given constant-input trajectory (for the root problems of
`candidates`). Everything is for braking with a signed damping `delta` (see the package
docstring) and is written for one state; normalized units (docs/theory.md).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from reachset.flow import flow, time_to_deflection_extremum
from reachset.time_optimal.fast_math import atan2

BANG_PLUS, BANG_MINUS, BOUNDARY = 1, -1, 0
_TOL = 1e-9


class Arcs(NamedTuple):
    """Fixed-size arc list: kind (+1, -1 or 0 = boundary) and duration (0 = unused slot)."""

    kind: jnp.ndarray
    duration: jnp.ndarray


def _consts(delta):
    wd = jnp.sqrt(1.0 - delta * delta)
    h = jnp.pi / wd
    return wd, h, jnp.exp(-delta * h)


def _parity(j):
    """(-1)^j for an integer-valued array."""
    return 1.0 - 2.0 * jnp.mod(j, 2.0)


def _chain_affine(s_first, j, delta):
    """(scale, shift) of j alternating half-period flows starting with s_first (j may be traced):
    y -> scale y + shift e_v.

    One half period is affine, P_s(x) = -F2 x + (1 + F2) s e_v, so j of them are
    (-F2)^j y + (-1)^(j-1) (1 + F2) s_first (1 + F2 + ... + F2^(j-1)) e_v."""
    _, h, f2 = _consts(delta)
    j = jnp.asarray(j, float)
    scale = _parity(j) * jnp.exp(-delta * h * j)
    ratio = jnp.expm1(-delta * h * j) / jnp.where(delta == 0.0, 1.0, jnp.expm1(-delta * h))
    geometric = jnp.where(delta == 0.0, j, ratio)
    return scale, -_parity(j) * (1.0 + f2) * s_first * geometric


def _apply(affine, y):
    scale, shift = affine
    return jnp.stack([scale * y[0] + shift, scale * y[1]])


def _chain(y, s_first, j, delta):
    """y after j alternating half-period flows starting with s_first (`_chain_affine`)."""
    return _apply(_chain_affine(s_first, j, delta), y)


def _arc_peak(x, s, t, delta):
    """max |p| along the s-arc from x over [0, t] (endpoints and the interior extremum).

    The flow at both times is one flow over a pair (broadcast), not two calls: one copy of its
    sin, cos and exp in the compiled program, where two were a tenth of the solver's (the same
    bits; docs/performance.md, "Sin, cos and atan2 computed once")."""
    pe, pt = _extremum_and_end(x, s, t, delta)
    return jnp.maximum(jnp.maximum(jnp.abs(x[1]), jnp.abs(pt)), jnp.abs(pe))


def _arc_range(x, s, t, delta):
    """(min p, max p) along the s-arc from x over [0, t] (endpoints and the interior
    extremum; p is monotone between extrema, which are pi/wd apart, so for t <= pi/wd
    every level in between is met). One flow over both times, as `_arc_peak`."""
    pe, pt = _extremum_and_end(x, s, t, delta)
    return jnp.minimum(jnp.minimum(x[1], pt), pe), jnp.maximum(jnp.maximum(x[1], pt), pe)


def _extremum_and_end(x, s, t, delta):
    """p along the s-arc from x at its interior extremum in (0, t) (at 0 if there is none) and
    at t, from one flow over the pair of times."""
    te = time_to_deflection_extremum(x[0], x[1], s, delta, fast=True)
    both = jnp.stack(jnp.broadcast_arrays(jnp.where(te < t, te, 0.0), t))
    return flow(x[0], x[1], s, both, delta, fast=True)[1]


def _within(peak, sqrt_esl):
    return peak <= sqrt_esl * (1 + _TOL) + _TOL


def _path_within(arcs: tuple, chain: tuple, sqrt_esl, delta):
    """Whether |p| <= A (`_within`) along each of `arcs` ((start, sign, duration, delta of the
    arc's flow) each: `delta`, or -delta for an arc given by its end, `_reversed_arc`) and along
    the first j half-period arcs of the chain from y0 (chain = (y0, s_first, j, n_max),
    j <= n_max).

    One `_arc_peak` in a loop over the given arcs, then the chain's first min(j, n_max): one
    copy of the peak's machinery in the compiled program (one per arc and one for the chain
    were 9 % of the solver's instructions; docs/performance.md, "One arc peak per path"), and
    under vmap as many peaks as the batch's longest chain needs, not n_max + 2 per path
    (docs/performance.md, "The chain's peaks up to its length")."""
    y0, s_first, j, n_max = chain
    _, h, _ = _consts(delta)
    n_given = len(arcs)
    starts = jnp.stack([x for x, _, _, _ in arcs])
    signs = _stacked(s for _, s, _, _ in arcs)
    durations = _stacked(t for _, _, t, _ in arcs)
    deltas = _stacked(d for _, _, _, d in arcs)
    n_chain = jnp.minimum(jnp.asarray(j, float), float(n_max))
    n_chain = jnp.where(n_chain > 0.0, n_chain, 0.0)  # (a NaN j: the given arcs alone)

    # the chain's nodes y0 -> scale y0 + s_first shift e_v (`_chain_affine` of s_first = 1:
    # the same bits, s_first being +-1), tabulated once for the joint, not per state and arc
    nodes = jax.vmap(lambda k: _chain_affine(1.0, k, delta))(jnp.arange(n_max, dtype=float))

    def arc(k):  # the k-th arc: a given one, then the chain's (k - n_given)-th
        i = jnp.minimum(k, n_given - 1)
        c = jnp.clip(k - n_given, 0, n_max - 1)
        given = k < n_given
        scale, shift = nodes[0][c], nodes[1][c] * s_first
        node = jnp.stack([scale * y0[0] + shift, scale * y0[1]])
        start = jnp.where(given, starts[i], node)
        sign = jnp.where(given, signs[i], s_first * _parity(jnp.asarray(c, float)))
        return start, sign, jnp.where(given, durations[i], h), jnp.where(given, deltas[i], delta)

    def body(carry):
        k, given_ok, chain_peak = carry
        peak = _arc_peak(*arc(k))
        given = k < n_given
        return (
            k + 1,
            given_ok & jnp.where(given, _within(peak, sqrt_esl), True),
            jnp.where(given, chain_peak, jnp.maximum(chain_peak, peak)),
        )

    def more(carry):
        return carry[0] < n_given + n_chain

    init = (jnp.asarray(0), jnp.asarray(True), jnp.asarray(0.0, starts.dtype))
    _, given_ok, chain_peak = jax.lax.while_loop(more, body, init)
    return given_ok & _within(chain_peak, sqrt_esl)


def _reversed_arc(end, s, t, delta):
    """The s-arc of duration t that ends at `end`, as an arc of `_path_within` that starts
    there: run backward, (v, p) -> (v, -p) makes it a forward flow with -delta and the same
    |p| (w(tau) = v(t - tau), q(tau) = -p(t - tau) obey the dynamics with -delta). Where the
    flow expands (delta < 0) a last arc is better followed from its exact end than from its
    start, whose rounding it would grow by e^(-delta t)."""
    return jnp.stack([end[0], -end[1]]), s, t, -delta


def _stacked(scalars):
    return jnp.stack(jnp.broadcast_arrays(*(jnp.asarray(z, float) for z in scalars)))


def _spiral(y, s, delta):
    """(log r, theta) of y about the equilibrium (s, 0) in the frame where the s-flow rotates
    clockwise at rate wd and decays at rate delta (invariant: log r - delta/wd theta)."""
    wd = jnp.sqrt(1.0 - delta * delta)
    z1 = y[1]
    z2 = (delta * y[1] - (y[0] - s)) / wd
    return 0.5 * jnp.log(z1 * z1 + z2 * z2), atan2(z2, z1)


def _half_period_spiral(x, s, delta):
    """`_spiral` of the s-arc's point a half period h = pi/wd after x, from x's own: log r
    falls by delta h and the angle turns by pi (clockwise), to (-pi, pi] as `_spiral` gives
    it. The point itself lies e^(-delta h) closer to the centre, e.g. 2.6e-10 at D = 0.99:
    computed by a flow, its spiral coordinates keep few digits there, and the root problems'
    crossings then missed the limit by up to 1e-7 (states inside B at D >= 0.985 called
    infeasible)."""
    _, h, _ = _consts(delta)
    lr, th = _spiral(x, s, delta)
    return lr - delta * h, jnp.where(th > 0.0, th - jnp.pi, th + jnp.pi)


def _on_trajectory(y, s, base_spiral, delta):
    """(signed gap, backward time) of y against the s-trajectory ending at the point whose
    spiral coordinates are `base_spiral`.

    The gap is continuous except where the unwrapped angle jumps by 2 pi, so a sign change is a
    crossing only if the gap vanishes there and the backward time lies in [0, pi/wd]: callers
    check both (`_crossing_ok`)."""
    wd = jnp.sqrt(1.0 - delta * delta)
    lr0, th0 = base_spiral
    lr, th = _spiral(y, s, delta)
    th = jnp.where(th >= th0 - 0.5, th, th + 2.0 * jnp.pi)
    back = (th - th0) / wd
    return lr - lr0 - delta / wd * (th - th0), back


def _crossing_ok(gap, back, h):
    return (jnp.abs(gap) <= 1e-8) & (back >= -_TOL) & (back <= h + _TOL)
