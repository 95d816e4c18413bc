"""The window driver's early-out (`reachset.time_optimal.outside_slab`): a state with |p| beyond
the deflection limit (the solver's tolerance and a margin) is infeasible in every half-period
window, so `widen_batch` does not re-solve it. Checked against the solver itself, window by
window (the first and every later one, at the edges of the supported joints), and the driver
against the previous one, which re-solved every state that `needs_window`.

(An LP would add nothing here: |p(0)| > sqrt_esl violates the constraint at t = 0 by
definition; what needs checking is that the solver's tolerance agrees, which this does.)

Slow: the sweep's later-window kernel (`joint_quantities._later_windows_grouped`, shared with
tests/test_sweep_min_time.py and `reachset bench --only mintime`) and the one-joint first window
compile (a minute or two each, cold).
"""

import jax
import numpy as np
import pytest

from reachset.time_optimal import (
    WINDOW_OFFSETS,
    merge_windows,
    needs_window,
    outside_slab,
    widen_batch,
    windows,
)
from sweeps.studies import joint_quantities as jq

# the edges of the supported joints and a few inside (sqrt_esl, D)
JOINTS = [
    (0.01, 0.0),
    (0.01, 0.97),
    (50.0, 0.0),
    (50.0, 0.97),
    (0.77, 0.0),
    (0.93, 0.16),
    (4.7, 0.01),
]


def _limit(a):
    return (a * (1.0 + 1e-9) + 1e-9) * (1.0 + windows.SLAB_MARGIN)


def test_outside_slab_is_beyond_the_solvers_tolerance():
    a = np.array([0.01, 1.0, 50.0])
    lim = a * (1.0 + 1e-9) + 1e-9
    assert not np.any(outside_slab(lim, a)) and not np.any(outside_slab(-lim, a))
    assert not np.any(outside_slab(a, a)) and not np.any(outside_slab(0.0 * a, a))
    assert np.all(outside_slab(np.nextafter(_limit(a), np.inf), a))
    assert np.all(outside_slab(-2.0 * a - 1.0, a))
    assert not outside_slab(np.nan, 1.0) and not outside_slab(1.0, np.nan)


def _outside_states(a):
    """States just beyond the skip threshold and far beyond it, both signs of p, several v."""
    ps = []
    for p in (np.nextafter(_limit(a), np.inf), _limit(a) * (1 + 1e-9), 1.5 * a + 0.01, 10 * a + 1):
        ps += [p, -p]
    vs = [0.0, 0.3, -0.9, 2.5, -7.0]
    return np.array([(v, p) for v in vs for p in ps])


@pytest.mark.slow
def test_states_outside_the_slab_are_infeasible_in_every_window():
    """The solver's first window and each later window (the sweep's kernel, per-state joint
    columns) find no path for any state the driver skips, at every joint, both problems."""
    v, p, a_col, d_col = [], [], [], []
    for a, d in JOINTS:
        xs = _outside_states(a)
        assert np.all(outside_slab(xs[:, 1], a))
        for sign in (1.0, -1.0):  # brake (v, p) with D, reach = brake (v, -p) with -D
            first = windows._first_batch(xs[:, 0], sign * xs[:, 1], a, sign * d)
            assert not np.any(np.asarray(first.feasible)), (a, d, sign)
            v += list(xs[:, 0])
            p += list(sign * xs[:, 1])
            a_col += [a] * len(xs)
            d_col += [sign * d] * len(xs)
    v, p, a_col, d_col = map(np.asarray, (v, p, a_col, d_col))
    for j0 in WINDOW_OFFSETS:
        sol = jq._later_windows_grouped(v, p, a_col, d_col, float(j0))
        assert not np.any(sol.feasible), j0
        assert np.all(np.isinf(sol.t_f)), j0


def _previous_widen_batch(solution, v, p, sqrt_esl, delta, solve):
    """The driver before the early-out: every state that needs a window is re-solved."""
    sol = jax.tree_util.tree_map(np.array, solution)
    for j0 in WINDOW_OFFSETS:
        todo = np.nonzero(np.asarray(needs_window(sol.t_f, j0, delta)))[0]
        if todo.size == 0:
            break
        rows = windows._rows  # a scalar joint stays a scalar
        more = solve(v[todo], p[todo], rows(sqrt_esl, todo), rows(delta, todo), float(j0))
        old = jax.tree_util.tree_map(lambda x, i=todo: x[i], sol)
        merged = merge_windows(old, jax.tree_util.tree_map(np.asarray, more))
        for field, new in zip(
            jax.tree_util.tree_leaves(sol), jax.tree_util.tree_leaves(merged), strict=True
        ):
            field[todo] = np.asarray(new)
    return sol


@pytest.mark.slow
def test_widen_batch_with_the_early_out_equals_the_previous_driver():
    """Bit for bit, on states inside and outside the slab of a deep joint (some need later
    windows, some are outside R) and of an edge joint, reaching and braking in one batch."""
    rng = np.random.default_rng(3)
    v, p, a_col, d_col = [], [], [], []
    for a, d in ((4.7, 0.01), (0.01, 0.97), (50.0, 0.0)):
        xs = np.c_[rng.uniform(-3, 3, 40), rng.uniform(-1.5 * a, 1.5 * a, 40)]
        xs[:4, 1] = [a, -a, _limit(a), -np.nextafter(_limit(a), np.inf)]
        for sign in (1.0, -1.0):
            v += list(xs[:, 0])
            p += list(sign * xs[:, 1])
            a_col += [a] * len(xs)
            d_col += [sign * d] * len(xs)
    v, p, a_col, d_col = map(np.asarray, (v, p, a_col, d_col))
    t_f = np.concatenate(
        [
            np.asarray(windows._first_batch(v[k : k + 1], p[k : k + 1], a_col[k], d_col[k]).t_f)
            for k in range(v.size)
        ]
    )
    t_f = np.where(np.isfinite(t_f), t_f, np.inf)
    first = windows.times_only(
        windows.Solution(
            np.isfinite(t_f), t_f, windows.Arcs(t_f, t_f), np.zeros(t_f.size, np.int32)
        )
    )
    first = jax.tree_util.tree_map(np.asarray, first)
    lanes = {"now": 0, "before": 0}

    def counted(key):
        def solve(*args):
            lanes[key] += args[0].size
            return jq._later_windows_grouped(*args)

        return solve

    got = widen_batch(first, v, p, a_col, d_col, counted("now"))
    want = _previous_widen_batch(first, v, p, a_col, d_col, counted("before"))
    for g, w in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want), strict=True):
        assert np.asarray(g).tobytes() == np.asarray(w).tobytes()
    out = outside_slab(p, a_col)
    assert out.sum() > 20 and (~out).sum() > 20
    assert np.any(got.feasible & (got.t_f > WINDOW_OFFSETS[0] * np.pi / np.sqrt(1 - d_col**2)))
    assert np.any(~got.feasible & ~out)  # infeasible inside the slab: still searched
    assert lanes["now"] < lanes["before"]
