"""Massive rollouts of eq. (8): rasters of R and B and upper bounds on the minimum times.

Reaching (Sec. III-A) rolls out forward in time from the origin; braking (Sec. III-B) rolls out
backward in time from the origin (the states reachable under x' = -f(x, s) are the states that
can be braked to rest, and the elapsed time is the braking time). Every rollout follows a
switching sequence (`Sequence`) and is EXACT:

1. `rollout_pieces` turns the sequence into pieces of constant input s = +-1 (exact flow,
   `reachset.flow.flow`) and boundary arcs (u = qdot, i.e. s = v, which holds p = +-A and moves v
   at the constant rate +-A). A bang arc is cut where it reaches |p| = A: there the rollout rides
   the limit if |v| <= 1 (Sec. II, III-A-3) and ends if |v| > 1 (no input keeps |p| <= A). Event
   times are solved inside windows where p is monotone, so no crossing is missed at any horizon.
2. `recorder` / `record_step` sample the pieces at t_j = (offset + j) dt plus n_sub - 1 exact
   sub-steps in between: a new piece starts from its closed-form state (`state_at`), inside a
   piece the state moves by the exact linear flow map of the step (no integration error).
3. `rollout_raster` scatters the smallest sample time per cell of a (qdot, phi) grid.

The families of sequences (`sample_sequence`) follow the structure of the time-optimal controls:
the switching function is a damped sine with zeros pi/wd apart (eq. 17, corrected), so between
boundary arcs the input alternates every half period after a free first arc. A raster time is
the time at which an admissible trajectory passed through the cell, so it is an UPPER BOUND on
the minimum time to reach (or brake from) the best point of that cell.

Everything is written for one rollout and vmapped; joint parameters, horizon and extent are
traced, only sizes are static. Normalized units throughout (docs/theory.md).
"""

from enum import IntEnum
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from reachset import _programs, roots
from reachset.closed_forms import f2, f3, sqrt_esl_b12, sqrt_esl_r12, sqrt_esl_r23
from reachset.flow import first_zero, flow, oscillator
from reachset.sets import brakable_boundary, reachable_boundary

N_SEGMENTS = 4  # segments per sequence: at most 3 boundary arcs
N_PIECES = 20  # event windows per rollout: one per bang arc plus two per contact
NEWTON_STEPS = (
    20  # Newton on ln p: 1e-14 on rollouts of every case up to D = 0.999 (16: 1e-6 there)
)
# shares of the families (bang-bang, ride-leave, ride-push, random), see `sample_sequence`
WEIGHTS_BANG_BANG = (0.5, 0.15, 0.15, 0.2)
WEIGHTS_BOUNDARY = (0.3, 0.25, 0.25, 0.2)


class Kind(IntEnum):
    """What a piece of a rollout does."""

    BANG = 0  # constant input s = +-1
    RIDE = 1  # boundary control s = v on |p| = A
    END = 2  # rollout over: horizon reached, sequence used up, or the limit left the slab


class Sequence(NamedTuple):
    """Switching sequence of one rollout: `N_SEGMENTS` segments, normalized time.

    Segment k applies bang inputs that alternate in sign: its first arc lasts `first[k]`, every
    later arc `period[k]`. It ends after `length[k]` of bang time, or when |p| reaches A. There,
    if |v| <= 1, the rollout rides the limit (s = v) for the fraction `ride[k]` of the longest
    admissible ride (until |v| = 1) and segment k + 1 starts; if |v| > 1 the rollout ends.
    Segment 0 starts with input `s0`; segment k >= 1 starts with the last input if `keep[k]`,
    else with its opposite (after a ride that is the input that leaves the limit; keeping it is
    admissible only at the corner |v| = 1, e.g. x_ch of Sec. III-A-2).
    `direction` is +1 (forward, R) or -1 (backward, B); samples are taken at (offset + j) dt.
    """

    s0: Float[Array, ""]
    first: Float[Array, " S"]
    period: Float[Array, " S"]
    length: Float[Array, " S"]
    ride: Float[Array, " S"]
    keep: Bool[Array, " S"]
    direction: Float[Array, ""]
    offset: Float[Array, ""]


class Pieces(NamedTuple):
    """A rollout as pieces starting at times t0 (non-decreasing) in states (v0, p0).

    kind is a `Kind`; s is the bang input of a BANG piece. The last piece is always END.
    """

    t0: Float[Array, " N"]
    v0: Float[Array, " N"]
    p0: Float[Array, " N"]
    s: Float[Array, " N"]
    kind: Array


class _Walker(NamedTuple):
    t: Array
    v: Array
    p: Array
    s: Array
    kind: Array
    seg: Array
    arc_left: Array  # bang time left in the current arc
    seg_left: Array  # bang time left in the current segment
    ride_left: Array  # time left on the boundary arc


def half_period(damping):
    """pi / wd: spacing of the switching-function zeros (eq. 17) and of the extrema of p."""
    return jnp.pi / jnp.sqrt(1.0 - damping * damping)


# --- phase 1: sequence -> pieces -------------------------------------------------------------


def _deflection(p0, dp0, tau, dd, fast=False):
    """(p, dp/dtau) after rollout time tau: p solves p'' + 2 dd p' + p = 0 (dd = direction * D)."""
    return oscillator(p0, dp0, tau, dd, fast), oscillator(dp0, -2.0 * dd * dp0 - p0, tau, dd, fast)


def _hermite_root(g0, m0, g1, m1, steps: int = 8):
    """Root s in [0, 1] of the cubic Hermite interpolant of (g, g') = (g0, m0) at 0 and
    (g1, m1) at 1 (slopes per unit s), g0 <= 0 < g1: safeguarded Newton, arithmetic only."""

    def probe(s):
        h = (
            ((2 * s - 3) * s * s + 1) * g0
            + ((s - 2) * s + 1) * s * m0
            + (3 - 2 * s) * s * s * g1
            + (s - 1) * s * s * m1
        )
        dh = 6 * s * (s - 1) * (g0 - g1) + ((3 * s - 4) * s + 1) * m0 + (3 * s - 2) * s * m1
        return h <= 0.0, h > 0.0, s - h / dh, True

    s0 = jnp.clip(-g0 / (g1 - g0), 0.0, 1.0)
    return roots.safeguarded_newton(probe, jnp.zeros_like(s0), jnp.ones_like(s0), s0, steps)[2]


def _contact_time(p0, dp0, level, lo, hi, ends, dd, fast=False):
    """Root of p(tau) = level in [lo, hi], where p is monotone and crosses the level.

    ends = ((p, p') at lo, (p, p') at hi). The cubic Hermite interpolant of the ends gives the
    start (good also at a tangential contact, where p' = 0 at an end). Then Newton on
    ln(p / level), which is concave where p has the sign of the level (ln cos is concave), so
    the iterates approach the root from below without overshoot, also where p grows like
    exp(D t) (backward in time, D near 1); below half the level, Newton on p - level;
    a step that leaves the bracket is replaced by bisection (`roots.safeguarded_newton`).
    """
    sgn = jnp.sign(level)
    (p_lo, dp_lo), (p_hi, dp_hi) = ends
    width = hi - lo
    s = _hermite_root(
        sgn * (p_lo - level), sgn * dp_lo * width, sgn * (p_hi - level), sgn * dp_hi * width
    )

    def probe(x):
        p, dp = _deflection(p0, dp0, x, dd, fast)
        ratio = p / level
        # far below the level (p / level < 1/2, ln undefined or steep), plain Newton on
        # p - level: p is monotone on the bracket, and ln-Newton from a tiny p, or bisection
        # from a wide bracket (pi/wd ~ 70 at D = 0.999) to an early contact, would take more
        # steps than there are
        near = ratio >= 0.5
        log_step = jnp.log(jnp.maximum(ratio, 1e-300)) * p / dp
        newton = x - jnp.where(near, log_step, (p - level) / jnp.where(dp != 0.0, dp, 1.0))
        return ratio <= 1.0, ratio > 1.0, newton, near | (dp != 0.0)

    return roots.safeguarded_newton(probe, lo, hi, lo + s * width, NEWTON_STEPS)[2]


def _next_segment(w: _Walker, seq: Sequence) -> _Walker:
    seg = w.seg + 1
    live = seg < seq.first.shape[0]
    seg_c = jnp.minimum(seg, seq.first.shape[0] - 1)
    return w._replace(
        seg=seg,
        s=jnp.where(seq.keep[seg_c], w.s, -w.s),
        arc_left=seq.first[seg_c],
        seg_left=seq.length[seg_c],
        kind=jnp.where(live, Kind.BANG, Kind.END),
    )


def _bang_step(w: _Walker, seq: Sequence, sqrt_esl, damping, horizon, fast=False) -> _Walker:
    """Advance under s = +-1 to the next switch, segment end or horizon, cut at |p| = A.

    The window is at most two monotone pieces of p (split at its extremum t_e; the next one is
    pi/wd later), so a contact is found by one bracketed root solve at any horizon.
    """
    d = seq.direction
    dd = d * damping
    dp0 = d * (w.s - w.v)
    t_e = first_zero(dp0, -2.0 * dd * dp0 - w.p, dd, fast)
    left = horizon - w.t
    h = jnp.minimum(jnp.minimum(w.arc_left, w.seg_left), left)
    h = jnp.maximum(jnp.minimum(h, t_e + half_period(damping)), 0.0)
    t_m = jnp.minimum(t_e, h)
    at_m, at_h = _deflection(w.p, dp0, t_m, dd, fast), _deflection(w.p, dp0, h, dd, fast)
    at_0 = (w.p, dp0)
    in_first = jnp.abs(at_m[0]) > sqrt_esl
    hit = in_first | (jnp.abs(at_h[0]) > sqrt_esl)
    level = jnp.where(jnp.where(in_first, at_m[0], at_h[0]) > 0.0, sqrt_esl, -sqrt_esl)
    lo, hi = jnp.where(in_first, 0.0, t_m), jnp.where(in_first, t_m, h)
    ends = _select(in_first, (at_0, at_m), (at_m, at_h))
    tc = jnp.where(hit, _contact_time(w.p, dp0, level, lo, hi, ends, dd, fast), h)
    v1, p1 = flow(w.v, w.p, w.s, d * tc, damping, fast)
    p1 = jnp.where(hit, level, jnp.clip(p1, -sqrt_esl, sqrt_esl))
    moved = w._replace(t=w.t + tc, v=v1, p=p1, arc_left=w.arc_left - h, seg_left=w.seg_left - h)
    # contact: ride if some admissible input (s = v) holds the limit, else the rollout ends
    max_ride = (1.0 - d * jnp.sign(level) * v1) / sqrt_esl
    seg_c = jnp.minimum(w.seg, seq.ride.shape[0] - 1)
    on_limit = moved._replace(
        kind=jnp.where(jnp.abs(v1) <= 1.0, Kind.RIDE, Kind.END),
        ride_left=seq.ride[seg_c] * jnp.maximum(max_ride, 0.0),
    )
    # no contact: switch at the end of an arc, start the next segment at the end of one
    arc_end = w.arc_left <= h
    switched = moved._replace(
        s=jnp.where(arc_end, -w.s, w.s),
        arc_left=jnp.where(arc_end, seq.period[seg_c], moved.arc_left),
    )
    free = _select(w.seg_left <= h, _next_segment(switched, seq), switched)
    out = _select(hit, on_limit, free)
    return out._replace(kind=jnp.where(~hit & (left <= h), Kind.END, out.kind))


def _ride_step(w: _Walker, seq: Sequence, sqrt_esl, horizon) -> _Walker:
    """Ride the limit: p = +-A held, v moves at rate +-A (s = v) towards |v| = 1."""
    dur = jnp.minimum(w.ride_left, horizon - w.t)
    v1 = jnp.clip(w.v + seq.direction * jnp.sign(w.p) * sqrt_esl * dur, -1.0, 1.0)
    nxt = _next_segment(w._replace(t=w.t + dur, v=v1, ride_left=jnp.zeros_like(dur)), seq)
    return nxt._replace(kind=jnp.where(horizon - w.t <= w.ride_left, Kind.END, nxt.kind))


def _select(cond, a, b):
    return jax.tree.map(lambda x, y: jnp.where(cond, x, y), a, b)


def _piece(w: _Walker) -> Pieces:
    return Pieces(w.t, w.v, w.p, w.s, w.kind)


def _start_walker(seq: Sequence, sqrt_esl, start=None) -> _Walker:
    """The walker of `rollout_pieces` before its first window."""
    zero = jnp.zeros_like(jnp.asarray(sqrt_esl, float))
    w0 = _Walker(
        t=zero,
        v=zero,
        p=zero,
        s=seq.s0 + zero,
        kind=jnp.asarray(Kind.BANG),
        seg=jnp.asarray(0),
        arc_left=seq.first[0] + zero,
        seg_left=seq.length[0] + zero,
        ride_left=zero,
    )
    if start is not None:
        t_s, v_s, p_s = (jnp.asarray(x, float) + zero for x in start)
        max_ride = (1.0 - seq.direction * jnp.sign(p_s) * v_s) / sqrt_esl
        w0 = w0._replace(
            t=t_s,
            v=v_s,
            p=p_s,
            kind=jnp.where(jnp.isfinite(t_s), Kind.RIDE, Kind.END),
            ride_left=seq.ride[0] * jnp.maximum(max_ride, 0.0),
        )
    return w0


def _window(w: _Walker, seq: Sequence, sqrt_esl, damping, horizon, fast=False) -> _Walker:
    """One event window of `rollout_pieces` (an ended walker stays as it is); fast: sin, cos
    and atan2 without libm (`reachset.flow`)."""
    bang = _bang_step(w, seq, sqrt_esl, damping, horizon, fast)
    ride = _ride_step(w, seq, sqrt_esl, horizon)
    return _select(w.kind == Kind.BANG, bang, _select(w.kind == Kind.RIDE, ride, w))


def rollout_pieces(
    seq: Sequence, sqrt_esl, damping, horizon, n_pieces: int = N_PIECES, start=None
) -> Pieces:
    """Exact pieces of one rollout from the origin up to `horizon` (n_pieces + 1 pieces).

    Each step is one event window: up to the next switch, segment end, extremum of p, horizon
    or contact with |p| = A (boundary arcs: Sec. III-A-3 for R, III-B-3 for B). A rollout that
    needs more windows than n_pieces ends early (END), which only loses coverage.

    start = (t, v, p) on the limit |p| = A with |v| <= 1 instead starts the rollout at time t
    with a ride there (segment 0: the fraction seq.ride[0] of the admissible ride, then
    segment 1 as usual; s0 is the input that leaves the limit after it is kept or flipped as
    after a contact, i.e. pass the opposite of the leaving input). Used for rides that start
    at a corner |v| = 1 reached tangentially (`reachset.extremals`).
    """
    w0 = _start_walker(seq, sqrt_esl, start)

    def step(w, _):
        return _window(w, seq, sqrt_esl, damping, horizon), _piece(w)

    w, pieces = jax.lax.scan(step, w0, None, length=n_pieces)
    last = _piece(w._replace(kind=jnp.asarray(Kind.END)))
    return jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), pieces, last)


def rollout_pieces_batch(
    seqs: Sequence,
    sqrt_esl,
    damping,
    horizon,
    n_pieces: int = N_PIECES,
    start=None,
    from_rest=None,
    fast: bool = False,
) -> Pieces:
    """`rollout_pieces` of a batch of sequences (leading axis; start: (t, v, p), one value per
    sequence), with the same pieces, stopping as soon as every rollout has ended. from_rest
    (with start; bool per sequence): these start at rest as without start, the others at
    their start, so that families of both kinds are one batch (one copy in a program).
    fast: the flows' sin, cos and atan2 without libm (`reachset.flow`; within a few ulp).

    The windows after a rollout's end repeat its last piece (an ended walker does not move), so
    the pieces are those of the full `n_pieces` windows; only windows in which some rollout is
    still going are computed (most extremals end after a fraction of the static bound; the
    random rollouts of `rollout_raster` end at the horizon, after a varying number)."""
    w0 = jax.vmap(lambda q: _start_walker(q, sqrt_esl))(seqs)
    if start is not None:
        given = jax.vmap(lambda q, t, v, p: _start_walker(q, sqrt_esl, (t, v, p)))(seqs, *start)
        if from_rest is None:
            w0 = given
        else:
            w0 = jax.tree.map(lambda r, g: jnp.where(from_rest, r, g), w0, given)
    window = jax.vmap(lambda w, q: _window(w, q, sqrt_esl, damping, horizon, fast))
    buf = jax.tree.map(lambda x: jnp.zeros((n_pieces,) + x.shape, x.dtype), _piece(w0))

    def live(state):
        i, w, _ = state
        return (i < n_pieces) & jnp.any(w.kind != Kind.END)

    def step(state):
        i, w, buf = state
        buf = jax.tree.map(lambda b, x: b.at[i].set(x), buf, _piece(w))
        return i + 1, window(w, seqs), buf

    i, w, buf = jax.lax.while_loop(live, step, (jnp.asarray(0), w0, buf))
    rest = jnp.arange(n_pieces)[:, None] >= i
    final = _piece(w)
    pieces = jax.tree.map(lambda b, x: jnp.where(rest, x[None], b), buf, final)
    last = _piece(w._replace(kind=jnp.full_like(w.kind, Kind.END)))
    return jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]).T, pieces, last)


def may_be_truncated(pieces: Pieces):
    """Whether some rollout of `pieces` (one, or a batch on the leading axis) may have been cut
    short by its static number of windows: it was still going when its last window began
    (the piece before the final END is not END). False means every rollout ended on its
    own (horizon, sequence used up, or leaving the slab), so a larger n_pieces gives the same
    pieces up to repeats of the END piece. True for a rollout that ended in exactly its last
    window too (the pieces cannot tell): a caller that retries with more windows only pays
    for a run it did not need."""
    return jnp.any(pieces.kind[..., -2] != Kind.END)


# --- phase 2: pieces -> states at sample times ------------------------------------------------


class Sample(NamedTuple):
    """State (v, p) and input s of a rollout at time t; live is False after it ended."""

    t: Array
    v: Array
    p: Array
    s: Array
    live: Array


def state_at(pieces: Pieces, t, direction, sqrt_esl, damping) -> Sample:
    """Closed-form state of a rollout at rollout time t >= 0 (exact flow from the piece start)."""
    return state_in_piece(pieces, jnp.sum(pieces.t0 <= t) - 1, t, direction, sqrt_esl, damping)


def state_in_piece(pieces: Pieces, k, t, direction, sqrt_esl, damping, fast=False) -> Sample:
    """`state_at` with the index k of the piece that holds t given (the last piece that starts
    at or before t); fast: the flow's sin and cos without libm (`reachset.flow.flow`)."""
    t0, v0, p0, s, kind = (x[k] for x in pieces)
    dt = t - t0
    v_bang, p_bang = flow(v0, p0, s, direction * dt, damping, fast)
    v_ride = jnp.clip(v0 + direction * jnp.sign(p0) * sqrt_esl * dt, -1.0, 1.0)
    ride = kind == Kind.RIDE
    # clip: the pieces keep |p| <= A exactly; this removes rounding of a few ulps only
    p = jnp.where(ride, p0, jnp.clip(p_bang, -sqrt_esl, sqrt_esl))
    return Sample(
        t, jnp.where(ride, v_ride, v_bang), p, jnp.where(ride, v_ride, s), kind != Kind.END
    )


class Recorder(NamedTuple):
    """What sampling one rollout needs, with no search or transcendental per sample.

    Samples are taken at t_j = (offset + j) dt (the main samples, j < n_steps) and at n_sub - 1
    sub-samples t_j + i dt / n_sub between them. `table` has one row per piece: its input s,
    start deflection p0, kind, end time and the exact state at its first main sample (seed);
    `piece_of` is the piece of every main sample; `maps[i - 1]` is the exact flow map of
    (v - s, p) over i dt / n_sub under constant s (so maps[-1] is the step dt).
    """

    table: Float[Array, "N 6"]  # s, p0, kind, t_end, seed v, seed p
    piece_of: Array  # (n_steps,) int32
    maps: Float[Array, "n_sub 2 2"]
    direction: Array
    offset: Array
    dt: Array


def _first_sample(t0, offset, dt):
    """Index j of the smallest t_j = (offset + j) dt >= t0, in the arithmetic of `record_step`."""
    j = jnp.maximum(jnp.ceil(t0 / dt - offset), 0.0)
    j = jnp.where((j > 0) & ((offset + j - 1.0) * dt >= t0), j - 1.0, j)
    return jnp.where((offset + j) * dt < t0, j + 1.0, j)


def _flow_map(direction, t, damping):
    """2x2 map of (v - s, p) over rollout time t under constant s (exact flow, eq. 17)."""
    cols = [
        jnp.stack(flow(e0, e1, 0.0, direction * t, damping)) for e0, e1 in ((1.0, 0.0), (0.0, 1.0))
    ]
    return jnp.stack(cols, axis=1)


def recorder(
    pieces: Pieces, seq: Sequence, sqrt_esl, damping, n_steps: int, n_sub: int = 1
) -> Recorder:
    """Precompute seeds, the piece of each main sample (a merge of two sorted lists: a piece
    counts from its first sample on) and the flow maps of the sub-steps.

    The step dt = (end time of the rollout) / n_steps: every sample of a rollout that ends
    early (it left the viable set, or used up its sequence) is still spent on live states.
    """
    dt = jnp.maximum(pieces.t0[-1], 1e-9) / n_steps
    j_first = _first_sample(pieces.t0, seq.offset, dt)
    seeds = jax.vmap(lambda t: state_at(pieces, t, seq.direction, sqrt_esl, damping))(
        (seq.offset + j_first) * dt
    )
    starts = jnp.zeros(n_steps, jnp.int32).at[j_first.astype(jnp.int32)].add(1, mode="drop")
    t_end = jnp.concatenate([pieces.t0[1:], jnp.full((1,), jnp.inf)])
    table = jnp.stack(
        [pieces.s, pieces.p0, pieces.kind.astype(float), t_end, seeds.v, seeds.p], axis=1
    )
    maps = jax.vmap(lambda i: _flow_map(seq.direction, i * dt / n_sub, damping))(
        jnp.arange(1, n_sub + 1)
    )
    return Recorder(table, jnp.cumsum(starts) - 1, maps, seq.direction, seq.offset, dt)


def _advance(rec: Recorder, v, p, s, p0, ride, m, tau, sqrt_esl):
    """State after rollout time tau within one piece: bang by the flow map m, ride linearly."""
    w = v - s
    v_bang = s + m[..., 0, 0] * w + m[..., 0, 1] * p
    p_bang = jnp.clip(m[..., 1, 0] * w + m[..., 1, 1] * p, -sqrt_esl, sqrt_esl)
    v_ride = jnp.clip(v + rec.direction * jnp.sign(p0) * sqrt_esl * tau, -1.0, 1.0)
    return jnp.where(ride, v_ride, v_bang), jnp.where(ride, p0, p_bang)


def record_step(rec: Recorder, carry, j, k, sqrt_esl):
    """Main sample j (in piece k) and its sub-samples, shape (n_sub,).

    The main sample is one exact step dt from main sample j - 1 inside a piece, or the exact
    seed where piece k starts; sub-sample i is the exact flow over i dt / n_sub from it, kept
    only before the piece ends. carry = (previous main (v, p), its piece index).
    """
    (v_prev, p_prev), k_prev = carry
    s, p0, kind, t_end, seed_v, seed_p = rec.table[k]
    ride = kind == Kind.RIDE
    v, p = _advance(rec, v_prev, p_prev, s, p0, ride, rec.maps[-1], rec.dt, sqrt_esl)
    fresh = k != k_prev
    v, p = jnp.where(fresh, seed_v, v), jnp.where(fresh, seed_p, p)
    n_sub = rec.maps.shape[0]
    tau = jnp.arange(n_sub) * (rec.dt / n_sub)
    maps = jnp.concatenate([jnp.eye(2)[None], rec.maps[:-1]])
    v_sub, p_sub = _advance(rec, v, p, s, p0, ride, maps, tau, sqrt_esl)
    t = (rec.offset + j) * rec.dt + tau
    live = (kind != Kind.END) & ((tau == 0.0) | (t < t_end))
    sample = Sample(t, v_sub, p_sub, jnp.where(ride, v_sub, s), live)
    return ((v, p), k), sample


def _start_carry(rec: Recorder):
    zero = jnp.zeros_like(rec.dt)
    return (zero, zero), jnp.asarray(-1, jnp.int32)


def rollout_states(
    seq: Sequence,
    sqrt_esl,
    damping,
    horizon,
    n_steps: int,
    n_sub: int = 1,
    n_pieces: int = N_PIECES,
) -> Sample:
    """All n_steps * n_sub recorded samples of one rollout, in time order, exactly as
    `rollout_raster` records them (live is False for samples that are not recorded).
    Main samples are (offset + j) dt apart with dt = (end time of the rollout) / n_steps."""
    pieces = rollout_pieces(seq, sqrt_esl, damping, horizon, n_pieces)
    rec = recorder(pieces, seq, sqrt_esl, damping, n_steps, n_sub)

    def step(carry, jk):
        return record_step(rec, carry, jk[0], jk[1], sqrt_esl)

    samples = jax.lax.scan(step, _start_carry(rec), (jnp.arange(n_steps), rec.piece_of))[1]
    return jax.tree.map(lambda x: x.reshape(-1), samples)


# --- families of switching sequences ----------------------------------------------------------


def first_arc_contacts(sqrt_esl, damping, direction):
    """Whether the first arc from the origin reaches the limit: reaching in r3 (sqrt(e_SL) <
    r23, the first arc's peak deflection, eq. 27), braking in b2 (sqrt(e_SL) < b12, eq. 28).
    Exactly there boundary arcs are time-optimal (Sec. III-A-3, III-B-3)."""
    return jnp.where(
        direction > 0, sqrt_esl < sqrt_esl_r23(damping), sqrt_esl < sqrt_esl_b12(damping)
    )


def _family_sequence(family, strat, u, s0, direction, half, contacts) -> Sequence:
    """Sequence of one family from a stratified number strat in [0, 1) and uniforms u (4, S).

    Arcs last pi/wd (the switching-function zeros, eq. 17) unless said otherwise; at a
    contact with the limit the structured families leave it at once, except where stated.
    0 bang-bang: first arc strat * pi/wd (r1, r2, b1; r3,1 and b2,1).
    1 ride-leave: first arc until the contact (if `contacts`, else random), ride the fraction
      strat of the admissible ride, leave (bang-singular-bang: r3,2 and, backward, b2,2).
    2 ride-push: first arc as in 1, ride to the corner |v| = 1 (x_ch of
      Sec. III-A-3, x_ch^- of III-B-1), keep the input for strat * pi/wd, then alternate
      (bang-singular-bang-bang: r3,3 and, backward, b2,3).
    3 random: random arcs, periods, lengths, rides and keeps (no structure assumed).
    """
    n = u.shape[1]
    seg = jnp.arange(n)
    rand = family == 3
    # the ride families wait for the first arc's contact where it has one, else the first
    # contact comes later and its place is randomized
    until_contact = jnp.where(contacts, 1.0, u[0])
    first = jnp.where(
        ((family == 0) & (seg == 0)) | ((family == 2) & (seg == 1)),
        strat,
        jnp.where(seg == 0, until_contact, 1.0),
    )
    first = jnp.where(rand, u[0], first) * half
    ride_rand = jnp.where(u[1] < 0.3, 0.0, jnp.where(u[1] > 0.7, 1.0, u[2]))
    ride_seg0 = jnp.where(family == 1, strat, jnp.where(family == 2, 1.0, 0.0))
    ride = jnp.where(rand, ride_rand, jnp.where(seg == 0, ride_seg0, 0.0))
    keep = jnp.where(rand, u[3] < 0.5, (family == 2) & (seg == 1))
    period = half * jnp.where(rand, 0.3 + 0.7 * u[2], 1.0)
    length = jnp.where(rand & (u[1] < 0.5), 4.0 * half * u[3], jnp.inf)
    return Sequence(
        s0=s0,
        first=first,
        period=period,
        length=length,
        ride=ride,
        keep=keep,
        direction=direction,
        offset=jnp.zeros(()),
    )


def sample_sequence(
    key, index, n_total, sqrt_esl, damping, n_segments: int = N_SEGMENTS
) -> Sequence:
    """Sequence number `index` of `n_total`: even indices forward (R), odd backward (B).

    Within a direction the families take the shares WEIGHTS_BOUNDARY where boundary arcs are
    optimal (`first_arc_contacts`), else WEIGHTS_BANG_BANG; each family's main
    parameter is stratified over its members, (rank + jitter) / count, so that for instance
    the bang-bang family sweeps the first switch time evenly. s0 alternates between +1 and -1
    (both share each stratum); the sample phase is random.
    """
    direction = jnp.where(index % 2 == 0, 1.0, -1.0)
    i = index // 2
    n_dir = max(n_total // 2, 1)
    contacts = first_arc_contacts(sqrt_esl, damping, direction)
    weights = jnp.where(contacts, jnp.array(WEIGHTS_BOUNDARY), jnp.array(WEIGHTS_BANG_BANG))
    bounds = jnp.round(jnp.concatenate([jnp.zeros(1), jnp.cumsum(weights)]) * n_dir)
    family = jnp.clip(jnp.sum(i >= bounds[1:-1]), 0, weights.shape[0] - 1)
    rank, count = i - bounds[family], bounds[family + 1] - bounds[family]
    # one draw per sequence (a single PRNG call also keeps the compile short)
    u = jax.random.uniform(jax.random.fold_in(key, index), (4 * n_segments + 2,))
    strat = (jnp.floor(rank / 2.0) + u[0]) / jnp.maximum(jnp.ceil(count / 2.0), 1.0)
    s0 = jnp.where(rank % 2 == 0, 1.0, -1.0)
    seq = _family_sequence(
        family,
        jnp.clip(strat, 0.0, 1.0),
        u[2:].reshape(4, n_segments),
        s0,
        direction,
        half_period(damping),
        contacts,
    )
    return seq._replace(offset=u[1])


@_programs.jit
def default_horizon(sqrt_esl, damping, tol: float = 1e-3):
    """Rollout horizon (normalized time) long enough to cover R and B up to the raster cells.

    Under bang-bang with half-period arcs the offset |v - s| at the switches grows as
    u_{n+1} = 2 + F2 u_n (u_0 = 1) and the peak deflection of arc n is F3 u_n (eqs. 21, 23),
    converging to the limit cycle's r12 (eq. 25). n = arcs until the peak is within tol of
    min(A, r12); then 3 more half periods for the last arcs, plus 2/A for the longest ride.
    """
    a = jnp.asarray(sqrt_esl, float)
    fd2, fd3 = f2(damping), f3(damping)
    target = jnp.minimum(a, sqrt_esl_r12(damping) * (1.0 - tol)) / fd3
    fixed = 2.0 / jnp.maximum(-jnp.expm1(jnp.log(fd2)), 1e-300)  # u* = 2 / (1 - F2)
    ratio = jnp.clip((fixed - target) / (fixed - 1.0), 1e-300, 1.0)
    n_damped = jnp.log(ratio) / jnp.minimum(jnp.log(fd2), -1e-300)
    n = jnp.where(fd2 < 1.0 - 1e-9, n_damped, 0.5 * (target - 1.0))
    n = jnp.clip(jnp.ceil(n), 0.0, 64.0)
    return half_period(damping) * (n + 3.0) + 2.0 / a


# --- raster -----------------------------------------------------------------------------------


class RolloutRaster(NamedTuple):
    """Rollout rasters over a (qdot, phi) grid, normalized units (index [i_v, i_p]).

    min_time_reach / min_time_brake: the minimum time to reach the cell from rest / to brake
    it to rest (Sec. III-A / III-B). From random rollouts (`rollout_raster`): the smallest time
    at which a rollout passed through the cell, an UPPER BOUND on the minimum time of the
    cell's best point. From the extremal families (`reachset.extremals`): the cell centre's
    time, interpolated between the two level sets around it, within one cell's travel time
    plus 0.5 % of the exact solver, on either side (docs/theory.md). NaN where no rollout came
    (outside the set, or beyond the horizon). mask_* is where the time is finite.
    """

    v_edges: Float[Array, " nv1"]
    p_edges: Float[Array, " np1"]
    mask_reach: Bool[Array, "nv np"]
    mask_brake: Bool[Array, "nv np"]
    min_time_reach: Float[Array, "nv np"]
    min_time_brake: Float[Array, "nv np"]
    sqrt_esl: Float[Array, ""]
    damping: Float[Array, ""]
    horizon: Float[Array, ""]

    # the cell centres, computed in numpy (a result's fields are concrete: no eager jax ops,
    # each of which a new process lowers and loads)
    @property
    def v_centres(self) -> np.ndarray:
        e = np.asarray(self.v_edges)
        return 0.5 * (e[1:] + e[:-1])

    @property
    def p_centres(self) -> np.ndarray:
        e = np.asarray(self.p_edges)
        return 0.5 * (e[1:] + e[:-1])

    def plot(self, ax, which: str = "reach", levels=None, cmap: str = "viridis"):
        """pcolormesh of the min-time field (which = "reach" or "brake") with isochrone
        contours at `levels` (default: 10 evenly spaced times); returns the mesh."""
        import numpy as np

        if which not in ("reach", "brake"):
            raise ValueError(f"which must be 'reach' or 'brake', got {which!r}")
        t = np.asarray(self.min_time_reach if which == "reach" else self.min_time_brake)
        v, p = np.asarray(self.v_edges), np.asarray(self.p_edges)
        mesh = ax.pcolormesh(v, p, t.T, cmap=cmap, shading="flat")
        if np.isfinite(t).any():
            levels = np.linspace(0.0, np.nanmax(t), 12)[1:-1] if levels is None else levels
            centres = 0.5 * (v[1:] + v[:-1]), 0.5 * (p[1:] + p[:-1])
            ax.contour(*centres, t.T, levels=levels, colors="k", linewidths=0.6)
        ax.set_xlabel("normalized link velocity v")
        ax.set_ylabel("normalized deflection p")
        ax.set_title(f"minimum time to {which}")
        return mesh


EXTENT_MARGIN = 0.04  # a grid's half-widths exceed its polygons' bounding box by 4 %


def polygon_extent(points, margin: float = EXTENT_MARGIN):
    """(v, p) half-widths of the origin-centred box that holds `points`, enlarged by `margin`."""
    return (1.0 + margin) * jnp.max(jnp.abs(points), axis=0)


@_programs.jit
def default_extent(sqrt_esl, damping, margin: float = EXTENT_MARGIN):
    """(v, p) half-widths: bounding box of the exact R and B polygons, enlarged by `margin`."""
    pts = jnp.concatenate(
        [reachable_boundary(sqrt_esl, damping, 256), brakable_boundary(sqrt_esl, damping, 256)]
    )
    return polygon_extent(pts, margin)


def _cell_index(sample: Sample, lo, width, shape):
    """Flat index (set, i_v, i_p) of a sample, or the out-of-range size where it is dropped."""
    n_v, n_p = shape
    iv = jnp.floor((sample.v - lo[0]) / width[0]).astype(jnp.int32)
    ip = jnp.floor((sample.p - lo[1]) / width[1]).astype(jnp.int32)
    ok = sample.live & (iv >= 0) & (iv < n_v) & (ip >= 0) & (ip < n_p)
    return jnp.where(ok, iv * n_p + ip, 2 * n_v * n_p)


def _chunk_raster(raster, chunk_index, key, params, sizes):
    """Roll out one chunk of sequences and scatter-min their sample times into the raster."""
    sqrt_esl, damping, horizon, lo, width = params
    n_cells, n_sequences, chunk, n_steps, n_sub, n_pieces = sizes
    index = chunk_index * chunk + jnp.arange(chunk)
    seqs = jax.vmap(lambda i: sample_sequence(key, i, n_sequences, sqrt_esl, damping))(index)
    # the windows stop once every rollout of the chunk has ended (the same pieces)
    pieces = rollout_pieces_batch(seqs, sqrt_esl, damping, horizon, n_pieces)
    recs = jax.vmap(lambda p, s: recorder(p, s, sqrt_esl, damping, n_steps, n_sub))(pieces, seqs)
    set_offset = jnp.where(seqs.direction > 0, 0, n_cells[0] * n_cells[1])[:, None]
    real = (index < n_sequences)[:, None]
    step = jax.vmap(record_step, in_axes=(0, 0, None, 0, None))

    def record(carry, jk):
        raster, lanes = carry
        lanes, sample = step(recs, lanes, jk[0], jk[1], sqrt_esl)
        flat = _cell_index(sample._replace(live=sample.live & real), lo, width, n_cells)
        return (raster.at[flat + set_offset].min(sample.t, mode="drop"), lanes), None

    lanes = jax.vmap(_start_carry)(recs)
    xs = (jnp.arange(n_steps), recs.piece_of.T)
    (raster, _), _ = jax.lax.scan(record, (raster, lanes), xs)
    return raster


def _nan_outside(times):
    return jnp.where(jnp.isfinite(times), times, jnp.nan)


def default_sizes(n_cells: tuple[int, int]) -> tuple[int, int]:
    """(n_sequences, n_steps) for a grid: both scale with the cells per axis n, so that the
    rollouts stay about as dense, across and along, as the cells (n_sub = 8 sub-samples per
    step): 512 x 512 gives 65536 rollouts of 8192 samples."""
    n = max(n_cells)
    return 128 * n, 2 * n


def rollout_raster(
    sqrt_esl,
    damping,
    n_cells: tuple[int, int] = (256, 256),
    n_sequences: int | None = None,
    n_steps: int | None = None,
    n_sub: int = 8,
    horizon=None,
    extent=None,
    seed=0,
    chunk: int = 4096,
    n_pieces: int = N_PIECES,
    chunks: tuple[int, int] | None = None,
) -> RolloutRaster:
    """Rasters of R and B (Sec. III-A, III-B) from n_sequences exact rollouts.

    Args:
        sqrt_esl, damping: joint (traced; D in [0, 1)).
        n_cells: (n_v, n_p) cells (static).
        n_sequences: rollouts, half forward from the origin (R), half backward (B) (static);
            default from `default_sizes`.
        n_steps: main samples per rollout (static), dt = (its end time) / n_steps; default
            from `default_sizes`.
        n_sub: samples per step dt (static): the main one plus n_sub - 1 exact sub-samples.
        horizon: rollout duration, normalized (traced); default `default_horizon`.
        extent: (v_max, p_max) half-widths of the grid (traced); default `default_extent`.
        seed: PRNG seed (traced int); the same seed gives the same raster.
        chunk: sequences rolled out at once (static); memory is O(chunk * n_steps + cells).
        n_pieces: event windows per rollout (static), see `rollout_pieces`.
        chunks: (start, stop), roll out only the chunks start..stop - 1 of the n_sequences
            (static; default all). Rasters of disjoint chunk ranges combine exactly by
            `combine_rasters` (e.g. computed on two devices at once).
    Returns:
        RolloutRaster; its times are upper bounds on the minimum times.

    Pure: jit it with static_argnames=STATIC_ARGNAMES (or use `rollout_raster_jit`).
    """
    sizes = default_sizes(n_cells)
    n_sequences = sizes[0] if n_sequences is None else n_sequences
    n_steps = sizes[1] if n_steps is None else n_steps
    chunk = min(chunk, n_sequences)
    a = jnp.asarray(sqrt_esl, float)
    d = jnp.asarray(damping, float)
    horizon = default_horizon(a, d) if horizon is None else jnp.asarray(horizon, float)
    half_width = default_extent(a, d) if extent is None else jnp.asarray(extent, float)
    lo, width = -half_width, 2.0 * half_width / jnp.array(n_cells, float)
    static = (n_cells, n_sequences, chunk, n_steps, n_sub, n_pieces)
    key = jax.random.key(seed)
    raster = jnp.full((2 * n_cells[0] * n_cells[1],), jnp.inf)

    def body(raster, c):
        return _chunk_raster(raster, c, key, (a, d, horizon, lo, width), static), None

    n_chunks = -(-n_sequences // chunk)
    start, stop = (0, n_chunks) if chunks is None else chunks
    if not 0 <= start < stop <= n_chunks:
        raise ValueError(f"chunks: need 0 <= start < stop <= {n_chunks}, got {chunks}")
    raster, _ = jax.lax.scan(body, raster, jnp.arange(start, stop))
    reach, brake = raster.reshape((2,) + tuple(n_cells))
    edges = [lo[i] + width[i] * jnp.arange(n_cells[i] + 1) for i in range(2)]
    return RolloutRaster(
        edges[0],
        edges[1],
        jnp.isfinite(reach),
        jnp.isfinite(brake),
        _nan_outside(reach),
        _nan_outside(brake),
        a,
        d,
        horizon,
    )


def combine_rasters(a: RolloutRaster, b: RolloutRaster) -> RolloutRaster:
    """The raster of the rollouts of a and of b (same joint, grid and sequences, disjoint
    `chunks`): cell by cell the earlier time (each raster's times are minima over its rollouts)."""
    reach = jnp.fmin(a.min_time_reach, b.min_time_reach)
    brake = jnp.fmin(a.min_time_brake, b.min_time_brake)
    return a._replace(
        mask_reach=a.mask_reach | b.mask_reach,
        mask_brake=a.mask_brake | b.mask_brake,
        min_time_reach=reach,
        min_time_brake=brake,
    )


STATIC_ARGNAMES = ("n_cells", "n_sequences", "n_steps", "n_sub", "chunk", "n_pieces", "chunks")
rollout_raster_jit = jax.jit(rollout_raster, static_argnames=STATIC_ARGNAMES)
