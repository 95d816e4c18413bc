"""Bang-bang braking paths that end in a near-double zero of the family-a root search.

A state built backwards from the origin along a bang-bang path (final arc, j half periods of
pi/wd, a first arc), with switches pi/wd apart, is braked optimally by that path where it
respects the limit (an extremal of the linear problem; its time bounds the optimum in any
case: Bellman). With a first arc just short of pi/wd, family a's gap has two zeros within one
grid cell, next to the end of [0, pi/wd] or to a wrap of the gap, where no dip is seen. For
braking the solver takes these paths from the unconstrained candidate, not from family a's
root problems (docs/performance.md, "the candidate as a backup"; by the root problems alone 7
of the 4014 states of a scan were infeasible or up to 7 % slow, and 30-45 % of the states
here). The paths are integrated by scipy (DOP853), at joints from that scan.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from reachset.time_optimal import batched_brake
from tests.reference import ode

JOINTS = [(20.6727, 0.0931), (12.9412, 0.0868), (1.6335, 0.1811), (3.7, 0.05)]


def _backwards(s, arcs, a, d):
    """The state from which the bang-bang path of `arcs` (durations, the final arc first, its
    input s, alternating) reaches the origin (scipy, backwards), or None where the path leaves
    |p| <= A (1 - 1e-9)."""
    x = np.zeros(2)
    for t in arcs:
        arc = solve_ivp(
            ode.rhs(d, s), (0.0, -t), x, method="DOP853", rtol=1e-12, atol=1e-13,
            t_eval=np.linspace(0.0, -t, 300),
        )  # fmt: skip
        if np.abs(arc.y[1]).max() > a * (1.0 - 1e-9):
            return None
        x, s = arc.y[:, -1], -s
    return x


def _solved(states, a, d):
    """`batched_brake` of up to 128 states, padded to 128 (one compile for every joint)."""
    pad = np.arange(128) % len(states)
    sol = batched_brake(states[pad, 0], states[pad, 1], a, d)
    return sol._replace(feasible=sol.feasible[: len(states)], t_f=sol.t_f[: len(states)])


def _paths(a, d, n, seed):
    """(states, path times) of n random paths that stay within |p| <= A (1 - 1e-9)."""
    rng = np.random.default_rng(seed)
    h = np.pi / np.sqrt(1.0 - d * d)
    states, times = [], []
    for _ in range(n):
        s = rng.choice([-1.0, 1.0])
        arcs = [h * 10 ** rng.uniform(-3, -0.3)] + [h] * int(rng.integers(0, 4))
        arcs.append(h * (1.0 - 10 ** rng.uniform(-4, -1)))  # the first arc, just short of h
        x = _backwards(s, arcs, a, d)
        if x is not None:
            states.append(x)
            times.append(sum(arcs))
    return np.array(states), np.array(times)


@pytest.mark.parametrize("a,d", JOINTS)
def test_paths_with_a_first_arc_just_short_of_a_half_period_are_not_beaten(a, d):
    states, times = _paths(a, d, 120, seed=int(1e4 * a + 1e3 * d))
    assert len(states) >= 20
    sol = _solved(states, a, d)
    assert np.all(sol.feasible)
    # the path is a bound (and, an extremal within the limit, the optimum): scipy's path
    # times are exact sums, its end states within ~1e-10 of the solver's flows
    np.testing.assert_array_less(np.asarray(sol.t_f), times * (1.0 + 1e-8) + 1e-8)
    assert np.max(np.abs(np.asarray(sol.t_f) - times) / times) < 1e-6


@pytest.mark.parametrize("a,d", [(2.0, 0.0), (2.0, 0.31), (50.0, 0.9)])
def test_states_on_the_final_arc_are_braked_along_it(a, d):
    """States on C_1, as scipy integrates it backwards from the origin (where it stays within
    the limit): the final arc alone is their optimum (an extremal). The unconstrained candidate
    read such a state (tau1 = 0) as ending with the opposite input and rejected it; with
    family a's rows skipped for braking, 24 of 200 of them at (2.0, 0.0) were infeasible
    (`braking.final_sign`)."""
    h = np.pi / np.sqrt(1.0 - d * d)
    rng = np.random.default_rng(int(100 * d) + 7)
    states, times = [], []
    for s, t in zip(rng.choice([-1.0, 1.0], 100), rng.uniform(0.02, 0.98, 100) * h, strict=True):
        x = _backwards(s, [t], a, d)
        if x is not None:
            states.append(x)
            times.append(t)
    states, times = np.array(states), np.array(times)
    assert len(states) >= 20
    sol = _solved(states, a, d)
    assert np.all(sol.feasible)
    np.testing.assert_allclose(np.asarray(sol.t_f), times, rtol=1e-9, atol=1e-9)
