"""Exact reachable and brakable sets (Sec. III-A-2c, III-B-1), built from exact flows.

Both sets are convex and point-symmetric (docs/theory.md). Their right-hand boundaries are two
constant-input arcs joined where the deflection is zero: the fields f(x, +1) and f(x, -1) are
parallel exactly on p = 0 (det[f(x,+1), f(x,-1)] = -2p), so switching there gives the envelope of
all one-switch arcs. The paper's "after hitting x1 = 0" is a slip for "zero deflection".

* R, deflection-bounded (sqrt(e_SL) < r12): from x_ch = (1, A) apply s = +1 until p = 0, then
  s = -1 until p = -A; mirror through the origin; close with the edges p = +-A.
* R, limit-cycle-bounded (sqrt(e_SL) >= r12, case r1): the half-period bang-bang limit cycle,
  which switches on p = 0 at v = +-(1 + F2) / (1 - F2). Its peak deflection is exactly r12,
  reached at (+-1, +-r12), so it is the construction above run at sqrt(e_SL) = r12.
* B: time reversal plus the mirror p -> -p maps braking with damping D to reaching with damping
  -D. So B is the mirror image of the deflection-bounded construction run with -D: from
  x_ch^- = (1, -A) backward in time with s = +1 until p = 0, then s = -1 until p = +A.

Functions are written for one joint (scalars) and are jit/vmap-able; `n` (samples per arc) is
static. With n samples per arc of turning angle <= pi and radius r, the chord error is below
r (pi / n)^2 / 8: 3e-7 r at the default n = 2048.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from reachset import _programs
from reachset.closed_forms import sqrt_esl_r12
from reachset.flow import (
    flow,
    time_to_deflection,
    time_to_deflection_extremum,
    time_to_zero_deflection,
)

N_PER_ARC = 2048


class Arcs(NamedTuple):
    """Right-hand boundary of a set as two constant-input arcs (normalized units).

    start: first arc's initial state; durations of arc 1 (input s1) and arc 2 (input -s1).
    damping is the (signed) damping the arcs are flown with.
    """

    start: jnp.ndarray  # (2,)
    s1: jnp.ndarray
    t1: jnp.ndarray
    t2: jnp.ndarray
    damping: jnp.ndarray


def deflection_bounded_arcs(sqrt_esl, damping) -> Arcs:
    """From (1, A): s = +1 until p = 0, then s = -1 until p = -A (valid for signed damping)."""
    a = jnp.asarray(sqrt_esl, float)
    t1 = time_to_zero_deflection(1.0, a, 1.0, damping)
    z = flow(1.0, a, 1.0, t1, damping)
    t2 = time_to_deflection(z[0], z[1], -1.0, -a, damping)
    return Arcs(jnp.stack([jnp.ones_like(a), a]), jnp.asarray(1.0), t1, t2, jnp.asarray(damping))


def arc_times(duration, damping, n: int, endpoint: bool = True):
    """n times on [0, duration] (or [0, duration) without the endpoint), spaced so that arc
    length per sample is about constant.

    The speed along an arc decays like exp(-D t), so the times are uniform in
    (1 - exp(-D t)) / D: important near D = 1, where an arc spends most of its time at rest.
    """
    frac = jnp.linspace(0.0, 1.0, n, endpoint=endpoint)
    x = damping * duration
    small = jnp.abs(x) < 1e-6
    x_safe = jnp.where(small, 1.0, x)
    warped = -jnp.log1p(frac * jnp.expm1(-x_safe)) / x_safe * duration
    times = jnp.where(small, frac * duration, warped)
    return times.at[-1].set(duration) if endpoint else times


def sample_arcs(arcs: Arcs, n: int = N_PER_ARC) -> jnp.ndarray:
    """(2n, 2) states along arc 1 (without its end, which starts arc 2) then arc 2 (with both
    ends), in the direction of the flow (clockwise)."""
    first = jax.vmap(lambda t: jnp.stack(flow(*arcs.start, arcs.s1, t, arcs.damping)))(
        arc_times(arcs.t1, arcs.damping, n, endpoint=False)
    )
    joint = flow(*arcs.start, arcs.s1, arcs.t1, arcs.damping)
    second = jax.vmap(lambda t: jnp.stack(flow(*joint, -arcs.s1, t, arcs.damping)))(
        arc_times(arcs.t2, arcs.damping, n)
    )
    return jnp.concatenate([first, second])


def _symmetric_ccw(right: jnp.ndarray) -> jnp.ndarray:
    """Closed CCW polygon from a clockwise right-hand boundary and its point reflection."""
    clockwise = jnp.concatenate([right, -right])
    ccw = clockwise[::-1]
    return jnp.concatenate([ccw, ccw[:1]])


def reachable_arcs(sqrt_esl, damping) -> Arcs:
    """Right boundary of R. For sqrt(e_SL) >= r12 (case r1) the deflection limit is inactive and
    R is the limit-cycle interior, which is exactly the construction at sqrt(e_SL) = r12: the
    limit cycle touches p = +-r12 at (+-1, +-r12) and switches on p = 0."""
    r12 = sqrt_esl_r12(damping)
    arcs = deflection_bounded_arcs(jnp.minimum(sqrt_esl, r12), damping)
    # In r1 arc 2 meets p = -r12 tangentially (the cycle's lowest point): take the closed-form
    # extremum time rather than an ill-conditioned crossing.
    z = flow(*arcs.start, arcs.s1, arcs.t1, damping)
    t_bottom = time_to_deflection_extremum(z[0], z[1], -arcs.s1, damping)
    return arcs._replace(t2=jnp.where(sqrt_esl >= r12, t_bottom, arcs.t2))


def reachable_right(sqrt_esl, damping, n: int = N_PER_ARC) -> jnp.ndarray:
    """(2n, 2) right boundary of R, clockwise from (1, A) to the corner on p = -A; p decreases."""
    return sample_arcs(reachable_arcs(sqrt_esl, damping), n)


def brakable_right(sqrt_esl, damping, n: int = N_PER_ARC) -> jnp.ndarray:
    """(2n, 2) right boundary of B, clockwise from its corner on p = +A to x_ch^- = (1, -A)."""
    mirrored = sample_arcs(deflection_bounded_arcs(sqrt_esl, -damping), n)
    # The mirror p -> -p reverses orientation: reverse so that it runs clockwise again.
    return mirrored.at[:, 1].multiply(-1.0)[::-1]


@_programs.jit(static_argnames=("n",))
def reachable_boundary(sqrt_esl, damping, n: int = N_PER_ARC) -> jnp.ndarray:
    """Boundary of R as a closed CCW polygon, shape (4n + 1, 2), normalized (v, p)."""
    return _symmetric_ccw(reachable_right(sqrt_esl, damping, n))


@_programs.jit(static_argnames=("n",))
def brakable_boundary(sqrt_esl, damping, n: int = N_PER_ARC) -> jnp.ndarray:
    """Boundary of B as a closed CCW polygon, shape (4n + 1, 2), normalized (v, p)."""
    return _symmetric_ccw(brakable_right(sqrt_esl, damping, n))
