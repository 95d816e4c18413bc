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

All functions are for one state and jit/vmap-able; `J` (half periods before the terminal piece)
and `K` (after an exit) are static bounds, and a state that needs more reports infeasible.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from reachset.flow import flow, time_to_deflection, time_to_deflection_extremum

BANG_PLUS, BANG_MINUS, BOUNDARY = 1, -1, 0
MAX_J, MAX_K = 3, 2
_GRID = 64
_BISECT = 50
_TOL = 1e-9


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


def _half_periods(y, s_first, j: int, delta):
    """j alternating half-period flows starting with s_first: P_s(x) = -F2 x + (1+F2) s e_v."""
    _, _, f2 = _consts(delta)
    v, p, s = y[0], y[1], s_first
    for _ in range(j):
        v, p, s = -f2 * v + (1.0 + f2) * s, -f2 * p, -s
    return jnp.stack([v, p])


def _arc_peak(x, s, t, delta):
    """max |p| along the s-arc from x over [0, t] (endpoints and the interior extremum)."""
    te = time_to_deflection_extremum(x[0], x[1], s, delta)
    pe = flow(x[0], x[1], s, jnp.where(te < t, te, 0.0), delta)[1]
    pt = flow(x[0], x[1], s, t, delta)[1]
    return jnp.maximum(jnp.maximum(jnp.abs(x[1]), jnp.abs(pt)), jnp.abs(pe))


def _chain_ok(y, s_first, j: int, sqrt_esl, delta):
    """Whether the j half-period arcs from y stay in the slab."""
    _, h, _ = _consts(delta)
    ok, s = jnp.asarray(True), s_first
    for _ in range(j):
        ok = ok & (_arc_peak(y, s, h, delta) <= sqrt_esl * (1 + _TOL) + _TOL)
        y = _half_periods(y, s, 1, delta)
        s = -s
    return ok


def _spiral(y, s, delta):
    """(log r, theta) of y about the equilibrium (s, 0) in the frame where the s-flow rotates
    clockwise at rate wd and decays at rate delta (invariant: log r - delta/wd theta)."""
    wd = jnp.sqrt(1.0 - delta * delta)
    z1 = y[1]
    z2 = (delta * y[1] - (y[0] - s)) / wd
    return 0.5 * jnp.log(z1 * z1 + z2 * z2), jnp.arctan2(z2, z1)


def _on_trajectory(y, s, base, delta):
    """(signed gap, backward time) of y against the s-trajectory ending at `base`.

    The gap is continuous except where the unwrapped angle jumps by 2 pi, so a sign change is a
    crossing only if the gap vanishes there and the backward time lies in [0, pi/wd]: callers
    check both (`_crossing_ok`)."""
    wd = jnp.sqrt(1.0 - delta * delta)
    lr0, th0 = _spiral(base, s, delta)
    lr, th = _spiral(y, s, delta)
    th = jnp.where(th >= th0 - 0.5, th, th + 2.0 * jnp.pi)
    back = (th - th0) / wd
    return lr - lr0 - delta / wd * (th - th0), back


def _crossing_ok(gap, back, h):
    return (jnp.abs(gap) <= 1e-8) & (back >= -_TOL) & (back <= h + _TOL)


def _roots(g, h, n_roots: int = 3):
    """Up to n_roots sign changes of g on (0, h], refined together by bisection.

    Returns [(root, found)]; callers validate each root (the gap may jump where an angle wraps).
    """
    # Uniform samples plus cubically clustered ones near t = 0, where a short first arc can
    # cross a terminal piece twice within one uniform cell (seen near the tangency point).
    frac = jnp.linspace(0.0, 1.0, _GRID // 2 + 1)
    ts = jnp.sort(jnp.concatenate([frac, frac[1:-1] ** 3])) * h
    n = ts.shape[0] - 1
    vals = jax.vmap(g)(ts)
    change = (vals[:-1] * vals[1:] <= 0) & jnp.isfinite(vals[:-1]) & jnp.isfinite(vals[1:])
    change = change & ~((vals[:-1] == 0) & (jnp.arange(n) == 0))
    idx = jnp.nonzero(change, size=n_roots, fill_value=n)[0]
    cell = jnp.minimum(idx, n - 1)
    lo, hi, g_lo = ts[cell], ts[cell + 1], vals[cell]
    gv = jax.vmap(g)

    def bisect(_, b):
        a, c = b
        m = 0.5 * (a + c)
        same = gv(m) * g_lo > 0
        return jnp.where(same, m, a), jnp.where(same, c, m)

    lo, hi = jax.lax.fori_loop(0, _BISECT, bisect, (lo, hi))
    root = jnp.where(g_lo == 0, lo, hi)
    return [(root[r], idx[r] < n) for r in range(n_roots)]


def _pad(kinds, durs, n: int) -> Arcs:
    kinds = list(kinds) + [0.0] * (n - len(kinds))
    durs = list(durs) + [0.0] * (n - len(durs))
    return Arcs(jnp.stack([jnp.asarray(k, float) for k in kinds]),
                jnp.stack([jnp.asarray(d, float) for d in durs]))


def _prefix(s1, tau1, j: int, h):
    kinds, durs, s = [s1], [tau1], -s1
    for _ in range(j):
        kinds.append(s)
        durs.append(h)
        s = -s
    return kinds, durs


# ---------------------------------------------------------------------------------------------
# family a: bang-bang into the origin along C_1 (no boundary arc)


def _family_a(x, sqrt_esl, delta, n_j: int, only_s1=None):
    """Candidates (T, Arcs) for first arc + j half periods + final arc along C_1."""
    _, h, _ = _consts(delta)
    origin = jnp.zeros(2)
    out = []
    for j in range(n_j + 1):
        for s1 in ((1.0, -1.0) if only_s1 is None else (only_s1,)):
            sf = s1 * (-1.0) ** (j + 1)

            def g(t, j=j, s1=s1, sf=sf):
                y = _half_periods(jnp.stack(flow(x[0], x[1], s1, t, delta)), -s1, j, delta)
                return _on_trajectory(y, sf, origin, delta)[0]

            for tau1, found in _roots(g, h):
                y0 = jnp.stack(flow(x[0], x[1], s1, tau1, delta))
                y = _half_periods(y0, -s1, j, delta)
                gap, tf = _on_trajectory(y, sf, origin, delta)
                ok = found & _crossing_ok(gap, tf, h)
                tf = jnp.maximum(tf, 0.0)
                ok = ok & (_arc_peak(x, s1, tau1, delta) <= sqrt_esl * (1 + _TOL) + _TOL)
                ok = ok & _chain_ok(y0, -s1, j, sqrt_esl, delta)
                ok = ok & (_arc_peak(y, sf, tf, delta) <= sqrt_esl * (1 + _TOL) + _TOL)
                kinds, durs = _prefix(s1, tau1, j, h)
                t = tau1 + j * h + tf
                out.append((jnp.where(ok, t, jnp.inf), kinds + [sf], durs + [tf]))
    return out


def _best(cands, n: int):
    """(T, Arcs) of the fastest candidate; T = inf if none."""
    ts = jnp.stack([c[0] for c in cands])
    arcs = [_pad(c[1], c[2], n) for c in cands]
    kinds = jnp.stack([a.kind for a in arcs])
    durs = jnp.stack([a.duration for a in arcs])
    i = jnp.argmin(ts)
    return ts[i], Arcs(kinds[i], durs[i])


# ---------------------------------------------------------------------------------------------
# the ride on p = -A and its exits (per joint, shared by all states)


class Exit(NamedTuple):
    v: jnp.ndarray  # where the ride is left
    tail_t: jnp.ndarray  # time from there to the origin (inf if this exit does not exist)
    tail: Arcs



def _tail_len(n_j: int, n_k: int) -> int:
    return max(n_j + 3, n_k + 1)


def _exits(sqrt_esl, delta, n_j: int, n_k: int):
    """Exits E_k (k half periods and a final arc after leaving) and the tangential end (-1, -A)."""
    _, h, f2 = _consts(delta)
    out = []
    for k in range(n_k + 1):
        sf = (-1.0) ** k
        level = sqrt_esl * (-f2) ** k  # -p(c) on C_1^sf: the mirrored forward flow with -delta
        tc = time_to_deflection(0.0, 0.0, sf, level, -delta)
        tc_safe = jnp.where(jnp.isfinite(tc) & (tc <= h), tc, 0.0)
        c = jnp.stack(flow(0.0, 0.0, sf, -tc_safe, delta))
        ok = jnp.isfinite(tc) & (tc <= h)
        ok = ok & (_arc_peak(c, sf, tc_safe, delta) <= sqrt_esl * (1 + _TOL) + _TOL)
        z, s = c, sf
        kinds, durs = [sf], [tc_safe]
        for _ in range(k):  # backward through k half periods
            s = -s
            prev = jnp.stack(flow(z[0], z[1], s, -h, delta))
            ok = ok & (_arc_peak(prev, s, h, delta) <= sqrt_esl * (1 + _TOL) + _TOL)
            kinds.insert(0, s)
            durs.insert(0, h)
            z = prev
        ok = ok & (jnp.abs(z[1] + sqrt_esl) <= 1e-7 * (1 + sqrt_esl)) & (jnp.abs(z[0]) <= 1.0)
        if k >= 1:
            ok = ok & (kinds[0] == 1.0)  # leaving p = -A upward needs s = +1
        out.append(Exit(z[0], jnp.where(ok, k * h + tc_safe, jnp.inf),
                        _pad(kinds, durs, _tail_len(n_j, n_k))))
    end = jnp.array([-1.0, -sqrt_esl])
    t_end, arcs_end = _best(_family_a(end, sqrt_esl, delta, n_j, only_s1=-1.0),
                            _tail_len(n_j, n_k))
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


def _families_bc(x, sqrt_esl, delta, exits, touch, n_j: int):
    """Candidates entering the ride (b) transversally or (c) along Lambda."""
    _, h, f2 = _consts(delta)
    out = []
    lam_base = jnp.array([1.0, -sqrt_esl])
    t_ride1, ride1, arcs1 = _ride_tail(1.0, exits, sqrt_esl)
    end_t = jnp.minimum(t_ride1, touch[0])
    use_touch = touch[0] < t_ride1
    end_kinds = jnp.where(use_touch, touch[1].kind, arcs1.kind)
    end_durs = jnp.where(use_touch, touch[1].duration, arcs1.duration)
    end_ride = jnp.where(use_touch, 0.0, ride1)
    for j in range(n_j + 1):
        s1 = -((-1.0) ** j)  # the arc arriving at the terminal piece is -1
        # (b): p after the prefix equals -A  <=>  p on the first arc equals -A / (-F2)^j
        level = -sqrt_esl / (-f2) ** j
        tau1 = time_to_deflection(x[0], x[1], s1, level, delta)
        tau1 = jnp.where(jnp.abs(x[1] - level) <= 1e-12, 0.0, tau1)
        ok = jnp.isfinite(tau1) & (tau1 <= h)
        tau1 = jnp.where(ok, tau1, 0.0)
        y0 = jnp.stack(flow(x[0], x[1], s1, tau1, delta))
        y = _half_periods(y0, -s1, j, delta)
        ok = ok & (_arc_peak(x, s1, tau1, delta) <= sqrt_esl * (1 + _TOL) + _TOL)
        ok = ok & _chain_ok(y0, -s1, j, sqrt_esl, delta) & (jnp.abs(y[0]) <= 1.0 + 1e-12)
        t_tail, ride, tail = _ride_tail(jnp.clip(y[0], -1.0, 1.0), exits, sqrt_esl)
        kinds, durs = _prefix(s1, tau1, j, h)
        t = tau1 + j * h + t_tail
        out.append((jnp.where(ok, t, jnp.inf), kinds + [BOUNDARY] + list(tail.kind),
                    durs + [ride] + list(tail.duration)))

        # (c): after the prefix, on Lambda (the +1 arc into (1, -A)), then +1 along it
        def g(t, j=j, s1=s1):
            yy = _half_periods(jnp.stack(flow(x[0], x[1], s1, t, delta)), -s1, j, delta)
            return _on_trajectory(yy, 1.0, lam_base, delta)[0]

        for tau1c, found in _roots(g, h):
            y0 = jnp.stack(flow(x[0], x[1], s1, tau1c, delta))
            y = _half_periods(y0, -s1, j, delta)
            gap, back = _on_trajectory(y, 1.0, lam_base, delta)
            okc = found & _crossing_ok(gap, back, h) & jnp.isfinite(end_t)
            back = jnp.maximum(back, 0.0)
            okc = okc & (_arc_peak(x, s1, tau1c, delta) <= sqrt_esl * (1 + _TOL) + _TOL)
            okc = okc & _chain_ok(y0, -s1, j, sqrt_esl, delta)
            okc = okc & (_arc_peak(y, 1.0, back, delta) <= sqrt_esl * (1 + _TOL) + _TOL)
            kinds, durs = _prefix(s1, tau1c, j, h)
            t = tau1c + j * h + back + end_t
            out.append((jnp.where(okc, t, jnp.inf),
                        kinds + [1.0, BOUNDARY] + list(end_kinds),
                        durs + [back, end_ride] + list(end_durs)))
    return out


def n_arcs(n_j: int = MAX_J, n_k: int = MAX_K) -> int:
    """Length of the arc arrays of a Solution."""
    return n_j + 4 + _tail_len(n_j, n_k)


def brake_time_optimal(v, p, sqrt_esl, delta, n_j: int = MAX_J, n_k: int = MAX_K) -> Solution:
    """Time-optimal braking of (v, p) to the origin under |p| <= sqrt_esl, signed damping delta.

    Returns the fastest admissible candidate; feasible = False (t_f = inf) if none exists
    within the structure bounds, which happens exactly outside B (up to those bounds).
    """
    a = jnp.asarray(sqrt_esl, float)
    exits = _exits(a, delta, n_j, n_k)
    touch = _best(_family_a(jnp.array([1.0, -a]), a, delta, n_j, only_s1=1.0),
                  _tail_len(n_j, n_k))
    cands, family = [], []
    for mirror in (1.0, -1.0):
        x = mirror * jnp.stack([jnp.asarray(v, float), jnp.asarray(p, float)])
        fa = _family_a(x, a, delta, n_j)
        fbc = _families_bc(x, a, delta, exits, touch, n_j)
        for c in fa + fbc:
            cands.append((c[0], [mirror * k for k in c[1]], c[2]))
        family += [0] * len(fa) + [1, 2, 2, 2] * (len(fbc) // 4)
    t_f, arcs = _best(cands, n_arcs(n_j, n_k))
    i = jnp.argmin(jnp.stack([c[0] for c in cands]))
    at_origin = (v == 0) & (p == 0)
    feasible = jnp.isfinite(t_f) | at_origin
    t_f = jnp.where(at_origin, 0.0, t_f)
    fam = jnp.where(feasible, jnp.asarray(family)[i], -1)
    return Solution(feasible, t_f, arcs, jnp.where(at_origin, 0, fam))


def reach_time_optimal(v, p, sqrt_esl, damping, n_j: int = MAX_J, n_k: int = MAX_K) -> Solution:
    """Time-optimal reaching of (v, p) from the origin: braking of (v, -p) with damping -D,
    arcs in reverse order (boundary arcs stay boundary arcs, on the mirrored side)."""
    sol = brake_time_optimal(v, -p, sqrt_esl, -damping, n_j, n_k)
    return sol._replace(arcs=Arcs(sol.arcs.kind[::-1], sol.arcs.duration[::-1]))


# The candidate enumeration is a large graph; XLA's expensive CPU passes cost minutes of compile
# for little run-time gain, so the batched solvers are compiled without them.
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def _reach_via_brake(brake):
    def reach(v, p, sqrt_esl, damping):
        sol = brake(v, -p, sqrt_esl, -damping)
        return sol._replace(arcs=Arcs(sol.arcs.kind[..., ::-1], sol.arcs.duration[..., ::-1]))

    return reach


batched_brake = jax.jit(jax.vmap(brake_time_optimal, in_axes=(0, 0, None, None)),
                        compiler_options=FAST_COMPILE)
batched_brake.__doc__ = "brake_time_optimal over a batch of states (one joint), jitted once."
batched_reach = _reach_via_brake(batched_brake)
batched_reach.__doc__ = "reach_time_optimal over a batch of states, sharing batched_brake's compile."
