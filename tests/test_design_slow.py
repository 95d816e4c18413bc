"""Slow checks of reachset.design: minimum-time gradients in every family of the time-optimal
solver against central differences, and design problems against dense brute-force sweeps
(tests/test_design.py's `brute_force`, which shares no code with the optimizer) and the LP
minimum-time reference (tests/reference/lp.py)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reachset as rs
from reachset import regions
from reachset.design import Problem, implicit, solve
from reachset.sets import brakable_right, reachable_right
from reachset.time_optimal import batched_brake, batched_reach
from tests.reference import lp
from tests.test_design import (
    USER,
    assert_matches_sweep,
    brute_force,
    physical_to_normalized,
    rel_err,
)

pytestmark = pytest.mark.slow


def _value_and_grad(v, p, a, delta):
    return jax.value_and_grad(implicit.min_time, argnums=(0, 1, 2, 3))(v, p, a, delta)


# one compiled function (value and gradient) serves every joint: a and delta are traced
_VG = jax.jit(jax.vmap(_value_and_grad, in_axes=(0, 0, None, None)))

# braking (delta = D) and reaching (delta = -D) joints covering families a, b, c, every case,
# D = 0, D near 1, small and large sqrt_esl
JOINTS = [(2.5, 0.3), (0.5, 0.1), (1.5, 0.05), (0.8, 0.6), (3.0, 0.0), (0.2, 0.9), (6.0, 0.2)]


@pytest.mark.parametrize("a,d", JOINTS)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_min_time_gradient_matches_central_differences(a, d, sign):
    """d t_f / d(v, p, sqrt_esl, delta) by the IFT on the switching-time equations against
    central differences of the solver, at random states inside B (braking) or the mirrored R
    (reaching), scaled 0.3-0.98 of the boundary, so near it too. A structure whose unknowns
    and equations differ would give a NaN gradient: every gradient must be finite."""
    delta = sign * d
    rng = np.random.default_rng(int(1000 * a + 100 * d + (sign > 0)))
    if sign > 0:
        b = np.asarray(brakable_right(a, d, 64))
    else:
        b = np.asarray(reachable_right(a, d, 64)) * np.array([1.0, -1.0])
    idx = rng.integers(0, len(b), 12)
    s = rng.uniform(0.3, 0.98, 12)
    v, p = jnp.asarray(b[idx, 0] * s), jnp.asarray(b[idx, 1] * s)
    t, g = _VG(v, p, a, delta)
    t = np.asarray(t)
    ok = np.isfinite(t)
    assert ok.sum() >= 8
    eps = 1e-6
    shifts = [(eps, 0, 0, 0), (0, eps, 0, 0), (0, 0, eps, 0), (0, 0, 0, eps)]
    for k, (dv, dp, da, dd) in enumerate(shifts):
        gk = np.asarray(g[k])
        assert np.all(np.isfinite(gk[ok])), (a, delta, k)
        if k == 3 and d == 0.0:
            continue  # delta = 0 joins braking (D >= 0) and reaching (D <= 0): one-sided there
        hi = np.asarray(_VG(v + dv, p + dp, a + da, delta + dd)[0])
        lo = np.asarray(_VG(v - dv, p - dp, a - da, delta - dd)[0])
        fd = (hi - lo) / (2 * eps)
        # the solver's times are exact to about 1e-15 of t_f, so the difference quotient
        # carries a rounding noise of about 1e-15 t_f / eps (1e-9 t_f): at (6, 0.2) a small
        # derivative gave 1.5681518e-3 at this step, 1.5681550e-3 at 1e-5 and 1.5681551e-3 at
        # 1e-4, against the IFT's 1.5681554e-3; a larger step has a larger truncation error
        noise = 1e-15 * np.abs(t) / eps
        for i in np.nonzero(ok & np.isfinite(fd))[0]:
            err = abs(gk[i] - fd[i])
            assert err <= 1e-6 * max(abs(fd[i]), 1e-3) + noise[i], (a, delta, k, i, gk[i], fd[i])


def test_worst_brake_time_gradient_matches_central_differences():
    from reachset.design import quantities as Q

    f = jax.jit(lambda x: Q.worst_brake_time(x[0], x[1]))
    g = jax.jit(jax.grad(lambda x: Q.worst_brake_time(x[0], x[1])))
    for a, d in [(2.5, 0.3), (1.2, 0.35), (0.6, 0.5)]:
        x = np.array([a, d])
        gx = np.asarray(g(jnp.asarray(x)))
        for i in range(2):
            e = np.zeros(2)
            e[i] = 1e-6
            fd = (float(f(jnp.asarray(x + e))) - float(f(jnp.asarray(x - e)))) / 2e-6
            assert rel_err(gx[i], fd) <= 1e-6, (a, d, i, gx[i], fd)


def test_infeasible_problem_is_reported():
    """qdot_max >= 20 rad/s is out of reach with these bounds (sweep: no admissible point)."""
    free = {"stiffness": (100.0, 2000.0)}
    design = solve(Problem.make(USER, free, "qdot_max", "maximize", ["qdot_max>=20"], starts=2))
    best, _, _ = brute_force(USER, free, "qdot_max", "maximize", [lambda o: o["qdot_max"] >= 20])
    assert best is None
    assert not design.feasible
    assert "qdot_max>=20" in design.reason
    assert design.to_dict()["optimum"] is None


def test_parameter_objective_with_inequality_active():
    """Minimize phi_max subject to qdot_max >= 6 (K fixed): the inequality binds."""
    fixed = {"stiffness": 800.0, "inertia": 0.8, "joint-damping": 5.0, "u-max": 2.5}
    free = {"phi-max": (0.01, 0.5)}
    design = solve(Problem.make(fixed, free, "phi-max", "minimize", ["qdot_max>=6"]))
    best, where, steps = brute_force(
        fixed, free, "phi-max", "minimize", [lambda o: o["qdot_max"] >= 6]
    )
    assert_matches_sweep(design, best, where, steps, "minimize")
    assert "qdot_max>=6" in design.active


def test_area_objective_with_brake_case_constraint():
    """Maximize the area of R over u_max with brake_case=b2 (b2 needs sqrt_esl < b12)."""
    fixed = {"stiffness": 500.0, "inertia": 0.8, "joint-damping": 3.0, "phi-max": 0.15}
    free = {"u-max": (0.5, 5.0)}
    design = solve(Problem.make(fixed, free, "reach_area", "maximize", ["brake_case=b2"]))
    best, where, steps = brute_force(
        fixed, free, "reach_area", "maximize", [lambda o: o["brake"] == 2]
    )
    assert_matches_sweep(design, best, where, steps, "maximize")
    assert design.cases["brake"] == "b2"


def test_brake_area_with_reach_case_r1_and_upper_inequality():
    """Maximize B's area over the joint damping with reach_case=r1 and qdot_max <= 12."""
    fixed = {"stiffness": 400.0, "inertia": 0.5, "phi-max": 0.3, "u-max": 1.0}
    free = {"joint-damping": (0.5, 20.0)}
    req = ["reach_case=r1", "qdot_max<=12"]
    design = solve(Problem.make(fixed, free, "brake_area", "maximize", req))
    best, where, steps = brute_force(
        fixed, free, "brake_area", "maximize",
        [lambda o: o["reach"] == 1, lambda o: o["qdot_max"] <= 12],
    )  # fmt: skip
    assert_matches_sweep(design, best, where, steps, "maximize")


def test_region_disjunction_two_free_parameters_bound_active():
    """Maximize qdot_max over stiffness and joint damping in region V or VI (a disjunction:
    one branch per region); the sweep is 401 x 401."""
    fixed = {"inertia": 0.8, "phi-max": 0.15, "u-max": 2.5}
    free = {"stiffness": (100.0, 2000.0), "joint-damping": (0.5, 10.0)}
    design = solve(Problem.make(fixed, free, "qdot_max", "maximize", ["region=V,VI"]))
    best, where, steps = brute_force(
        fixed, free, "qdot_max", "maximize", [lambda o: np.isin(o["region"], [5, 6])], n=401
    )
    assert_matches_sweep(design, best, where, steps, "maximize")
    assert design.region in ("V", "VI")
    assert any("bound" in a for a in design.active)


def test_reach_case_r3_region_constraint_minimize_stiffness():
    """Minimize K subject to region=II (r3, b2, R subset of B) and qdot_max >= 3.5."""
    fixed = {"inertia": 0.8, "phi-max": 0.15, "u-max": 2.5, "joint-damping": 8.0}
    free = {"stiffness": (50.0, 2000.0)}
    design = solve(
        Problem.make(fixed, free, "stiffness", "minimize", ["region=II", "qdot_max>=3.5"])
    )
    best, where, steps = brute_force(
        fixed, free, "stiffness", "minimize",
        [lambda o: o["region"] == 2, lambda o: o["qdot_max"] >= 3.5],
    )  # fmt: skip
    if best is None:
        assert not design.feasible
    else:
        assert_matches_sweep(design, best, where, steps, "minimize")


def test_partly_overdamped_box_is_masked():
    fixed = {"inertia": 0.8, "phi-max": 0.15, "u-max": 2.5, "stiffness": 100.0}
    design = solve(Problem.make(fixed, {"joint-damping": (0.0, 40.0)}, "qdot_max", "minimize"))
    best, where, steps = brute_force(
        fixed, {"joint-damping": (0.0, 40.0)}, "qdot_max", "minimize", []
    )
    assert design.feasible and design.normalized["D"] <= 0.999 + 1e-9
    assert_matches_sweep(design, best, where, steps, "minimize")
    assert any("D <= 0.999" in a for a in design.active)


def _time_sweep(fixed, free_name, lo, hi, state, problem, n):
    ks = np.geomspace(lo, hi, n)
    vals = {k: np.full(n, float(v)) for k, v in fixed.items()} | {free_name: ks}
    a, d, omega = physical_to_normalized(
        vals["stiffness"], vals["inertia"], vals["joint-damping"], vals["phi-max"], vals["u-max"]
    )
    u = vals["u-max"]
    v, p = state[0] / u, omega * state[1] / u
    solver = batched_brake if problem == "brake" else batched_reach
    t = np.array(
        [float(solver(np.array([v[i]]), np.array([p[i]]), a[i], d[i]).t_f[0]) for i in range(n)]
    )
    return ks, t / omega, a, d, v, p


@pytest.mark.parametrize("problem", ["brake", "reach"])
def test_min_time_objective_against_sweep_and_lp(problem):
    """Minimize the braking (reaching) time of a state over the stiffness: the optimum beats a
    241-point sweep of the package's solver and agrees with the exact-ZOH LP minimum time
    (HiGHS) at the optimum, within the LP's discretization."""
    fixed = {"inertia": 0.8, "phi-max": 0.15, "u-max": 2.5, "joint-damping": 5.0}
    state = (2.0, 0.05)
    name = f"{problem}_time"
    design = solve(Problem.make(fixed, {"stiffness": (100.0, 2000.0)}, name, "minimize",
                                state=state, starts=3))  # fmt: skip
    ks, t, a, d, v, p = _time_sweep(fixed, "stiffness", 100.0, 2000.0, state, problem, 241)
    i = int(np.nanargmin(t))
    best = float(t[i])
    steps = {"stiffness": math.log(20.0) / 240}
    assert_matches_sweep(design, best, {"stiffness": ks[i]}, steps, "minimize", rtol=1e-9)
    a_o, d_o = design.normalized["sqrt_esl"], design.normalized["D"]
    k = design.optimum["stiffness"]
    omega = math.sqrt(k / 0.8)
    x = np.array([state[0] / 2.5, omega * state[1] / 2.5])
    dt = 0.01
    ref_fn = lp.min_time_brake if problem == "brake" else lp.min_time_reach
    ref = ref_fn(x, a_o, d_o, dt, 60.0)
    tau = design.objective["value"] * omega
    assert ref - 0.01 * ref - 2 * dt <= tau <= ref + 1e-6, (tau, ref)


def test_worst_brake_time_objective_against_sweep():
    """Minimize worst_brake_time over the stiffness (R subset of B implied): the optimum beats
    a sweep whose worst case is the max over 256 points of R's exact boundary."""
    fixed = {"inertia": 0.8, "phi-max": 0.15, "u-max": 2.5, "joint-damping": 5.0}
    design = solve(Problem.make(fixed, {"stiffness": (100.0, 2000.0)}, "worst_brake_time",
                                "minimize", starts=3))  # fmt: skip
    ks = np.geomspace(100.0, 2000.0, 61)
    best, where = math.inf, None
    for k in ks:
        a, d, omega = physical_to_normalized(k, 0.8, 5.0, 0.15, 2.5)
        r = np.asarray(reachable_right(a, d, 128))
        t = np.asarray(batched_brake(r[:, 0], r[:, 1], a, d).t_f)
        w = float(t.max()) / omega
        if w < best:
            best, where = w, k
    assert design.feasible
    assert design.objective["value"] <= best * (1 + 1e-6)
    assert abs(math.log(design.optimum["stiffness"] / where)) <= 1.5 * math.log(20.0) / 60


def _brute_force_front(fixed, free, bounds, n=41, m=128):
    """Best qdot_max on an n x n grid (log K, linear D_J) with R subset of B (exact labels)
    and worst brake time <= c for each c in `bounds`; the worst brake time of a joint is the
    max of the package's time-optimal solver over m points of R's exact boundary
    (`reachable_right`); D > 0.999 is outside the supported range. Shares no code with
    reachset.design. Points are visited in order of
    decreasing qdot_max, so each joint's worst time is computed only while needed."""
    (k_lo, k_hi), (d_lo, d_hi) = free["stiffness"], free["joint-damping"]
    kk, dd = np.meshgrid(np.geomspace(k_lo, k_hi, n), np.linspace(d_lo, d_hi, n), indexing="ij")
    kk, dd = kk.ravel(), dd.ravel()
    m_, phi, u = fixed["inertia"], fixed["phi-max"], fixed["u-max"]
    a, d, omega = physical_to_normalized(kk, m_, dd, phi, u)
    admissible = d <= 0.999  # the supported range (near-critical and overdamped masked)
    d = np.where(admissible, d, 0.5)
    _, _, subset, _ = (np.asarray(x) for x in jax.vmap(regions.label)(a, d))
    q = u * np.asarray(rs.eps_max(a, d))
    order = [i for i in np.argsort(-q) if subset[i] and admissible[i]]
    worst = {}

    def worst_of(i):
        if i not in worst:
            r = np.asarray(reachable_right(a[i], d[i], m))
            t = np.asarray(batched_brake(r[:, 0], r[:, 1], a[i], d[i]).t_f)
            worst[i] = float(t.max()) / omega[i]
        return worst[i]

    out = []
    for c in bounds:
        i = next((i for i in order if worst_of(i) <= c), None)
        out.append(None if i is None else (q[i], kk[i], dd[i], worst_of(i)))
    steps = (math.log(k_hi / k_lo) / (n - 1), (d_hi - d_lo) / (n - 1))
    return out, steps


def test_pareto_front_against_brute_force(tmp_path):
    """The Pareto front of figures/fig_pareto.py (max qdot_max s.t. R subset of B and
    worst_brake_time <= c, over K and D_J) at three bounds: each point equals or beats the best
    point of a 41 x 41 brute-force sweep and lies within 1.5 of its cells; its worst brake
    time, recomputed on 512 exact boundary points, meets the bound."""
    from figures import fig_pareto

    ds = fig_pareto.compute(tmp_path / "p.nc", fractions=(1.0, 0.9, 0.8))
    bounds = ds["bound"].values
    ref, (dk, dd) = _brute_force_front(fig_pareto.FIXED, fig_pareto.FREE, bounds)
    qs = ds["qdot_max"].values
    assert np.all(np.diff(qs) < 0)  # a tighter bound costs speed
    for j, c in enumerate(bounds):
        assert ref[j] is not None
        q_ref, k_ref, dj_ref, _ = ref[j]
        k, dj = float(ds["stiffness"][j]), float(ds["joint_damping"][j])
        assert qs[j] >= q_ref * (1 - 1e-9), (c, qs[j], q_ref)
        assert abs(math.log(k / k_ref)) <= 1.5 * dk, (c, k, k_ref)
        assert abs(dj - dj_ref) <= 1.5 * dd, (c, dj, dj_ref)
        a, d, omega = physical_to_normalized(k, 0.8, dj, 0.15, 2.5)
        r = np.asarray(reachable_right(a, d, 512))
        w = float(np.asarray(batched_brake(r[:, 0], r[:, 1], a, d).t_f).max()) / omega
        # worst_brake_time is the largest of 2 x 32 samples of R's boundary (its error is second
        # order in the pass-2 spacing, `quantities.worst_brake_time`): 512 exact points find a
        # maximum up to ~1e-6 relative above it (1.3e-6 measured at the loose bound)
        assert w <= c * (1 + 1e-5), (c, w)
        assert w == pytest.approx(float(ds["worst_brake_time"][j]), rel=1e-4)


# A state exactly on Lambda where the unconstrained path touches the limit at (1, -A) (so on
# R's boundary, in reaching form): the optimal arc list (+1, +1 through the touch, -1) has 3
# unknowns and 4 equations, and the IFT does not apply (an audit found SLSQP stopped there on a
# NaN gradient). K = 23.9, M = 0.047, u_max = 0.86, D_J = 0.240383, phi_max = 0.0538889, state
# (1.3, 0.05), normalized.
KINK = (1.5116279069767442, 1.3110570028687032, 1.4130290491809359, 0.11340348385525802)


def test_min_time_derivative_at_a_kink_lies_between_its_one_sided_slopes():
    """Where the switching-time system is not square the derivative is the solver's central
    difference: finite in every input, and in D (whose neighbours on both sides are inside R)
    between the one-sided secants of the solver over 1e-4."""
    v, p, a, d = KINK
    kinds, durations = (np.asarray(x) for x in implicit._solve_brake(v, -p, a, -d).arcs)
    unknowns, equations = implicit.structure_counts(kinds, durations, v, -p, a, -d)
    assert int(unknowns) != int(equations)  # the case this test is about
    g = np.asarray(jax.grad(implicit.reach_time, argnums=(0, 1, 2, 3))(v, p, a, d))
    assert np.all(np.isfinite(g))
    t0, h = float(implicit.reach_time(v, p, a, d)), 1e-4 * d
    up = (float(implicit.reach_time(v, p, a, d + h)) - t0) / h
    down = (t0 - float(implicit.reach_time(v, p, a, d - h))) / h
    lo, hi = sorted([up, down])
    assert lo - 1e-3 * abs(lo) <= g[3] <= hi + 1e-3 * abs(hi), (g, up, down)


def test_reach_time_optimum_on_the_boundary_of_r_against_brute_force():
    """The audit's problem: minimize the reaching time of (1.3 rad/s, 0.05 rad) over D_J and
    phi_max with qdot_max <= 1.9. The optimum lies where the qdot_max bound meets R's boundary
    (through the state), beyond which the time is +inf: the design must find it (the implied
    'state in R' margin is active), beat the best admissible point of a 41 x 41 sweep of the
    solver and `reachset.eps_max`, and agree with the exact-ZOH LP minimum time (HiGHS)."""
    fixed = {"stiffness": 23.9, "inertia": 0.047, "u-max": 0.86}
    free = {"joint-damping": (0.05, 1.2), "phi-max": (0.04, 0.3)}
    state = (1.3, 0.05)
    design = solve(Problem.make(fixed, free, "reach_time", "minimize",
                                require=["qdot_max<=1.9"], state=state))  # fmt: skip
    assert design.feasible
    assert "qdot_max<=1.9" in design.active
    assert any(a.startswith("state in R") for a in design.active)
    dj, phi = np.meshgrid(np.geomspace(0.05, 1.2, 41), np.geomspace(0.04, 0.3, 41))
    a, d, omega = physical_to_normalized(23.9, 0.047, dj.ravel(), phi.ravel(), 0.86)
    ok = 0.86 * np.asarray(rs.eps_max(a, d)) <= 1.9
    v, p = state[0] / 0.86, omega * state[1] / 0.86
    t = np.full(a.size, np.inf)
    for i in np.flatnonzero(ok):
        t[i] = float(batched_reach(np.array([v]), np.array([p]), a[i], d[i]).t_f[0]) / omega
    best = float(np.min(t))
    assert math.isfinite(best)
    assert design.objective["value"] <= best * (1 + 1e-9), (design.objective, best)
    a_o, d_o = design.normalized["sqrt_esl"], design.normalized["D"]
    x = np.array([v, p])
    dt = 0.005
    ref = lp.min_time_reach(x, a_o, d_o, dt, 10.0)
    tau = design.objective["value"] * omega
    assert ref - 0.01 * ref - 2 * dt <= tau <= ref + 1e-6, (tau, ref)
