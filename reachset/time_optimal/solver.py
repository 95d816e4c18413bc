"""The time-optimal solver: every candidate of `candidates` for one state and one window of
half periods, and the fastest admissible one as a `Solution` (see the package docstring)."""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from reachset.braking import final_sign
from reachset.near_origin import near_origin_brake, path_peak
from reachset.time_optimal.candidates import (
    MAX_J,
    MAX_K,
    _assemble,
    _columns,
    _exits,
    _family_b,
    _ride_tail,
    _rooted,
    _table,
    _tail_len,
    _tangent_tails,
    _unconstrained,
    n_half,
)
from reachset.time_optimal.geometry import Arcs, _consts, _within

FAMILY_A, FAMILY_B, FAMILY_C = 0, 1, 2


class Solution(NamedTuple):
    feasible: jnp.ndarray
    t_f: jnp.ndarray
    arcs: Arcs
    family: jnp.ndarray  # 0 a (bang-bang), 1 b (transversal ride), 2 c (via Lambda), -1 none


def brake_time_optimal(
    v,
    p,
    sqrt_esl,
    delta,
    n_j: int = MAX_J,
    n_k: int = MAX_K,
    j0=0.0,
    n_peak: int | None = None,
    sign: int | None = None,
) -> Solution:
    """Time-optimal braking of (v, p) to the origin under |p| <= sqrt_esl, signed damping delta.

    Returns the fastest admissible candidate; feasible = False (t_f = inf) if none exists
    within the structure bounds, which happens exactly outside B (up to those bounds). A state
    braked within `near_origin.T_NEAR` by the unconstrained two-arc path, inside the slab, gets
    that exact path (`reachset.near_origin`, relative precision: t_f -> 0 with the state).

    The enumeration covers j0..j0+n_j half periods before the terminal piece (j0 may be
    traced; n_peak >= j0 + n_j, static, bounds the chain checks). `windows` widens the
    window for states that need more, as braking with delta < 0 (reaching) near the limit
    cycle does.

    sign (static): the sign of delta, +1 for delta >= 0 (braking) and -1 for delta < 0
    (reaching), when the caller knows it: the program then holds only that problem's
    candidates (a smaller compile); None (default) decides by branches on delta. The same
    candidates either way.
    """
    if sign not in (None, 1, -1):
        raise ValueError(f"sign must be None, 1 or -1, got {sign!r}")
    n_peak = n_j if n_peak is None else n_peak
    a = jnp.asarray(sqrt_esl, float)
    delta = jnp.asarray(delta, float)
    _, h, _ = _consts(delta)
    x = jnp.stack([jnp.asarray(v, float), jnp.asarray(p, float)])
    n_len, slots = _tail_len(n_j, n_k), n_half(n_j)
    no_tail = Arcs(jnp.zeros(n_len), jnp.zeros(n_len))

    # the exact two-arc path near the origin (below), which the unconstrained optimum takes
    with jax.named_scope("near_origin"):
        near = near_origin_brake(x[0], x[1], delta)
    # the unconstrained optima of the state and of the tangent points
    with jax.named_scope("unconstrained"):
        (t_u, bb), tangent_optima = _unconstrained(x, a, delta, near, sign)
    with jax.named_scope("joint_tails"):  # per joint: shared by all states of a batch
        (touch_t, touch_arcs), end = _tangent_tails(a, delta, n_j, n_len, sign, tangent_optima)
        exits = _exits(a, delta, n_j, n_k, end)
    ride1_t, ride1, ride1_arcs = _ride_tail(1.0, exits, a)
    use_touch = touch_t < ride1_t  # after Lambda: on through the touch point, or ride from it
    end_t = jnp.minimum(ride1_t, touch_t)
    end_ride = jnp.where(use_touch, 0.0, ride1)
    end_tail = Arcs(
        jnp.where(use_touch, touch_arcs.kind, ride1_arcs.kind),
        jnp.where(use_touch, touch_arcs.duration, ride1_arcs.duration),
    )

    # families a and c. With delta >= 0 a family-a path (switches pi/wd apart, into the
    # origin along C_1) is an extremal of the unconstrained problem, hence its optimum (linear
    # dynamics, 0 inside the input set), which is unique: the unconstrained candidate below.
    # So family a's rows are skipped there (half the root problems), and the candidate also
    # finds the paths whose near-double zeros the root search misses
    # (tests/test_time_optimal_paths.py). With delta < 0 (reaching) every row is searched.
    # With a static sign the table holds the rows searched; else a per-row branch skips them.
    table = _table(n_j, with_a=sign != 1)
    active = None if sign is not None else (jnp.asarray(table.lam) == 1.0) | (delta < 0.0)
    with jax.named_scope("families_a_c"):
        r = _rooted(x, table, a, delta, n_peak, j0, active)
    cm, cs1, cj, csf, clam = _columns(table, j0)
    t_ac = jnp.where(clam == 1.0, r.t + end_t, r.t)
    t_ac = jnp.where((clam == 1.0) & ~jnp.isfinite(end_t), jnp.inf, t_ac)
    # family b
    with jax.named_scope("family_b"):
        mb, jb, t_b, s1b, tau1b, rideb, tailb = _family_b(x, a, delta, exits, n_j, n_peak, j0)

    times = jnp.concatenate([t_ac, t_b, jnp.stack([t_u])])
    k = jnp.argmin(times)
    n_ac = t_ac.size
    c = jnp.minimum(k, n_ac - 1)
    kb = jnp.clip(k - n_ac, 0, t_b.shape[0] - 1)
    is_c = clam[c] == 1.0
    arcs_ac = _assemble(
        cm[c],
        cs1[c],
        cj[c],
        r.tau1[c],
        jnp.where(is_c, 1.0, csf[c]),
        r.back[c],
        jnp.where(is_c, end_ride, 0.0),
        Arcs(jnp.where(is_c, end_tail.kind, 0.0), jnp.where(is_c, end_tail.duration, 0.0)),
        slots,
        h,
    )
    arcs_b = _assemble(
        mb[kb],
        s1b[kb],
        jb[kb],
        tau1b[kb],
        0.0,
        0.0,
        rideb[kb],
        Arcs(tailb.kind[kb], tailb.duration[kb]),
        slots,
        h,
    )
    arcs_u = _assemble(
        1.0,
        bb.s1,
        bb.n_half,
        bb.tau1,
        final_sign(bb),
        bb.tau_final,
        0.0,
        no_tail,
        slots,
        h,
    )
    which = jnp.where(k < n_ac, 0, jnp.where(k < n_ac + t_b.shape[0], 1, 2))

    def pick(f):
        return jnp.where(which == 0, f(arcs_ac), jnp.where(which == 1, f(arcs_b), f(arcs_u)))

    arcs = Arcs(pick(lambda s: s.kind), pick(lambda s: s.duration))
    family = jnp.where(which == 1, FAMILY_B, jnp.where((which == 0) & is_c, FAMILY_C, FAMILY_A))

    t_f = times[k]
    # near the origin the other candidates lose their digits; the exact two-arc path wins there
    with jax.named_scope("near_origin"):
        near = near._replace(ok=near.ok & _within(path_peak(x[0], x[1], near, delta), a))
    arcs_near = _assemble(1.0, near.s1, 0.0, near.tau1, -near.s1, near.tau2, 0.0, no_tail, slots, h)
    t_f = jnp.where(near.ok, near.t_f, t_f)
    arcs = Arcs(
        jnp.where(near.ok, arcs_near.kind, arcs.kind),
        jnp.where(near.ok, arcs_near.duration, arcs.duration),
    )
    family = jnp.where(near.ok, FAMILY_A, family)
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


def reach_time_optimal(
    v, p, sqrt_esl, damping, n_j: int = MAX_J, n_k: int = MAX_K, j0=0.0, n_peak: int | None = None
) -> Solution:
    """Time-optimal reaching of (v, p) from the origin: braking of (v, -p) with damping -D,
    arcs in reverse order (boundary arcs stay boundary arcs, on the mirrored side)."""
    return reversed_arcs(brake_time_optimal(v, -p, sqrt_esl, -damping, n_j, n_k, j0, n_peak))


def damping_sign(delta) -> int:
    """The static `sign` of a signed damping known on the host: +1 for delta >= 0 (-0.0
    included, as the traced branches of `brake_time_optimal` decide), -1 for delta < 0."""
    return 1 if float(delta) >= 0.0 else -1
