"""Rasters of R and B and their minimum-time fields from dense families of Pontryagin extremals.

For the linear dynamics (8) with |s| <= 1 and the slab |p| <= A, the set R_t reachable from
rest within time t, and the set B_t brakable to rest within t, are convex (a convex combination
of admissible inputs is admissible) and nested (the joint may wait at the origin). So the
minimum-time field T(x) = min{t : x in R_t} has convex sublevel sets, and it is known
everywhere once every R_t is known. This module computes it in three steps:

1. **Extremals.** On a free arc the maximum principle gives s = sign(sigma) with the switching
   function sigma(t) = lambda(t) . (2D, 1), a damped sine whose zeros are pi/wd apart (eq. 17).
   The initial costate angle theta therefore fixes the first input s0 = +-1 and the first
   switch tau0 in [0, pi/wd); every later arc lasts pi/wd (`extremal_sequences`, family
   "bang"). Once the deflection limit binds, the constrained extremals ride the limit
   (u = qdot, s = v, Sec. III-A-3 / III-B-3) and leave it where sigma vanishes again: after a
   ride of any fraction of the admissible ride, with the opposite input and pi/wd arcs
   (family "leave"), or at the corner |v| = 1 (x_ch), keeping the input for any tau in
   [0, pi/wd] (family "push"; densely, 128 durations, from the earliest arrival at that
   corner: `push_sequences`; and leaving at 256 points along the limit from their earliest
   arrival, 1024 below sqrt_esl = 0.1, each ending at its next contact, which every later
   level then holds: `leave_sequences`, `leave_sizes`). Where no contact admits a ride, the
   corners are reached tangentially or by a contact with |v| = 1, after any number of arcs
   (`arrival_at_corner`). These are the structures of the
   time-optimal solutions (`reachset.time_optimal`: at most one boundary arc). Each is
   rolled out EXACTLY, forward in time for R and backward in time for B
   (`reachset.rollouts.rollout_pieces`).
2. **Level sets.** All rollouts are sampled at common times t_j, placed where the sets grow
   fast (`level_times`; a sample taken after a rollout ended is its last state, which lies
   in every later R_t). The samples up to t_j lie in R_{t_j}, so their convex hull does too.
   The hull is kept as its support function on K directions, h_j(c) = max c . x, in
   coordinates scaled by the raster extent (cumulative max over j, since R_t grows;
   `support_levels` leaves out the states that cannot change a maximum: ended extremals,
   and chunks inside the previous level).
3. **Raster.** A cell centre x lies in the level set j iff c . x <= h_j(c) for every c. Along
   a row of cells this is an interval whose ends move monotonically with j; the first level
   containing x, interpolated linearly between levels, is its time. The same along the
   column; the field is the smaller of the two estimates (both lie between the times of the
   last level that misses x and the first that contains it, and the one across the level
   curves is the sharp one). A cell is covered when the final level holds its centre; its
   time is that of the first level that comes within TIME_SLACK = 0.05 cells of the centre.
   Without the slack a centre on the boundary of the final set (B at sqrt_esl = 1, D = 0.2:
   3e-8 inside it) got the time of whichever later level's hull happened to close the last
   4e-5 (its samples creep along that boundary): 4.10 against the solver's 3.30. Inside,
   the slack moves a time by at most 5 % of one cell's travel time.

Coverage is by construction: every cell inside the hull of the final level gets a time, and
no sampling density is needed inside the sets, only along their boundaries (where the hull's
chords err quadratically in the spacing of the extremals). The times are exact up to the
hull's chords, the K-gon and the interpolation between levels; tests/test_extremals.py checks
them against `reachset.time_optimal` and the LP minimum times, and the sets against the exact
polygons. Normalized units throughout (docs/theory.md, "Extremal rasters").
"""

import functools
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from reachset import _programs
from reachset.flow import first_zero, flow, oscillator
from reachset.rollouts import (
    Pieces,
    RolloutRaster,
    Sequence,
    default_extent,
    default_horizon,
    half_period,
    may_be_truncated,
    rollout_pieces_batch,
    state_in_piece,
)

N_SEGMENTS = 8  # free segment + boundary contacts per extremal (a contact ends a segment)
N_DIRECTIONS = 1024  # support directions of the level sets (see `directions`)
N_LEVELS = 256  # time levels t_j
# cells: a covered centre's time is the first level that comes this close to it (step 3)
TIME_SLACK = 0.05
N_BANG = 1024  # bang-bang extremals per input sign s0 (first switch tau0)
N_FIRST = 64  # first switches of the ride families, per sign
N_RIDE = 24  # ride fractions / push durations of the ride families
N_PUSH = 128  # push durations from the earliest arrival at the far corner, per mirror
N_LEAVE = 256  # leave points along the limit from their earliest arrival, per mirror
# at small sqrt_esl the leave points must be spaced well below a cell in v: a cell near the
# opposite limit waits for the next leave point, a ride of (spacing in v) / sqrt_esl
N_LEAVE_FINE = 1024
LEAVE_FINE_BELOW = 0.1  # sqrt_esl below which `extremal_raster` uses N_LEAVE_FINE
# every flow of the extremals (arrivals, rollouts, states at the levels) uses the vectorizable
# sin, cos and atan2 of `reachset.time_optimal.fast_math` (`reachset.flow`, fast): within a few
# ulp of libm's, about 15 % less CPU for the raster (docs/performance.md, "Phase-plane sets")
FAST = True


# --- step 1: the extremal families ------------------------------------------------------------


def _stratified(n: int):
    """n points (i + 1/2) / n in (0, 1)."""
    return (jnp.arange(n) + 0.5) / n


def _sequences(s0, tau0, ride, keep, push, h, direction, n_segments: int) -> Sequence:
    """Batched `Sequence`s: segment 0 has first arc tau0 and pi/wd arcs, rides the fraction
    `ride` of the admissible ride at its first contact; segment 1 leaves (keep False, first
    arc pi/wd) or pushes (keep True, first arc `push`); later contacts are left at once."""
    n = s0.shape[0]
    seg = jnp.arange(n_segments)[None, :]
    first = jnp.where(seg == 0, tau0[:, None], h)
    first = jnp.where((seg == 1) & keep[:, None], push[:, None], first)
    return Sequence(
        s0=s0,
        first=first,
        period=jnp.full((n, n_segments), h),
        length=jnp.full((n, n_segments), jnp.inf),
        ride=jnp.where(seg == 0, ride[:, None], 0.0),
        keep=(seg == 1) & keep[:, None],
        direction=jnp.full((n,), direction),
        offset=jnp.zeros((n,)),
    )


def costate_switch(theta, damping):
    """(s0, tau0) of the extremal with initial costate angle theta (lambda = (cos, sin)):
    s0 = sign(sigma(0)) and tau0 = the first zero of sigma(t) = lambda(t) . (2D, 1), where the
    costate solves lambda' = -A^T lambda. sigma solves the time-reversed oscillator of eq. (17):
    sigma'' - 2D sigma' + sigma = 0 (its zeros are pi/wd apart)."""
    lv, lp = jnp.cos(theta), jnp.sin(theta)
    d = jnp.asarray(damping, float)
    sigma0 = 2.0 * d * lv + lp
    # lambda' = -A^T lambda with A = [[-2D, 1], [-1, 0]]: (lv', lp') = (2D lv + lp, -lv)
    dsigma0 = 2.0 * d * (2.0 * d * lv + lp) - lv
    wd = jnp.sqrt(1.0 - d * d)
    # sigma = R e^{Dt} cos(wd t - psi): the first zero after t = 0
    psi = jnp.arctan2((dsigma0 - d * sigma0) / wd, sigma0)
    phase = jnp.mod(psi + 0.5 * jnp.pi, jnp.pi)
    return jnp.where(sigma0 >= 0.0, 1.0, -1.0), phase / wd


def first_switch_quantile(q, damping, direction):
    """First switch tau0 in [0, pi/wd) at the quantile q in [0, 1] of the bang family.

    Two neighbouring extremals, tau0 apart by delta, differ after time t by about
    2 delta e^(-direction D (t - tau0)) (every switch shifts by delta, and the flow carries a
    deviation at tau0 on). Forward (R) the flow contracts, and tau0 is spread evenly: the gap
    is largest, 2 delta, just after the switch. Backward (B) it expands, so an even spread
    leaves gaps that grow as e^(D t) at the smallest tau0 first; spacing tau0 evenly in
    e^(-D tau0) instead makes every gap at time t the same, smaller than the even spread's
    widest by (D pi/wd) / (1 - e^(-D pi/wd)) (12.5 at D = 0.97; 1 as D -> 0)."""
    d = jnp.asarray(damping, float)
    h = half_period(d)
    rate = d * jnp.maximum(-jnp.asarray(direction, float), 0.0)
    safe = jnp.where(rate > 0.0, rate, 1.0)
    graded = -jnp.log1p(q * jnp.expm1(-safe * h)) / safe
    return jnp.where(rate > 0.0, jnp.minimum(graded, h), q * h)


def bang_sequences(damping, direction: float, n_bang: int = N_BANG, n_segments=N_SEGMENTS):
    """Family "bang": 2 n_bang extremals, tau0 at the stratified quantiles of
    `first_switch_quantile` for s0 = +1 then -1 (the initial costate angle,
    `costate_switch`); a contact is left at once."""
    h = half_period(jnp.asarray(damping, float))
    tau = jnp.tile(first_switch_quantile(_stratified(n_bang), damping, direction), 2)
    s0 = jnp.repeat(jnp.array([1.0, -1.0]), n_bang)
    off = jnp.zeros(2 * n_bang)
    return _sequences(s0, tau, off, off.astype(bool), off, h, direction, n_segments)


def contact_switches(seqs: Sequence, pieces, damping, n_first: int, n_bang: int):
    """First switches for the ride families, (2, n_first) for s0 = +1, -1: spread over the
    bang extremals whose first contact with the limit admits a ride (|v| <= 1 there; the
    others end at it), each admissible quantile refined to a sub-grid of its spacing (in the
    quantiles of `first_switch_quantile`). Where the window is narrow (backward at high
    damping: the reversed flow expands, so few tau0 arrive with |v| <= 1) this is what puts
    the ride families on it. Where none admits a ride, the whole range is used."""
    h = seqs.period[0, 0]
    ride = jnp.any(pieces.kind == 1, axis=1).reshape(2, n_bang)  # Kind.RIDE
    q = jnp.broadcast_to(_stratified(n_bang), (2, n_bang))
    n_ok = jnp.sum(ride, axis=1, keepdims=True)
    ok_sorted = jnp.sort(jnp.where(ride, q, jnp.inf), axis=1)
    none = n_ok == 0
    n_use = jnp.where(none, n_bang, n_ok)
    table = jnp.where(none, q, ok_sorted)
    f = _stratified(n_first)[None, :] * n_use - 0.5
    k = jnp.clip(jnp.round(f), 0, n_use - 1).astype(jnp.int32)
    picked = jnp.take_along_axis(table, k, axis=1) + (f - k) / n_bang
    tau = first_switch_quantile(jnp.clip(picked, 0.0, 1.0), damping, seqs.direction[0])
    return jnp.clip(tau, 0.0, h)


def ride_sequences(
    tau_first, damping, direction: float, n_ride: int = N_RIDE, n_segments=N_SEGMENTS
):
    """Families "leave" and "push" from first switches tau_first (2, n_first), s0 = +1, -1:
    leave: ride the fraction k / n_ride (k = 1..n_ride) of the admissible ride, leave with
      the opposite input, pi/wd arcs;
    push: ride to the corner |v| = 1, keep the input for (k + 1/2) / n_ride pi/wd, then
      pi/wd arcs. 4 n_first n_ride extremals."""
    h = half_period(jnp.asarray(damping, float))
    n_first = tau_first.shape[1]
    # per sign, fraction-major: neighbours in the batch are neighbours on the level sets
    # (a chunk of `support_levels` then raises fewer blocks of directions)
    s0 = jnp.repeat(jnp.array([1.0, -1.0]), n_first * n_ride)
    tau = jnp.tile(tau_first[:, None, :], (1, n_ride, 1)).reshape(-1)
    frac = jnp.tile(jnp.repeat(jnp.arange(1, n_ride + 1) / n_ride, n_first), 2)
    n = s0.shape[0]
    leave = _sequences(s0, tau, frac, jnp.zeros(n, bool), jnp.zeros(n), h, direction, n_segments)
    push = _sequences(
        s0, tau, jnp.ones(n), jnp.ones(n, bool), (frac - 0.5 / n_ride) * h, h, direction, n_segments
    )
    return jax.tree.map(lambda x, y: jnp.concatenate([x, y]), leave, push)


N_ARRIVAL_ARCS = (
    16  # full half-period arcs searched before an arrival at a corner (`arrival_at_corner`)
)


def _arc_stays_inside(v, p, s, dur, sqrt_esl, damping, direction):
    """Whether the arc from (v, p) under input s for dur (<= pi/wd) keeps |p| <= A: its end,
    and its extremum of p if that comes first (p' = direction (s - v) solves the oscillator)."""
    dd = direction * damping
    dp0 = direction * (s - v)
    t_e = first_zero(dp0, -2.0 * dd * dp0 - p, dd, fast=FAST)
    p_e = oscillator(p, dp0, jnp.minimum(t_e, dur), dd, fast=FAST)
    # p is monotone from t_e on: the next extremum is h later
    p_end = oscillator(p, dp0, dur, dd, fast=FAST)
    return (jnp.abs(p_e) <= sqrt_esl) & (jnp.abs(p_end) <= sqrt_esl)


def _arc_starts(tau0, s_first, sqrt_esl, damping, direction, n_arcs: int):
    """Bang-bang arcs from the origin: s_first for tau0, then full pi/wd arcs of alternating
    input. For m = 0 .. n_arcs - 1, the arc after m full arcs: its start (v, p), its input s,
    and whether every earlier arc stayed inside |p| <= A; each with a leading axis m. (The
    walk is cheap; what is evaluated on the arcs, `_tangent_gap` and `_contact_gap`, runs only
    on the arcs it is needed for: every arc on the search grid, one per root in the bisection.)"""
    h = half_period(damping)
    v1, p1 = flow(0.0, 0.0, s_first, direction * tau0, damping, fast=FAST)
    inside = _first_arc_inside(tau0, -s_first, sqrt_esl, damping, direction)

    def arc(carry, m):
        v, p, ok = carry
        s = jnp.where(m % 2 == 0, -s_first, s_first)  # the input of the arc after m full arcs
        out = (v, p, jnp.broadcast_to(s, jnp.shape(v)), ok)
        ok = ok & _arc_stays_inside(v, p, s, h, sqrt_esl, damping, direction)
        v, p = flow(v, p, s, direction * h, damping, fast=FAST)
        return (v, p, ok), out

    return jax.lax.scan(arc, (v1, p1, inside), jnp.arange(n_arcs))[1]


def _tangent_gap(v, p, s, m, ok, tau0, s1, sqrt_esl, damping, direction):
    """On the arc after m full arcs (`_arc_starts`), if its input is s1: (p + A at its first
    extremum of p, time of that extremum, every earlier arc stays inside |p| <= A and the
    extremum is a minimum). The extremum has v = s1, so a zero is a tangential arrival at the
    corner (s1, -A) after m + 2 arcs."""
    dd = direction * damping
    dp0 = direction * (s1 - v)
    t_e = first_zero(dp0, -2.0 * dd * dp0 - p, dd, fast=FAST)
    p_e = oscillator(p, dp0, t_e, dd, fast=FAST)
    t = tau0 + m * half_period(damping) + t_e
    return p_e + sqrt_esl, t, ok & (p_e < 0.0) & (s == s1)


def _tangent_gap_across(v, p, s, m, ok, tau0, s1, sqrt_esl, damping, direction):
    """`_tangent_gap` continued across the arc's start: the extremum of p nearest to it, also
    one before it (t_e < 0, on the flow of input s1 continued backwards), and valid on the
    search grid whatever the earlier arcs do. Its zeros move continuously with tau0 where the
    tangency reaches the switch that starts the arc, and where an earlier arc's contact with
    the limit begins: the tau0 of an arrival whose tangency comes just after a switch can form
    a window narrower than the grid's spacing, with no valid grid point of `_tangent_gap`
    (sqrt_esl = 39.4, D = 0.78 backward: -1 for 0.529, +1 for exactly pi/wd, -1 for 0.0017
    onto (-1, -A), a window of less than 0.005). A root counts (finite time) only where it is
    an arrival: t_e >= 0, every earlier arc inside |p| <= A and the gap zero to rounding
    (the jump where the nearest extremum changes sides is a sign change, not a root)."""
    dd = direction * damping
    h = half_period(damping)
    dp0 = direction * (s1 - v)
    t_next = first_zero(dp0, -2.0 * dd * dp0 - p, dd, fast=FAST)
    t_e = jnp.where(t_next > 0.5 * h, t_next - h, t_next)  # extrema of p are h apart
    p_e = oscillator(p, dp0, t_e, dd, fast=FAST)
    gap = p_e + sqrt_esl
    root = ok & (t_e >= 0.0) & (jnp.abs(gap) <= 1e-9 * (1.0 + sqrt_esl))
    t = jnp.where(root, tau0 + m * h + t_e, jnp.inf)
    return gap, t, (p_e < 0.0) & (s == s1)


def _contact_gap(v, p, s, m, ok, tau0, v_corner, sqrt_esl, damping, direction, n_bisect=50):
    """On the arc after m full arcs (`_arc_starts`), if its input is -v_corner (a transversal
    arrival at the corner has p' != 0 there): (v - v_corner at its first contact with p = -A,
    its time, every earlier arc stays inside |p| <= A). A zero is a transversal arrival at the
    corner (v_corner, -A): |v| = 1 exactly, where a ride can start."""
    dd = direction * damping
    h = half_period(damping)
    dp0 = direction * (s - v)
    # p is monotone on [0, t_e] and on [t_e, t_e + h] (extrema of p are h apart): the first
    # crossing of -A lies in the first of the two whose end is below -A. The arc is continued
    # past its switch at h, so that the contact moves continuously with tau0 where it reaches
    # the switch (the arrival may need a contact just before it, as at sqrt_esl = 39.3989,
    # D = 0.7826); `arrival_at_corner` keeps roots with the contact by h.
    t_e = first_zero(dp0, -2.0 * dd * dp0 - p, dd, fast=FAST)
    in_first = oscillator(p, dp0, t_e, dd, fast=FAST) < -sqrt_esl
    crosses = in_first | (oscillator(p, dp0, t_e + h, dd, fast=FAST) < -sqrt_esl)

    def bisect(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        above = oscillator(p, dp0, mid, dd, fast=FAST) > -sqrt_esl
        return jnp.where(above, mid, lo), jnp.where(above, hi, mid)

    start = (jnp.where(in_first, 0.0, t_e), jnp.where(in_first, t_e, t_e + h))
    lo, hi = jax.lax.fori_loop(0, n_bisect, bisect, start)
    t_x = 0.5 * (lo + hi)
    v_x, _ = flow(v, p, s, direction * t_x, damping, fast=FAST)
    # no crossing: the limit of v_x - v_corner where the contact first appears, at the
    # minimum of p (v = s there), so that the gap is continuous across that onset
    gap = jnp.where(crosses, v_x - v_corner, s - v_corner)
    return gap, tau0 + m * h + t_x, ok & (s == -v_corner)


def _first_arc_span(v_c, sqrt_esl, damping, direction: float, h, n_bisect: int):
    """Longest first arc (input -v_c from rest, at most h) that stays inside |p| <= A: h, or
    the arc's contact time with the limit (bisection on `_first_arc_inside`, which
    is monotone in the arc's length). The tangential arrival often needs a first arc that
    ends just before that contact (B at D = 0.7, sqrt_esl = 1: 0.653 against 0.656), so the
    search grid must end there, not straddle it."""
    inside = lambda tau: _first_arc_inside(tau, v_c, sqrt_esl, damping, direction)  # noqa: E731

    def bisect(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        ok = inside(mid)
        return jnp.where(ok, mid, lo), jnp.where(ok, hi, mid)

    lo, _ = jax.lax.fori_loop(0, n_bisect, bisect, (jnp.zeros_like(h), h))
    return jnp.where(inside(h), h, lo)


def _first_arc_inside(tau0, s1, sqrt_esl, damping, direction):
    """Whether the first arc of `_tangent_gap` (input -s1 from rest for tau0) stays inside
    |p| <= A."""
    dd = direction * damping
    dq0 = -direction * s1
    t_1 = first_zero(dq0, -2.0 * dd * dq0, dd, fast=FAST)
    return jnp.abs(oscillator(0.0, dq0, jnp.minimum(t_1, tau0), dd, fast=FAST)) <= sqrt_esl


def _first_roots(gaps_at, gap_of, tau_hi, n_roots: int, n_grid: int, n_bisect: int):
    """For each k < n_roots, the first tau0 in (0, tau_hi) where gap k changes sign between
    two valid grid points, refined by bisection, and whether there is one. gaps_at(tau) ->
    (gap, time, valid) of every k, each (n_roots,) + tau.shape; gap_of(tau) the same of gap k
    at tau[k] only, each (n_roots,)."""
    grid = _stratified(n_grid) * tau_hi
    gap, _, ok = gaps_at(grid)
    change = ((gap[:, :-1] < 0.0) != (gap[:, 1:] < 0.0)) & ok[:, :-1] & ok[:, 1:]
    i = jnp.argmax(change, axis=1)

    def below(tau):  # gap k at tau[k]
        return gap_of(tau)[0] < 0.0

    def bisect(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        same = below(mid) == below(lo)
        return jnp.where(same, mid, lo), jnp.where(same, hi, mid)

    lo, hi = jax.lax.fori_loop(0, n_bisect, bisect, (grid[i], grid[i + 1]))
    tau0 = 0.5 * (lo + hi)
    return tau0, gap_of(tau0)[1], jnp.any(change, axis=1)


def arrival_at_corner(
    sqrt_esl,
    damping,
    direction: float,
    v_corner,
    n_grid: int = 256,
    n_bisect: int = 60,
    n_arcs: int = N_ARRIVAL_ARCS,
):
    """(t, tau0, s_first, n_full): the earliest time t at which a bang-bang extremal from the
    origin arrives at the corner (v_corner, -A), v_corner = +-1: s_first for tau0, n_full
    full pi/wd arcs, then one more arc, either tangentially (input v_corner up to its
    extremum of p, `_tangent_gap`) or by a contact with |v| = 1 exactly (`_contact_gap`;
    sqrt_esl = 39.4, D = 0.78 backward: -1 for 0.516, then +1 for 5.015 < pi/wd onto
    (-1, -A), the exact solver's path, whose window of tau0 is far narrower than the bang
    family's spacing), or tangentially just after a switch (`_tangent_gap_across`: sqrt_esl =
    39.4, D = 0.78 backward, a window of tau0 narrower than the grid's spacing). Per arc
    count, first input and kind, the first root in tau0 over the first arc's span, by
    bisection; t = inf where none exists. The last arc's input is s_first (-1)^(n_full + 1)."""
    h = half_period(damping)
    joint = (sqrt_esl, damping, direction)

    kinds = (_tangent_gap, _contact_gap, _tangent_gap_across)
    n_kinds = len(kinds)
    root = jnp.arange(n_kinds * n_arcs)  # root r: kind r // n_arcs on arc r % n_arcs

    def gaps(v, p, s, arcs, ok, tau):  # every kind, stacked along the first axis
        parts = [x.reshape((n_kinds, n_arcs) + x.shape[1:]) for x in (v, p, s, arcs, ok, tau)]
        out = [g(*(x[i] for x in parts), v_corner, *joint) for i, g in enumerate(kinds)]
        return tuple(jnp.concatenate(x) for x in zip(*out, strict=True))

    def search(s_first):
        span = _first_arc_span(-s_first, sqrt_esl, damping, direction, h, n_bisect)

        def on_grid(tau):  # every arc at every grid point, the walk shared by the kinds
            v, p, s, ok = (
                jnp.tile(x, (n_kinds, 1)) for x in _arc_starts(tau, s_first, *joint, n_arcs)
            )
            arcs, taus = (jnp.broadcast_to(x, v.shape) for x in (root[:, None] % n_arcs, tau))
            return gaps(v, p, s, arcs, ok, taus)

        def on_roots(tau):  # root r's arc at tau[r] (the bisection)
            arc = root % n_arcs
            v, p, s, ok = (x[arc, root] for x in _arc_starts(tau, s_first, *joint, n_arcs))
            return gaps(v, p, s, arc, ok, tau)

        tau0, t_c, any_root = _first_roots(
            on_grid, on_roots, span, n_kinds * n_arcs, n_grid, n_bisect
        )
        by_switch = t_c <= tau0 + (root % n_arcs + 1.0) * h * (1.0 + 1e-12)
        t = jnp.where(any_root & by_switch, t_c, jnp.inf)
        return t, tau0, jnp.full(n_kinds * n_arcs, s_first)

    # arrivals after an even / odd number of full arcs: one program for both first inputs;
    # ordered (kind, first input, arc), so that ties go to the same arrival as one search per
    # kind did
    s_firsts = jnp.stack([-v_corner, v_corner])
    found = jax.vmap(search)(s_firsts)  # each (first input, kind * arc)
    t_all, tau_all, s_all = (
        jnp.swapaxes(x.reshape(2, n_kinds, n_arcs), 0, 1).reshape(-1) for x in found
    )
    k = jnp.argmin(t_all)
    return t_all[k], tau_all[k], s_all[k], k % n_arcs


def corner_arrival(sqrt_esl, damping, direction: float, n_grid: int = 256, n_bisect: int = 60):
    """(v_c, p_c, t_c, tau0, s_first, n_full): entry corner (v_c, p_c = -A) of the rides (the
    end |v| = 1 of the limit from which a ride moves inward; the p = +A corner is its point
    mirror) and its `arrival_at_corner`. At high damping backward (B) this is the only way
    onto the limit with |v| <= 1: every transversal contact of the expanding reversed flow
    has |v| > 1, where no input holds the limit. At large sqrt_esl the arrival needs several
    arcs (sqrt_esl = 50, D = 0.7: B's extremals reach the limit after two to three half
    periods); two arcs only left B's outer boundary, the paths through the corner, uncovered."""
    # on p = -A a ride moves v at the rate -direction * A: it starts at v_c
    v_c = jnp.where(direction > 0, 1.0, -1.0)
    arrival = arrival_at_corner(sqrt_esl, damping, direction, v_c, n_grid, n_bisect)
    return v_c, -sqrt_esl, *arrival


def corner_sequences(damping, direction: float, n_ride: int = N_RIDE, n_segments=N_SEGMENTS):
    """Rides that start at the entry corner (`corner_arrival`) of p = -A, 2 n_ride of them:
    ride the fraction k / n_ride and leave, or ride to the far corner and keep the input
    for (k + 1/2) / n_ride pi/wd. s0 is the opposite of the leaving input (see
    `rollouts.rollout_pieces`, start); the p = +A mirror flips s0."""
    h = half_period(jnp.asarray(damping, float))
    frac = jnp.arange(1, n_ride + 1) / n_ride
    s_leave = direction * 1.0  # leaving p = -A inward: direction * (s - v) > 0 with |v| < 1
    s0 = jnp.full((2 * n_ride,), -s_leave)
    ride = jnp.concatenate([frac, jnp.ones(n_ride)])
    keep = jnp.concatenate([jnp.zeros(n_ride, bool), jnp.ones(n_ride, bool)])
    push = jnp.concatenate([jnp.zeros(n_ride), (frac - 0.5 / n_ride) * h])
    seqs = _sequences(s0, jnp.zeros(2 * n_ride), ride, keep, push, h, direction, n_segments)
    # segment 0 is the ride itself: the leaving arc is segment 1's first arc
    return seqs


def far_corner_time(pieces, sqrt_esl, direction: float):
    """Earliest time at which any extremal of `pieces` stands at a far corner of the limit:
    the end (v, p) = (direction sign(p), +-A) of a ride (rides move v towards it, see
    `rollouts._ride_step`). The two far corners are point mirrors, so their earliest times are
    equal; returns (t, v, p) of the earliest one (t = inf where no extremal gets there)."""
    sgn = jnp.sign(pieces.p0)
    at = (
        (jnp.abs(pieces.p0) >= sqrt_esl * (1.0 - 1e-12))
        & (jnp.abs(pieces.v0 - direction * sgn) <= 1e-9)
        & jnp.isfinite(pieces.t0)
    )
    t = jnp.where(at, pieces.t0, jnp.inf).reshape(-1)
    k = jnp.argmin(t)
    return t[k], direction * sgn.reshape(-1)[k], sgn.reshape(-1)[k] * sqrt_esl


def push_sequences(damping, direction: float, v_far, n_push: int = N_PUSH, n_segments=2):
    """Family "push from the far corner": start at the far corner (v_far, +-A) at its earliest
    time (`far_corner_time`, rollouts started there with no ride), keep the ride's input
    s = v_far for (k + 1/2) / n_push pi/wd, then pi/wd arcs. The time-optimal braking paths
    that ride to the corner and leave it with the same input (the solver's family c, e.g.
    r2-b2 near the limit) leave at any time in (0, pi/wd): the 24 push durations of
    `ride_sequences` left those cells 1-2 % slow, so this family samples them densely."""
    h = half_period(jnp.asarray(damping, float))
    push = _stratified(n_push) * h
    zero = jnp.zeros(n_push)
    s0 = jnp.full((n_push,), 1.0) * v_far
    return _sequences(s0, zero, zero, jnp.ones(n_push, bool), push, h, direction, n_segments)


def limit_arrival(pieces, sqrt_esl, direction: float, v_grid):
    """Earliest time T(v) at which an extremal of `pieces` stands on the limit p = -A at v
    (contacts mirrored from p = +A through the origin), for v in v_grid: a ride that starts
    at (t0, v0) passes v after |v - v0| / A when v lies ahead of it (rides move v at the rate
    direction sign(p) A, `rollouts._ride_step`). inf where no ride gets there."""
    sgn = jnp.sign(pieces.p0)
    ride = (pieces.kind == 1) & jnp.isfinite(pieces.t0)  # Kind.RIDE
    t0 = jnp.where(ride, pieces.t0, jnp.inf).reshape(-1)
    v0 = (-sgn * pieces.v0).reshape(-1)  # mirrored onto p = -A (p = +A contacts: v -> -v)
    v0 = jnp.where(pieces.p0.reshape(-1) < 0.0, pieces.v0.reshape(-1), v0)
    # per extremal: its first ride only (later ones start later on the same curve family)
    n_ext, n_p = pieces.t0.shape
    k = jnp.argmin(t0.reshape(n_ext, n_p), axis=1)
    t0 = jnp.take_along_axis(t0.reshape(n_ext, n_p), k[:, None], 1)[:, 0]
    v0 = jnp.take_along_axis(v0.reshape(n_ext, n_p), k[:, None], 1)[:, 0]
    ahead = -direction * (v_grid[None, :] - v0[:, None])  # on p = -A, v moves at -direction A
    t = jnp.where(ahead >= 0.0, t0[:, None] + ahead / sqrt_esl, jnp.inf)
    return jnp.min(t, axis=0)


def leave_sequences(damping, direction: float, n_leave: int = N_LEAVE, n_segments=2):
    """Family "leave from the limit": start on p = -A at v (`limit_arrival`, no ride) and leave
    it inward at once with s = direction, pi/wd arcs, up to the next contact, where the
    extremal ends (n_segments = 2: the start, then the leaving segment). The 24 ride
    fractions of `ride_sequences` space the leave points by up to 1/12 in v, which at small
    sqrt_esl is a ride of 8/sqrt_esl time units; these n_leave points are the leave points of
    all arrivals.

    Ending at the next contact keeps that contact point in every later level set (a level
    holds an ended extremal's last state). At sqrt_esl = 0.01 the leaving arc crosses the
    slab in ~0.01 time units, a fraction of a level step (~0.8), so the contact point on the
    opposite limit, which bounds R_t and B_t there, was seen by no level: the extremal had
    bounced on (8 segments) and its states at the level times lay anywhere in the slab, and
    cells next to the opposite limit came out up to 2 time units (2 % to 9 %) late. The
    optimal paths leave the limit at most once and touch it no more (`reachset.time_optimal`),
    so nothing after that contact is needed."""
    h = half_period(jnp.asarray(damping, float))
    zero = jnp.zeros(n_leave)
    s0 = jnp.full((n_leave,), -direction)  # flipped at the start: leaves with s = direction
    return _sequences(s0, zero, zero, jnp.zeros(n_leave, bool), zero, h, direction, n_segments)


def n_extremals(
    n_bang: int = N_BANG,
    n_first: int = N_FIRST,
    n_ride: int = N_RIDE,
    n_push: int = N_PUSH,
    n_leave: int = N_LEAVE,
) -> int:
    """Extremals per direction (R or B)."""
    return 2 * n_bang + 4 * n_first * n_ride + 4 * n_ride + 2 * n_push + 2 * n_leave


def extremal_pieces(sqrt_esl, damping, direction: float, horizon, sizes, n_pieces: int):
    """Exact pieces of all extremals of one direction (bang, then leave and push).

    sizes: (n_bang, n_first, n_ride), optionally followed by (n_push, n_leave) (default
    N_PUSH, N_LEAVE); `n_extremals(*sizes)` extremals in all."""
    n_bang, n_first, n_ride, n_push, n_leave = (*sizes, N_PUSH, N_LEAVE)[:5]
    bang = bang_sequences(damping, direction, n_bang)
    p_bang = _pieces(bang, sqrt_esl, damping, horizon, n_pieces)
    tau = contact_switches(bang, p_bang, damping, n_first, n_bang)
    rides = ride_sequences(tau, damping, direction, n_ride)
    # the entry corner (v_c, -A) and the far corner (-v_c, -A): one program for both
    v_c = jnp.where(direction > 0, 1.0, -1.0)
    p_c = -jnp.asarray(sqrt_esl, float)
    arrive = jax.vmap(arrival_at_corner, in_axes=(None, None, None, 0))
    t_c, t_t = arrive(sqrt_esl, damping, direction, jnp.stack([v_c, -v_c]))[0]
    corner = _with_mirrors(corner_sequences(damping, direction, n_ride), (t_c, v_c, p_c))
    # the rides (from rest) and the corner rides in one batch
    n_rides = rides.s0.shape[0]
    seqs = jax.tree.map(lambda x, y: jnp.concatenate([x, y]), rides, corner[0])
    start = tuple(jnp.concatenate([jnp.zeros(n_rides), x]) for x in corner[1])
    from_rest = jnp.arange(seqs.s0.shape[0]) < n_rides
    p_ride_corner = rollout_pieces_batch(
        seqs, sqrt_esl, damping, horizon, n_pieces, start, from_rest, fast=FAST
    )
    seen = jax.tree.map(lambda *x: jnp.concatenate(x), p_bang, p_ride_corner)
    t_f, v_f, p_f = far_corner_time(seen, sqrt_esl, direction)
    # or tangentially onto the far corner (-v_c, -A), with no ride before (sqrt_esl = 50,
    # D = 0.45 backward: no contact admits a ride, and the entry corner is never touched)
    use = t_t < t_f
    t_f, v_f, p_f = (jnp.where(use, x, y) for x, y in ((t_t, t_f), (-v_c, v_f), (-sqrt_esl, p_f)))
    # no arrival: start at the origin instead (plain bang rollouts, admissible all the same)
    found = jnp.isfinite(t_f)
    t_f, v_f, p_f = (jnp.where(found, x, 0.0) for x in (t_f, v_f, p_f))
    v_f = jnp.where(found, v_f, 1.0)
    push = push_sequences(damping, direction, v_f, n_push)
    p_push = _mirrored(push, (t_f, v_f * found, p_f), sqrt_esl, damping, horizon, n_pieces)
    v_l = 2.0 * _stratified(n_leave) - 1.0
    t_l = limit_arrival(seen, sqrt_esl, direction, v_l)
    # no arrival: start at the origin instead (plain bang rollouts, admissible all the same)
    on = jnp.isfinite(t_l)
    leave = leave_sequences(damping, direction, n_leave)
    start = tuple(jnp.where(on, x, 0.0) for x in (t_l, v_l, -sqrt_esl))
    p_leave = _mirrored(leave, start, sqrt_esl, damping, horizon, n_pieces)
    return jax.tree.map(lambda *x: jnp.concatenate(x), seen, p_push, p_leave)


def ride_dormancy(pieces, sqrt_esl, sizes):
    """Per extremal of `extremal_pieces`, the time from which its states can matter to the
    level sets: the first contact with the limit for the ride families (before it they follow
    bang extremals whose first switch lies between two of the bang family's; +inf if they
    never touch it), the start for the others (`support_levels`, since)."""
    n_bang, n_first, n_ride = sizes[:3]
    first, stop = 2 * n_bang, 2 * n_bang + 4 * n_first * n_ride
    contact = (jnp.abs(pieces.p0) >= sqrt_esl * (1.0 - 1e-9)) & (pieces.t0 > 0.0)
    t_contact = jnp.min(jnp.where(contact, pieces.t0, jnp.inf), axis=1)
    rides = (jnp.arange(pieces.t0.shape[0]) >= first) & (jnp.arange(pieces.t0.shape[0]) < stop)
    return jnp.where(rides, t_contact, pieces.t0[:, 0])


def _with_mirrors(seqs: Sequence, start) -> tuple[Sequence, tuple]:
    """seqs and then their mirror images (first input sign flipped), with their starts
    start = (t, v, p) and its mirror (t, -v, -p); t, v, p are scalars or one value per
    sequence."""
    n = seqs.s0.shape[0]
    t, v, p = (jnp.broadcast_to(jnp.asarray(x, float), (n,)) for x in start)
    m = jnp.repeat(jnp.array([1.0, -1.0]), n)
    both = jax.tree.map(lambda x: jnp.concatenate([x, x]), seqs)
    both = both._replace(s0=m * both.s0)
    return both, (jnp.concatenate([t, t]), m * jnp.concatenate([v, v]), m * jnp.concatenate([p, p]))


def _mirrored(seqs: Sequence, start, sqrt_esl, damping, horizon, n_pieces: int) -> Pieces:
    """Exact pieces of seqs and then of their mirror images (`_with_mirrors`), in one batch:
    one copy of the rollout machinery in the program, whose size is what a second process
    pays to load it."""
    both, starts = _with_mirrors(seqs, start)
    return rollout_pieces_batch(both, sqrt_esl, damping, horizon, n_pieces, starts, fast=FAST)


# Event windows of `extremal_raster`'s first try. `pieces_needed` bounds a free oscillation that
# lasts the whole horizon, but the extremals end after their N_SEGMENTS contacts: at most 18
# windows at 22 of 23 joints (sqrt_esl 0.01-50, D 0-0.97), 32 at sqrt_esl = 50, D = 0, where
# they never touch the limit. At sqrt_esl = 0.01 the bound is 256 windows, and the static size
# alone took 40 % of the 512 x 512 raster's time (1.15 s against 0.66 s with 64, the same
# raster bit for bit; 32 gave 0.61 s but a second try at sqrt_esl = 50, D = 0). A try that may
# have cut an extremal short is repeated with the bound (`piece_tries`).
N_PIECES_FIRST = 64


def piece_tries(sqrt_esl, damping, horizon=None) -> tuple[int, ...]:
    """The static numbers of event windows `extremal_raster` tries in turn, until no extremal
    may have been cut short (`rollouts.may_be_truncated`): N_PIECES_FIRST, then
    `pieces_needed`, then four times that."""
    needed = pieces_needed(sqrt_esl, damping, horizon)
    return tuple(sorted({min(N_PIECES_FIRST, needed), needed, 4 * needed}))


def pieces_needed(sqrt_esl, damping, horizon=None, n_segments: int = N_SEGMENTS) -> int:
    """Event windows an extremal needs up to the horizon (static size for `rollout_pieces`):
    two per half period (switch and extremum of p), two per contact, rounded up to a power of
    two so that few sizes get compiled."""
    h = float(half_period(damping))
    horizon = float(default_horizon(sqrt_esl, damping)) if horizon is None else float(horizon)
    need = 2 * math.ceil(horizon / h) + 2 * n_segments + 4
    return 1 << max(5, math.ceil(math.log2(need)))


# --- step 2: level sets as support functions --------------------------------------------------


def directions(n: int = N_DIRECTIONS):
    """n unit vectors at angles 2 pi k / n (n a multiple of 4, so the axes are among them:
    the flat edges p = +-A of the sets are then exact sides of the K-gon).

    The K-gon contains the hull; a vertex overshoots by up to (edge length) x 2 pi / n where
    two neighbouring support lines touch far-apart points. With n = 256 that put a cell of B
    at D = 0.97 (1.0, 0.97; cell (-0.695, -0.167)) into the level t = 1.30 while the exact
    hull of the same extremals (scipy) reaches it at 1.34 (solver 1.330, LP 1.34): 5 % low.
    n = 1024 cuts the overshoot fourfold."""
    ang = jnp.arange(n) * (2.0 * jnp.pi / n)
    c, s = jnp.cos(ang), jnp.sin(ang)
    axis = jnp.arange(n) % (n // 4) == 0
    return jnp.stack([jnp.where(axis, jnp.round(c), c), jnp.where(axis, jnp.round(s), s)], 1)


def _pieces(seqs: Sequence, sqrt_esl, damping, horizon, n_pieces: int):
    return rollout_pieces_batch(seqs, sqrt_esl, damping, horizon, n_pieces, fast=FAST)


def level_pieces(t0, t_levels):
    """k[i, j]: the piece of extremal i that holds t_levels[j] (sorted), as `state_at` finds it
    at t clipped to the extremal's span (the last piece that starts at or before t); 0 before
    the extremal starts. One pass over the pieces (where each one's first level is) instead of
    a search at every level."""
    n = t0.shape[0]
    first = jnp.searchsorted(t_levels, t0, side="left")  # first level at or after each start
    starts = jnp.zeros((n, t_levels.shape[0] + 1), jnp.int32)
    starts = starts.at[jnp.arange(n)[:, None], first].add(1)
    return jnp.maximum(jnp.cumsum(starts, axis=1)[:, :-1] - 1, 0)


def _states(pieces, k, direction, t, sqrt_esl, damping):
    """(v, p) of every extremal at time t, in its piece k (`level_pieces`; its last state if it
    ended before t)."""

    def one(pc, k):
        t_c = jnp.clip(t, pc.t0[0], pc.t0[-1])
        st = state_in_piece(pc, k, t_c, direction, sqrt_esl, damping, fast=FAST)
        # before a rollout starts (the corner rides start at t_c > 0): the origin
        early = t < pc.t0[0]
        return jnp.where(early, 0.0, st.v), jnp.where(early, 0.0, st.p)

    return jax.vmap(one)(pieces, k)


CHUNK = 512  # extremals per step of `support_levels`
COARSE = 32  # every COARSE-th direction bounds the COARSE - 1 between it and the next
BLOCK = 128  # directions per block that `raise_support` skips or raises
LIVE_BAND = 16  # levels per band of the extremals' order (`support_levels`)
N_TEST = 16  # vertices of the polygon inscribed in the previous level set (`support_levels`)
# the levels are placed by how fast the sets grow (`_levels`): measured on N_GROWTH_LEVELS
# intervals, GROWTH_DIRECTIONS support directions; UNIFORM_SHARE of them evenly in time
N_GROWTH_LEVELS = 32
GROWTH_DIRECTIONS = 64
UNIFORM_SHARE = 0.25


def last_levels(pieces, t_levels):
    """Index of the last level at which each extremal can still move a level set: the first
    level at or after its end (its state stays there from then on, and the sets only grow);
    len(t_levels) where it runs past the last level."""
    return jnp.searchsorted(t_levels, pieces.t0[:, -1], side="left")


def _inscribed(h, dirs, n_test: int):
    """(vertices, edges, real, usable) of a polygon inside the K-gon of h (scaled
    coordinates, O(1)): every (K / n_test)-th vertex of the K-gon (convex, CCW), shrunk
    towards their mean by 1e-6, so that neither rounding nor the edges left out of the test
    (real False: shorter than 1e-9, the K-gon's vertices coincide there up to rounding) can
    put a point of the K-gon's boundary inside it. usable is False where the polygon has no
    area (level 0: a single point)."""
    verts = kgon(h, dirs)[:: dirs.shape[0] // n_test]
    centre = jnp.mean(verts, axis=0, keepdims=True)
    verts = centre + (1.0 - 1e-6) * (verts - centre)
    edges = jnp.roll(verts, -1, axis=0) - verts
    area = 0.5 * jnp.sum(verts[:, 0] * edges[:, 1] - verts[:, 1] * edges[:, 0])
    real = jnp.sum(edges * edges, axis=1) > 1e-18
    return verts, edges, real, area > 1e-6


def _max_dots(u, q, dirs):
    """max over the states (u, q) of dirs[k] . (u, q), per direction."""
    return jnp.max(u[:, None] * dirs[None, :, 0] + q[:, None] * dirs[None, :, 1], axis=0)


def _cone_weights(dirs, stride: int):
    """(a, b) >= 0 with dirs[m] = a dirs[k] + b dirs[k + 1] for the coarse directions
    k = m // stride and k + 1 (every stride-th direction, cyclically) that bracket m."""
    n = dirs.shape[0]
    k = jnp.arange(n) // stride
    c1, c2 = dirs[k * stride], dirs[((k + 1) * stride) % n]

    def cross(x, y):
        return x[:, 0] * y[:, 1] - x[:, 1] * y[:, 0]

    det = cross(c1, c2)
    return cross(dirs, c2) / det, cross(c1, dirs) / det, k


def raise_support(h, u, q, dirs, coarse: int = COARSE, block: int = BLOCK):
    """max(h, max over the states (u, q) of dirs . (u, q)): the same numbers as the plain
    max over every direction, with the blocks of `block` directions that no state can raise
    left out. A direction m between the coarse directions c_k and c_k+1 (every `coarse`-th)
    is m = a c_k + b c_k+1 with a, b >= 0, so m . x <= a H_k + b H_k+1 for every state x,
    where H = the states' maxima on the coarse directions; a block is skipped where that
    bound (plus 1e-12 of the states' size for rounding) does not exceed h. Where the
    directions do not split into blocks (fewer than 2 blocks), every direction is raised."""
    n = dirs.shape[0]
    if n % block or block % coarse or n // block < 2:
        return jnp.maximum(h, _max_dots(u, q, dirs))
    a, b, k = _cone_weights(dirs, coarse)
    hc = _max_dots(u, q, dirs[::coarse])
    size = jnp.max(jnp.abs(u) + jnp.abs(q))
    bound = a * hc[k] + b * jnp.roll(hc, -1)[k] + 1e-12 * (1.0 + size)
    need = (bound > h).reshape(n // block, block).any(axis=1)

    def one(i, h):
        def raise_block(h):
            part = jax.lax.dynamic_slice_in_dim(dirs, i * block, block)
            old = jax.lax.dynamic_slice_in_dim(h, i * block, block)
            new = jnp.maximum(old, _max_dots(u, q, part))
            return jax.lax.dynamic_update_slice_in_dim(h, new, i * block, 0)

        return jax.lax.cond(need[i], raise_block, lambda h: h, h)

    return jax.lax.fori_loop(0, n // block, one, h)


def support_levels(
    pieces,
    direction,
    sqrt_esl,
    damping,
    t_levels,
    scale,
    dirs,
    chunk=CHUNK,
    n_test=N_TEST,
    since=None,
):
    """h[j, k] = max over extremals and times <= t_j of dirs[k] . (v / scale_v, p / scale_p)
    (the support function of the level set j's hull, cumulated: the sets grow).

    The same maxima as over every extremal at every level (a max is exact in any order),
    with the terms that cannot change them left out:
    * an extremal that has ended stays at its last state, which the level at or after its end
      already holds (`last_levels`), and level 0 holds the origin, where every extremal that
      has not started yet stands: so the extremals are ordered by their last level, in bands
      of LIVE_BAND levels (the family order kept within a band, so that a chunk's states lie
      close together), and level j takes the bands still live, `chunk` at a time (backward
      in time most extremals leave the slab within a few half periods: B costs a fraction
      of R);
    * a chunk whose states all lie strictly inside a polygon inscribed in the previous level's
      K-gon (`_inscribed`) has c . x < h_{j-1}(c) for every direction c: its K dot products
      are skipped (n_test cross products per state instead);
    * of the other chunks, only the blocks of directions that a bound from every COARSE-th
      direction says some state can raise (`raise_support`).
    * an extremal counts as standing at the origin before its time `since` (default: its
      start, where it does), and a chunk of such extremals only is skipped (`ride_dormancy`:
      the ride families follow bang extremals up to their first contact).
    The states at the levels come from the piece that holds each level (`level_pieces`, one
    pass per extremal), not from a search per level."""
    n = pieces.t0.shape[0]
    since = pieces.t0[:, 0] if since is None else since
    # bands of LIVE_BAND levels: within a band the extremals keep their family order, in which
    # neighbours lie close on the level sets, so that a chunk raises few blocks of directions
    band = last_levels(pieces, t_levels) // LIVE_BAND
    order = jnp.argsort(-band, stable=True)
    n_pad = -(-n // chunk) * chunk
    # padding repeats the first extremal: its states are in the sets anyway
    order = jnp.concatenate([order, jnp.full(n_pad - n, order[0])])
    ranked = jax.tree.map(lambda x: x[order], pieces)
    since = since[order]
    piece_of = level_pieces(ranked.t0, t_levels)
    n_levels = t_levels.shape[0]
    live = jnp.sum(band[None, :] >= jnp.arange(n_levels)[:, None] // LIVE_BAND, axis=1)
    live = live.at[0].set(n)

    def level(h, tj_live):
        t, j, n_live = tj_live
        verts, edges, real, usable = _inscribed(h, dirs, n_test)

        def block(i, hj):
            part = jax.tree.map(lambda x: jax.lax.dynamic_slice_in_dim(x, i * chunk, chunk), ranked)
            k = jax.lax.dynamic_slice(piece_of, (i * chunk, j), (chunk, 1))[:, 0]
            v, p = _states(part, k, direction, t, sqrt_esl, damping)
            awake = t >= jax.lax.dynamic_slice_in_dim(since, i * chunk, chunk)
            u, q = jnp.where(awake, v / scale[0], 0.0), jnp.where(awake, p / scale[1], 0.0)
            cross = edges[None, :, 0] * (q[:, None] - verts[None, :, 1]) - edges[None, :, 1] * (
                u[:, None] - verts[None, :, 0]
            )
            inside = usable & jnp.all((cross > 0.0) | ~real[None, :])
            inside = inside | ~jnp.any(awake)
            return jax.lax.cond(inside, lambda hj: hj, lambda hj: raise_support(hj, u, q, dirs), hj)

        h = jax.lax.fori_loop(0, (n_live + chunk - 1) // chunk, block, h)
        return h, h

    levels = (t_levels, jnp.arange(n_levels), live)
    return jax.lax.scan(level, jnp.full(dirs.shape[0], -jnp.inf), levels)[1]


# --- step 3: raster ---------------------------------------------------------------------------


def kgon(h, dirs):
    """Vertices of the K-gon {x : dirs[k] . x <= h[k]} in CCW order: vertex k is where the
    lines k and k + 1 meet (h is a support function, so every line touches the set)."""
    c2, h2 = jnp.roll(dirs, -1, axis=0), jnp.roll(h, -1)
    det = dirs[:, 0] * c2[:, 1] - dirs[:, 1] * c2[:, 0]
    x = (h * c2[:, 1] - h2 * dirs[:, 1]) / det
    y = (dirs[:, 0] * h2 - c2[:, 0] * h) / det
    return jnp.stack([x, y], axis=1)


def _chain(x, xp, fp):
    """Piecewise-linear chain through (xp, fp), xp non-decreasing, at x (inside its range)."""
    i = jnp.clip(jnp.searchsorted(xp, x, side="right"), 1, xp.shape[0] - 1)
    x0, x1 = xp[i - 1], xp[i]
    w = jnp.clip((x - x0) / jnp.where(x1 > x0, x1 - x0, 1.0), 0.0, 1.0)
    return fp[i - 1] + w * (fp[i] - fp[i - 1])


def _line_bounds(h, dirs, axis: int, other):
    """Ends (lo, hi) of the level sets on the lines where coordinate 1 - axis equals `other`
    (n_lines,), per level, shape (n_levels, n_lines) each; lo = inf, hi = -inf where a line
    misses the set. The two chains of the K-gon between its extreme vertices along the lines'
    normal are graphs over `other`."""
    k = dirs.shape[0]
    q = k // 4
    # axis 0 (rows, lines of constant p): right chain = vertices from the bottom line (3K/4)
    # to the top line (K/4), left chain = the others reversed; axis 1 (columns): the top
    # chain = vertices 0..K/2 - 1 reversed (u increasing), bottom = K/2..K - 1
    if axis == 0:
        hi_idx = jnp.concatenate([jnp.arange(3 * q, k), jnp.arange(0, q)])
        lo_idx = jnp.arange(q, 3 * q)[::-1]
    else:
        hi_idx = jnp.arange(0, 2 * q)[::-1]
        lo_idx = jnp.arange(2 * q, k)

    def level(hj):
        verts = kgon(hj, dirs)
        a_, b_ = verts[:, axis], verts[:, 1 - axis]
        hi = _chain(other, b_[hi_idx], a_[hi_idx])
        lo = _chain(other, b_[lo_idx], a_[lo_idx])
        # extent along the lines' normal: the support values of the two axis directions
        b_max = hj[q] if axis == 0 else hj[0]
        b_min = -(hj[3 * q] if axis == 0 else hj[2 * q])
        miss = (other > b_max) | (other < b_min)
        return jnp.where(miss, jnp.inf, lo), jnp.where(miss, -jnp.inf, hi)

    return jax.vmap(level)(h)


def _first_level(x, ends, t_levels):
    """Time at which the non-decreasing ends (n_levels,) first reach x, linear between levels
    (t_0 where level 0 already does, +inf where none does)."""
    j = jnp.searchsorted(ends, x, side="left")
    jc = jnp.clip(j, 1, ends.shape[0] - 1)
    e0, e1 = ends[jc - 1], ends[jc]
    # a level whose set misses the line has ends -inf: take the next level's time there
    frac = jnp.where(
        jnp.isfinite(e0), jnp.clip((x - e0) / jnp.where(e1 > e0, e1 - e0, 1.0), 0.0, 1.0), 1.0
    )
    t = t_levels[jc - 1] + frac * (t_levels[jc] - t_levels[jc - 1])
    return jnp.where(j == 0, t_levels[0], jnp.where(j >= ends.shape[0], jnp.inf, t))


def _field_along(h, dirs, t_levels, centres_a, centres_b, axis: int):
    """Times on cell centres (a along `axis`, lines at b) from the line intervals; shape
    (n_b, n_a). A centre is covered iff the final interval holds it; its time is that of the
    first level whose ends come within `TIME_SLACK` cells of it (module doc, step 3)."""
    lo, hi = _line_bounds(h, dirs, axis, centres_b)
    slack = TIME_SLACK * (centres_a[1] - centres_a[0])

    def line(lo_l, hi_l):
        covered = (centres_a <= hi_l[-1]) & (centres_a >= lo_l[-1])  # in the final interval
        # both ends eased by the slack: x - slack against hi, -x - slack against -lo
        eased = jnp.maximum(
            _first_level(centres_a - slack, hi_l, t_levels),
            _first_level(-centres_a - slack, -lo_l, t_levels),
        )
        return jnp.where(covered, eased, jnp.inf)

    return jax.vmap(line, in_axes=(1, 1))(lo, hi)


def time_field(h, dirs, t_levels, u_centres, q_centres):
    """Minimum-time field on cell centres (scaled coordinates), index [i_v, i_p]; inf outside
    the final level set. The smaller of the row and column estimates (see module doc)."""
    rows = _field_along(h, dirs, t_levels, u_centres, q_centres, 0).T
    cols = _field_along(h, dirs, t_levels, q_centres, u_centres, 1)
    return jnp.minimum(rows, cols)


def _grid(half_width, n_cells):
    """Cell edges (v, p) and cell centres in coordinates scaled by the half-widths."""
    lo, width = -half_width, 2.0 * half_width / jnp.array(n_cells, float)
    edges = [lo[i] + width[i] * jnp.arange(n_cells[i] + 1) for i in range(2)]
    centres = [0.5 * (e[1:] + e[:-1]) / half_width[i] for i, e in enumerate(edges)]
    return edges, centres


def _last_time(pieces, horizon):
    """Where the levels end: the last end of an extremal, nothing grows after it (backward at
    high damping every extremal leaves the slab within a few half periods), at most the
    horizon. An extremal whose start was never reached (no arrival at its corner: t0 = inf)
    does not count: it would stretch the levels to the horizon, and along a final boundary
    that a trajectory traces at speed ~|x|, the hull's chords between levels cut a sagitta of
    (|x| dt)^2 / (8 |x|) off the set (B at sqrt_esl = 50, D = 0.1 is complete at t = 24.5,
    R's horizon is 79: 526 cells missed with levels to 79, 54 with levels to 24.5)."""
    t_end = pieces.t0[:, -1]
    last = jnp.max(jnp.where(jnp.isfinite(t_end), t_end, 0.0))
    return jnp.minimum(horizon, last)


def _growth(pieces, direction, sqrt_esl, damping, t_coarse, scale):
    """How far the hull of the extremals' states grows on each interval of t_coarse: the
    largest increase of its support over GROWTH_DIRECTIONS directions, in coordinates
    scaled by the raster's half-widths (the support cumulated: the sets grow)."""
    k = level_pieces(pieces.t0, t_coarse)
    dirs = directions(GROWTH_DIRECTIONS)

    def support(t, k_t):
        v, p = _states(pieces, k_t, direction, t, sqrt_esl, damping)
        return _max_dots(v / scale[0], p / scale[1], dirs)

    h = jax.lax.cummax(jax.vmap(support, in_axes=(0, 1))(t_coarse, k), axis=0)
    return jnp.max(h[1:] - h[:-1], axis=1)


def level_times(growth, t_coarse, n_levels: int, uniform_share: float):
    """n_levels times from t_coarse[0] to t_coarse[-1], placed by the growth of the sets on
    each coarse interval (`_growth`): the share 1 - uniform_share of the levels in
    proportion to the growth, the rest evenly in time, evenly in time within each interval
    (the inverse of the piecewise-linear cumulative weight)."""
    n_c = growth.shape[0]
    total = jnp.sum(growth)
    by_growth = jnp.where(total > 0.0, growth / jnp.where(total > 0.0, total, 1.0), 1.0 / n_c)
    weight = (1.0 - uniform_share) * by_growth + uniform_share / n_c
    cdf = jnp.concatenate([jnp.zeros(1), jnp.cumsum(weight)])
    cdf = cdf / cdf[-1]
    return jnp.interp(jnp.linspace(0.0, 1.0, n_levels), cdf, t_coarse)


def _levels(pieces, direction, sqrt_esl, damping, horizon, scale, n_levels: int):
    """The time levels t_j on [0, `_last_time`], dense where the sets grow fast
    (`level_times`). Evenly spaced levels left cells whose time is short against the span
    one level step late: the sets are traced within a few time units but fill their last
    cells slowly (R at sqrt_esl = 0.05, D = 0.9: span 62, step 0.24; cells next to the
    origin with times of 0.01-0.06 all got the first level's 0.24), and a cell is crossed in
    far less than a step there."""
    t_coarse = jnp.linspace(0.0, _last_time(pieces, horizon), N_GROWTH_LEVELS + 1)
    growth = _growth(pieces, direction, sqrt_esl, damping, t_coarse, scale)
    return level_times(growth, t_coarse, n_levels, UNIFORM_SHARE)


def _direction_field(
    sqrt_esl, damping, horizon, half_width, direction, n_cells, n_levels, n_dirs, sizes, n_pieces
):
    """Minimum-time field of R (direction +1) or B (-1) on the cell centres (inf outside), and
    whether n_pieces may have cut an extremal short (`rollouts.may_be_truncated`)."""
    a = jnp.asarray(sqrt_esl, float)
    d = jnp.asarray(damping, float)
    _, centres = _grid(half_width, n_cells)
    dirs = directions(n_dirs)
    pieces = extremal_pieces(a, d, direction, horizon, sizes, n_pieces)
    h, t_levels = _level_supports(
        pieces, direction, a, d, horizon, half_width, dirs, sizes, n_levels
    )
    return time_field(h, dirs, t_levels, *centres), may_be_truncated(pieces)


def _level_supports(
    pieces, direction, sqrt_esl, damping, horizon, half_width, dirs, sizes, n_levels, part=None
):
    """(support values, all level times) of one set: its levels (`_levels`), and the supports
    (`support_levels`, the ride families dormant until their first contact) at the levels of
    index `part` (default: every level)."""
    t_levels = _levels(pieces, direction, sqrt_esl, damping, horizon, half_width, n_levels)
    mine = t_levels if part is None else jnp.take(t_levels, part)
    since = ride_dormancy(pieces, sqrt_esl, sizes)
    h = support_levels(pieces, direction, sqrt_esl, damping, mine, half_width, dirs, since=since)
    return h, t_levels


def _split_fields(
    sqrt_esl, damping, horizon, half_width, sign, n_cells, n_levels, n_dirs, sizes, n_pieces
):
    """Body of `_fields` on device i of two (sign: R's +1 on device 0, B's -1 on device 1,
    shape (1,)): the extremals of its own set, then both sets' pieces on both devices, the
    levels j = i mod 2 of both sets here (each device's maxima cumulated over its own levels:
    the same skips, exact), then the field of its own set from the levels of both devices
    (their cumulative max is that of every level). R costs several times B, so this keeps
    both devices busy until the end."""
    a = jnp.asarray(sqrt_esl, float)
    d = jnp.asarray(damping, float)
    me = jax.lax.axis_index("set")
    dirs = directions(n_dirs)
    both = jax.lax.all_gather(extremal_pieces(a, d, sign[0], horizon, sizes, n_pieces), "set")

    def half(pieces, direction):
        part = 2 * jnp.arange(n_levels // 2) + me
        return _level_supports(
            pieces, direction, a, d, horizon, half_width, dirs, sizes, n_levels, part
        )

    h_half, t_levels = jax.lax.map(lambda x: half(*x), (both, jnp.array([1.0, -1.0])))
    # (device, set, level / 2, K): level 2 m + i is device i's level m
    h_all = jax.lax.all_gather(h_half, "set")[:, me]
    h = jax.lax.cummax(jnp.moveaxis(h_all, 0, 1).reshape(n_levels, -1), axis=0)
    _, centres = _grid(half_width, n_cells)
    field = time_field(h, dirs, t_levels[me], *centres)
    return field[None], may_be_truncated(both)[None]


def _assemble(sqrt_esl, damping, horizon, half_width, reach, brake, n_cells) -> RolloutRaster:
    edges, _ = _grid(half_width, n_cells)
    return RolloutRaster(
        edges[0],
        edges[1],
        jnp.isfinite(reach),
        jnp.isfinite(brake),
        jnp.where(jnp.isfinite(reach), reach, jnp.nan),
        jnp.where(jnp.isfinite(brake), brake, jnp.nan),
        jnp.asarray(sqrt_esl, float),
        jnp.asarray(damping, float),
        horizon,
    )


def _fields(
    sqrt_esl, damping, horizon, half_width, n_cells, n_levels, n_dirs, sizes, n_pieces, n_devices
):
    """Minimum-time fields of R and B stacked, shape (2, n_v, n_p), and whether n_pieces may
    have cut an extremal of either set short (`rollouts.may_be_truncated`). With n_devices = 2 they
    run on two CPU devices at once (`_split_fields`; XLA runs a program's partition on one
    CPU thread, and one program for both means one executable to load); else one after the
    other. The same maxima either way; the sign of the direction is traced in both."""
    signs = jnp.array([1.0, -1.0])
    static = (n_cells, n_levels, n_dirs, sizes, n_pieces)

    def field(a, d, t, hw, sign):
        return _direction_field(a, d, t, hw, sign, *static)

    args = (sqrt_esl, damping, horizon, half_width)
    if n_devices < 2 or n_levels % 2:
        fields, cut = jax.lax.map(lambda sign: field(*args, sign), signs)
        return fields, jnp.any(cut)
    mesh = jax.sharding.Mesh(np.array(jax.local_devices()[:2]), ("set",))
    fields, cut = jax.shard_map(
        lambda a, d, t, hw, sign: _split_fields(a, d, t, hw, sign, *static),
        mesh=mesh,
        in_specs=(P(), P(), P(), P(), P("set")),
        out_specs=(P("set"), P("set")),
        check_vma=False,  # the scans' carries start unvarying and become varying
    )(*args, signs)
    return fields, jnp.any(cut)


def _checked_raster(
    sqrt_esl, damping, horizon, half_width, n_cells, n_levels, n_dirs, sizes, n_pieces, n_devices=1
):
    """(raster, whether n_pieces may have cut an extremal short)."""
    sizes_ = (n_cells, n_levels, n_dirs, sizes, n_pieces, n_devices)
    (reach, brake), cut = _fields(sqrt_esl, damping, horizon, half_width, *sizes_)
    return _assemble(sqrt_esl, damping, horizon, half_width, reach, brake, n_cells), cut


def _extremal_raster(
    sqrt_esl, damping, horizon, half_width, n_cells, n_levels, n_dirs, sizes, n_pieces, n_devices=1
):
    sizes_ = (n_cells, n_levels, n_dirs, sizes, n_pieces, n_devices)
    return _checked_raster(sqrt_esl, damping, horizon, half_width, *sizes_)[0]


_STATIC = ("n_cells", "n_levels", "n_dirs", "sizes", "n_pieces", "n_devices")
# traced once per machine: the program is kept on disk (reachset._programs)
_checked_raster_jit = _programs.jit(_checked_raster, static_argnames=_STATIC)


def extremal_raster_fn(
    n_cells: tuple[int, int] = (256, 256),
    n_levels: int = N_LEVELS,
    n_dirs: int = N_DIRECTIONS,
    sizes: tuple[int, ...] = (N_BANG, N_FIRST, N_RIDE),
    n_pieces: int = 64,
):
    """The pure raster function of traced (sqrt_esl, damping, horizon, half_width) for fixed
    sizes, to jit or lower (benchmarks, tests; one program, R then B on one device)."""
    return functools.partial(
        _extremal_raster,
        n_cells=tuple(n_cells),
        n_levels=n_levels,
        n_dirs=n_dirs,
        sizes=tuple(sizes),
        n_pieces=n_pieces,
    )


def leave_sizes(sqrt_esl: float, sizes: tuple[int, ...]) -> tuple[int, ...]:
    """sizes with (n_push, n_leave) appended where they are left out: N_LEAVE_FINE leave
    points below sqrt_esl = LEAVE_FINE_BELOW, N_LEAVE above (one more static size). A cell
    next to the opposite limit waits for the next leave point, a ride of (2 / n_leave) /
    sqrt_esl; a cell's own ride is (its width in v) / sqrt_esl, so the leave points must be
    spaced well below a cell in v where the ride dominates the time (sqrt_esl = 0.01: 256
    points, a cell apart, put cells up to 0.8 time units late at times of 10, 7 %)."""
    if len(sizes) > 3:
        return tuple(sizes)
    n_leave = N_LEAVE_FINE if float(sqrt_esl) < LEAVE_FINE_BELOW else N_LEAVE
    return (*sizes, N_PUSH, n_leave)


def extremal_raster(
    sqrt_esl,
    damping,
    n_cells: tuple[int, int] = (256, 256),
    n_levels: int = N_LEVELS,
    n_dirs: int = N_DIRECTIONS,
    sizes: tuple[int, ...] = (N_BANG, N_FIRST, N_RIDE),
    horizon=None,
    extent=None,
    n_pieces: int | None = None,
) -> RolloutRaster:
    """Rasters of R and B with their minimum-time fields from extremal families (module doc).

    Args:
        sqrt_esl, damping: one joint (concrete numbers; D in [0, 1)).
        n_cells: (n_v, n_p) cells.
        n_levels: time levels t_j on [0, horizon].
        n_dirs: support directions of the level sets.
        sizes: (n_bang, n_first, n_ride) of `extremal_sequences`, optionally followed by
            (n_push, n_leave); `n_extremals(*sizes)` per set. Without (n_push, n_leave):
            (N_PUSH, N_LEAVE), and N_LEAVE_FINE leave points where sqrt_esl <
            LEAVE_FINE_BELOW (`leave_sizes`).
        horizon: normalized time span (default `rollouts.default_horizon`).
        extent: (v_max, p_max) half-widths of the grid (default `rollouts.default_extent`).
        n_pieces: event windows per extremal (static). Default: the first of `piece_tries`
            that cuts no extremal short (the same raster as any larger number); given, that
            number, with a warning if it may have cut one short (a loss of coverage).
    Returns:
        `RolloutRaster` (same fields and .plot as the rollout rasters): times at cell centres,
        NaN outside the sets.
    """
    if n_pieces is not None and (
        isinstance(n_pieces, bool) or not float(n_pieces).is_integer() or n_pieces < 1
    ):
        raise ValueError(f"n_pieces must be an integer >= 1 (or None), got {n_pieces!r}")
    a, d = float(sqrt_esl), float(damping)
    horizon = float(default_horizon(a, d)) if horizon is None else float(horizon)
    half_width = default_extent(a, d) if extent is None else jnp.asarray(extent, float)
    tries = piece_tries(a, d, horizon) if n_pieces is None else (int(n_pieces),)
    sizes = leave_sizes(a, sizes)
    static = dict(n_cells=tuple(n_cells), n_levels=n_levels, n_dirs=n_dirs, sizes=tuple(sizes))
    n_devices = min(2, len(jax.local_devices()))
    for n in tries:
        raster, cut = _checked_raster_jit(
            a, d, horizon, np.asarray(half_width), n_devices=n_devices, n_pieces=n, **static
        )
        if not bool(cut):
            return raster
    warnings.warn(
        f"extremal_raster: {tries[-1]} event windows may have cut an extremal short at "
        f"sqrt_esl = {a}, damping = {d} (cells near the sets' boundaries may be missed); "
        "pass a larger n_pieces",
        RuntimeWarning,
        stacklevel=2,
    )
    return raster


__all__ = [
    "costate_switch",
    "arrival_at_corner",
    "directions",
    "extremal_raster",
    "extremal_raster_fn",
    "bang_sequences",
    "contact_switches",
    "first_switch_quantile",
    "extremal_pieces",
    "ride_sequences",
    "far_corner_time",
    "leave_sequences",
    "leave_sizes",
    "limit_arrival",
    "n_extremals",
    "push_sequences",
    "piece_tries",
    "pieces_needed",
    "support_levels",
    "time_field",
]
