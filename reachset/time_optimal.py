"""Time-optimal reaching and braking with the deflection limit (Sec. II-D, III-A, III-B).

Both problems are one: time reversal plus the mirror p -> -p maps reaching x_d with damping D
to braking M x_d with damping -D, with the same input signs and boundary arcs in reverse order
(see `sets`). So everything here is braking to the origin with a signed damping `delta`.

Structure (Pontryagin with a first-order state constraint). On unconstrained arcs the input is
bang-bang and the switching function's zeros are h = pi/wd apart (eq. 17). A boundary arc
(u = qdot, holding p = -A; v falls at rate A; |v| <= 1) is entered transversally or tangentially
and left where the switching function vanishes. Hence every optimal path is

    first arc (s1, 0 <= tau1 <= h)  ->  j half periods  ->  terminal piece,

with the terminal pieces (and their point reflections)

* C_1: the final arc into the origin (family "a");
* the ride segment p = -A, entered transversally by a -1 arc (family "b");
* Lambda, the +1 arc that meets p = -A tangentially at (1, -A), then the ride or, at the touch
  point, the unconstrained remainder (family "c");

and a ride that leaves the boundary at an exit E_k (from which k half periods and a final arc
reach the origin) or tangentially at (-1, -A). Every candidate is built from exact flows, checked
against |p| <= A on every arc, and the fastest is returned. The enumeration is tested against the
exact-discretization LP minimum time in every case (tests/test_time_optimal.py).

Families a and c need the first-arc duration tau1 at which the arc, continued by j half periods,
meets a terminal trajectory: the roots of a gap function of tau1 on (0, h]. All those root
problems (both mirrors, every j and s1) are one vectorized array program: a shared grid of
first-arc flows locates sign changes (`_brackets`, which also finds near-double zeros), and
Illinois (modified regula falsi) refines them; for delta < 0 the search runs along the terminal
arc pulled back through the chain instead (`_rooted`).

Braking with delta >= 0 adds one more candidate: the unconstrained optimum (`braking`), taken
when its whole trajectory respects |p| <= A (it is then optimal for the constrained problem
too), with up to MAX_HALF half periods. One call enumerates j0..j0+J half periods before the
terminal piece and K after an exit (static bounds; j0 = 0 by default); `widen` (used by
`batched_brake` and `batched_reach`) searches the further windows up to MAX_HALF for the states
that need them. A state that needs more reports infeasible.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from reachset.braking import brake_unconstrained
from reachset.flow import flow, time_to_deflection, time_to_deflection_extremum

BANG_PLUS, BANG_MINUS, BOUNDARY = 1, -1, 0
MAX_J, MAX_K = 3, 2
MAX_HALF = 24  # half-period slots of a Solution: the unconstrained candidate's structure bound
_N_UNIFORM = 33  # uniform grid points on [0, h] for the root search ...
_N_CLUSTER = 31  # ... plus cubically clustered ones near 0 (two crossings within one cell)
_N_ROOTS = 4  # brackets refined per root problem
_N_DIPS = 2  # near-double zeros looked for per root problem
_DIP_STEPS = 4  # parabolic steps towards a local minimum of |gap|
_REFINE = 10  # Illinois steps from a bracket of <= h/32 (order ~1.44 per step: ~1e-15 from 1e-2)
_TOL = 1e-9
_WRAP_MARGIN = 0.25  # a valid crossing has a backward time in [0, h]; wraps sit >= 0.5 off
FAMILY_A, FAMILY_B, FAMILY_C = 0, 1, 2


class Arcs(NamedTuple):
    """Fixed-size arc list: kind (+1, -1 or 0 = boundary) and duration (0 = unused slot)."""

    kind: jnp.ndarray
    duration: jnp.ndarray


class Solution(NamedTuple):
    feasible: jnp.ndarray
    t_f: jnp.ndarray
    arcs: Arcs
    family: jnp.ndarray  # 0 a (bang-bang), 1 b (transversal ride), 2 c (via Lambda), -1 none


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
    """max |p| along the s-arc from x over [0, t] (endpoints and the interior extremum)."""
    te = time_to_deflection_extremum(x[0], x[1], s, delta)
    pe = flow(x[0], x[1], s, jnp.where(te < t, te, 0.0), delta)[1]
    pt = flow(x[0], x[1], s, t, delta)[1]
    return jnp.maximum(jnp.maximum(jnp.abs(x[1]), jnp.abs(pt)), jnp.abs(pe))


def _within(peak, sqrt_esl):
    return peak <= sqrt_esl * (1 + _TOL) + _TOL


def _chain_peak(y0, s_first, j, n_max: int, delta):
    """max |p| over the first j (<= n_max) half-period arcs of the chain from y0."""
    _, h, _ = _consts(delta)
    i = jnp.arange(n_max, dtype=float)
    nodes = jax.vmap(lambda k: _chain(y0, s_first, k, delta))(i)
    signs = s_first * _parity(i)
    peaks = jax.vmap(lambda y, s: _arc_peak(y, s, h, delta))(nodes, signs)
    return jnp.max(jnp.where(i < j, peaks, 0.0))


def _spiral(y, s, delta):
    """(log r, theta) of y about the equilibrium (s, 0) in the frame where the s-flow rotates
    clockwise at rate wd and decays at rate delta (invariant: log r - delta/wd theta)."""
    wd = jnp.sqrt(1.0 - delta * delta)
    z1 = y[1]
    z2 = (delta * y[1] - (y[0] - s)) / wd
    return 0.5 * jnp.log(z1 * z1 + z2 * z2), jnp.arctan2(z2, z1)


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


# ---------------------------------------------------------------------------------------------
# families a and c: root problems in tau1, one row of a candidate table each


class Table(NamedTuple):
    """Root-problem candidates: mirror m, first sign s1 (in the mirrored frame), half periods j,
    terminal sign sf, and whether the terminal trajectory is Lambda (family c) or C_1 (a)."""

    m: np.ndarray
    s1: np.ndarray
    j: np.ndarray
    sf: np.ndarray
    lam: np.ndarray


def _table(n_j: int, mirrors=(1.0, -1.0), with_c: bool = True, only_s1=None) -> Table:
    """Family a for both first signs (its mirror images are the same candidates: -C_1^s is
    C_1^-s), family c for each mirror (Lambda is tied to one side of the slab)."""
    rows = []
    for j in range(n_j + 1):
        for s1 in ((1.0, -1.0) if only_s1 is None else (only_s1,)):
            rows.append((1.0, s1, j, s1 * (-1.0) ** (j + 1), 0.0))
    if with_c:
        for m in mirrors:
            for j in range(n_j + 1):
                rows.append((m, -((-1.0) ** j), j, 1.0, 1.0))
    return Table(*np.asarray(rows, float).T)


def _columns(table: Table, j0):
    """The table's columns as arrays, its half-period counts shifted by j0 (may be traced):
    the signs that depend on j's parity follow it (a: sf = s1 (-1)^(j+1); c: s1 = -(-1)^j)."""
    m, s1, j, sf, lam = (jnp.asarray(c) for c in table)
    j = j + j0
    s1 = jnp.where(lam == 1.0, -_parity(j), s1)
    sf = jnp.where(lam == 1.0, 1.0, s1 * _parity(j + 1.0))
    return m, s1, j, sf, lam


def _grid(h):
    frac = np.linspace(0.0, 1.0, _N_UNIFORM)
    cluster = np.linspace(0.0, 1.0, _N_CLUSTER + 2)[1:-1] ** 3
    return jnp.asarray(np.sort(np.concatenate([frac, cluster]))) * h


def _brackets(ts, vals, backs, h, gap):
    """Up to _N_ROOTS brackets (lo, hi, g_lo, g_hi, found) of valid-looking zeros of one gap
    function sampled at ts.

    Sign changes between samples give one bracket each, except where the gap jumps (the
    unwrapped angle wraps: backward times near -0.5/wd and (2 pi - 0.5)/wd at the two ends).
    Two zeros close together (the chain end passing near the terminal trajectory almost
    tangentially) leave no sign change on the grid: at the _N_DIPS samples where |gap| has its
    smallest local minima, the minimum is refined by successive parabolic interpolation, and if
    the gap changes sign there it gives two brackets."""
    n = ts.shape[0] - 1
    finite = jnp.isfinite(vals)
    off = jnp.maximum(-backs, backs - h)  # distance of the backward time from [0, h]
    change = (vals[:-1] * vals[1:] <= 0) & finite[:-1] & finite[1:]
    change = change & ~((vals[:-1] == 0) & (jnp.arange(n) == 0))
    change = change & (jnp.minimum(off[:-1], off[1:]) <= _WRAP_MARGIN)

    sign = jnp.sign(vals)
    mag = jnp.abs(vals)
    inner = slice(1, -1)
    dip = (sign[:-2] == sign[inner]) & (sign[inner] == sign[2:]) & (sign[inner] != 0)
    dip = dip & (mag[inner] <= mag[:-2]) & (mag[inner] <= mag[2:]) & finite[inner]
    dip = dip & finite[:-2] & finite[2:] & (off[inner] <= _WRAP_MARGIN)
    score = jnp.where(dip, mag[inner], jnp.inf)
    ks = []
    for _ in range(_N_DIPS):  # the smallest local minima, by repeated argmin (cheap in vmap)
        ks.append(jnp.argmin(score))
        score = score.at[ks[-1]].set(jnp.inf)
    k = jnp.stack(ks) + 1
    ok_dip = dip[k - 1]

    def lowest(k):
        sg = sign[k]
        f = lambda t: sg * gap(t)
        a, b, c = ts[k - 1], ts[k], ts[k + 1]
        fa, fb, fc = sg * vals[k - 1], sg * vals[k], sg * vals[k + 1]
        for _ in range(_DIP_STEPS):
            num = (b - a) ** 2 * (fb - fc) - (b - c) ** 2 * (fb - fa)
            den = (b - a) * (fb - fc) - (b - c) * (fb - fa)
            t = b - 0.5 * num / jnp.where(den != 0.0, den, 1.0)
            mid = jnp.where(b - a > c - b, 0.5 * (a + b), 0.5 * (b + c))
            t = jnp.where((den != 0.0) & (t > a) & (t < c) & (t != b), t, mid)
            ft = f(t)
            left, better = t < b, ft < fb
            a, fa, b, fb, c, fc = (
                jnp.where(left & better | ~left & ~better, a, jnp.where(left, t, b)),
                jnp.where(left & better | ~left & ~better, fa, jnp.where(left, ft, fb)),
                jnp.where(better, t, b), jnp.where(better, ft, fb),
                jnp.where(left & better, b, jnp.where(~left & ~better, t, c)),
                jnp.where(left & better, fb, jnp.where(~left & ~better, ft, fc)))
        return b, sg * fb

    t_e, g_e = jax.vmap(lowest)(k)
    crossed = ok_dip & (g_e * vals[k] < 0)
    lo = jnp.concatenate([ts[:-1], ts[k - 1], t_e])
    hi = jnp.concatenate([ts[1:], t_e, ts[k + 1]])
    g_lo = jnp.concatenate([vals[:-1], vals[k - 1], g_e])
    g_hi = jnp.concatenate([vals[1:], g_e, vals[k + 1]])
    valid = jnp.concatenate([change, crossed, crossed])
    rank = jnp.cumsum(valid) - 1
    pick = jnp.stack([jnp.argmax(valid & (rank == r)) for r in range(_N_ROOTS)])
    found = jnp.arange(_N_ROOTS) < jnp.sum(valid)
    return lo[pick], hi[pick], g_lo[pick], g_hi[pick], found


def _illinois(g, a, b, ga, gb):
    """Refine a sign change of g on [a, b] (ga * gb <= 0) by the Illinois method."""

    def step(_, st):
        a, b, ga, gb = st
        denom = gb - ga
        c = jnp.where(denom != 0.0, b - gb * (b - a) / jnp.where(denom != 0.0, denom, 1.0),
                      0.5 * (a + b))
        c = jnp.clip(c, jnp.minimum(a, b), jnp.maximum(a, b))
        gc = g(c)
        flip = gc * gb < 0.0
        a, ga = jnp.where(flip, b, a), jnp.where(flip, gb, 0.5 * ga)
        return a, c, ga, gc

    a, b, ga, gb = jax.lax.fori_loop(0, _REFINE, step, (a, b, ga, gb))
    return jnp.where(jnp.abs(ga) < jnp.abs(gb), a, b)


class Rooted(NamedTuple):
    """Per candidate and root: time (inf if inadmissible), tau1, terminal duration."""

    t: jnp.ndarray
    tau1: jnp.ndarray
    back: jnp.ndarray


def _rooted(x, table: Table, sqrt_esl, delta, n_peak: int, along_terminal: bool = False,
            j0=0.0) -> Rooted:
    """Solve the root problems of `table` for the state x; shapes (candidates, _N_ROOTS).

    A root problem asks where the first arc (s1 from the mirrored state, duration tau1 in
    [0, h]) meets the preimage, under the affine chain of j half periods, of the terminal
    trajectory (sf into `base`, backward time in [0, h]); the preimage is itself a trajectory,
    of input (sf - shift) / scale, because the dynamics commute with such maps. Either arc can
    be the parameter. With delta >= 0 the chain contracts and the first arc is searched
    (`along_terminal` False). With delta < 0 the chain expands by F2^-j (up to ~1e6), the
    preimage is tiny, and the first arc sweeps around it faster than any grid resolves; then
    the terminal arc is the parameter, against the first arc's spiral. The table's j are
    shifted by j0; chains are checked against |p| <= A over at most n_peak half periods."""
    _, h, _ = _consts(delta)
    lam_base = jnp.array([1.0, -sqrt_esl])
    m, s1, j, sf, lam = _columns(table, j0)
    base = jnp.where(lam[:, None] == 1.0, lam_base[None, :], jnp.zeros((1, 2)))
    scale, shift = jax.vmap(lambda s, k: _chain_affine(s, k, delta))(-s1, j)
    s_pre = (sf - shift) / scale  # the terminal trajectory pulled back through the chain
    base_pre = jnp.stack([(base[:, 0] - shift) / scale, base[:, 1] / scale], axis=1)
    ts = _grid(h)

    def first_arc(t, c):
        return m[c] * jnp.stack(flow(x[0], x[1], m[c] * s1[c], t, delta))

    if along_terminal:
        first_end = jax.vmap(lambda c: first_arc(h, c))(jnp.arange(m.shape[0]))
        target = jax.vmap(lambda y, s: _spiral(y, s, delta))(first_end, s1)

        def point(t, c):  # on the pulled-back terminal arc, t before its end
            return jnp.stack(flow(base_pre[c, 0], base_pre[c, 1], s_pre[c], -t, delta))

        def against(y, c):  # (gap, first-arc time left to its end at h)
            return _on_trajectory(y, s1[c], (target[0][c], target[1][c]), delta)

        def grid_points(c):
            return jnp.stack(flow(base_pre[c, 0], base_pre[c, 1], s_pre[c], -ts, delta))
    else:
        target = jax.vmap(lambda y, s: _spiral(y, s, delta))(base_pre, s_pre)
        point = first_arc

        def against(y, c):  # (gap, terminal-arc duration)
            return _on_trajectory(y, s_pre[c], (target[0][c], target[1][c]), delta)

        # The grid shares the two first-arc flows (s = +1, -1 on x) over all candidates.
        arcs = jax.vmap(lambda s: jnp.stack(flow(x[0], x[1], s, ts, delta)))(
            jnp.array([1.0, -1.0]))

        def grid_points(c):
            return m[c] * jnp.where(m[c] * s1[c] > 0, arcs[0], arcs[1])  # (2, n_t)

    def gap(t, c):
        return against(point(t, c), c)[0]

    def grid_gap(c):
        return jax.vmap(lambda y: against(y, c), in_axes=1)(grid_points(c))

    cands = jnp.arange(m.shape[0])
    vals, backs = jax.vmap(grid_gap)(cands)  # (C, n_t) each
    lo, hi, g_lo, g_hi, found = jax.vmap(
        lambda g, b, c: _brackets(ts, g, b, h, lambda t: gap(t, c)))(vals, backs, cands)
    c_idx = jnp.broadcast_to(cands[:, None], lo.shape)

    def refine_one(a, b, ga, gb, c):
        t = _illinois(lambda t: gap(t, c), a, b, ga, gb)
        g, other = against(point(t, c), c)
        ok = _crossing_ok(g, other, h)
        other = jnp.clip(other, 0.0, h)
        tau1, back = (h - other, t) if along_terminal else (t, other)
        y0 = first_arc(tau1, c)
        y = _apply((scale[c], shift[c]), y0)
        ok = ok & _within(_arc_peak(x, m[c] * s1[c], tau1, delta), sqrt_esl)
        ok = ok & _within(_chain_peak(y0, -s1[c], j[c], n_peak, delta), sqrt_esl)
        ok = ok & _within(_arc_peak(y, sf[c], back, delta), sqrt_esl)
        return jnp.where(ok, tau1 + j[c] * h + back, jnp.inf), tau1, back

    flat = lambda z: z.reshape(-1)
    t, tau1, back = jax.vmap(refine_one)(flat(lo), flat(hi), flat(g_lo), flat(g_hi), flat(c_idx))
    t = jnp.where(flat(found), t, jnp.inf)
    return Rooted(*(z.reshape(lo.shape) for z in (t, tau1, back)))


def _rooted_either(x, table: Table, sqrt_esl, delta, n_peak: int, j0=0.0) -> Rooted:
    """`_rooted` with the better-conditioned parameter for the sign of delta."""
    return jax.lax.cond(
        delta < 0.0,
        lambda: _rooted(x, table, sqrt_esl, delta, n_peak, along_terminal=True, j0=j0),
        lambda: _rooted(x, table, sqrt_esl, delta, n_peak, along_terminal=False, j0=j0))


# ---------------------------------------------------------------------------------------------
# assembling arc lists


def _tail_len(n_j: int, n_k: int) -> int:
    return max(n_j + 2, n_k + 1)


def n_half(n_j: int = MAX_J) -> int:
    """Half-period slots of a Solution's arc list."""
    return max(n_j, MAX_HALF)


def n_arcs(n_j: int = MAX_J, n_k: int = MAX_K) -> int:
    """Length of the arc arrays of a Solution."""
    return n_half(n_j) + 3 + _tail_len(n_j, n_k)


def _assemble(m, s1, j, tau1, mid_kind, mid_dur, ride, tail: Arcs, n_slots: int, h) -> Arcs:
    """[first arc, j half periods (of n_slots), middle arc, boundary ride, tail], mirrored by m.

    Unused slots have duration 0 (the readers drop them: `arc_structure.compress`)."""
    i = jnp.arange(1, n_slots + 1, dtype=float)
    kinds = jnp.concatenate([jnp.stack([s1]), s1 * _parity(i), jnp.stack([mid_kind, 0.0]),
                             tail.kind])
    durs = jnp.concatenate([jnp.stack([tau1]), jnp.where(i <= j, h, 0.0),
                            jnp.stack([mid_dur, ride]), tail.duration])
    return Arcs(m * kinds, durs)


def _bang_bang_arcs(table: Table, r: Rooted, n_j: int, n_len: int, h):
    """(time, Arcs) of the fastest family-a candidate of a table (for the per-joint tails)."""
    k = jnp.argmin(r.t.reshape(-1))
    c, q = k // _N_ROOTS, k % _N_ROOTS
    t = r.t.reshape(-1)[k]
    arcs = _assemble(1.0, jnp.asarray(table.s1)[c], jnp.asarray(table.j)[c], r.tau1[c, q],
                     jnp.asarray(table.sf)[c], r.back[c, q], 0.0, Arcs(jnp.zeros(0), jnp.zeros(0)),
                     n_j, h)
    kinds, durs = arcs.kind[:n_j + 2], arcs.duration[:n_j + 2]  # drop the (empty) ride slot
    pad = n_len - kinds.shape[0]
    return t, Arcs(jnp.pad(kinds, (0, pad)), jnp.pad(durs, (0, pad)))


# ---------------------------------------------------------------------------------------------
# the ride on p = -A and its exits (per joint, shared by all states)


class Exit(NamedTuple):
    v: jnp.ndarray  # where the ride is left
    tail_t: jnp.ndarray  # time from there to the origin (inf if this exit does not exist)
    tail: Arcs


def _exits(sqrt_esl, delta, n_j: int, n_k: int):
    """Exits E_k (k half periods and a final arc after leaving) and the tangential end (-1, -A)."""
    _, h, f2 = _consts(delta)
    n_len = _tail_len(n_j, n_k)
    out = []
    for k in range(n_k + 1):
        sf = (-1.0) ** k
        level = sqrt_esl * (-f2) ** k  # -p(c) on C_1^sf: the mirrored forward flow with -delta
        tc = time_to_deflection(0.0, 0.0, sf, level, -delta)
        tc_safe = jnp.where(jnp.isfinite(tc) & (tc <= h), tc, 0.0)
        c = jnp.stack(flow(0.0, 0.0, sf, -tc_safe, delta))
        ok = jnp.isfinite(tc) & (tc <= h) & _within(_arc_peak(c, sf, tc_safe, delta), sqrt_esl)
        z, s = c, sf
        kinds, durs = [sf], [tc_safe]
        for _ in range(k):  # backward through k half periods
            s = -s
            prev = jnp.stack(flow(z[0], z[1], s, -h, delta))
            ok = ok & _within(_arc_peak(prev, s, h, delta), sqrt_esl)
            kinds.insert(0, s)
            durs.insert(0, h)
            z = prev
        ok = ok & (jnp.abs(z[1] + sqrt_esl) <= 1e-7 * (1 + sqrt_esl)) & (jnp.abs(z[0]) <= 1.0)
        if k >= 1:
            ok = ok & (kinds[0] == 1.0)  # leaving p = -A upward needs s = +1
        pad = n_len - len(kinds)
        tail = Arcs(jnp.asarray(kinds + [0.0] * pad, float),
                    jnp.stack([jnp.asarray(d, float) for d in durs] + [jnp.zeros(())] * pad))
        out.append(Exit(z[0], jnp.where(ok, k * h + tc_safe, jnp.inf), tail))
    end = jnp.array([-1.0, -sqrt_esl])
    table = _table(n_j, mirrors=(1.0,), with_c=False, only_s1=-1.0)
    t_end, arcs_end = _bang_bang_arcs(table, _rooted_either(end, table, sqrt_esl, delta, n_j),
                                      n_j, n_len, h)
    out.append(Exit(jnp.asarray(-1.0), t_end, arcs_end))
    return out


def _ride_tail(vb, exits, sqrt_esl):
    """Fastest way on from (vb, -A): ride down to an exit at v_e <= vb, then its tail."""
    ts = jnp.stack([jnp.where(e.v <= vb + 1e-12, (vb - e.v) / sqrt_esl + e.tail_t, jnp.inf)
                    for e in exits])
    i = jnp.argmin(ts)
    rides = jnp.stack([(vb - e.v) / sqrt_esl for e in exits])
    kinds = jnp.stack([e.tail.kind for e in exits])[i]
    durs = jnp.stack([e.tail.duration for e in exits])[i]
    return ts[i], rides[i], Arcs(kinds, durs)


def _family_b(x, sqrt_esl, delta, exits, n_j: int, n_peak: int, j0=0.0):
    """Entering the ride transversally: first arc + j half periods (j0..j0+n_j) + a -1 arc
    reaching p = -A (closed-form event times). Per (mirror, j): time, tau1, ride, tail."""
    _, h, _ = _consts(delta)
    ms = jnp.repeat(jnp.array([1.0, -1.0]), n_j + 1)
    js = jnp.tile(jnp.arange(n_j + 1, dtype=float), 2) + j0

    def one(m, j):
        xm = m * x
        s1 = -_parity(j)  # the arc arriving at the ride is -1
        level = -sqrt_esl / (_parity(j) * jnp.exp(-delta * h * j))  # p = -A after the chain
        tau1 = time_to_deflection(xm[0], xm[1], s1, level, delta)
        tau1 = jnp.where(jnp.abs(xm[1] - level) <= 1e-12, 0.0, tau1)
        ok = jnp.isfinite(tau1) & (tau1 <= h)
        tau1 = jnp.where(ok, tau1, 0.0)
        y0 = jnp.stack(flow(xm[0], xm[1], s1, tau1, delta))
        y = _chain(y0, -s1, j, delta)
        ok = ok & _within(_arc_peak(xm, s1, tau1, delta), sqrt_esl)
        ok = ok & _within(_chain_peak(y0, -s1, j, n_peak, delta), sqrt_esl)
        ok = ok & (jnp.abs(y[0]) <= 1.0 + 1e-12)
        t_tail, ride, tail = _ride_tail(jnp.clip(y[0], -1.0, 1.0), exits, sqrt_esl)
        return jnp.where(ok, tau1 + j * h + t_tail, jnp.inf), s1, tau1, ride, tail

    t, s1, tau1, ride, tail = jax.vmap(one)(ms, js)
    return ms, js, t, s1, tau1, ride, tail


# ---------------------------------------------------------------------------------------------
# the unconstrained candidate (delta >= 0)


def _unconstrained(x, sqrt_esl, delta):
    """The unconstrained optimum (`braking.brake_unconstrained`) as a candidate: its time if its
    whole trajectory respects |p| <= A and it has at most MAX_HALF half periods, else inf."""
    bb = brake_unconstrained(x[0], x[1], jnp.maximum(delta, 0.0))
    y0 = jnp.stack(flow(x[0], x[1], bb.s1, bb.tau1, delta))
    y = _chain(y0, -bb.s1, bb.n_half, delta)
    sf = bb.s1 * _parity(bb.n_half + 1.0)
    ok = (delta >= 0.0) & jnp.isfinite(bb.t_f) & (bb.n_half <= MAX_HALF)
    ok = ok & _within(_arc_peak(x, bb.s1, bb.tau1, delta), sqrt_esl)
    ok = ok & _within(_chain_peak(y0, -bb.s1, bb.n_half, MAX_HALF, delta), sqrt_esl)
    ok = ok & _within(_arc_peak(y, sf, bb.tau_final, delta), sqrt_esl)
    return jnp.where(ok, bb.t_f, jnp.inf), bb


# ---------------------------------------------------------------------------------------------
# the solver


def brake_time_optimal(v, p, sqrt_esl, delta, n_j: int = MAX_J, n_k: int = MAX_K, j0=0.0,
                       n_peak: int | None = None) -> Solution:
    """Time-optimal braking of (v, p) to the origin under |p| <= sqrt_esl, signed damping delta.

    Returns the fastest admissible candidate; feasible = False (t_f = inf) if none exists
    within the structure bounds, which happens exactly outside B (up to those bounds).

    The enumeration covers j0..j0+n_j half periods before the terminal piece (j0 may be
    traced; n_peak >= j0 + n_j, static, bounds the chain checks). `deep_brake` widens the
    window for states that need more, as braking with delta < 0 (reaching) near the limit
    cycle does.
    """
    n_peak = n_j if n_peak is None else n_peak
    a = jnp.asarray(sqrt_esl, float)
    delta = jnp.asarray(delta, float)
    _, h, _ = _consts(delta)
    x = jnp.stack([jnp.asarray(v, float), jnp.asarray(p, float)])
    n_len, slots = _tail_len(n_j, n_k), n_half(n_j)
    no_tail = Arcs(jnp.zeros(n_len), jnp.zeros(n_len))

    exits = _exits(a, delta, n_j, n_k)
    touch_table = _table(n_j, mirrors=(1.0,), with_c=False, only_s1=1.0)
    touch_t, touch_arcs = _bang_bang_arcs(
        touch_table, _rooted_either(jnp.array([1.0, -a]), touch_table, a, delta, n_j), n_j,
        n_len, h)
    ride1_t, ride1, ride1_arcs = _ride_tail(1.0, exits, a)
    use_touch = touch_t < ride1_t  # after Lambda: on through the touch point, or ride from it
    end_t = jnp.minimum(ride1_t, touch_t)
    end_ride = jnp.where(use_touch, 0.0, ride1)
    end_tail = Arcs(jnp.where(use_touch, touch_arcs.kind, ride1_arcs.kind),
                    jnp.where(use_touch, touch_arcs.duration, ride1_arcs.duration))

    # families a and c
    table = _table(n_j)
    r = _rooted_either(x, table, a, delta, n_peak, j0)
    cm, cs1, cj, csf, clam = _columns(table, j0)
    lam = clam[:, None]
    t_ac = jnp.where(lam == 1.0, r.t + end_t, r.t)
    t_ac = jnp.where((lam == 1.0) & ~jnp.isfinite(end_t), jnp.inf, t_ac)
    # family b
    mb, jb, t_b, s1b, tau1b, rideb, tailb = _family_b(x, a, delta, exits, n_j, n_peak, j0)
    # the unconstrained optimum
    t_u, bb = _unconstrained(x, a, delta)

    times = jnp.concatenate([t_ac.reshape(-1), t_b, jnp.stack([t_u])])
    k = jnp.argmin(times)
    n_ac = t_ac.size
    c, q = jnp.minimum(k, n_ac - 1) // _N_ROOTS, jnp.minimum(k, n_ac - 1) % _N_ROOTS
    kb = jnp.clip(k - n_ac, 0, t_b.shape[0] - 1)
    is_c = lam[c, 0] == 1.0
    arcs_ac = _assemble(
        cm[c], cs1[c], cj[c], r.tau1[c, q], jnp.where(is_c, 1.0, csf[c]), r.back[c, q],
        jnp.where(is_c, end_ride, 0.0),
        Arcs(jnp.where(is_c, end_tail.kind, 0.0), jnp.where(is_c, end_tail.duration, 0.0)),
        slots, h)
    arcs_b = _assemble(mb[kb], s1b[kb], jb[kb], tau1b[kb], 0.0, 0.0, rideb[kb],
                       Arcs(tailb.kind[kb], tailb.duration[kb]), slots, h)
    arcs_u = _assemble(1.0, bb.s1, bb.n_half, bb.tau1, bb.s1 * _parity(bb.n_half + 1.0),
                       bb.tau_final, 0.0, no_tail, slots, h)
    which = jnp.where(k < n_ac, 0, jnp.where(k < n_ac + t_b.shape[0], 1, 2))
    pick = lambda f: jnp.where(which == 0, f(arcs_ac), jnp.where(which == 1, f(arcs_b),
                                                                 f(arcs_u)))
    arcs = Arcs(pick(lambda s: s.kind), pick(lambda s: s.duration))
    family = jnp.where(which == 1, FAMILY_B,
                       jnp.where((which == 0) & is_c, FAMILY_C, FAMILY_A))

    t_f = times[k]
    at_origin = (x[0] == 0) & (x[1] == 0)
    feasible = jnp.isfinite(t_f) | at_origin
    t_f = jnp.where(at_origin, 0.0, t_f)
    arcs = Arcs(arcs.kind, jnp.where(at_origin | ~feasible, 0.0, arcs.duration))
    fam = jnp.where(at_origin, FAMILY_A, jnp.where(feasible, family, -1))
    return Solution(feasible, t_f, arcs, fam)


def reversed_arcs(sol: Solution) -> Solution:
    """A braking solution read as the reaching one it mirrors: the arcs in reverse order
    (last axis, so one state or a batch)."""
    return sol._replace(arcs=Arcs(sol.arcs.kind[..., ::-1], sol.arcs.duration[..., ::-1]))


def reach_time_optimal(v, p, sqrt_esl, damping, n_j: int = MAX_J, n_k: int = MAX_K, j0=0.0,
                       n_peak: int | None = None) -> Solution:
    """Time-optimal reaching of (v, p) from the origin: braking of (v, -p) with damping -D,
    arcs in reverse order (boundary arcs stay boundary arcs, on the mirrored side)."""
    return reversed_arcs(brake_time_optimal(v, -p, sqrt_esl, -damping, n_j, n_k, j0, n_peak))


# The candidate graph is large; XLA's expensive CPU passes cost compile time for little run-time
# gain, so the batched solvers are compiled without them.
FAST_COMPILE = {"xla_llvm_disable_expensive_passes": True}


def _reach_via_brake(brake):
    def reach(v, p, sqrt_esl, damping):
        return reversed_arcs(brake(v, -p, sqrt_esl, -damping))

    return reach


MAX_DEPTH = MAX_HALF - MAX_J  # largest window offset j0 of `deep_brake`


def brake_time_optimal_windows(v, p, sqrt_esl, delta) -> Solution:
    """`brake_time_optimal` with every half-period window up to MAX_HALF, inside one traced
    function (for callers that vmap over joints as well as states, e.g. sweeps).

    A while loop over windows j0 = J+1, 2(J+1), ... runs while this state's time exceeds j0 h,
    the least time of any path in the window (as `widen`); under vmap it runs as long as any
    state of the batch needs it, and a state's result does not depend on the others."""
    delta = jnp.asarray(delta, float)
    _, h, _ = _consts(delta)
    first = brake_time_optimal(v, p, sqrt_esl, delta)

    def more(carry):
        j0, _ = carry
        return (j0 <= MAX_DEPTH) & ~(carry[1].t_f <= j0 * h)

    def window(carry):
        j0, sol = carry
        new = brake_time_optimal(v, p, sqrt_esl, delta, j0=j0, n_peak=MAX_HALF)
        better = new.t_f < sol.t_f
        sol = jax.tree_util.tree_map(lambda a, b: jnp.where(better, a, b), new, sol)
        return j0 + (MAX_J + 1.0), sol

    return jax.lax.while_loop(more, window, (jnp.asarray(MAX_J + 1.0), first))[1]


def reach_time_optimal_windows(v, p, sqrt_esl, damping) -> Solution:
    """`reach_time_optimal` with every half-period window (`brake_time_optimal_windows`)."""
    return reversed_arcs(brake_time_optimal_windows(v, -p, sqrt_esl, -damping))
DEEP_BLOCK = 256  # states per `deep_brake` call in `widen`


def _deep(v, p, sqrt_esl, delta, j0):
    return brake_time_optimal(v, p, sqrt_esl, delta, j0=j0, n_peak=MAX_HALF)


_shallow_batch = jax.jit(jax.vmap(brake_time_optimal, in_axes=(0, 0, None, None)),
                         compiler_options=FAST_COMPILE)
deep_brake = jax.jit(jax.vmap(_deep, in_axes=(0, 0, None, None, None)),
                     compiler_options=FAST_COMPILE)
deep_brake.__doc__ = """brake_time_optimal over a batch with the half-period window j0..j0+J
(j0 traced: one compile for every window)."""


def widen(solution: Solution, v, p, sqrt_esl, delta, solver=None) -> Solution:
    """Search windows j0 = J+1, 2(J+1), ... (up to MAX_HALF half periods) for the states whose
    time so far exceeds j0 h, the least time of any path in that window (each half period takes
    h = pi/wd), and keep the faster path. Infeasible states are re-solved until a window finds
    a path; a host-side loop over windows, each on the states still in question."""
    solver = deep_brake if solver is None else solver
    sol = jax.tree_util.tree_map(np.array, solution)
    v, p = np.asarray(v, float), np.asarray(p, float)
    h = float(np.pi / np.sqrt(1.0 - float(delta) ** 2))
    for j0 in range(MAX_J + 1, MAX_DEPTH + 1, MAX_J + 1):
        todo = np.nonzero(~(sol.t_f <= j0 * h))[0]  # inf (infeasible) included
        if todo.size == 0:
            break
        # fixed-size blocks: one compile for every window and any number of states
        pad = -todo.size % DEEP_BLOCK
        idx = np.pad(todo, (0, pad), mode="edge")
        parts = [solver(v[idx[k:k + DEEP_BLOCK]], p[idx[k:k + DEEP_BLOCK]], sqrt_esl, delta,
                        float(j0)) for k in range(0, idx.size, DEEP_BLOCK)]
        more = jax.tree_util.tree_map(
            lambda *a, n=todo.size: np.concatenate([np.asarray(x) for x in a])[:n], *parts)
        better = more.t_f < sol.t_f[todo]
        at = todo[better]
        for field in ("feasible", "t_f", "family"):
            getattr(sol, field)[at] = getattr(more, field)[better]
        sol.arcs.kind[at] = more.arcs.kind[better]
        sol.arcs.duration[at] = more.arcs.duration[better]
    return sol


def batched_brake(v, p, sqrt_esl, delta) -> Solution:
    """brake_time_optimal over a batch of states (one joint): one jitted pass, then `widen`
    for the states that need more than J half periods. Returns numpy arrays."""
    return widen(_shallow_batch(v, p, sqrt_esl, delta), v, p, sqrt_esl, delta)


batched_reach = _reach_via_brake(batched_brake)
batched_reach.__doc__ = "reach_time_optimal over a batch of states (via batched_brake)."
