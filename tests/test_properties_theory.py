"""Property-based tests of the 1-DOF theory over its whole supported range (hypothesis).

Random joints (sqrt_esl log-uniform over SQRT_ESL_RANGE, D over DAMPING_RANGE with both ends
drawn often) and random states never give NaN (or inf where a value exists) in any output, and
the outputs agree with independent computations: scipy DOP853 replays of the set boundaries and
of the time-optimal arcs (tests/reference/ode.py), shoelace areas of the polygons, and the
double integrator y'' = s that the model becomes near the origin (y = v - 2 D p). Times are
continuous at the origin, down to the smallest double. Invalid parameters raise a ValueError
whose message starts with the parameter's name.

The default profile keeps few examples (the solver's compile dominates); the `_slow` variants
run many more (pytest -m slow).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from reachset import closed_forms as cf
from reachset import rollouts
from reachset.areas import brakable_area, reachable_area
from reachset.braking import brake_unconstrained, by_switching_curve
from reachset.feedback import brake_feedback
from reachset.joint import DAMPING_RANGE, SQRT_ESL_RANGE, Joint, check_state
from reachset.near_origin import T_NEAR, far_from_origin, near_origin_brake
from reachset.regions import label, rsubb
from reachset.sets import (
    brakable_boundary,
    brakable_right,
    deflection_bounded_arcs,
    reachable_arcs,
    reachable_boundary,
    reachable_right,
)
from reachset.time_optimal import batched_brake, batched_reach
from tests.reference import ode
from tests.tiers import slow

LO, HI = SQRT_ESL_RANGE
FAST = settings(
    max_examples=6,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
SLOW = settings(
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

D_MAX = DAMPING_RANGE[1]
sqrt_esls = st.one_of(
    st.sampled_from([LO, HI]),
    st.floats(math.log(LO), math.log(HI)).map(math.exp).map(lambda a: min(max(a, LO), HI)),
)
dampings = st.one_of(st.sampled_from([0.0, 0.5, 0.9, D_MAX]), st.floats(0.0, D_MAX))
joints = st.tuples(sqrt_esls, dampings)


def both(prop, strategy, fast_examples=None):
    """(fast test, slow test) of one property."""
    fast_settings = FAST if fast_examples is None else settings(FAST, max_examples=fast_examples)
    fast = fast_settings(given(strategy)(prop))
    slow = pytest.mark.slow(SLOW(given(strategy)(prop)))
    return fast, slow


# --- closed forms, labels, sets, areas -------------------------------------------------------


def _closed_forms(joint):
    a, d = joint
    finite = {
        "f1": cf.f1(d),
        "f2": cf.f2(d),
        "f3": cf.f3(d),
        "qdot_max_deflection": cf.qdot_max_deflection(a, d),
        "deflection_at_max_velocity": cf.deflection_at_max_velocity(a, d),
        "eps_max": cf.eps_max(a, d),
        "sqrt_esl_r23": cf.sqrt_esl_r23(d),
    }
    for name, value in finite.items():
        assert np.isfinite(float(value)), (name, a, d)
    # documented +inf: no limit cycle at D = 0 (and its size ~ 2 / (pi D) overflows below
    # D ~ 1e-308); no b1 region only within ~1e-5 of D = 1
    infinite_where_documented = {
        "qdot_max_limit_cycle": cf.qdot_max_limit_cycle(d),
        "sqrt_esl_r12": cf.sqrt_esl_r12(d),
        "sqrt_esl_b12": cf.sqrt_esl_b12(d),
    }
    for name, value in infinite_where_documented.items():
        v = float(value)
        assert not np.isnan(v) and v > 0, (name, a, d)
        assert np.isfinite(v) or (name != "sqrt_esl_b12" and d < 1e-300), (name, a, d)
    assert 1.0 <= float(cf.eps_max(a, d)) <= 1.0 + a * float(cf.f3(d)) * (1 + 1e-12)
    r, b, s, region = (int(x) for x in label(a, d))
    assert r in (1, 2, 3) and b in (1, 2) and s in (0, 1) and 1 <= region <= 8, (a, d)
    bound = float(rsubb(d))
    assert not np.isnan(bound) and bound >= 0.0 and (np.isfinite(bound) or d < 1e-300)


test_closed_forms_and_labels, test_closed_forms_and_labels_slow = both(_closed_forms, joints, 5)


def _shoelace(poly):
    x, y = poly[:-1, 0], poly[:-1, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _replay_arcs(arcs, damping):
    """DOP853 along the two arcs of a right-hand boundary: (switch state, corner)."""
    start = np.asarray(arcs.start, float)
    s1 = float(arcs.s1)
    mid = ode.integrate(start, s1, float(arcs.t1), damping)
    end = ode.integrate(mid, -s1, float(arcs.t2), damping)
    return mid, end


def _sets(joint):
    a, d = joint
    r12 = float(cf.sqrt_esl_r12(d))
    height = {"R": min(a, r12), "B": a}
    polys = {
        "R": np.asarray(reachable_boundary(a, d, 512)),
        "B": np.asarray(brakable_boundary(a, d, 512)),
    }
    areas = {"R": float(reachable_area(a, d)), "B": float(brakable_area(a, d))}
    for key, poly in polys.items():
        assert np.all(np.isfinite(poly)), (key, a, d)
        top = np.abs(poly[:, 1]).max()
        assert top == pytest.approx(height[key], rel=1e-9), (key, a, d)  # spans the slab only
        assert np.isfinite(areas[key]) and areas[key] > 0, (key, a, d)
        # chord error of 512 samples per arc: below 1e-5 of the area
        assert areas[key] == pytest.approx(_shoelace(poly), rel=1e-4), (key, a, d)
    # independent replay of the boundary arcs (R with D; B: the mirror p -> -p of the arcs
    # with -D): switch on p = 0, corner on p = -height, where the sampled boundary ends too
    rights = {
        "R": np.asarray(reachable_right(a, d, 512)),
        "B": np.asarray(brakable_right(a, d, 512))[::-1] * np.array([1.0, -1.0]),
    }
    for key, arcs, damping in (
        ("R", reachable_arcs(a, d), d),
        ("B", deflection_bounded_arcs(a, -d), -d),
    ):
        mid, end = _replay_arcs(arcs, damping)
        scale = max(1.0, height[key])
        assert abs(mid[1]) <= 1e-8 * scale, (key, a, d, mid)
        assert end[1] == pytest.approx(-height[key], rel=1e-7, abs=1e-9 * scale), (key, a, d)
        np.testing.assert_allclose(rights[key][-1], end, rtol=1e-7, atol=1e-9 * scale)


test_sets_and_areas, test_sets_and_areas_slow = both(_sets, joints)


# --- rollouts ----------------------------------------------------------------------------------


@jax.jit
def _rollouts(a, d, key):
    seqs = jax.vmap(lambda i: rollouts.sample_sequence(key, i, 8, a, d))(jnp.arange(8))
    horizon = rollouts.default_horizon(a, d)
    pieces = jax.vmap(lambda s: rollouts.rollout_pieces(s, a, d, horizon, 8))(seqs)
    samples = jax.vmap(lambda s: rollouts.rollout_states(s, a, d, horizon, 16, 2, 8))(seqs)
    return seqs.direction, pieces, samples, horizon


def _rollout_pieces(args):
    (a, d), seed = args
    direction, pieces, samples, horizon = _rollouts(a, d, jax.random.key(seed))
    pieces = jax.tree_util.tree_map(np.asarray, pieces)
    live = np.asarray(samples.live)
    for field in (samples.t, samples.v, samples.p):
        assert np.all(np.isfinite(np.asarray(field)[live])), (a, d)
    assert np.all(np.abs(np.asarray(samples.p)[live]) <= a * (1 + 1e-12))
    assert np.isfinite(float(horizon)) and float(horizon) > 0
    # every bang piece, replayed by DOP853 (backward in time for B), ends where the next starts
    scale = max(1.0, a)
    for r in range(pieces.t0.shape[0]):
        for k in range(pieces.t0.shape[1] - 1):
            dt = pieces.t0[r, k + 1] - pieces.t0[r, k]
            if pieces.kind[r, k] != rollouts.Kind.BANG or dt <= 0 or dt > 50:
                continue
            x0 = np.array([pieces.v0[r, k], pieces.p0[r, k]])
            end = ode.integrate(x0, float(pieces.s[r, k]), float(direction[r]) * dt, d)
            np.testing.assert_allclose(
                [pieces.v0[r, k + 1], pieces.p0[r, k + 1]], end, rtol=1e-7, atol=1e-8 * scale
            )


test_rollouts_replay, test_rollouts_replay_slow = both(
    _rollout_pieces, st.tuples(joints, st.integers(0, 2**31 - 1)), 4
)


# --- time-optimal solutions ------------------------------------------------------------------

SOLVERS = {
    "brake": (batched_brake, brakable_boundary),
    "reach": (batched_reach, reachable_boundary),
}


def _replay(x0, arcs, damping, scale):
    """DOP853 on bang arcs, v' = p on boundary arcs; returns the end state and max |p|."""
    from scipy.integrate import solve_ivp

    x, peak = np.array(x0, float), abs(x0[1])
    for kind, dur in arcs:
        if kind == 0:
            x = np.array([x[0] + x[1] * dur, x[1]])
        else:
            sol = solve_ivp(
                ode.rhs(damping, float(kind)),
                (0.0, dur),
                x,
                method="DOP853",
                rtol=1e-12,
                atol=1e-14 * scale,
                t_eval=np.linspace(0, dur, 40),
            )
            peak = max(peak, np.abs(sol.y[1]).max())
            x = sol.y[:, -1]
    return x, peak


def _compress(kinds, durations):
    out = []
    for k, t in zip(np.asarray(kinds), np.asarray(durations), strict=True):
        if t > 0:
            out.append((int(round(float(k))), float(t)))
    return out


def _time_optimal(args):
    (a, d), problem, index, frac = args
    solve, boundary = SOLVERS[problem]
    poly = np.asarray(boundary(a, d, 256))
    assume(0.0 < frac < 0.98 or frac > 1.03)
    x = poly[index % (len(poly) - 1)] * frac  # the set is convex and contains the origin
    sol = solve(np.array([x[0]]), np.array([x[1]]), a, d)
    feasible, t_f = bool(sol.feasible[0]), float(sol.t_f[0])
    assert not np.isnan(t_f) and not np.any(np.isnan(sol.arcs.duration))
    assert feasible == np.isfinite(t_f)
    if frac > 1.03:
        assert not feasible, (problem, a, d, x)
        return
    # inside: feasible wherever the optimum has at most MAX_HALF half periods (documented):
    # certainly when the set is not much wider than the slab's bang-bang reach
    if np.abs(poly[:, 0]).max() <= 6.0:
        assert feasible, (problem, a, d, x)
    if not feasible:
        return
    arcs = _compress(sol.arcs.kind[0], sol.arcs.duration[0])
    assert abs(sum(t for _, t in arcs) - t_f) <= 1e-9 * max(1.0, t_f)
    start, goal = (x, np.zeros(2)) if problem == "brake" else (np.zeros(2), x)
    scale = max(1e-300, np.abs(x).max())
    end, peak = _replay(start, arcs, d, scale)
    assert np.abs(end - goal).max() <= 1e-6 * max(1.0, a) * min(1.0, 1e3 * scale) + 1e-12, (
        problem,
        a,
        d,
        x,
        arcs,
        end,
    )
    assert peak <= a * (1 + 1e-7) + 1e-9


states = st.tuples(
    joints,
    st.sampled_from(["brake", "reach"]),
    st.integers(0, 10**6),
    st.one_of(st.floats(0.01, 0.97), st.floats(1.04, 1.5)),
)
test_time_optimal_replays, test_time_optimal_replays_slow = both(_time_optimal, states, 4)
# the exact solver takes ~1 min to trace and compile cold: both tiers in the slow suite
test_time_optimal_replays = slow(test_time_optimal_replays)


def _double_integrator_time(y, p):
    """Minimum time of y'' = s, |s| <= 1, from (y, p) to rest (the model near the origin);
    in units of sigma = max(sqrt|y|, |p|), since T(sigma^2 y, sigma p) = sigma T(y, p)."""
    sigma = max(math.sqrt(abs(y)), abs(p))
    if sigma == 0.0:
        return 0.0
    y, p = y / sigma / sigma, p / sigma
    if y + p * abs(p) / 2 > 0:
        return sigma * (p + 2.0 * math.sqrt(y + p * p / 2))
    return sigma * (-p + 2.0 * math.sqrt(-y + p * p / 2))


def _continuity(args):
    (a, d), problem, angle, log_eps = args
    eps = 10.0**log_eps
    solve = SOLVERS[problem][0]
    x = eps * np.array([math.cos(angle), math.sin(angle)])
    x = np.where(np.abs(x) < np.finfo(float).tiny, 0.0, x)  # XLA flushes subnormals to zero
    sol = solve(np.array([x[0]]), np.array([x[1]]), a, d)
    t_f = float(sol.t_f[0])
    assert bool(sol.feasible[0]) and np.isfinite(t_f), (problem, a, d, x)
    if not np.any(x):
        assert t_f == 0.0
        return
    # reaching x is braking (v, -p) with damping -D; near the origin both are the double
    # integrator in y = v - 2 delta p, with relative corrections O(t)
    delta, p = (d, x[1]) if problem == "brake" else (-d, -x[1])
    y = x[0] - 2.0 * delta * p
    t_di = _double_integrator_time(y, p)
    # where the double integrator's path stays well inside the slab it is the answer, with
    # relative corrections O(t); its peak |p| is |p| plus the first arc's duration
    first = 0.5 * (t_di - abs(p)) + abs(p)
    if first + abs(p) <= 0.5 * a:
        assert t_f <= 3.0 * math.sqrt(eps) * (1 + 2 * d) + 3 * eps
        assert abs(t_f / t_di - 1.0) <= 5.0 * t_di + 1e-9, (problem, a, d, x, t_f, t_di)
    else:  # the slab binds: a ride at |p| = A; no faster than without the slab (whose time
        # is the double integrator's up to O(t) relative)
        assert t_f >= t_di * (1 - 5.0 * t_di - 1e-9)


near_origin = st.tuples(
    joints,
    st.sampled_from(["brake", "reach"]),
    st.floats(0.0, 2 * math.pi),
    st.floats(-320.0, -6.0),
)
test_times_continuous_at_origin, test_times_continuous_at_origin_slow = both(
    _continuity, near_origin
)


_unconstrained = jax.jit(brake_unconstrained)


def _unconstrained_continuity(args):
    d, angle, log_eps = args
    x = 10.0**log_eps * np.array([math.cos(angle), math.sin(angle)])
    x = np.where(np.abs(x) < np.finfo(float).tiny, 0.0, x)  # XLA flushes subnormals to zero
    assume(np.any(x != 0.0))
    sol = _unconstrained(x[0], x[1], d)
    t_f = float(sol.t_f)
    t_di = _double_integrator_time(x[0] - 2.0 * d * x[1], x[1])
    assert np.isfinite(t_f) and float(sol.tau1) >= 0 and float(sol.tau_final) >= 0
    assert abs(t_f / t_di - 1.0) <= 5.0 * t_di + 1e-9, (d, x, t_f, t_di)


test_unconstrained_continuous_at_origin, test_unconstrained_continuous_at_origin_slow = both(
    _unconstrained_continuity,
    st.tuples(dampings, st.floats(0.0, 2 * math.pi), st.floats(-320.0, -4.0)),
    20,
)


_switching_curve_time = jax.jit(lambda v, p, d: by_switching_curve(v, p, d).t_f)
_near = jax.jit(near_origin_brake)
_far = jax.jit(far_from_origin)
_FAR = T_NEAR * math.exp(3.0 * T_NEAR)  # far_from_origin's radius (its docstring)


def _beyond_far_radius(args):
    """Just beyond far_from_origin's radius (max |y|, |p|, y = v - 2 D p) the switching curve's
    braking time (`braking.by_switching_curve`, code independent of `near_origin`) exceeds
    T_NEAR, and the near-origin path is not ok: the bound that lets the time-optimal solver
    drop that path at the tangent points."""
    d, angle = args
    y, p = np.array([math.cos(angle), math.sin(angle)])
    y, p = np.array([y, p]) / max(abs(y), abs(p)) * _FAR * (1.0 + 1e-9)  # the max-norm sphere
    v = y + 2.0 * d * p
    assert bool(_far(v, p, d)) and not bool(_near(v, p, d).ok)
    assert float(_switching_curve_time(v, p, d)) > T_NEAR, (d, v, p)
    assert not bool(_near(v, p, -d).ok)  # reaching (delta = -D): the bound holds for |delta| < 1


test_beyond_far_radius, test_beyond_far_radius_slow = both(
    _beyond_far_radius, st.tuples(dampings, st.floats(0.0, 2 * math.pi)), 20
)


def test_tangent_points_are_far_from_origin():
    """The time-optimal solver's tangent points (+-1, -A), over the whole joint range and both
    signs of delta: far from the origin, and no near-origin path."""
    a = np.geomspace(LO, HI, 61)
    d = np.concatenate([-np.linspace(0.0, D_MAX, 15), np.linspace(0.0, D_MAX, 15)])
    a, d = (z.ravel() for z in np.meshgrid(a, d))
    for v in (1.0, -1.0):
        far = jax.vmap(far_from_origin)(np.full_like(a, v), -a, d)
        near = jax.vmap(near_origin_brake)(np.full_like(a, v), -a, d)
        assert np.all(np.asarray(far)) and not np.any(np.asarray(near.ok))


@slow  # the exact solver (~1 min to trace and compile cold)
@pytest.mark.parametrize("problem", ["brake", "reach"])
def test_issue_states_near_origin(problem):
    """The reported cases: (1e-300, 1e-300) and eps (1, 1) for eps = 1e-14 .. 1e-16 (times of
    pi/wd or 2-5x off before), at the joint edges: the double-integrator time to 1e-6."""
    solve = SOLVERS[problem][0]
    for a, d in ((LO, 0.0), (0.43, 0.21), (HI, D_MAX)):
        eps = np.array([1e-300, 1e-16, 1e-15, 1e-14, 1e-12])
        sol = solve(eps, eps, a, d)
        delta, sign = (d, 1.0) if problem == "brake" else (-d, -1.0)
        for e, t in zip(eps, sol.t_f, strict=True):
            t_di = _double_integrator_time(e - 2.0 * delta * sign * e, sign * e)
            assert t == pytest.approx(t_di, rel=1e-6), (problem, a, d, e, t, t_di)


# --- feedback ---------------------------------------------------------------------------------

_feedback = jax.jit(jax.vmap(brake_feedback, in_axes=(0, 0, None, None, None)))


def _feedback_finite(args):
    (a, d), scale = args
    rng = np.random.default_rng(int(1e6 * a * (1 + d)) % 2**32)
    v, p = rng.uniform(-1, 1, (2, 64)) * np.array([[10.0**scale], [min(a, 10.0**scale)]])
    s = np.asarray(_feedback(jnp.asarray(v), jnp.asarray(p), a, d, 0.01))
    assert np.all(np.isfinite(s)) and np.all(np.abs(s) <= 1.0)


test_feedback_finite, test_feedback_finite_slow = both(
    _feedback_finite, st.tuples(joints, st.floats(-300.0, 3.0))
)


# --- invalid parameters ------------------------------------------------------------------------

bad_sqrt_esl = st.one_of(
    st.sampled_from(
        [0.0, -1.0, math.nan, math.inf, -math.inf, 1e-13, 1e155, LO * 0.999, HI * 1.001]
    ),
    st.floats(-1e300, LO, exclude_max=True),
    st.floats(HI, 1e308, exclude_min=True),
)
bad_damping = st.one_of(
    st.sampled_from([-1e-12, 0.9999, 1.0, 1.5, math.nan, math.inf]),
    st.floats(D_MAX, 1e300, exclude_min=True),
    st.floats(-1e300, 0.0, exclude_max=True),
)


def _invalid(args):
    which, value = args
    if which == "sqrt_esl":
        call = lambda: Joint.normalized(value, 0.2)  # noqa: E731
    elif which == "damping":
        call = lambda: Joint.normalized(1.5, value)  # noqa: E731
    else:
        kwargs = dict(stiffness=400.0, inertia=0.8, phi_max=0.05, u_max=1.5, damping=0.2)
        kwargs[which] = value
        call = lambda: Joint.physical(**kwargs)  # noqa: E731
    with pytest.raises(ValueError) as err:
        call()
    assert str(err.value).startswith(which), str(err.value)
    assert "np.float64" not in str(err.value) and "\n" not in str(err.value)


physical_bad = st.one_of(
    st.tuples(
        st.sampled_from(["stiffness", "inertia", "phi_max", "u_max"]),
        st.sampled_from([0.0, -2.0, math.nan, math.inf]),
    ),
    st.tuples(st.just("phi_max"), st.sampled_from([1e-9, 1e6])),  # sqrt_esl out of range
)
invalid = st.one_of(
    st.tuples(st.just("sqrt_esl"), bad_sqrt_esl),
    st.tuples(st.just("damping"), bad_damping),
    physical_bad,
)
test_invalid_parameters_name_the_parameter, test_invalid_parameters_slow = both(
    _invalid, invalid, 40
)


def test_physical_messages_name_the_derived_quantity():
    with pytest.raises(ValueError, match=r"^joint_damping: the damping ratio D .* got 500$"):
        Joint.physical(1.0, 1.0, 0.1, 1.0, joint_damping=1000.0)
    with pytest.raises(ValueError, match=r"^stiffness / inertia must give a finite"):
        Joint.physical(1e300, 1e-300, 1.0, 1.0, damping=0.1)
    with pytest.raises(ValueError, match=r"^sqrt_esl must lie in \[0.001, 1000\].*got 1e-13$"):
        Joint.normalized(1e-13, 0.1)


def test_states_must_be_finite():
    assert check_state(1.0, -2.0) == (1.0, -2.0)
    for bad in ((math.nan, 0.0), (0.0, math.inf), ([0.0, 1.0], [0.0, -math.inf])):
        with pytest.raises(ValueError, match="^state must be finite"):
            check_state(*bad)


# each of these compiles programs of its own (~7-20 s cold): both tiers in the slow suite
test_sets_and_areas = slow(test_sets_and_areas)
test_times_continuous_at_origin = slow(test_times_continuous_at_origin)
test_rollouts_replay = slow(test_rollouts_replay)
