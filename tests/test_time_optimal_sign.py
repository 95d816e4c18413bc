"""The solver's kernels for one sign of delta (`sign`, static) and the per-joint tails.

* The ways on from the two tangent points of p = -A (`candidates._tangent_tails`): for
  delta >= 0 the unconstrained optimum from each point, for delta < 0 the root problems. Each
  finite tail, integrated by scipy (DOP853) from its point with its arc list, must end at the
  origin within the limit; for delta >= 0 it must be no slower than the root problems'
  (`_tangent_roots`, valid at any delta), which it replaces.
* `first_window` with the static sign holds only that problem's candidates: it must give what
  the kernel for either sign (branches on delta) gives.
* The tangent points' unconstrained optima join the states' batch under vmap
  (`candidates._with_tangents_batched`): the same results as one state at a time.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from reachset import time_optimal
from reachset.near_origin import near_origin_brake
from reachset.time_optimal import candidates
from reachset.time_optimal.candidates import MAX_J, MAX_K
from tests.reference import ode
from tests.tiers import slow

# sqrt_esl from 0.01 to 50, D from 0 to 0.97, and negative (reaching) dampings
JOINTS = [(0.01, 0.0), (0.05, 0.9), (0.43, 0.21), (1.3, 0.0), (2.0, 0.7), (5.0, 0.97), (50.0, 0.3)]
JOINTS += [(a, -d) for a, d in JOINTS if d > 0.0] + [(1.0, -0.02), (0.8, -0.6), (2.5, -0.1)]
N_LEN = candidates._tail_len(MAX_J, MAX_K)


@functools.cache
def _tails(sign):
    return jax.jit(lambda a, d: candidates._tangent_tails(a, d, MAX_J, N_LEN, sign))


@functools.cache
def _rooted_tails():
    def tails(a, d):
        _, h, _ = candidates._consts(d)
        touch, end = candidates._tangent_roots(a, d, MAX_J)
        arcs = functools.partial(candidates._bang_bang_arcs, n_j=MAX_J, n_len=N_LEN, h=h)
        return arcs(*touch), arcs(*end)

    return jax.jit(tails)


def _follow(x, kinds, durations, a, d):
    """The end of the arc list from x (scipy), and the largest |p| / a on the way."""
    peak = abs(x[1]) / a
    for s, t in zip(kinds, durations, strict=True):
        if t <= 0.0:
            continue
        assert s in (1.0, -1.0), "a tail has bang-bang arcs only"
        ts = np.linspace(0.0, t, 200)
        arc = solve_ivp(
            ode.rhs(d, s), (0.0, t), x, method="DOP853", rtol=1e-12, atol=1e-13, t_eval=ts
        )
        peak = max(peak, np.abs(arc.y[1]).max() / a)
        x = arc.y[:, -1]
    return x, peak


@pytest.mark.parametrize("a,d", JOINTS)
def test_tangent_tails_reach_the_origin_within_the_limit(a, d):
    sign = time_optimal.damping_sign(d)
    tails = _tails(sign)(a, d)
    points = [np.array([1.0, -a]), np.array([-1.0, -a])]
    for x, (t, arcs) in zip(points, tails, strict=True):
        if not np.isfinite(t):
            continue
        kinds, durations = np.asarray(arcs.kind), np.asarray(arcs.duration)
        np.testing.assert_allclose(durations.sum(), float(t), rtol=1e-12)
        end, peak = _follow(x, kinds, durations, a, d)
        assert np.hypot(*end) < 1e-7 * (1.0 + a), (x, end)
        assert peak <= 1.0 + 1e-7, (x, peak)
    if sign > 0:  # no slower than the root problems' tails it replaces
        for (t, _), (t_root, _) in zip(tails, _rooted_tails()(a, d), strict=True):
            assert float(t) <= float(t_root) * (1.0 + 1e-9) + 1e-9


def test_tangent_tails_exist_of_both_kinds():
    """The test above checks something: tails from both points for braking (where they were
    not found by the root problems: a first arc of +1 from the ride's end, admissible), and from
    (1, -A) for reaching."""
    found = {
        (a, d): [np.isfinite(float(t)) for t, _ in _tails(time_optimal.damping_sign(d))(a, d)]
        for a, d in JOINTS
    }
    assert found[(1.3, 0.0)] == found[(50.0, 0.3)] == [True, True]
    assert found[(2.0, 0.7)] == [False, True]
    assert found[(1.0, -0.02)][0] and found[(0.8, -0.6)][0] and found[(2.5, -0.1)][0]


def _states(a, d, n, seed):
    """States around the set the kernel solves: B for d >= 0, R mirrored (p -> -p) else."""
    from reachset.sets import brakable_boundary, reachable_boundary

    if d >= 0:
        poly = np.asarray(brakable_boundary(a, d, 1024))
    else:
        poly = np.asarray(reachable_boundary(a, -d, 1024)) * np.array([1.0, -1.0])
    lo, hi = poly.min(0), poly.max(0)
    rng = np.random.default_rng(seed)
    return (lo + hi) / 2 + (hi - lo) / 2 * rng.uniform(-1.2, 1.2, size=(n, 2))


@functools.cache
def _kernel(sign):
    fn = time_optimal.first_window if sign is None else time_optimal.FIRST_WINDOW[sign]
    return jax.jit(
        jax.vmap(fn, in_axes=(0, 0, None, None)), compiler_options=time_optimal.FAST_COMPILE
    )


@slow  # three programs of the solver (~15 s each, cold); the traced window driver's slow test
@pytest.mark.parametrize("a,d", JOINTS)  # compares the two kinds of kernel as well
def test_static_sign_kernel_equals_the_kernel_for_either_sign(a, d):
    x = _states(a, d, 256, seed=int(1000 * a + 100 * abs(d)))
    v, p = jnp.asarray(x[:, 0]), jnp.asarray(x[:, 1])
    got = _kernel(time_optimal.damping_sign(d))(v, p, a, d)
    want = _kernel(None)(v, p, a, d)
    np.testing.assert_array_equal(np.asarray(got.feasible), np.asarray(want.feasible))
    ok = np.asarray(want.feasible)
    assert ok.any()
    np.testing.assert_allclose(np.asarray(got.t_f)[ok], np.asarray(want.t_f)[ok], rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(got.family), np.asarray(want.family))


def test_sign_is_checked_and_follows_the_traced_branches():
    assert time_optimal.damping_sign(0.0) == time_optimal.damping_sign(-0.0) == 1
    assert time_optimal.damping_sign(-1e-300) == -1
    with pytest.raises(ValueError, match="sign"):
        time_optimal.brake_time_optimal(0.1, 0.1, 1.0, 0.2, sign=0)


def _optima_one_by_one(x, a, d):
    near = near_origin_brake(x[0], x[1], d)
    return candidates._with_tangents_batched(x, near, a, d)


@functools.cache
def _optima_kernels():
    one = jax.jit(_optima_one_by_one)
    states = jax.jit(jax.vmap(_optima_one_by_one, in_axes=(0, None, None)))
    joints = jax.jit(jax.vmap(_optima_one_by_one))
    return one, states, joints


def test_tangent_points_join_the_batch_with_the_same_results():
    """The unconstrained optima of the states and of the tangent points
    (`candidates._with_tangents_batched`): under vmap over the states of one joint (the tangent
    points join the batch once: their optima come out unbatched) and under vmap over joints as
    well (every element on its own), equal to one state at a time (bit for bit for one joint)."""
    one, states, joints = _optima_kernels()
    rng = np.random.default_rng(7)
    for a, d in ((0.43, 0.21), (0.05, 0.9), (5.0, 0.0)):
        x = rng.uniform(-1.0, 1.0, (6, 2)) * np.array([2.0, a])
        x[0] = [1e-4, -2e-5]  # a near-origin path
        (t_s, bb_s), (t_tan, bb_tan) = states(x, a, d)
        assert t_tan.shape == (len(x), 2)  # vmap broadcasts the per-joint outputs
        for i in range(len(x)):
            (t1, bb1), (t1_tan, bb1_tan) = one(x[i], a, d)
            assert float(t_s[i]) == float(t1) and float(bb_s.tau1[i]) == float(bb1.tau1)
            np.testing.assert_array_equal(t_tan[i], t1_tan)
            np.testing.assert_array_equal(bb_tan.tau_final[i], bb1_tan.tau_final)
        assert np.isfinite(t_s[0])
    joint_a = np.array([0.43, 0.05, 5.0, 1.3])
    joint_d = np.array([0.21, 0.9, 0.0, 0.5])
    x = rng.uniform(-1.0, 1.0, (4, 2)) * np.stack([np.full(4, 2.0), joint_a], axis=1)
    (t_s, _), (t_tan, _) = joints(x, joint_a, joint_d)
    assert t_tan.shape == (4, 2)
    for i in range(4):  # per-element joint constants: vectorized arithmetic, to an ulp or so
        (t1, _), (t1_tan, _) = one(x[i], joint_a[i], joint_d[i])
        np.testing.assert_allclose(t_s[i], t1, rtol=1e-14)
        np.testing.assert_allclose(t_tan[i], t1_tan, rtol=1e-14)
