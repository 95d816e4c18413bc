"""The braking feedback with an active deflection limit, in a loop sampled at dt: against the
open-loop minimum time of the solver (itself checked against the LP in test_time_optimal), on
an exact zero-order-hold plant (the exact flow under each held input) that does not enforce the
limit, so any violation shows."""

import zlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from matplotlib.path import Path

from reachset.feedback import brake_feedback_limited, plan_input
from reachset.flow import flow
from reachset.sets import brakable_boundary
from reachset.time_optimal import batched_brake
from tests.tiers import slow

DT = 0.01
_LAW = jax.jit(brake_feedback_limited)  # one compile for the single-state checks
# (sqrt_esl, D): case b2 with every sub-case, D = 0, heavy damping; none of them round.
JOINTS = {"b2": (0.43, 0.21), "D=0": (0.61, 0.0), "heavy": (0.37, 0.83)}


def _inside(a, d, n, seed):
    poly = np.asarray(brakable_boundary(a, d))
    rng = np.random.default_rng(seed)
    pts = rng.uniform(poly.min(0), poly.max(0), size=(40 * n, 2))
    return pts[Path(poly).contains_points(pts)][:n]


def _closed_loop(a, d, t_end):
    @jax.jit
    def roll(x0):
        def step(x, _):
            s = brake_feedback_limited(x[0], x[1], a, d, DT)
            nxt = jnp.stack(flow(x[0], x[1], s, DT, d))
            return nxt, (nxt, s)

        return jax.lax.scan(step, x0, None, length=int(t_end / DT))[1]

    return roll


@pytest.mark.slow  # ~1 min: 500 re-planned steps per state; the input law is checked below
@pytest.mark.parametrize(
    "name",
    [
        "b2",
        pytest.param("D=0", marks=pytest.mark.slow),
        pytest.param("heavy", marks=pytest.mark.slow),
    ],
)
def test_sampled_loop_brakes_in_t_f_plus_o_dt_within_the_limit(name):
    a, d = JOINTS[name]
    states = _inside(a, d, 5, zlib.crc32(name.encode()))
    t_f = batched_brake(states[:, 0], states[:, 1], a, d).t_f
    roll = _closed_loop(a, d, float(np.max(t_f)) + 3.0)
    radius = 5 * DT
    for x0, tf in zip(states, t_f, strict=False):
        xs, us = map(np.asarray, roll(jnp.asarray(x0)))
        assert np.all(np.abs(us) <= 1.0)
        # The held input overshoots a boundary arc's entry by O(dt^2) only.
        assert np.abs(xs[:, 1]).max() <= a * (1 + 1e-3), (x0, np.abs(xs[:, 1]).max() / a)
        r = np.linalg.norm(xs, axis=1)
        outside = np.nonzero(r >= radius)[0]
        t_in = (outside[-1] + 1) * DT if outside.size else 0.0
        assert t_in <= tf + 20 * DT, (x0, t_in, tf)  # t_f + O(dt), and it stays in the ball
        assert t_in >= tf - 20 * DT, (x0, t_in, tf)  # no faster than the optimum allows
        assert r[-1] < 1e-4  # converges, no chattering


# slow: ~45 s cold on a 2-core machine
@pytest.mark.slow
def test_instantaneous_input_is_the_first_arc_and_outside_b_is_finite():
    a, d = JOINTS["b2"]
    for x0 in _inside(a, d, 6, 9):
        sol = batched_brake(x0[:1], x0[1:], a, d)
        kinds, durs = sol.arcs.kind[0], sol.arcs.duration[0]
        first = kinds[np.nonzero(durs > 0)[0][0]]
        want = x0[0] if first == 0 else first  # boundary control: motor velocity = link velocity
        assert float(_LAW(*map(np.float64, (x0[0], x0[1], a, d, 0.0)))) == pytest.approx(want)


@slow  # the limited law compile (~45 s cold)
def test_plan_input_is_the_mean_of_the_plan_over_the_step():
    # A boundary arc from (0.5, -A): v(t) = 0.5 - A t, so the mean over dt is 0.5 - A dt / 2.
    a, d = 0.4, 0.3
    kinds, durs = jnp.array([0.0, 1.0]), jnp.array([1.0, 2.0])
    assert float(plan_input(0.5, -a, kinds, durs, d, 0.1)) == pytest.approx(0.5 - a * 0.05)
    # A bang arc of 0.03 then the other sign: mean (0.03 - 0.07) / 0.1.
    kinds, durs = jnp.array([1.0, -1.0]), jnp.array([0.03, 2.0])
    assert float(plan_input(0.2, 0.1, kinds, durs, d, 0.1)) == pytest.approx(-0.4)
    # Past the end of the plan the motor stops.
    kinds, durs = jnp.array([1.0, 0.0]), jnp.array([0.04, 0.0])
    assert float(plan_input(0.2, 0.1, kinds, durs, d, 0.1)) == pytest.approx(0.4)
    # Far outside B no plan exists: the saturated unconstrained law, a finite input.
    s = float(_LAW(*map(np.float64, (3.0, 0.0, a, d, DT))))
    assert -1.0 <= s <= 1.0 and np.isfinite(s)
