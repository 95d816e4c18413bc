"""Objectives and constraint margins of a design, as differentiable functions of the five
physical parameters (docs/design.md).

Parameters, in this order (`NAMES`): stiffness K_J [Nm/rad], inertia M [kg m^2], joint damping
D_J [Nms/rad], phi_max [rad], u_max [rad/s]. Normalization (docs/theory.md, as
`reachset.Joint.physical`): omega = sqrt(K_J / M), D = D_J / (2 sqrt(K_J M)),
sqrt_esl = omega phi_max / u_max.

Every margin is dimensionless and >= 0 exactly where its constraint holds; the case and region
constraints are smooth inequalities on the boundaries r12, r23, b12 (eqs. 25, 27, 28) and
rsubb, written as (x - y) / (x + y) so that they stay in [-1, 1] where a boundary is 0 or +inf.
"""

import jax
import jax.numpy as jnp

from reachset import areas, closed_forms
from reachset.design import implicit
from reachset.joint import DAMPING_RANGE, SQRT_ESL_RANGE
from reachset.regions import label

NAMES = ("stiffness", "inertia", "joint-damping", "phi-max", "u-max")
UNITS = {
    "stiffness": "N m rad-1",
    "inertia": "kg m2",
    "joint-damping": "N m s rad-1",
    "phi-max": "rad",
    "u-max": "rad s-1",
}
LONG_NAMES = {
    "stiffness": "joint stiffness K_J",
    "inertia": "link inertia M",
    "joint-damping": "joint damping D_J",
    "phi-max": "maximum elastic deflection phi_max",
    "u-max": "maximum motor velocity u_max",
}
STATE_OBJECTIVES = ("brake_time", "reach_time")
OBJECTIVES = ("qdot_max", "reach_area", "brake_area", "worst_brake_time", *STATE_OBJECTIVES)
OBJECTIVE_UNITS = {
    "qdot_max": "rad s-1",
    "reach_area": "rad2 s-1",
    "brake_area": "rad2 s-1",
    "worst_brake_time": "s",
    "brake_time": "s",
    "reach_time": "s",
}
OBJECTIVE_LONG_NAMES = {
    "qdot_max": "maximum link velocity",
    "reach_area": "area of the reachable set R",
    "brake_area": "area of the brakable set B",
    "worst_brake_time": "largest minimum braking time over R",
    "brake_time": "minimum braking time of the state",
    "reach_time": "minimum reaching time of the state",
}
WORST_SAMPLES = 16  # R-boundary samples per arc for worst_brake_time, in each of two passes
STRICT = 1e-10  # margin kept from every case boundary, so that the exact labels agree


def normalized(params):
    """(sqrt_esl, D, omega) of a parameter vector (NAMES order; docs/theory.md)."""
    k, m, dj, phi, u = (params[i] for i in range(5))
    omega = jnp.sqrt(k / m)
    return omega * phi / u, dj / (2.0 * jnp.sqrt(k * m)), omega


def normalized_state(params, state):
    """(v, p) of a physical state (qdot [rad/s], phi [rad]): qdot / u_max, omega phi / u_max."""
    omega = jnp.sqrt(params[0] / params[1])
    return state[0] / params[4], omega * state[1] / params[4]


def qdot_max(a, d):
    """eps_max (eqs. 19, 22) in normalized units, safe to differentiate at D = 0 (where the
    limit cycle does not exist)."""
    d_safe = jnp.where(d > 0.0, d, 0.5)
    cycle = closed_forms.qdot_max_limit_cycle(d_safe)
    bounded = closed_forms.qdot_max_deflection(a, d)
    in_r1 = (d > 0.0) & (a >= closed_forms.sqrt_esl_r12(d_safe))
    return jnp.where(in_r1, cycle, bounded)


def reach_area(a, d):
    """Area of R (normalized), `reachset.areas.arcs_area` of the differentiable arcs."""
    return areas.arcs_area(implicit.reachable_arcs(a, d))


def brake_area(a, d):
    """Area of B (normalized): the deflection-bounded construction with -D."""
    return areas.arcs_area(implicit.deflection_bounded_arcs(a, -d))


def worst_brake_time(a, d):
    """max over R of the minimum braking time (normalized), +inf unless R subset of B.

    T_B has convex sublevel sets (B_T), so its maximum over the convex R sits at an extreme
    point: on R's curved boundary (and, by the point symmetry T(-x) = T(x), on its right half).
    Pass 1 samples 2 WORST_SAMPLES points along it, pass 2 as many again around the best; the
    value is the largest sample (its error is second order in the pass-2 spacing) and its
    gradient is the Danskin gradient of that sample (the sample positions move with the
    design)."""
    arcs = implicit.reachable_arcs(a, d)
    n = 2 * WORST_SAMPLES
    step = 2.0 / (n - 1)

    def one_pass(sigmas, _):  # one traced body for both passes: the solver compiles once
        pts = jax.vmap(lambda s: implicit.boundary_point(arcs, s))(sigmas)
        t = jax.vmap(lambda x: implicit.brake_time(x[0], x[1], a, d))(pts)
        k = jnp.argmax(jnp.where(jnp.isnan(t), -jnp.inf, t))
        centre = jax.lax.stop_gradient(sigmas[k])
        return jnp.clip(jnp.linspace(centre - step, centre + step, n), 0.0, 2.0), t

    _, ts = jax.lax.scan(one_pass, jnp.linspace(0.0, 2.0, n), None, length=2)
    return jnp.max(ts[1])


INSIDE = 1e-7  # relative margin kept inside R or B for a state objective (its time is finite)


def inside_margin(name: str, params, state):
    """1 - gauge of the state (physical) in the set that `name` (reach_time: R, brake_time: B)
    needs, less INSIDE: >= 0 where the time is finite, with a gradient on both sides of the
    set's boundary (`implicit.gauge`), where the time itself jumps to +inf."""
    a, d, _ = normalized(params)
    v, p = normalized_state(params, state)
    if name == "reach_time":
        g = implicit.gauge(implicit.reachable_arcs(a, d), jnp.stack([v, p]))
    else:  # B is the mirror p -> -p of the construction with -D (reachset.sets)
        g = implicit.gauge(implicit.deflection_bounded_arcs(a, -d), jnp.stack([v, -p]))
    return 1.0 - g - INSIDE


def quantity(name: str, params, state=None):
    """Physical value of objective `name` (OBJECTIVES or a parameter name) at `params`."""
    if name in NAMES:
        return params[NAMES.index(name)]
    a, d, omega = normalized(params)
    u = params[4]
    if name == "qdot_max":
        return u * qdot_max(a, d)
    if name == "reach_area":
        return reach_area(a, d) * areas.physical_area_factor(omega, u)
    if name == "brake_area":
        return brake_area(a, d) * areas.physical_area_factor(omega, u)
    if name == "worst_brake_time":
        return worst_brake_time(a, d) / omega
    if name in STATE_OBJECTIVES:
        v, p = normalized_state(params, state)
        fn = implicit.brake_time if name == "brake_time" else implicit.reach_time
        return fn(v, p, a, d) / omega
    raise KeyError(name)


def ratio_margin(x, y):
    """(x - y) / (x + y) for x, y >= 0, with its limits -1 at y = inf and 1 at x = inf."""
    x_inf, y_inf = jnp.isinf(x), jnp.isinf(y)
    xs = jnp.where(x_inf | y_inf, 1.0, x)
    ys = jnp.where(x_inf | y_inf, 1.0, y)
    safe = (xs - ys) / jnp.where(xs + ys > 0, xs + ys, 1.0)
    return jnp.where(y_inf, -1.0, jnp.where(x_inf, 1.0, safe))


def case_margins(a, d) -> dict:
    """Margins (>= 0 iff it holds) of every case and region predicate at (A, D)."""
    d_safe = jnp.where(d > 0.0, d, 0.5)
    r12 = jnp.where(d > 0.0, closed_forms.sqrt_esl_r12(d_safe), jnp.inf)
    r23 = closed_forms.sqrt_esl_r23(d)
    b12 = closed_forms.sqrt_esl_b12(d)
    sub = ratio_margin(a, implicit.rsubb(d))
    return {
        "r1": ratio_margin(a, r12) - STRICT,
        "r2": jnp.minimum(ratio_margin(r12, a), ratio_margin(a, r23)) - STRICT,
        "r3": ratio_margin(r23, a) - STRICT,
        "b1": ratio_margin(a, b12) - STRICT,
        "b2": ratio_margin(b12, a) - STRICT,
        "subset": sub - STRICT,
        "not_subset": -sub - STRICT,
    }


def admissible_margins(a, d) -> dict:
    """The supported range of the theory (reachset.joint): D <= 0.999, sqrt_esl in [1e-3, 1e3]."""
    lo, hi = SQRT_ESL_RANGE
    return {
        "damping": DAMPING_RANGE[1] - d,
        "sqrt_esl_low": jnp.log(a / lo),
        "sqrt_esl_high": jnp.log(hi / a),
    }


LABEL = jax.jit(label)  # the exact labels of one joint (reachset.regions.label), compiled


def normalized_np(x: dict) -> tuple:
    """(sqrt_esl, D) of a parameter dict (docs/theory.md), in plain floats."""
    omega = (x["stiffness"] / x["inertia"]) ** 0.5
    d = x["joint-damping"] / (2.0 * (x["stiffness"] * x["inertia"]) ** 0.5)
    return omega * x["phi-max"] / x["u-max"], d
