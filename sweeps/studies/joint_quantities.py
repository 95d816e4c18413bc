"""Per-joint quantities of a 1-DOF sweep: one jax function of (sqrt_esl, damping, omega, u_max).

The physics comes from `reachset` (labels: `regions.label`; eps_max: eqs. 19 and 22; areas:
`reachset.areas`; minimum times: `reachset.time_optimal`). This module only chooses and converts
units (NOTES.md: qdot = u_max v, phi = u_max p / omega, t = tau / omega).
"""

from functools import cache

import jax
import jax.numpy as jnp

from reachset import areas, closed_forms, regions, time_optimal

QUANTITIES = ("labels", "eps_max", "qdot_max", "areas", "min_time")
PROBLEMS = ("reach", "brake")

ATTRS = {
    "reach_case": {"long_name": "reaching case (Sec. III-A): 1, 2, 3 = r1, r2, r3"},
    "brake_case": {"long_name": "braking case (Sec. III-B): 1, 2 = b1, b2"},
    "r_subset_b": {"long_name": "R is a subset of B (direct containment): 0 no, 1 yes"},
    "region": {"long_name": "design region of Fig. 10 (NOTES.md numbering); 0: none of the eight"},
    "eps_max": {"long_name": "maximum velocity increase qdot_max / u_max (eqs. 19, 22)",
                "units": "1"},
    "qdot_max": {"long_name": "maximum link velocity eps_max * u_max", "units": "rad/s"},
    "reach_area": {"long_name": "area of R in normalized (v, p)", "units": "1"},
    "brake_area": {"long_name": "area of B in normalized (v, p)", "units": "1"},
    "reach_area_phys": {"long_name": "area of R in (qdot, phi)", "units": "rad^2/s"},
    "brake_area_phys": {"long_name": "area of B in (qdot, phi)", "units": "rad^2/s"},
    "min_time_reach": {"long_name": "minimum time to reach the state from rest; NaN outside R",
                       "units": "s (normalized: tau)"},
    "min_time_brake": {"long_name": "minimum time to brake the state to rest; NaN outside B",
                       "units": "s (normalized: tau)"},
}


def _min_time(problem: str, states: tuple):
    # every half-period window in the traced function: joints with large sqrt(e_SL) and small D
    # need more than J half periods (`time_optimal.brake_time_optimal_windows`)
    solve = time_optimal.reach_time_optimal_windows if problem == "reach" else \
        time_optimal.brake_time_optimal_windows
    qdot = jnp.asarray([s[0] for s in states])
    phi = jnp.asarray([s[1] for s in states])

    def times(a, d, omega, u):
        sol = jax.vmap(lambda v, p: solve(v, p, a, d))(qdot / u, omega * phi / u)
        return jnp.where(sol.feasible, sol.t_f, jnp.nan) / omega

    return times


def point_function(quantities: tuple, physical: bool, states: tuple = (), problems: tuple = ()):
    """The per-joint function of the chosen quantities (cached: one compile per sweep shape).
    `states` are (qdot, phi) pairs in physical units (normalized in normalized mode)."""
    return _point_function(tuple(quantities), bool(physical), tuple(states), tuple(problems))


@cache
def _point_function(quantities: tuple, physical: bool, states: tuple, problems: tuple):
    solvers = {p: _min_time(p, states) for p in problems}

    def point(a, d, omega, u):
        out = {}
        if "labels" in quantities:
            r, b, s, reg = regions.label(a, d)
            out |= {"reach_case": r, "brake_case": b, "r_subset_b": s, "region": reg}
        eps = closed_forms.eps_max(a, d)
        if "eps_max" in quantities:
            out["eps_max"] = eps
        if "qdot_max" in quantities:
            out["qdot_max"] = eps * u
        if "areas" in quantities:
            out["reach_area"] = areas.reachable_area(a, d)
            out["brake_area"] = areas.brakable_area(a, d)
            if physical:
                factor = areas.physical_area_factor(omega, u)
                out["reach_area_phys"] = out["reach_area"] * factor
                out["brake_area_phys"] = out["brake_area"] * factor
        for problem, times in solvers.items():
            out[f"min_time_{problem}"] = times(a, d, omega, u)
        return out

    return point
