"""Braking feedback u = kappa(x) (Sec. III-B), for the controllers that call it every step.

`brake_feedback` is the unconstrained time-optimal synthesis of `switching` (bang-bang across
S_b), which is exact while the deflection limit is inactive: always when sqrt(e_SL) = inf (the
paper's n-DOF experiment), and in practice in case b1 away from the set boundary. On the
deflection limit it switches to boundary control u = qdot (Sec. II-D-2), clipped to the motor
limit, whenever the bang input would push the deflection outward.

`brake_feedback_limited` is the synthesis with the limit active: it re-plans the time-optimal
solution with boundary arcs (`time_optimal`) at every call and returns the plan's input over the
next sampling period.

Sampled at dt, a pure bang-bang law chatters across the final arc C_1 (a trajectory of its own
input), which slows the approach. `band` > 0 (about 2 dt |B| = 2 dt sqrt(1 + 4D^2)) keeps the
final arc's input for states within that margin above C_1, so the sampled loop follows it.
"""

import jax
import jax.numpy as jnp

from reachset.flow import flow, time_to_deflection_extremum
from reachset.switching import locate


def brake_feedback(v, p, sqrt_esl, damping, band=0.0):
    """Normalized motor velocity s in [-1, 1] for the normalized state (v, p).

    Args:
        v, p: normalized link velocity and deflection.
        sqrt_esl: deflection limit A (jnp.inf: no limit).
        damping: D in [0, 1).
        band: margin above C_1 treated as on it (0 for the ideal continuous-time law).
    """
    here = locate(v, p, damping)
    y = v - 2.0 * damping * p
    final = (here.k == 1) & (here.margin > 0) & (here.margin <= band)
    on_curve = (here.margin == 0) | final
    bang = jnp.where(on_curve, jnp.sign(y), -here.sign * jnp.sign(here.margin))
    bang = jnp.where((v == 0) & (p == 0), 0.0, bang)
    outward = (p >= sqrt_esl) & (bang > v) | (p <= -sqrt_esl) & (bang < v)
    return jnp.where(outward, jnp.clip(v, -1.0, 1.0), bang)


def sampled_band(damping, dt):
    """The `band` that suits a loop sampled every dt (normalized time)."""
    return 2.0 * dt * jnp.sqrt(1.0 + 4.0 * damping * damping)


def plan_input(v, p, kinds, durations, damping, dt):
    """Mean motor velocity of an arc plan over its first dt (0 after it ends); dt = 0: the
    input at t = 0+ (the first arc with a positive duration).

    Bang arcs contribute s * duration; a boundary arc (u = qdot, p held; v' = p) from (v_b, p)
    contributes v_b tau + p tau^2 / 2. The states at the arc starts come from the exact flow."""
    kinds, durations = jnp.asarray(kinds, float), jnp.asarray(durations, float)

    def arc(carry, kd):
        x, t0, acc, first = carry
        kind, dur = kd
        take = jnp.clip(dt - t0, 0.0, dur)
        ride = kind == 0.0
        acc = acc + jnp.where(ride, x[0] * take + 0.5 * x[1] * take * take, kind * take)
        start_u = jnp.where(ride, x[0], kind)
        first = jnp.where(jnp.isnan(first) & (dur > 0), start_u, first)
        bang = jnp.stack(flow(x[0], x[1], jnp.where(ride, 0.0, kind), dur, damping))
        x = jnp.where(ride, jnp.stack([x[0] + x[1] * dur, x[1]]), bang)
        return (x, t0 + dur, acc, first), None

    init = (
        jnp.stack([jnp.asarray(v, float), jnp.asarray(p, float)]),
        jnp.zeros(()),
        jnp.zeros(()),
        jnp.full((), jnp.nan),
    )
    (_, _, acc, first), _ = jax.lax.scan(arc, init, (kinds, durations))
    first = jnp.where(jnp.isnan(first), 0.0, first)
    return jnp.where(dt > 0, acc / jnp.where(dt > 0, dt, 1.0), first)


RELAX = 0.01  # relative widening of the slab for states the sampling pushed just outside B


def brake_feedback_limited(v, p, sqrt_esl, damping, dt=0.0):
    """Braking feedback with the deflection limit |p| <= sqrt_esl active (case b2 and the
    boundary of B in b1): the open-loop time-optimal solution from (v, p)
    (`time_optimal.brake_time_optimal`, boundary arcs included) is re-planned at every call,
    and its input over the next dt is returned (its mean over [0, dt], so that a loop sampled
    at dt follows the plan to O(dt^2) per step; dt = 0: the instantaneous input, s = v on a
    boundary arc). A state just beyond |p| = A is planned from its projection onto the slab;
    a state the sampling pushed just outside B follows the plan for the slab that its own bang
    arc meets tangentially (B's edge is made of such paths); farther out, where no plan exists,
    the unconstrained law saturated at the boundary (`brake_feedback`) is returned.

    Jit- and vmap-able; one call costs two solves (~3e-4 s of CPU), against ~1e-7 s for the
    closed-form `brake_feedback`, which is exact whenever the limit does not bind.
    """
    from reachset.time_optimal import brake_time_optimal

    # A sampled loop entering a boundary arc overshoots |p| = A by O(dt^2); such a state is
    # outside the slab (so outside B), and is planned from its projection onto the slab.
    p_in = jnp.clip(p, -sqrt_esl, sqrt_esl)

    # A state pushed out of B by the sampling lies just beyond a path that meets |p| = A
    # tangentially (at the p-extremum of a bang arc, where v = s = +-1: B's edge). It is planned
    # in the slab that its own arc meets tangentially, the smaller of the +1 and -1 arcs'
    # extremal |p|, so it overshoots A by what the sampling added, O(dt^2).
    def extremum(s):
        te = time_to_deflection_extremum(v, p, s, damping)
        return jnp.abs(flow(v, p, s, jnp.where(jnp.isfinite(te), te, 0.0), damping)[1])

    def above(e):
        return jnp.where(e >= sqrt_esl, e, jnp.inf)

    wide = jnp.minimum(above(extremum(1.0)), above(extremum(-1.0))) * (1.0 + 1e-9)
    wide = jnp.where(jnp.isfinite(wide), wide, sqrt_esl * (1.0 + RELAX))

    def plan(x_p, slab):  # both plans in one vmapped solve: one solver in the compiled graph
        sol = brake_time_optimal(v, x_p, slab, damping)
        return sol.feasible, plan_input(v, x_p, sol.arcs.kind, sol.arcs.duration, damping, dt)

    ok, planned = jax.vmap(plan)(
        jnp.stack([p_in, jnp.asarray(p, float)]), jnp.stack([jnp.asarray(sqrt_esl, float), wide])
    )
    fallback = brake_feedback(v, p, sqrt_esl, damping)
    s = jnp.where(ok[0], planned[0], jnp.where(ok[1], planned[1], fallback))
    return jnp.clip(s, -1.0, 1.0)
