"""Time-optimal reaching and braking with the deflection limit, against the exact-discretization
LP minimum time (HiGHS), replayed with scipy's DOP853 (boundary arcs in closed form)."""

import zlib

import hypothesis
import hypothesis.extra.numpy as hnp
import hypothesis.strategies as st
import jax
import numpy as np
import pytest
from matplotlib.path import Path
from scipy.integrate import solve_ivp

from reachset.arc_structure import compress, structure_name, sub_case
from reachset.sets import brakable_boundary, reachable_boundary
from reachset.time_optimal import batched_brake, batched_reach, candidates, fast_math
from tests.reference import lp, ode
from tests.tiers import slow, tiered

_BATCHED = {"brake": batched_brake, "reach": batched_reach}


def _one(problem):
    """Single-state solve through the shared batched compile (one XLA compile per module)."""

    def solve(v, p, a, d):
        sol = _BATCHED[problem](np.array([v]), np.array([p]), a, d)
        return jax.tree_util.tree_map(lambda x: x[0], sol)

    return solve


SOLVE = {"brake": _one("brake"), "reach": _one("reach")}
CHUNK = 128  # states per call of `_chunked`: the shape of tests/test_time_optimal_paths.py


def _chunked(problem, v, p, a, d):
    """`_BATCHED[problem]` over any number of states in calls of CHUNK (the last one padded),
    so that the test files share one compile per problem (JAX's persistent cache)."""
    idx = np.pad(np.arange(v.size), (0, -v.size % CHUNK), mode="edge")
    parts = [
        _BATCHED[problem](v[idx[k : k + CHUNK]], p[idx[k : k + CHUNK]], a, d)
        for k in range(0, idx.size, CHUNK)
    ]
    return jax.tree_util.tree_map(lambda *c: np.concatenate(c)[: v.size], *parts)


# One joint per case and sub-case family; none of them round.
JOINTS = {
    "r3,b2": (0.43, 0.21),
    "r2,b2": (0.93, 0.16),
    "r2,b1": (1.7, 0.23),
    "r1,b2": (1.87, 0.84),
    "D=0": (0.77, 0.0),
    "b1 near corner": (1.946, 0.2678),
}


def _inside(poly, rng, n):
    path, pts = Path(poly), []
    while len(pts) < n:
        x = rng.uniform(poly.min(0), poly.max(0))
        if path.contains_point(x):
            pts.append(x)
    return pts


def _replay(x0, arcs, damping, sqrt_esl):
    """Independent replay: DOP853 on bang arcs, v' = p on boundary arcs; returns end, max |p|."""
    x, peak = np.array(x0, float), abs(x0[1])
    for kind, dur in arcs:
        if kind == 0:
            assert abs(abs(x[1]) - sqrt_esl) < 1e-6 and abs(x[0]) <= 1 + 1e-6
            x = np.array([x[0] + x[1] * dur, x[1]])
            assert abs(x[0]) <= 1 + 1e-6  # boundary control needs |qdot| <= u_max
        else:
            t = np.linspace(0, dur, 50)
            sol = solve_ivp(
                ode.rhs(damping, float(kind)),
                (0, max(dur, 1e-300)),
                x,
                method="DOP853",
                rtol=1e-12,
                atol=1e-13,
                t_eval=t,
            )
            peak = max(peak, np.abs(sol.y[1]).max())
            x = sol.y[:, -1]
    return x, peak


def _check(problem, a, d, x, dt=0.01, t_max=60.0):
    sol = SOLVE[problem](x[0], x[1], a, d)
    assert bool(sol.feasible), (problem, a, d, x)
    t_f = float(sol.t_f)
    ref = (lp.min_time_brake if problem == "brake" else lp.min_time_reach)(x, a, d, dt, t_max)
    # The LP time is an upper bound within its discretization: 1% plus two steps.
    assert ref - 0.01 * ref - 2 * dt <= t_f <= ref + 1e-6, (problem, a, d, x, t_f, ref)
    arcs = compress(sol.arcs.kind, sol.arcs.duration)
    start = x if problem == "brake" else np.zeros(2)
    end, peak = _replay(start, arcs, d, a)
    goal = np.zeros(2) if problem == "brake" else np.asarray(x)
    assert np.abs(end - goal).max() < 1e-6, (problem, a, d, x, arcs, end)
    assert peak <= a * (1 + 1e-7) + 1e-7
    if int(sol.family) == 0:  # unconstrained bang-bang: no bang longer than pi/wd (eq. 17)
        h = np.pi / np.sqrt(1 - d * d)
        assert all(t <= h + 1e-9 for k, t in arcs if k != 0)
    return arcs


# all slow (the LP's ~25 s per case; the CI budget): the default suite compares the solver with
# the LP in test_regressions_match_lp
@pytest.mark.parametrize(
    "problem, name",
    tiered([(p, n) for p in ("brake", "reach") for n in JOINTS], []),
)
def test_minimum_time_matches_lp(name, problem):
    a, d = JOINTS[name]
    poly = np.asarray((brakable_boundary if problem == "brake" else reachable_boundary)(a, d))
    rng = np.random.default_rng(zlib.crc32(f"{name}{problem}".encode()))
    for x in _inside(poly, rng, 3):
        _check(problem, a, d, x)


# Edges of the parameter space, none of them round: tiny and huge sqrt(e_SL), D = 0 with a large
# slab (many half periods: `widen`), D close to 1 (h = pi / wd ~ 13), rides of ~40 time units.
# (sqrt_esl, D, LP step): the step grows with the times so that the LP stays small.
EDGES = {
    "A=0.051 long rides": (0.051, 0.31, 0.05),
    "A=8.3 many half periods": (8.3, 0.021, 0.02),
    "A=2.9 D=0": (2.9, 0.0, 0.02),
    "D=0.97": (0.31, 0.97, 0.02),
    "A=0.013": (0.013, 0.47, 0.05),
}


# every edge in the slow suite (they need the later windows: a second compile, ~50 s cold)
@pytest.mark.parametrize(
    "problem, name",
    tiered(
        [(p, n) for p in ("brake", "reach") for n in EDGES],
        [],
    ),
)
def test_edge_joints_match_lp(name, problem):
    a, d, dt = EDGES[name]
    poly = np.asarray((brakable_boundary if problem == "brake" else reachable_boundary)(a, d))
    rng = np.random.default_rng(zlib.crc32(f"edge{name}{problem}".encode()))
    for x in _inside(poly, rng, 2):
        _check(problem, a, d, x, dt=dt, t_max=250.0)


@slow  # the later windows of the solver (a second compile, ~50 s cold)
@pytest.mark.parametrize("problem", ["brake", "reach"])
def test_tiny_slab_rides_and_replays(problem):
    """sqrt(e_SL) = 1.3e-3: times of hundreds of units (the ride moves v at rate A), beyond a
    practical LP horizon; the replay must still land, within the limit, mostly riding."""
    a, d = 0.0013, 0.47
    poly = np.asarray((brakable_boundary if problem == "brake" else reachable_boundary)(a, d))
    for x in _inside(poly, np.random.default_rng(5), 3):
        sol = SOLVE[problem](x[0], x[1], a, d)
        assert bool(sol.feasible)
        arcs = compress(sol.arcs.kind, sol.arcs.duration)
        start = x if problem == "brake" else np.zeros(2)
        end, peak = _replay(start, arcs, d, a)
        goal = np.zeros(2) if problem == "brake" else np.asarray(x)
        assert np.abs(end - goal).max() < 1e-6 and peak <= a * (1 + 1e-7) + 1e-7
        ride = sum(t for k, t in arcs if k == 0)
        assert ride >= 0.9 * float(sol.t_f)


# States the earlier enumeration got wrong (found by comparing solvers on random states), each
# checked against the LP: a valid root behind two wraps of the gap's angle (a 0.38 slower path
# was returned), a near-double zero with no sign change on the grid (reported infeasible; the
# LP reaches it in 4.8), and a reach at D = 0.84 whose chain amplifies errors by F2^-1 ~ 130.
REGRESSIONS = [
    ("brake", 1.7, 0.23, (-2.34802358, 1.02803815), 0.01),
    ("reach", 3.0, 0.05, (-1.0142433, -2.6494653), 0.01),
    ("reach", 1.87, 0.84, (0.87071964, -0.08058831), 0.02),
    # 2.6e-4 inside B: an unconverged Illinois root rejected at Lambda's tangency (`_REFINE`)
    ("brake", 0.8375, 0.5817, (-2.662011823718909, -0.009146621448511997), 0.01),
]


@pytest.mark.parametrize("problem,a,d,x,dt", tiered(REGRESSIONS, [REGRESSIONS[0], REGRESSIONS[-1]]))
def test_regressions_match_lp(problem, a, d, x, dt):
    _check(problem, a, d, np.asarray(x), dt=dt)


# Family c whose first arc passes next to the corner (-1, +A) where Lambda touches the limit
# (mirror m = -1): +1 for tau1, then -1 arriving tangentially at the corner, then the ride. The
# corner is a distance A from Lambda's centre, so at small A such a first arc sweeps the angle
# about that centre at a rate ~ 1/A, faster than the solver's grid resolves: it lost those roots
# and called the states infeasible (found at (0.05, 0.9) by comparing the raster on every cell;
# the LP brakes (-1.1216684, -0.01726563) there in 21.88). The states are built backwards from
# the corner by scipy, at joints and arc lengths that appear nowhere else.
def _before_the_corner(a, d, back, tau1):
    """The state from which +1 for tau1, then -1 for `back` reach the corner (-1, +A) (scipy's
    DOP853, backwards); None where that path leaves |p| <= A."""
    x = np.array([-1.0, a])
    for s, t in ((-1.0, back), (1.0, tau1)):
        if t < 1e-9:  # no arc (scipy needs an interval)
            continue
        arc = solve_ivp(
            ode.rhs(d, s), (0.0, -t), x, method="DOP853", rtol=1e-12, atol=1e-13,
            t_eval=np.linspace(0.0, -t, 400),
        )  # fmt: skip
        if arc.y[1].min() < -a or arc.y[1].max() > a * (1 + 1e-12):
            return None
        x = arc.y[:, -1]
    return x


CORNER_JOINTS = [  # (sqrt_esl, D, back as a fraction of pi / wd, tau1 as a fraction of A, dt)
    (0.083, 0.93, 0.02, 0.7, 0.05),
    (0.037, 0.81, 0.03, 0.6, 0.05),
    (0.019, 0.44, 0.05, 0.0, 0.05),  # no +1 arc: the state lies on the -1 arc into the corner
    (0.061, 0.12, 0.03, 0.0, 0.05),
]


@pytest.mark.parametrize("a,d,back,tau1,dt", tiered(CORNER_JOINTS, CORNER_JOINTS[:1]))
def test_first_arcs_past_the_corner_match_lp(a, d, back, tau1, dt):
    x = _before_the_corner(a, d, back * np.pi / np.sqrt(1 - d * d), tau1 * a)
    assert x is not None  # the path respects the limit (its arcs are short)
    _check("brake", a, d, x, dt=dt, t_max=2.5 / a)


@hypothesis.settings(max_examples=40, deadline=None)
@hypothesis.given(
    a=st.floats(0.004, 0.2),
    d=st.floats(0.0, 0.97),
    back=st.floats(0.0, 0.3),
    tau1=st.floats(0.0, 1.0),
)
def test_first_arcs_past_the_corner_are_solved(a, d, back, tau1):
    """Every state a short +1, -1 path takes to the corner is brakable, and the solver's time
    is at most that path's time plus the solver's time from the corner (Bellman)."""
    back = back * np.pi / np.sqrt(1 - d * d)
    x = _before_the_corner(a, d, back, tau1 * a)
    hypothesis.assume(x is not None)
    sols = [SOLVE["brake"](*y, a, d) for y in (x, (-1.0, a))]  # one state a call: one compile
    assert all(bool(sol.feasible) for sol in sols), (a, d, x)
    t_x, t_corner = (float(sol.t_f) for sol in sols)
    assert t_x <= back + tau1 * a + t_corner + 1e-7 * (1 + t_corner), (t_x, t_corner)


# States just inside the exact sets (a relative 1e-4 to 1e-2 inside the boundary, towards the
# origin: the sets are convex and hold it, so these lie inside by at least 1e-4 of the distance
# from the origin to the limit). At these joints the Illinois refinement stopped 7.6e-9 short
# of a root next to a second zero, which put Lambda's tangency past the limit, and 7 of 2000
# states called infeasible (found by this scan at 32 random joints; `candidates._REFINE`).
NEAR_BOUNDARY_JOINTS = [(0.2289, 0.8971), (0.8375, 0.5817), (0.0713, 0.4452), (6.31, 0.7034)]


@pytest.mark.parametrize("a,d", tiered(NEAR_BOUNDARY_JOINTS, NEAR_BOUNDARY_JOINTS[:2]))
@pytest.mark.parametrize("problem", ["brake", "reach"])
def test_states_just_inside_the_sets_are_solved(problem, a, d):
    boundary = brakable_boundary if problem == "brake" else reachable_boundary
    poly = np.asarray(boundary(a, d, 4096))
    rng = np.random.default_rng(zlib.crc32(f"inside{problem}{a}{d}".encode()))
    k = rng.integers(0, len(poly) - 1, 4000)
    w = rng.uniform(0.0, 1.0, (4000, 1))
    x = (poly[k] * (1 - w) + poly[k + 1] * w) * (1 - 10 ** rng.uniform(-4, -2, (4000, 1)))
    sol = _chunked(problem, x[:, 0], x[:, 1], a, d)
    assert np.all(sol.feasible), x[~np.asarray(sol.feasible)][:3]


# D close to 1: the first arc's end after a half period lies e^(-D h) ~ 1e-10 from its centre,
# so its spiral coordinates, computed from that point, kept few digits; the root problems'
# crossings then missed the limit by ~1e-7 and states well inside B were called infeasible, in
# no order along a ray (found at (1.0, 0.99), e.g. (3.2, 0) and (3.41, 0), by an audit against
# the LP). B and R are convex, so along a ray from the origin every state inside is solved.
NEAR_ONE = [(1.13, 0.987, "brake"), (0.27, 0.9935, "brake"), (0.61, 0.998, "reach")]


@pytest.mark.parametrize("a,d,problem", tiered(NEAR_ONE, NEAR_ONE[:1]))
def test_damping_near_one_solves_every_state_inside_along_rays(a, d, problem):
    boundary = brakable_boundary if problem == "brake" else reachable_boundary
    poly = np.asarray(boundary(a, d, 4096))
    rng = np.random.default_rng(zlib.crc32(f"near one{a}{d}".encode()))
    k = rng.integers(0, len(poly) - 1, 24)
    ends = poly[k] + rng.uniform(0.0, 1.0, (24, 1)) * (poly[k + 1] - poly[k])
    frac = np.linspace(0.3, 0.99, 16)
    x = (ends[:, None, :] * frac[None, :, None]).reshape(-1, 2)
    sol = _chunked(problem, x[:, 0], x[:, 1], a, d)
    assert np.all(sol.feasible), x[~np.asarray(sol.feasible)][:3]


# Reaching at D close to 1, 1e-4 inside R (found by a scan of random joints): the last arc,
# along Lambda to its touch point, was followed forward from the crossing, where the flow grows
# a rounding error by e^(D back) (1e4 here), and its peak passed `_within` or not depending on
# the compile's rounding (feasible, infeasible, feasible along the ray). R(T) is convex and
# holds the origin, so along a ray the minimum time never decreases.
RAY_NEAR_ONE = (0.31509953750657155, 0.9906612598062655, (-0.9472189104058055, 0.02649865549548991))


def test_reach_near_one_close_to_the_boundary_is_solved_and_monotone_along_the_ray():
    a, d, x = RAY_NEAR_ONE
    frac = np.array([0.5, 0.9, 0.999, 0.9995, 0.9997, 0.9998, 0.99985, 0.9999])
    xs = np.asarray(x)[None, :] / 0.9999 * frac[:, None]
    sol = _chunked("reach", xs[:, 0], xs[:, 1], a, d)
    assert np.all(sol.feasible), frac[~np.asarray(sol.feasible)]
    assert np.all(np.diff(np.asarray(sol.t_f)) >= 0)


# A state close to B's (and R's) boundary at low damping: its optimal path touches the limit
# at Lambda's point (1, -A) after one arc and needs 4-5 half periods on from there. The ways on
# from the limit had at most 3 (MAX_J), so states within 6e-4 of the boundary were called
# infeasible, "needs more than 24 half periods" (found by an audit against the LP).
LOW_DAMPING_EDGE = (10.0, 0.005, (-11.076846391914145, -0.3593139404299045))  # B's edge


def test_low_damping_close_to_the_boundary_is_solved_and_monotone_along_the_ray():
    a, d, x = LOW_DAMPING_EDGE
    frac = np.array([0.99, 0.999, 0.9994, 0.9996, 0.9998, 0.9999, 0.99995])
    xs = np.asarray(x)[None, :] * frac[:, None]
    sol = _chunked("brake", xs[:, 0], xs[:, 1], a, d)
    assert np.all(sol.feasible), frac[~np.asarray(sol.feasible)]
    assert np.all(np.diff(np.asarray(sol.t_f)) >= 0)
    assert int(sol.family[-1]) == 2  # via Lambda's touch point
    outside = _chunked("brake", np.array([x[0] * 1.0001]), np.array([x[1] * 1.0001]), a, d)
    assert not bool(outside.feasible[0])


@slow  # the LP over 17 time units (~30 s each)
@pytest.mark.parametrize(
    "problem, x",
    [
        ("brake", tuple(np.asarray(LOW_DAMPING_EDGE[2]) * 0.9998)),
        ("reach", (10.920539961089835, -0.056532009305741905)),
    ],
)
def test_low_damping_close_to_the_boundary_matches_lp(problem, x):
    _check(problem, *LOW_DAMPING_EDGE[:2], np.asarray(x), dt=0.01, t_max=30.0)


@slow  # the LP at D close to 1 (~20 s)
@pytest.mark.parametrize(
    "problem,a,d,x",
    [
        ("brake", 1.0, 0.99, (3.41, 0.0)),
        ("brake", 0.2, 0.9993, (1.37, -0.03)),
        ("reach", *RAY_NEAR_ONE[:2], tuple(np.asarray(RAY_NEAR_ONE[2]) * (0.99 / 0.9999))),
    ],
)
def test_damping_near_one_matches_lp(problem, a, d, x):
    _check(problem, a, d, np.asarray(x), dt=0.02, t_max=30.0)


@slow  # 300 states per call: a second compile of the solver's windows (~40 s cold)
def test_feasible_exactly_inside_the_exact_sets():
    """Every state well inside R or B is solved; states well outside are infeasible."""
    rng = np.random.default_rng(12)
    for a, d in ((0.43, 0.21), (8.3, 0.021), (1.87, 0.84), (0.051, 0.31)):
        for problem, boundary in (("brake", brakable_boundary), ("reach", reachable_boundary)):
            poly = np.asarray(boundary(a, d))
            pts = rng.uniform(1.2 * poly.min(0), 1.2 * poly.max(0), size=(300, 2))
            # keep a margin from the edge: 1% of the set's size, by shrinking and growing it
            c = 0.5 * (poly.min(0) + poly.max(0))
            inner = Path(c + 0.99 * (poly - c)).contains_points(pts)
            outer = ~Path(c + 1.01 * (poly - c)).contains_points(pts)
            sol = _BATCHED[problem](pts[:, 0], pts[:, 1], a, d)
            assert np.all(sol.feasible[inner]), (problem, a, d)
            assert not np.any(sol.feasible[outer]), (problem, a, d)


@pytest.mark.slow  # the two drivers share one kernel set; ~60 s each on 2 cores
def test_windows_in_one_traced_function_equal_widen():
    """reach_time_optimal_windows (a while loop over windows, for vmapping over joints too)
    gives what batched_reach's host-side widen gives, at a joint that needs many windows."""
    from reachset.time_optimal import reach_time_optimal_windows

    a, d = EDGES["A=8.3 many half periods"][:2]
    xs = np.array(_inside(np.asarray(reachable_boundary(a, d)), np.random.default_rng(8), 12))
    ref = batched_reach(xs[:, 0], xs[:, 1], a, d)
    one = jax.jit(jax.vmap(reach_time_optimal_windows, in_axes=(0, 0, None, None)))
    got = one(xs[:, 0], xs[:, 1], a, d)
    assert np.all(ref.feasible) and np.all(np.asarray(got.feasible))
    np.testing.assert_allclose(np.asarray(got.t_f), ref.t_f, rtol=1e-12)
    assert ref.t_f.max() > 5 * np.pi  # some states needed windows beyond J = 3


def test_every_sub_case_occurs_and_is_optimal():
    """r3,1-3 and b2,1-3 at a joint in r3/b2, on states chosen inside each area."""
    a, d = 0.43, 0.21
    seen = set()
    rng = np.random.default_rng(4)
    for problem, poly in (("reach", reachable_boundary(a, d)), ("brake", brakable_boundary(a, d))):
        for x in _inside(np.asarray(poly), rng, 14):
            sol = SOLVE[problem](x[0], x[1], a, d)
            arcs = compress(sol.arcs.kind, sol.arcs.duration)
            seen.add(sub_case(problem, a, d, arcs))
    assert {"r3,1", "r3,2", "r3,3", "b2,1", "b2,2", "b2,3"} <= seen, seen


@slow  # the later windows of the solver (a second compile, ~50 s cold)
def test_boundary_states_and_the_origin():
    a, d = 0.43, 0.21
    assert float(SOLVE["brake"](0.0, 0.0, a, d).t_f) == 0.0
    # On the lower boundary inside the ride segment: ride, then the final arc.
    _check("brake", a, d, np.array([0.6, -a]))
    # Just outside B and R: infeasible, not an error.
    poly = np.asarray(brakable_boundary(a, d))
    far = poly[np.argmax(poly[:, 0])] * 1.01
    assert not bool(SOLVE["brake"](far[0], far[1], a, d).feasible)
    assert not bool(SOLVE["reach"](3.0, 0.0, a, d).feasible)


def test_structure_names():
    assert structure_name([(1, 1.0), (-1, 1.0)]) == "bang-bang"
    assert structure_name([(1, 1.0), (0, 1.0), (-1, 1.0)]) == "bang-singular-bang"
    assert structure_name([(-1, 1.0), (1, 1.0), (0, 1.0), (1, 1.0)]) == "bang-bang-singular-bang"


@hypothesis.given(st.floats(-3.0, 3.0), st.sampled_from([1.0, -1.0]), st.integers(0, 4000))
def test_boundary_input_keeps_the_bound_and_nothing_else(v, side, ulps):
    """`arc_structure.boundary_input`: a link velocity within rounding (1e-10) beyond the input
    bound is the bound; any other value, inside or truly beyond, is left as it is."""
    from reachset.arc_structure import boundary_input

    assert float(boundary_input(v)) == (v if abs(v) <= 1.0 or abs(v) > 1.0 + 1e-10 else np.sign(v))
    past = side * (1.0 + 100 * ulps * np.spacing(1.0))  # up to 4e5 ulp (9e-11) past the bound
    assert float(boundary_input(past)) == side
    assert float(boundary_input(side * (1.0 + 1e-9))) == side * (1.0 + 1e-9)


# slow: compiles the unbatched solver path apart (~130 s cold on a 2-core machine)
@pytest.mark.slow
def test_batched_equals_looped():
    """The batched path (one vmapped jit over the states, then `widen` on the states that need
    later windows) equals the genuinely unbatched one: a Python loop of single-state jitted
    calls of the window kernels with the window rule, on states (inside, outside, near the
    origin) of several cases, including one that needs many windows."""
    from reachset.time_optimal import (
        WINDOW_OFFSETS,
        first_window,
        later_window,
        merge_windows,
        needs_window,
        reversed_arcs,
    )

    first, later = jax.jit(first_window), jax.jit(later_window)

    def unbatched(problem, v, p, a, d):
        sign = -1.0 if problem == "reach" else 1.0  # reaching x = braking (v, -p) with -D
        sol = first(v, sign * p, a, sign * d)
        for j0 in WINDOW_OFFSETS:
            if not bool(needs_window(sol.t_f, j0, sign * d)):
                break
            sol = merge_windows(sol, later(v, sign * p, a, sign * d, float(j0)))
        return reversed_arcs(sol) if problem == "reach" else sol

    rng = np.random.default_rng(2)
    cases = [
        JOINTS["r3,b2"],
        JOINTS["r2,b1"],
        JOINTS["r1,b2"],
        JOINTS["D=0"],
        EDGES["A=8.3 many half periods"][:2],
    ]
    windows_used = False
    for a, d in cases:
        for problem, boundary in (("brake", brakable_boundary), ("reach", reachable_boundary)):
            poly = np.asarray(boundary(a, d))
            xs = np.array(_inside(poly, rng, 3) + [1.3 * poly.max(0), [1e-9, -2e-9]])
            batched = _BATCHED[problem](xs[:, 0], xs[:, 1], a, d)
            for k, x in enumerate(xs):
                one = unbatched(problem, x[0], x[1], a, d)
                assert bool(one.feasible) == bool(batched.feasible[k]), (problem, a, d, x)
                np.testing.assert_allclose(batched.t_f[k], float(one.t_f), rtol=1e-12)
                np.testing.assert_allclose(batched.arcs.duration[k], one.arcs.duration, atol=1e-12)
                used = np.asarray(one.arcs.duration) > 0
                assert np.array_equal(batched.arcs.kind[k][used], np.asarray(one.arcs.kind)[used])
            windows_used |= bool(
                np.nanmax(np.where(batched.feasible, batched.t_f, 0.0))
                > WINDOW_OFFSETS[0] * np.pi / np.sqrt(1 - d * d)
            )
    assert windows_used  # some state needed a window beyond the first


@pytest.mark.slow  # the two drivers share one kernel set; ~60 s each on 2 cores
def test_widen_batch_with_per_state_joint_columns():
    """The host-side window driver as a batching layer calls it: every argument a per-state
    column, the window kernel mapped over a dict of columns (`as_columns` / `from_columns`),
    padded to a fixed block. It gives what batched_brake gives, for two joints and both signs
    of the damping in one batch: reaching at a joint that needs many windows (braking (v, -p)
    with -D) and braking at another."""
    from reachset.time_optimal import as_columns, from_columns, later_window, widen_batch

    kernel = jax.jit(jax.vmap(lambda v, p, a, d, j0: as_columns(later_window(v, p, a, d, j0))))

    def solve(v, p, a, d, j0):  # like sweeps.engine.batching.evaluate: fixed blocks of 16
        n = v.size
        pad = lambda x: np.pad(np.broadcast_to(x, (n,)), (0, -n % 16), mode="edge")  # noqa: E731
        cols = kernel(pad(v), pad(p), pad(a), pad(d), pad(np.full(n, j0)))
        return from_columns({k: np.asarray(c)[:n] for k, c in cols.items()})

    joints = [EDGES["A=8.3 many half periods"][:2], JOINTS["r2,b1"]]
    xs, a_col, d_col = [], [], []
    for (a, d), n, sign in zip(joints, (12, 4), (-1.0, 1.0), strict=True):
        boundary = reachable_boundary if sign < 0 else brakable_boundary
        pts = _inside(np.asarray(boundary(a, d)), np.random.default_rng(8), n)
        xs += [(v, sign * p) for v, p in pts]
        a_col += [a] * len(pts)
        d_col += [sign * d] * len(pts)
    xs, a_col, d_col = np.array(xs), np.array(a_col), np.array(d_col)
    first = [
        batched_brake(xs[k : k + 1, 0], xs[k : k + 1, 1], a_col[k], d_col[k])
        for k in range(len(xs))
    ]
    ref = jax.tree_util.tree_map(lambda *c: np.concatenate(c), *first)
    from reachset.time_optimal.windows import _first_batch

    start = jax.tree_util.tree_map(
        lambda *c: np.concatenate(c),
        *[
            _first_batch(xs[k : k + 1, 0], xs[k : k + 1, 1], a_col[k], d_col[k])
            for k in range(len(xs))
        ],
    )
    got = widen_batch(start, xs[:, 0], xs[:, 1], a_col, d_col, solve)
    assert np.array_equal(got.feasible, ref.feasible)
    np.testing.assert_allclose(got.t_f, ref.t_f, rtol=1e-12)
    np.testing.assert_allclose(got.arcs.duration, ref.arcs.duration, atol=1e-12)
    # some states needed windows beyond J = 3 (slower or infeasible in the first)
    assert np.any((got.t_f < start.t_f) | (got.feasible & ~start.feasible))


# --- the solver's vectorizable arctan2 (reachset.time_optimal.fast_math), against numpy ---

_ATAN2 = jax.jit(fast_math.atan2)
_ULP_PI = np.spacing(np.pi)


def test_atan2_matches_numpy_on_a_million_points():
    """Within 1 ulp of pi absolute and 2 eps relative, over 16 decades of both coordinates,
    on the diagonals and at the reduction threshold q = 0.66."""
    rng = np.random.default_rng(7)
    n = 1 << 20
    y = rng.standard_normal(n) * 10.0 ** rng.uniform(-8, 8, n)
    x = rng.standard_normal(n) * 10.0 ** rng.uniform(-8, 8, n)
    y[:1000] = x[:1000] * rng.choice([1.0, -1.0], 1000)
    y[1000:2000] = x[1000:2000] * 0.66 * (1.0 + rng.uniform(-1e-12, 1e-12, 1000))
    got, ref = np.asarray(_ATAN2(y, x)), np.arctan2(y, x)
    assert np.abs(got - ref).max() <= _ULP_PI
    assert np.all(np.abs(got - ref) <= 2 * np.finfo(float).eps * np.abs(ref))


def test_atan2_signed_zeros_infinities_and_nan():
    special = np.array([0.0, -0.0, np.inf, -np.inf, 1.0, -1.0, -2.5, 1e300, np.nan])
    y, x = (a.ravel() for a in np.meshgrid(special, special))
    got, ref = np.asarray(_ATAN2(y, x)), np.arctan2(y, x)
    np.testing.assert_array_equal(got, ref)
    assert np.array_equal(np.signbit(got), np.signbit(ref))


@hypothesis.given(
    hnp.arrays(np.float64, 64, elements=st.floats(-1e300, 1e300, allow_subnormal=False)),
    hnp.arrays(np.float64, 64, elements=st.floats(-1e300, 1e300, allow_subnormal=False)),
)
def test_atan2_property(y, x):
    got, ref = np.asarray(_ATAN2(y, x)), np.arctan2(y, x)
    # XLA flushes subnormal results to zero: compare where numpy's result is normal or zero
    normal = (np.abs(ref) >= np.finfo(float).tiny) | (ref == 0)
    assert np.all(np.abs(got - ref)[normal] <= _ULP_PI)
    assert np.all(np.abs(got[~normal]) <= np.finfo(float).tiny)


# --- the solver's vectorizable sin and cos (fast_math.sincos) and the fast paths using them ---

_SINCOS = jax.jit(fast_math.sincos)


def test_sincos_matches_numpy():
    """Within 2 ulp of 1 absolute (and 2 ulp of the value where it is >= 1e-3) for |x| up to
    1e6, at multiples of pi/4 (the reduction's octant ends), tiny arguments and the specials."""
    rng = np.random.default_rng(11)
    n = 1 << 20
    x = rng.uniform(-1.0, 1.0, n) * 10.0 ** rng.uniform(-12, 6, n)
    x[:4000] = np.pi / 4 * rng.integers(-400, 400, 4000) * (1 + rng.uniform(-1e-15, 1e-15, 4000))
    s, c = (np.asarray(z) for z in _SINCOS(x))
    for got, ref in ((s, np.sin(x)), (c, np.cos(x))):
        assert np.abs(got - ref).max() <= 2 * np.spacing(1.0)
        big = np.abs(ref) >= 1e-3
        assert np.all(np.abs(got - ref)[big] <= 2 * np.spacing(np.abs(ref[big])))
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan])
    s, c = (np.asarray(z) for z in _SINCOS(special))
    with np.errstate(invalid="ignore"):  # numpy's own sin(inf) = nan warns
        np.testing.assert_array_equal(s, np.sin(special))
        np.testing.assert_array_equal(c, np.cos(special))
    assert np.array_equal(np.signbit(s[:2]), [False, True])


@hypothesis.given(
    hnp.arrays(np.float64, 32, elements=st.floats(allow_nan=True, allow_infinity=True)),
    st.floats(-1e300, 1e300),
)
def test_computed_once_is_the_value_itself(x, finite):
    """The division by one of `fast_math._computed_once` returns x bit for bit, signed zeros,
    infinities and NaN included, for any finite `finite`; a subnormal may flush to zero."""
    got = np.asarray(jax.jit(fast_math._computed_once)(x, finite))
    nan, subnormal = np.isnan(x), (x != 0) & (np.abs(x) < np.finfo(float).tiny)
    same_bits = got.view(np.int64) == x.view(np.int64)
    assert np.all(same_bits[~nan & ~subnormal])
    assert np.all(np.isnan(got[nan]))
    # XLA flushes subnormals to zero on CPU (of the sign): the only change allowed
    assert np.all(same_bits[subnormal] | (got[subnormal] == 0.0))


def test_sincos_is_compiled_once_for_many_consumers():
    """One sin and cos read by several reductions is compiled into one kernel, not copied into
    each (`fast_math._computed_once`: XLA's CPU fusion copies cheap elementwise chains into
    every consumer). The sine polynomial's first coefficient marks each copy in the compiled
    program; a jax or XLA that folds the division again makes this fail."""

    def many(x):
        s, c = fast_math.sincos(x)
        return [(s * k + c).max() for k in range(1, 7)]

    text = jax.jit(many).lower(np.zeros(256)).compile().as_text()
    coefficient = repr(fast_math._SIN[0])  # as HLO prints it; 6 copies without the division
    assert 1 <= text.count(coefficient) <= 2, text.count(coefficient)


def test_fast_flow_and_unconstrained_braking_match_the_libm_paths():
    """flow(..., fast=True) and brake_unconstrained(..., fast=True) (the solver's inner loops)
    against the default paths: flows and extremum times within 1e-14, crossings and the
    unconstrained optimum within 1e-12."""
    from reachset.braking import brake_unconstrained
    from reachset.flow import flow, time_to_deflection, time_to_deflection_extremum

    rng = np.random.default_rng(12)
    n = 20000
    v, p = rng.uniform(-3, 3, n), rng.uniform(-3, 3, n)
    s, t = rng.choice([-1.0, 1.0], n), rng.uniform(-4, 4, n)
    d = rng.choice([0.0, 0.05, 0.21, 0.5, 0.84, 0.97], n)
    pairs = (
        (lambda *a: flow(*a, fast=True), flow, (v, p, s, t, d)),
        (
            lambda *a: time_to_deflection_extremum(*a, fast=True),
            time_to_deflection_extremum,
            (v, p, s, d),
        ),
    )
    for fast_f, ref_f, args in pairs:
        got, ref = jax.jit(fast_f)(*args), jax.jit(ref_f)(*args)
        np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-14, atol=1e-14)
    level = rng.uniform(-1, 1, n)
    got = np.asarray(jax.jit(lambda *a: time_to_deflection(*a, fast=True))(v, p, s, level, d))
    ref = np.asarray(jax.jit(time_to_deflection)(v, p, s, level, d))
    assert np.array_equal(np.isfinite(got), np.isfinite(ref))
    f = np.isfinite(ref)
    np.testing.assert_allclose(got[f], ref[f], rtol=1e-12, atol=1e-12)
    fast_bb = jax.jit(jax.vmap(lambda v, p, d: brake_unconstrained(v, p, d, fast=True)))(v, p, d)
    ref_bb = jax.jit(jax.vmap(brake_unconstrained))(v, p, d)
    for got, ref in zip(fast_bb, ref_bb, strict=True):
        np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-12, atol=1e-13)


_smallest_two = jax.jit(jax.vmap(lambda s: candidates._smallest(s, 2)))


@hypothesis.settings(max_examples=30, deadline=None)
@hypothesis.given(
    hnp.arrays(
        np.float64,
        st.tuples(st.integers(1, 8), st.integers(2, 64)),
        elements=st.sampled_from([0.0, 5e-324 * 2**60, 1e-300, 0.25, 0.5, 1.0, 3.0, 1e300, np.inf]),
    )
)
def test_smallest_entries_like_a_stable_sort(score):
    """`candidates._smallest` (the dips' selection: integer keys with the index in their low
    bits) picks what numpy's stable argsort puts first, ties and infinities included."""
    got = np.asarray(_smallest_two(score))
    want = np.argsort(score, axis=-1, kind="stable")[:, :2]
    np.testing.assert_array_equal(got, want)
