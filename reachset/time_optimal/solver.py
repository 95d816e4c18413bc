"""The time-optimal solver: every candidate of `candidates` for one state and one window of
half periods, and the fastest admissible one as a `Solution` (see the package docstring)."""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from reachset.braking import final_sign
from reachset.near_origin import NearOrigin, near_origin_brake, path_peak
from reachset.time_optimal.candidates import (
    MAX_J,
    MAX_K,
    Rooted,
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


def families_a_c(
    v, p, sqrt_esl, delta, n_j: int = MAX_J, j0=0.0, n_peak: int | None = None, sign=None
) -> Rooted:
    """The root problems of families a and c of `brake_time_optimal` (same arguments): per
    row of the candidate table, the fastest admissible root. With delta >= 0 a family-a path
    (switches pi/wd apart, into the origin along C_1) is an extremal of the unconstrained
    problem, hence its optimum (linear dynamics, 0 inside the input set), which is unique: the
    solver's unconstrained candidate. So family a's rows are skipped there (half the root
    problems), and that candidate also finds the paths whose near-double zeros the root search
    misses (tests/test_time_optimal_paths.py). With delta < 0 (reaching) every row is
    searched. With a static sign the table holds the rows searched; else a per-row branch
    skips them. They need nothing of the solver's other candidates, so they can be a program
    of their own (`windows.FIRST_WINDOW_STAGES`, then `select`)."""
    n_peak = n_j if n_peak is None else n_peak
    a = jnp.asarray(sqrt_esl, float)
    delta = jnp.asarray(delta, float)
    x = jnp.stack([jnp.asarray(v, float), jnp.asarray(p, float)])
    table = _table(n_j, with_a=sign != 1)
    active = None if sign is not None else (jnp.asarray(table.lam) == 1.0) | (delta < 0.0)
    with jax.named_scope("families_a_c"):
        return _rooted(x, table, a, delta, n_peak, j0, active)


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

    The solve is two independent halves, joined by `select`: `other_candidates` (the
    unconstrained optimum, the near-origin path, family b, the tails after Lambda) and
    `families_a_c` (root problems). `windows.FIRST_WINDOW_STAGES` cuts it into two programs
    that `sweeps.engine.batching.Staged` compiles side by side: the near-origin path,
    families a and c and the unconstrained candidates, then the other candidates with
    `select`.
    """
    if sign not in (None, 1, -1):
        raise ValueError(f"sign must be None, 1 or -1, got {sign!r}")
    others = other_candidates(v, p, sqrt_esl, delta, n_j, n_k, j0, n_peak, sign)
    rooted = families_a_c(v, p, sqrt_esl, delta, n_j, j0, n_peak, sign)
    return select(v, p, delta, rooted, others, n_j, j0, sign)


class Others(NamedTuple):
    """Every candidate of `brake_time_optimal` but families a and c, per state (and the
    joint's exits, whose tails family b's rows refer to by index), ready for `select`."""

    t_u: jnp.ndarray  # the unconstrained optimum's time and arcs
    u_kind: jnp.ndarray
    u_duration: jnp.ndarray
    end_t: jnp.ndarray  # after Lambda (family c): the faster tail, its ride and arcs
    end_ride: jnp.ndarray
    end_kind: jnp.ndarray
    end_duration: jnp.ndarray
    mb: jnp.ndarray  # family b, per row: mirror, half periods, time, first arc, ride, exit
    jb: jnp.ndarray
    t_b: jnp.ndarray
    s1b: jnp.ndarray
    tau1b: jnp.ndarray
    rideb: jnp.ndarray
    exitb: jnp.ndarray  # the exit each row rides to (an index into the joint's exits)
    exit_kind: jnp.ndarray  # the joint's exits' tails (`candidates._exits`): (exits, slots)
    exit_duration: jnp.ndarray
    near_ok: jnp.ndarray  # the exact two-arc path near the origin, where admissible
    near_t_f: jnp.ndarray
    near_kind: jnp.ndarray
    near_duration: jnp.ndarray


def other_candidates(
    v,
    p,
    sqrt_esl,
    delta,
    n_j: int = MAX_J,
    n_k: int = MAX_K,
    j0=0.0,
    n_peak=None,
    sign=None,
    near: NearOrigin | None = None,
    unconstrained=None,
) -> Others:
    """The candidates of `brake_time_optimal` (same arguments) other than families a and c:
    the near-origin path (`near`: `near_origin_brake` of the state, if the caller has it),
    the unconstrained optimum, the tails after Lambda and family b. unconstrained: the
    state's and the tangent points' unconstrained candidates, if the caller has them
    (`candidates.unconstrained_batch`, `windows.first_window_given_batch`)."""
    n_peak = n_j if n_peak is None else n_peak
    a = jnp.asarray(sqrt_esl, float)
    delta = jnp.asarray(delta, float)
    _, h, _ = _consts(delta)
    x = jnp.stack([jnp.asarray(v, float), jnp.asarray(p, float)])
    n_len, slots = _tail_len(n_j, n_k), n_half(n_j)
    no_tail = Arcs(jnp.zeros(n_len), jnp.zeros(n_len))

    # the exact two-arc path near the origin (below), which the unconstrained optimum takes
    if near is None:
        with jax.named_scope("near_origin"):
            near = near_origin_brake(x[0], x[1], delta)
    # the unconstrained optima of the state and of the tangent points
    if unconstrained is None:
        with jax.named_scope("unconstrained"):
            unconstrained = _unconstrained(x, a, delta, near, sign)
    (t_u, bb), tangent_optima = unconstrained
    with jax.named_scope("joint_tails"):  # per joint: shared by all states of a batch
        # the ways on from the limit, with as many half periods as the unconstrained candidate
        n_tail = n_half(n_j)
        (touch_t, touch_arcs), end = _tangent_tails(a, delta, n_tail, n_len, sign, tangent_optima)
        exits = _exits(a, delta, n_tail, n_k, end)
    ride1_t, ride1, ride1_arcs = _ride_tail(1.0, exits, a)
    use_touch = touch_t < ride1_t  # after Lambda: on through the touch point, or ride from it
    # family b
    with jax.named_scope("family_b"):
        mb, jb, t_b, s1b, tau1b, rideb, exitb = _family_b(x, a, delta, exits, n_j, n_peak, j0)
    arcs_u = _assemble(
        1.0, bb.s1, bb.n_half, bb.tau1, final_sign(bb), bb.tau_final, 0.0, no_tail, slots, h
    )
    # near the origin the other candidates lose their digits; the exact two-arc path wins there
    with jax.named_scope("near_origin"):
        ok = near.ok & _within(path_peak(x[0], x[1], near, delta), a)
    arcs_near = _assemble(1.0, near.s1, 0.0, near.tau1, -near.s1, near.tau2, 0.0, no_tail, slots, h)
    return Others(
        t_u, arcs_u.kind, arcs_u.duration,
        jnp.minimum(ride1_t, touch_t),
        jnp.where(use_touch, 0.0, ride1),
        jnp.where(use_touch, touch_arcs.kind, ride1_arcs.kind),
        jnp.where(use_touch, touch_arcs.duration, ride1_arcs.duration),
        mb, jb, t_b, s1b, tau1b, rideb, exitb, exits.tail.kind, exits.tail.duration,
        ok, near.t_f, arcs_near.kind, arcs_near.duration,
    )  # fmt: skip


def select(v, p, delta, r: Rooted, o: Others, n_j: int = MAX_J, j0=0.0, sign=None) -> Solution:
    """The fastest admissible candidate of `brake_time_optimal`, from its families a and c
    (`families_a_c`) and its other candidates (`other_candidates`); the exact near-origin
    path where it is admissible, and the origin itself."""
    delta = jnp.asarray(delta, float)
    _, h, _ = _consts(delta)
    x = jnp.stack([jnp.asarray(v, float), jnp.asarray(p, float)])
    slots = n_half(n_j)
    table = _table(n_j, with_a=sign != 1)
    cm, cs1, cj, csf, clam = _columns(table, j0)
    t_ac = jnp.where(clam == 1.0, r.t + o.end_t, r.t)
    t_ac = jnp.where((clam == 1.0) & ~jnp.isfinite(o.end_t), jnp.inf, t_ac)
    t_b = o.t_b

    times = jnp.concatenate([t_ac, t_b, jnp.stack([o.t_u])])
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
        jnp.where(is_c, o.end_ride, 0.0),
        Arcs(jnp.where(is_c, o.end_kind, 0.0), jnp.where(is_c, o.end_duration, 0.0)),
        slots,
        h,
    )
    arcs_b = _assemble(
        o.mb[kb],
        o.s1b[kb],
        o.jb[kb],
        o.tau1b[kb],
        0.0,
        0.0,
        o.rideb[kb],
        Arcs(o.exit_kind[o.exitb[kb]], o.exit_duration[o.exitb[kb]]),
        slots,
        h,
    )
    arcs_u = Arcs(o.u_kind, o.u_duration)
    which = jnp.where(k < n_ac, 0, jnp.where(k < n_ac + t_b.shape[0], 1, 2))

    def pick(f):
        return jnp.where(which == 0, f(arcs_ac), jnp.where(which == 1, f(arcs_b), f(arcs_u)))

    arcs = Arcs(pick(lambda s: s.kind), pick(lambda s: s.duration))
    family = jnp.where(which == 1, FAMILY_B, jnp.where((which == 0) & is_c, FAMILY_C, FAMILY_A))

    t_f = times[k]
    t_f = jnp.where(o.near_ok, o.near_t_f, t_f)
    arcs = Arcs(
        jnp.where(o.near_ok, o.near_kind, arcs.kind),
        jnp.where(o.near_ok, o.near_duration, arcs.duration),
    )
    family = jnp.where(o.near_ok, FAMILY_A, family)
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
