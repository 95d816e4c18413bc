"""The candidate families of the time-optimal solver and the arc lists they produce.

* families a and c: the root problems in the first-arc duration tau1 (`_rooted`), one row of a
  candidate table (`_table`) each, bracketed on a shared grid and refined by Illinois
  (`reachset.roots`);
* family b and the exits of the ride on p = -A (`_exits`, `_ride_tail`, `_family_b`);
* the unconstrained optimum (`_unconstrained`, delta >= 0);
* the fixed-size arc lists (`_assemble`).

See the package docstring for the structure they enumerate.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from reachset import roots
from reachset.braking import BangBang, brake_unconstrained, final_sign
from reachset.flow import flow, time_to_deflection
from reachset.near_origin import NearOrigin
from reachset.time_optimal.geometry import (
    Arcs,
    _apply,
    _arc_peak,
    _arc_range,
    _chain,
    _chain_affine,
    _consts,
    _crossing_ok,
    _half_period_spiral,
    _on_trajectory,
    _parity,
    _path_within,
    _reversed_arc,
    _spiral,
    _within,
)

MAX_HALF = 24  # half-period slots of a Solution: the unconstrained candidate's structure bound
# MAX_J: half periods before the terminal piece in one window (`windows` widens it). MAX_K:
# half periods after an exit of the ride. The ways on from the limit (after an exit, from
# Lambda's touch point, from the ride's tangential end) may take as many half periods as the
# unconstrained candidate: at low damping the way on from the touch point takes 4-5 (sqrt(e_SL)
# = 10, D = 0.005), and with 3 (MAX_J, as they had) states within 6e-4 of B's boundary were
# called infeasible (found by an audit against the LP)
MAX_J, MAX_K = 3, MAX_HALF
_N_UNIFORM = 33  # uniform grid points on [0, h] for the root search ...
_N_CLUSTER = 31  # ... plus cubically clustered ones near 0 (two crossings within one cell)
_N_ROOTS = 4  # brackets refined per root problem
_N_DIPS = 2  # near-double zeros looked for per root problem
_DIP_STEPS = 4  # parabolic steps towards a local minimum of |gap|
# Illinois steps from a bracket of <= h/32. Order ~1.44 per step gives ~1e-15 from 1e-2 once
# it converges, but a bracket whose end lies next to a second zero starts slowly: 10 steps left
# |gap| = 7.6e-9 at (sqrt_esl, D) = (0.8375, 0.5817), which passes `_crossing_ok` (1e-8) but
# puts Lambda's tangency 1.4e-8 beyond the limit, so the root was rejected and the state called
# infeasible (7 of 2000 states just inside B at (0.2289, 0.8971)); 12 steps converge there.
_REFINE = 16
_N_REFINE = 4  # brackets refined per round, over all rows of a table (docs/performance.md)
_WRAP_MARGIN = 0.25  # a valid crossing has a backward time in [0, h]; wraps sit >= 0.5 off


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


def _table(
    n_j: int, mirrors=(1.0, -1.0), with_c: bool = True, only_s1=None, with_a: bool = True
) -> Table:
    """Family a for both first signs (its mirror images are the same candidates: -C_1^s is
    C_1^-s), family c for each mirror (Lambda is tied to one side of the slab)."""
    rows = []
    for j in range(n_j + 1) if with_a else ():
        for s1 in (1.0, -1.0) if only_s1 is None else (only_s1,):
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


def _first_index(mask):
    """The first index where mask holds, 0 if none (`jnp.argmax(mask)`, written as a min
    reduction: XLA's CPU backend runs argmax/argmin as a scalar variadic reduce, which was a
    tenth of the solver's run time)."""
    n = mask.shape[-1]
    first = jnp.min(jnp.where(mask, jnp.arange(n), n), axis=-1)
    return jnp.where(first < n, first, 0)


def _smallest(score, k: int):
    """The indices of the k smallest entries of score (>= 0 or inf, at most 64 entries), the
    first of equal ones first; where fewer than k are finite, the first indices not yet taken.

    One integer min per index, over keys that carry the index in their low 6 bits: a
    nonnegative double's bits order like the double, so only entries within 64 ulp of each other
    are ordered by index instead of by value (`jnp.argmin` is a slow scalar reduction on XLA's
    CPU backend, and a min followed by `_first_index` two reductions)."""
    assert score.shape[-1] <= 64
    index = jnp.arange(score.shape[-1], dtype=jnp.int64)
    keys = (jax.lax.bitcast_convert_type(score, jnp.int64) & ~63) | index
    picks = []
    for _ in range(k):
        picks.append(jnp.min(keys, axis=-1) & 63)
        keys = jnp.where(index == picks[-1][..., None], jnp.iinfo(jnp.int64).max, keys)
    return jnp.stack(picks, axis=-1).astype(int)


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
    near = off <= _WRAP_MARGIN
    change = (vals[:-1] * vals[1:] <= 0) & finite[:-1] & finite[1:]
    change = change & ~((vals[:-1] == 0) & (jnp.arange(n) == 0))
    change = change & (near[:-1] | near[1:])

    sign = jnp.sign(vals)
    mag = jnp.abs(vals)
    inner = slice(1, -1)
    dip = (sign[:-2] == sign[inner]) & (sign[inner] == sign[2:]) & (sign[inner] != 0)
    dip = dip & (mag[inner] <= mag[:-2]) & (mag[inner] <= mag[2:]) & finite[inner]
    dip = dip & finite[:-2] & finite[2:] & near[inner]
    score = jnp.where(dip, mag[inner], jnp.inf)
    k = _smallest(score, _N_DIPS) + 1
    ok_dip = dip[k - 1]

    def lowest(k):
        sg = sign[k]

        def f(t):
            return sg * gap(t)

        a, b, c = ts[k - 1], ts[k], ts[k + 1]
        fa, fb, fc = sg * vals[k - 1], sg * vals[k], sg * vals[k + 1]
        b, fb = roots.parabolic_minimum(f, a, b, c, fa, fb, fc, _DIP_STEPS)
        return b, sg * fb

    with jax.named_scope("dips"):
        t_e, g_e = jax.vmap(lowest)(k)
    crossed = ok_dip & (g_e * vals[k] < 0)
    # The candidates, in order: the n cells, then [ts[k - 1], t_e] and [t_e, ts[k + 1]] of
    # each dip; the first _N_ROOTS valid ones are kept. They are read off bit masks (the cells
    # fit one int64: n <= 63) by lowest set bits, not by ranks over a concatenation (which
    # XLA's CPU backend fused into one slow loop: a fifth of the solver's time).
    assert n <= 63 and _N_DIPS <= 16
    cell_bits = jnp.sum(jnp.where(change, jnp.left_shift(1, jnp.arange(n, dtype=jnp.int64)), 0))
    changes = cell_bits  # one set bit per sign change (cell_bits is used up below)
    dip_bits = jnp.sum(
        jnp.where(
            jnp.concatenate([crossed, crossed]),
            jnp.left_shift(1, jnp.arange(2 * _N_DIPS, dtype=jnp.int64)),
            0,
        )
    )
    dip_lo = jnp.concatenate([ts[k - 1], t_e])
    dip_hi = jnp.concatenate([t_e, ts[k + 1]])
    dip_glo = jnp.concatenate([vals[k - 1], g_e])
    dip_ghi = jnp.concatenate([g_e, vals[k + 1]])
    picks = []
    for _ in range(_N_ROOTS):
        in_cells = (cell_bits != 0) | (dip_bits == 0)
        bits = jnp.where(in_cells, cell_bits, dip_bits)
        low = bits & -bits
        i = jnp.where(low != 0, 63 - jax.lax.clz(low), 0)  # none left: cell 0 (as before)
        i_cell = jnp.where(in_cells, i, 0)
        i_dip = jnp.where(in_cells, 0, i)
        picks.append(
            (
                jnp.where(in_cells, ts[i_cell], dip_lo[i_dip]),
                jnp.where(in_cells, ts[i_cell + 1], dip_hi[i_dip]),
                jnp.where(in_cells, vals[i_cell], dip_glo[i_dip]),
                jnp.where(in_cells, vals[i_cell + 1], dip_ghi[i_dip]),
            )
        )
        cell_bits = jnp.where(in_cells, cell_bits & (cell_bits - 1), cell_bits)
        dip_bits = jnp.where(in_cells, dip_bits, dip_bits & (dip_bits - 1))
    total = jax.lax.population_count(changes) + 2 * jnp.sum(crossed)  # no sum over the cells
    found = jnp.arange(_N_ROOTS) < total
    lo, hi, g_lo, g_hi = (jnp.stack(z) for z in zip(*picks, strict=True))
    return lo, hi, g_lo, g_hi, found


class Rooted(NamedTuple):
    """Per candidate (row of the table): the fastest admissible root's time (inf if none),
    tau1 and terminal duration."""

    t: jnp.ndarray
    tau1: jnp.ndarray
    back: jnp.ndarray


class _Problems(NamedTuple):
    """The root problems of a table for one state: a point runs back along the terminal
    trajectory pulled back through the chain (from `start` under `s_move`, per joint) and is
    measured against the first arc from the state (input `s1`, spiral coordinates `target` of
    its end after h)."""

    m: jnp.ndarray
    s1: jnp.ndarray
    j: jnp.ndarray
    sf: jnp.ndarray
    scale: jnp.ndarray
    shift: jnp.ndarray
    start: jnp.ndarray  # (C, 2)
    s_move: jnp.ndarray
    target: tuple
    end: jnp.ndarray  # (C, 2): where the terminal trajectory ends (the origin, or Lambda's touch)


def _problems(x, table: Table, sqrt_esl, delta, j0) -> _Problems:
    """Set up the root problems of `table` for the state x (see `_rooted`)."""
    _, h, _ = _consts(delta)
    m, s1, j, sf, lam = _columns(table, j0)
    base = jnp.where(lam[:, None] == 1.0, jnp.array([1.0, -sqrt_esl])[None, :], jnp.zeros((1, 2)))
    scale, shift = jax.vmap(lambda s, k: _chain_affine(s, k, delta))(-s1, j)
    s_pre = (sf - shift) / scale  # the terminal trajectory pulled back through the chain
    base_pre = jnp.stack([(base[:, 0] - shift) / scale, base[:, 1] / scale], axis=1)
    xm = m[:, None] * x[None, :]  # the state in each row's mirrored frame
    target = jax.vmap(lambda y, s: _half_period_spiral(y, s, delta))(xm, s1)  # the end after h
    return _Problems(m, s1, j, sf, scale, shift, base_pre, s_pre, target, base)


def _point(pb: _Problems, t, c, delta):
    """The point at time t back along row c's pulled-back terminal trajectory."""
    y = pb.start[c]
    # materialized: XLA would otherwise copy the flow's sin, cos and exp into every consumer
    return jax.lax.optimization_barrier(
        jnp.stack(flow(y[0], y[1], pb.s_move[c], -t, delta, fast=True))
    )


def _against(pb: _Problems, y, c, delta):
    """(gap, time back along the first arc from its end) of the point y in row c."""
    return _on_trajectory(y, pb.s1[c], (pb.target[0][c], pb.target[1][c]), delta)


def _gap(pb: _Problems, t, c, delta):
    return _against(pb, _point(pb, t, c, delta), c, delta)[0]


class Brackets(NamedTuple):
    """Per row and root slot (C, _N_ROOTS): bracket ends, gap values there, whether found."""

    lo: jnp.ndarray
    hi: jnp.ndarray
    g_lo: jnp.ndarray
    g_hi: jnp.ndarray
    found: jnp.ndarray


def _bracket_all(pb: _Problems, delta, active=None) -> Brackets:
    """The brackets of every row: the gap sampled on `_grid`, then `_brackets`. A row that is
    not `active` (per row; shared by a batch, like the table and delta) is skipped: no
    brackets, and under vmap no work (a conditional on a value the batch shares)."""
    _, h, _ = _consts(delta)
    ts = _grid(h)
    rows = jnp.arange(pb.m.shape[0])
    # The flow is linear in (v, p, s): its responses on the grid are computed once (per joint,
    # not per state and row), and kept apart from the per-state arithmetic, which XLA would
    # otherwise fuse with them and so re-evaluate their sin, cos and exp for every element.
    basis = jnp.eye(3)
    responses = jax.lax.optimization_barrier(
        jax.vmap(lambda e: jnp.stack(flow(e[0], e[1], e[2], -ts, delta)))(basis)
    )  # (3, 2, n_t): back along the terminal arc

    wd = jnp.sqrt(1.0 - delta * delta)

    def row_brackets(c):
        def gap():
            # `_against` of `_point` at every grid time, by the responses: the moving point and
            # the fixed centre s1 are per joint, so its spiral coordinates are too (computed once
            # for a batch of states under vmap); the rest of `geometry._on_trajectory` is per
            # state
            start, s_move = pb.start[c], pb.s_move[c]
            pts = [
                start[0] * responses[0, i] + start[1] * responses[1, i] + s_move * responses[2, i]
                for i in (0, 1)
            ]
            lr, th = _spiral(pts, pb.s1[c], delta)
            lr0, th0 = pb.target[0][c], pb.target[1][c]
            th = jnp.where(th >= th0 - 0.5, th, th + 2.0 * jnp.pi)
            return lr - lr0 - delta / wd * (th - th0), (th - th0) / wd

        def unused():
            return jnp.zeros_like(ts), jnp.zeros_like(ts)

        # A conditional on a value shared by the batch, never false: it keeps vals and backs in
        # memory, which XLA's CPU backend would otherwise fuse into (and so recompute for)
        # every mask of `_brackets`, twice per slice; `optimization_barrier` does not survive
        # it.
        with jax.named_scope("grid"):
            vals, backs = jax.lax.cond(delta < 2.0, gap, unused)  # (n_t,) each
        return _brackets(ts, vals, backs, h, lambda t: _gap(pb, t, c, delta))

    def row_or_none(c):
        if active is None:
            return row_brackets(c)
        none = (*(jnp.zeros(_N_ROOTS) for _ in range(4)), jnp.zeros(_N_ROOTS, bool))  # untraced
        return jax.lax.cond(active[c], row_brackets, lambda c: none, c)

    # one row at a time (a loop): under vmap a row's temporaries over a batch of states stay
    # in cache, where all rows at once (batch x 16 x 64) did not
    return Brackets(*jax.lax.map(row_or_none, rows))


def _refine_slot(pb: _Problems, x, sqrt_esl, delta, n_peak: int, a, b, ga, gb, c):
    """One bracket of row c refined by Illinois and checked: (time or inf, tau1, back)."""
    _, h, _ = _consts(delta)
    t = roots.illinois(lambda t: _gap(pb, t, c, delta), a, b, ga, gb, _REFINE)
    g, other = _against(pb, _point(pb, t, c, delta), c, delta)
    ok = _crossing_ok(g, other, h)
    tau1 = h - jnp.clip(other, 0.0, h)  # the first arc, up to where the point meets it
    back = t  # the time back along the terminal trajectory
    m, s1, j, sf = pb.m[c], pb.s1[c], pb.j[c], pb.sf[c]
    y0 = m * jnp.stack(flow(x[0], x[1], m * s1, tau1, delta, fast=True))
    y = _apply((pb.scale[c], pb.shift[c]), y0)
    # the last arc from its exact end where the flow expands (delta < 0): from y, a crossing's
    # rounding grew e^(-delta back) (1e4 at D = 0.99) past `_within` at Lambda's touch point
    # (reach states 1e-4 inside R called infeasible, depending on the compile)
    from_end = _reversed_arc(pb.end[c], sf, back, delta)
    backward = delta < 0.0
    last = (
        jnp.where(backward, from_end[0], y),
        sf,
        back,
        jnp.where(backward, from_end[3], delta),
    )
    arcs = ((x, m * s1, tau1, delta), last)  # the first and the last
    ok = ok & _path_within(arcs, (y0, -s1, j, n_peak), sqrt_esl, delta)
    return jnp.where(ok, tau1 + j * h + back, jnp.inf), tau1, back


def _refine_all(pb: _Problems, br: Brackets, x, sqrt_esl, delta, n_peak: int) -> Rooted:
    """Refine the found brackets, _N_REFINE at a time in slot order, keeping each row's
    fastest admissible root (the first of equal ones). One round serves almost every state;
    a state with more brackets takes more rounds (a while loop: under vmap, as many as the
    batch's worst state needs)."""
    n_rows = pb.m.shape[0]
    flat = [z.reshape(-1) for z in (br.lo, br.hi, br.g_lo, br.g_hi)]
    found = br.found.reshape(-1)
    row = jnp.repeat(jnp.arange(n_rows), br.found.shape[1])
    rank = jnp.cumsum(found) - 1
    n_found = jnp.sum(found)
    slots = jnp.arange(_N_REFINE)

    def round_(r):
        first = r * _N_REFINE
        idx = jnp.nonzero(found & (rank >= first), size=_N_REFINE, fill_value=0)[0]
        t, tau1, back = jax.vmap(
            lambda a, b, ga, gb, c: _refine_slot(pb, x, sqrt_esl, delta, n_peak, a, b, ga, gb, c)
        )(*(z[idx] for z in flat), row[idx])
        t = jnp.where(first + slots < n_found, t, jnp.inf)
        hit = row[idx][:, None] == jnp.arange(n_rows)[None, :]  # (K, C)
        t_rows = jnp.where(hit, t[:, None], jnp.inf)
        t_min = jnp.min(t_rows, axis=0)
        k = _first_index((t_rows == t_min[None, :]).T)  # argmin (t is never NaN), as a min
        return Rooted(t_min, tau1[k], back[k])

    def more(carry):
        return carry[0] * _N_REFINE < n_found

    def step(carry):
        r, best = carry
        new = round_(r)
        better = new.t < best.t
        return r + 1, jax.tree_util.tree_map(lambda a, b: jnp.where(better, a, b), new, best)

    none = Rooted(jnp.full(n_rows, jnp.inf), jnp.zeros(n_rows), jnp.zeros(n_rows))
    init = roots.varying_with((jnp.asarray(0), none), x)  # one batching pass (trace time)
    return jax.lax.while_loop(more, step, init)[1]


def _rooted(x, table: Table, sqrt_esl, delta, n_peak: int, j0=0.0, active=None) -> Rooted:
    """Solve the root problems of `table` for the state x; per row (candidate), the fastest
    admissible root.

    A root problem asks where the first arc (s1 from the mirrored state, duration tau1 in
    [0, h]) meets the preimage, under the affine chain of j half periods, of the terminal
    trajectory (sf into `base`, backward time in [0, h]); the preimage is itself a trajectory,
    of input (sf - shift) / scale, because the dynamics commute with such maps. The parameter
    is the time back along that preimage, against the first arc's spiral (`_Problems`). Along
    the first arc instead, two cases sweep faster than any grid resolves: with delta < 0 the
    chain expands by F2^-j (up to ~1e6), the preimage is tiny and the first arc sweeps around
    it; and Lambda starts a distance A from its own centre, so at small A a first arc passing
    its corner sweeps around it as fast (sqrt_esl = 0.05, D = 0.9 lost its crossings). Family
    a with delta >= 0, where the first arc would do, is not searched at all (`solver`: the
    unconstrained candidate is that path). The table's j are shifted by j0; chains are checked
    against |p| <= A over at most n_peak half periods. Rows that are not `active` (per row,
    shared by a batch; default all) are skipped: no root (t = inf)."""
    pb = _problems(x, table, sqrt_esl, delta, j0)
    with jax.named_scope("brackets"):
        br = _bracket_all(pb, delta, active)
    with jax.named_scope("refine"):
        return _refine_all(pb, br, x, sqrt_esl, delta, n_peak)


def root_counts(x, table: Table, sqrt_esl, delta, j0=0.0, active=None) -> dict:
    """Debug path: how much root-finding work one state's `_rooted` does, for profiling
    (docs/performance.md): brackets found (each refined by _REFINE Illinois steps), the
    rounds of _N_REFINE refinements they take, and the rows searched (`active`, as the solver
    passes it: family a only for delta < 0)."""
    br = _bracket_all(_problems(x, table, sqrt_esl, delta, j0), delta, active)
    n = jnp.sum(br.found)
    rows = table.m.size if active is None else jnp.sum(active)
    return {"brackets": n, "rounds": jnp.maximum(1, -(-n // _N_REFINE)), "rows": rows}


# ---------------------------------------------------------------------------------------------
# assembling arc lists


def _tail_len(n_j: int, n_k: int) -> int:
    return max(n_half(n_j) + 2, n_k + 1)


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
    kinds = jnp.concatenate(
        [jnp.stack([s1]), s1 * _parity(i), jnp.stack([mid_kind, 0.0]), tail.kind]
    )
    durs = jnp.concatenate(
        [jnp.stack([tau1]), jnp.where(i <= j, h, 0.0), jnp.stack([mid_dur, ride]), tail.duration]
    )
    return Arcs(m * kinds, durs)


def _tail_arcs(s1, j, tau1, sf, back, n_j: int, n_len: int, h) -> Arcs:
    """[first arc, j half periods (of n_j slots), final arc], padded to n_len: a tail."""
    arcs = _assemble(1.0, s1, j, tau1, sf, back, 0.0, Arcs(jnp.zeros(0), jnp.zeros(0)), n_j, h)
    kinds, durs = arcs.kind[: n_j + 2], arcs.duration[: n_j + 2]  # drop the (empty) ride slot
    pad = n_len - kinds.shape[0]
    return Arcs(jnp.pad(kinds, (0, pad)), jnp.pad(durs, (0, pad)))


def _bang_bang_arcs(table: Table, r: Rooted, n_j: int, n_len: int, h):
    """(time, Arcs) of the fastest family-a candidate of a table (for the per-joint tails)."""
    c = jnp.argmin(r.t)
    column = lambda z: jnp.asarray(z)[c]  # noqa: E731
    tail = _tail_arcs(
        column(table.s1), column(table.j), r.tau1[c], column(table.sf), r.back[c], n_j, n_len, h
    )
    return r.t[c], tail


# ---------------------------------------------------------------------------------------------
# the ride on p = -A and its exits (per joint, shared by all states)


class Exit(NamedTuple):
    v: jnp.ndarray  # where the ride is left
    tail_t: jnp.ndarray  # time from there to the origin (inf if this exit does not exist)
    tail: Arcs


def _tangent_roots(sqrt_esl, delta, n_j: int):
    """The per-joint root problems at the two tangent points of p = -A: from (1, -A) with
    s1 = +1 (on from the touch point of Lambda) and from (-1, -A) with s1 = -1 (the
    tangential end of the ride), as one vmapped `_rooted` (one copy in the compiled graph).
    Used for delta < 0 (`_tangent_tails`; for delta >= 0 the unconstrained optima replace it).
    Returns ((touch table, Rooted), (end table, Rooted))."""
    tables = [_table(n_j, mirrors=(1.0,), with_c=False, only_s1=s) for s in (1.0, -1.0)]
    stacked = Table(*(np.stack(c) for c in zip(*tables, strict=True)))
    points = jnp.stack([jnp.array([1.0, -sqrt_esl]), jnp.array([-1.0, -sqrt_esl])])
    r = jax.vmap(lambda x, t: _rooted(x, Table(*t), sqrt_esl, delta, n_j))(points, stacked)
    pick = lambda i: Rooted(*(z[i] for z in r))  # noqa: E731
    return (tables[0], pick(0)), (tables[1], pick(1))


def _tangent_tails(sqrt_esl, delta, n_j: int, n_len: int, sign: int | None = None, optima=None):
    """The ways on to the origin from the two tangent points of p = -A, per joint, as
    ((time, Arcs) from (1, -A), (time, Arcs) from (-1, -A)): on from where Lambda touches the
    limit, and from the tangential end of the ride. Each is the fastest family-a path (at most
    n_j half periods) with an admissible trajectory, inf if there is none.

    For delta >= 0 that is the unconstrained optimum from the point (`_unconstrained_path`),
    for the reason family a's rows are skipped for the states (`solver`): a family-a path is an
    extremal of the unconstrained problem, hence its unique optimum (a path from the point whose
    first sign differs from the arc that arrives there is admissible all the same: its arcs are
    checked against the limit). optima: those optima (t, BangBang) at the two points if the
    caller has them (the solver evaluates them with the state's, `_unconstrained`), else
    evaluated here. For delta < 0, the root problems of `_tangent_roots`. sign: the sign of
    delta when the caller knows it (static), else None (a branch on delta)."""
    _, h, _ = _consts(delta)

    def by_unconstrained():
        t, bb = _tangent_optima(sqrt_esl, delta) if optima is None else optima
        t = jnp.where(bb.n_half <= n_j, t, jnp.inf)  # a tail has n_j half-period slots
        sf = jax.vmap(final_sign)(bb)
        tail = lambda i: _tail_arcs(  # noqa: E731
            bb.s1[i], bb.n_half[i], bb.tau1[i], sf[i], bb.tau_final[i], n_j, n_len, h
        )
        return (t[0], tail(0)), (t[1], tail(1))

    def by_roots():
        touch, end = _tangent_roots(sqrt_esl, delta, n_j)
        return _bang_bang_arcs(*touch, n_j, n_len, h), _bang_bang_arcs(*end, n_j, n_len, h)

    if sign is None:
        return jax.lax.cond(delta >= 0.0, by_unconstrained, by_roots)
    return by_unconstrained() if sign > 0 else by_roots()


def _exits(sqrt_esl, delta, n_j: int, n_k: int, end) -> Exit:
    """Exits E_k (k = 0..n_k half periods and a final arc after leaving) and the tangential end
    (-1, -A) (end: its (time, Arcs) from `_tangent_tails`), stacked along a leading axis.

    E_k is the point where C_1^sf (sf = (-1)^k), followed back from the origin until p reaches
    the level it has after k backward half periods, then back through those half periods, meets
    p = -A. One vmapped program over k, the half periods in a loop masked beyond k (per joint:
    the run time is nothing, the copies in the graph were a tenth of the solver's)."""
    _, h, f2 = _consts(delta)
    n_len = _tail_len(n_j, n_k)

    def exit_k(k):
        sf = _parity(k)
        power = jax.lax.fori_loop(0, n_k, lambda i, w: jnp.where(i < k, w * -f2, w), 1.0)
        level = sqrt_esl * power  # -p(c) on C_1^sf: the mirrored forward flow with -delta
        tc = time_to_deflection(0.0, 0.0, sf, level, -delta)
        tc_safe = jnp.where(jnp.isfinite(tc) & (tc <= h), tc, 0.0)
        c = jnp.stack(flow(0.0, 0.0, sf, -tc_safe, delta))
        ok = jnp.isfinite(tc) & (tc <= h) & _within(_arc_peak(c, sf, tc_safe, delta), sqrt_esl)

        def back(i, carry):  # one half period backward, for i < k
            z, s, ok = carry
            prev = jnp.stack(flow(z[0], z[1], -s, -h, delta))
            ok_prev = ok & _within(_arc_peak(prev, -s, h, delta), sqrt_esl)
            here = i < k
            return jnp.where(here, prev, z), jnp.where(here, -s, s), jnp.where(here, ok_prev, ok)

        z, s, ok = jax.lax.fori_loop(0, n_k, back, (c, sf, ok))
        ok = ok & (jnp.abs(z[1] + sqrt_esl) <= 1e-7 * (1 + sqrt_esl)) & (jnp.abs(z[0]) <= 1.0)
        ok = ok & ((k == 0) | (s == 1.0))  # leaving p = -A upward needs s = +1
        i = jnp.arange(n_len)
        kinds = jnp.where(i <= k, sf * _parity(k - i), 0.0)  # [s after k flips, ..., sf]
        durs = jnp.where(i < k, h, jnp.where(i == k, tc_safe, 0.0))
        return Exit(z[0], jnp.where(ok, k * h + tc_safe, jnp.inf), Arcs(kinds, durs))

    exits = jax.vmap(exit_k)(jnp.arange(n_k + 1, dtype=float))
    t_end, arcs_end = end
    tangential = Exit(jnp.asarray(-1.0), t_end, arcs_end)
    return jax.tree_util.tree_map(lambda e, t: jnp.concatenate([e, t[None]]), exits, tangential)


def _ride_exit(vb, exits: Exit, sqrt_esl):
    """Fastest way on from (vb, -A): ride down to an exit at v_e <= vb, then its tail, as
    (time, ride, index of the exit): a per-state candidate carries the index, and the exit's
    arcs (per joint) are gathered once, for the selected candidate (`solver.select`)."""
    rides = (vb - exits.v) / sqrt_esl
    ts = jnp.where(exits.v <= vb + 1e-12, rides + exits.tail_t, jnp.inf)
    i = jnp.argmin(ts)
    return ts[i], rides[i], i


def _ride_tail(vb, exits: Exit, sqrt_esl):
    """`_ride_exit` with the exit's arcs: (time, ride, Arcs)."""
    t, ride, i = _ride_exit(vb, exits, sqrt_esl)
    return t, ride, Arcs(exits.tail.kind[i], exits.tail.duration[i])


_N_B = 4  # family-b rows evaluated per round (of 2 (n_j + 1); most states need 1 to 3)


def _family_b(x, sqrt_esl, delta, exits, n_j: int, n_peak: int, j0=0.0):
    """Entering the ride transversally: first arc + j half periods (j0..j0+n_j) + a -1 arc
    reaching p = -A (closed-form event times). Per (mirror, j): time, tau1, ride, tail.

    A row is a candidate only if its first arc meets the level within a half period h, i.e.
    if the level lies in the range of p over [0, h] (`_arc_range`, with a margin): only those
    rows are evaluated, _N_B at a time (`_compacted`); the others are inf."""
    _, h, _ = _consts(delta)
    ms = jnp.repeat(jnp.array([1.0, -1.0]), n_j + 1)
    js = jnp.tile(jnp.arange(n_j + 1, dtype=float), 2) + j0

    def level_of(j):
        return -sqrt_esl / (_parity(j) * jnp.exp(-delta * h * j))  # p = -A after the chain

    def one(m, j):
        xm = m * x
        s1 = -_parity(j)  # the arc arriving at the ride is -1
        level = level_of(j)
        tau1 = time_to_deflection(xm[0], xm[1], s1, level, delta, fast=True)
        tau1 = jnp.where(jnp.abs(xm[1] - level) <= 1e-12, 0.0, tau1)
        ok = jnp.isfinite(tau1) & (tau1 <= h)
        tau1 = jnp.where(ok, tau1, 0.0)
        y0 = jnp.stack(flow(xm[0], xm[1], s1, tau1, delta, fast=True))
        y = _chain(y0, -s1, j, delta)
        ok = ok & _path_within(((xm, s1, tau1, delta),), (y0, -s1, j, n_peak), sqrt_esl, delta)
        ok = ok & (jnp.abs(y[0]) <= 1.0 + 1e-12)
        t_tail, ride, exit_ = _ride_exit(jnp.clip(y[0], -1.0, 1.0), exits, sqrt_esl)
        return jnp.where(ok, tau1 + j * h + t_tail, jnp.inf), s1, tau1, ride, exit_

    def may_meet(m, j):
        lo, hi = _arc_range(m * x, -_parity(j), h, delta)
        level = level_of(j)
        margin = 1e-9 * (1.0 + jnp.abs(level) + jnp.abs(lo) + jnp.abs(hi))
        return (level >= lo - margin) & (level <= hi + margin)

    n_rows = ms.shape[0]  # `one`'s outputs, untraced
    exit0 = jnp.zeros(n_rows, int)  # an exit's index, as `_ride_exit` gives it
    default = (jnp.full(n_rows, jnp.inf), -_parity(js), jnp.zeros(n_rows), jnp.zeros(n_rows), exit0)
    t, s1, tau1, ride, exit_ = _compacted(one, jax.vmap(may_meet)(ms, js), (ms, js), default, _N_B)
    return ms, js, t, s1, tau1, ride, exit_


def _compacted(fn, mask, rows, default, k: int):
    """fn over the rows where mask holds, k rows per round, the others left at default.

    rows: the per-row arguments of fn (leading axis: rows); default: fn's outputs for every
    row (leading axis: rows). Equal to jnp.where(mask, vmap(fn)(*rows), default) row by row,
    at the cost of the rounds a batch's worst state needs (a while loop; one for most)."""
    n = mask.shape[0]
    rank = jnp.cumsum(mask) - 1
    count = jnp.sum(mask)

    def step(carry):
        r, out = carry
        idx = jnp.nonzero(mask & (rank >= r * k), size=k, fill_value=0)[0]
        valid = r * k + jnp.arange(k) < count
        new = jax.vmap(fn)(*(z[idx] for z in rows))
        hit = (idx[:, None] == jnp.arange(n)[None, :]) & valid[:, None]  # (k, n)
        slot = _first_index(hit.T)  # per row: its slot this round (if any)
        here = jnp.any(hit, axis=0)

        def merge(o, v):
            cond = jnp.reshape(here, here.shape + (1,) * (o.ndim - 1))
            return jnp.where(cond, v[slot], o)

        return r + 1, jax.tree_util.tree_map(merge, out, new)

    def more(carry):
        return carry[0] * k < count

    init = roots.varying_with((jnp.asarray(0), default), mask)  # one batching pass (trace)
    return jax.lax.while_loop(more, step, init)[1]


# ---------------------------------------------------------------------------------------------
# the unconstrained candidate (delta >= 0)


def _unconstrained_path(x, sqrt_esl, delta, max_half: int, near: NearOrigin):
    """The unconstrained optimum from x (`braking.brake_unconstrained`, delta >= 0) as a
    candidate: (its time if its whole trajectory respects |p| <= A and it has at most max_half
    half periods, else inf; its BangBang). near: x's near-origin path
    (`near_origin.near_origin_brake`)."""
    bb = brake_unconstrained(x[0], x[1], jnp.maximum(delta, 0.0), fast=True, near=near)
    y0 = jnp.stack(flow(x[0], x[1], bb.s1, bb.tau1, delta, fast=True))
    y = _chain(y0, -bb.s1, bb.n_half, delta)
    ok = jnp.isfinite(bb.t_f) & (bb.n_half <= max_half)
    arcs = ((x, bb.s1, bb.tau1, delta), (y, final_sign(bb), bb.tau_final, delta))  # first, last
    ok = ok & _path_within(arcs, (y0, -bb.s1, bb.n_half, max_half), sqrt_esl, delta)
    return jnp.where(ok, bb.t_f, jnp.inf), bb


def _optima(points, nears, sqrt_esl, delta):
    """`_unconstrained_path` (up to MAX_HALF half periods) at each of the points."""
    return jax.vmap(lambda y, n: _unconstrained_path(y, sqrt_esl, delta, MAX_HALF, n))(
        points, nears
    )


def _tangent_points(sqrt_esl):
    return jnp.stack([jnp.stack([1.0, -sqrt_esl]), jnp.stack([-1.0, -sqrt_esl])])


def _not_near(n: int) -> NearOrigin:
    """No near-origin path at n points (the tangent points: `near_origin.far_from_origin`)."""
    return NearOrigin(jnp.zeros(n, bool), jnp.full(n, jnp.inf), *(jnp.zeros(n) for _ in range(3)))


def _tangent_optima(sqrt_esl, delta):
    """`_unconstrained_path` at the tangent points (1, -A) and (-1, -A)."""
    return _optima(_tangent_points(sqrt_esl), _not_near(2), sqrt_esl, delta)


def _joined(xs, nears, sqrt_esl, delta):
    """The optima of the states xs (N, 2) (nears: their near-origin paths) and of the two
    tangent points, as one `_optima` of N + 2 points: ((t, BangBang) of the states, (t,
    BangBang) of the points)."""
    n = xs.shape[0]
    points = jnp.concatenate([xs, _tangent_points(sqrt_esl)])
    nears = jax.tree_util.tree_map(lambda z, f: jnp.concatenate([z, f]), nears, _not_near(2))
    t, bb = _optima(points, nears, sqrt_esl, delta)
    head, tail = (lambda z: z[:n]), (lambda z: z[n:])
    return (t[:n], BangBang(*map(head, bb))), (t[n:], BangBang(*map(tail, bb)))


def _with_tangents(x, near, sqrt_esl, delta):
    """(the state's optimum, the tangent points' optima): `_joined` of the one state."""
    one = jax.tree_util.tree_map(lambda z: z[None], near)
    (t, bb), tangents = _joined(x[None], one, sqrt_esl, delta)
    return (t[0], BangBang(*(z[0] for z in bb))), tangents


# Under vmap over the states of one joint, the tangent points join the batch once (N + 2
# points), not once per state: one copy of the unconstrained machinery in the compiled program,
# where a separate per-joint evaluation was a second (a tenth of the solver's graph).
_with_tangents_batched = jax.custom_batching.custom_vmap(_with_tangents)


@_with_tangents_batched.def_vmap
def _with_tangents_rule(axis_size, in_batched, x, near, sqrt_esl, delta):
    x_b, near_b, a_b, d_b = in_batched
    if x_b and all(jax.tree_util.tree_leaves(near_b)) and not a_b and not d_b:
        out = _joined(x, near, sqrt_esl, delta)
        return out, ((True, BangBang(*[True] * 5)), (False, BangBang(*[False] * 5)))
    # the joint varies along the batch too: every element on its own
    args = jax.tree_util.tree_map(
        lambda z, b: z if b else jnp.broadcast_to(z, (axis_size, *jnp.shape(z))),
        (x, near, sqrt_esl, delta),
        (x_b, near_b, a_b, d_b),
    )
    out = jax.vmap(_with_tangents)(*args)
    return out, jax.tree_util.tree_map(lambda _: True, out)


def _unconstrained(x, sqrt_esl, delta, near: NearOrigin, sign: int | None = None):
    """The unconstrained candidates: (t, BangBang) of the state (near: its near-origin path)
    and of the two tangent points (for `_tangent_tails`), evaluated together
    (`_with_tangents_batched`), for delta >= 0 only (`_if_damped`)."""
    return _if_damped(lambda: _with_tangents_batched(x, near, sqrt_esl, delta), (), delta, sign)


def unconstrained_batch(xs, sqrt_esl, delta, nears: NearOrigin, sign: int | None = None):
    """`_unconstrained` of a batch of states of one joint, written for the batch: xs (N, 2),
    nears with a leading axis of N. ((t, BangBang) per state, (t, BangBang) of the tangent
    points), as `jax.vmap` of `_unconstrained` over the states gives them, bit for bit
    (tests/test_batching.py), without tracing `_with_tangents` for one state as well (the
    primal of its `custom_vmap`: 0.3-0.4 s of the staged solver's trace)."""
    n = xs.shape[0]
    return _if_damped(lambda: _joined(xs, nears, sqrt_esl, delta), (n,), delta, sign)


def _if_damped(candidate, shape: tuple, delta, sign: int | None):
    """candidate() for delta >= 0, else its outputs at inf (shape: the states' axes): skipped
    statically with sign = -1 (the sign of delta when the caller knows it), else by a branch
    (not a mask: the damping is shared by a batch)."""

    def skipped():  # the candidate's outputs, not traced again (`jax.eval_shape` would)
        zeros = lambda n: BangBang(*(jnp.zeros(n) for _ in BangBang._fields))  # noqa: E731
        return (jnp.full(shape, jnp.inf), zeros(shape)), (jnp.full(2, jnp.inf), zeros(2))

    if sign is None:
        return jax.lax.cond(delta >= 0.0, candidate, skipped)
    return candidate() if sign > 0 else skipped()
