"""Minimum times of `reachset sweep` (the first half-period window traced per block, the later
windows on the host for the states that need them) against `reachset solve`'s solver
(`sweeps.engine.solve_batch.solve`, one call per joint: the joint's parameters shared by the
batch, a separately compiled program), and the chunking changes no bit. The window kernels
themselves are checked against the exact-discretization LP in tests/test_time_optimal.py.

Slow: the sweep's two kernels compile (minutes). The joints are 64 and the states those of the
"deep" set of `reachset bench --only mintime`, so the bench and this test share the programs.
"""

import math

import numpy as np
import pytest
import xarray as xr

from reachset import time_optimal
from sweeps.benchmarks import mintime_bench
from sweeps.engine import solve_batch
from sweeps.engine.runner import run_sweep

# 32 shallow joints (every optimum in the first window) and 32 deep ones (sqrt(e_SL) 3 to 6,
# D <= 0.1: reaching near the limit cycle needs later windows); states in and outside the sets
SQRT_ESL = [round(float(x), 6) for x in np.r_[np.linspace(0.5, 1.0, 32), np.linspace(3.0, 6.0, 32)]]
DAMPING = [round(float(x), 6) for x in np.r_[np.linspace(0.2, 0.6, 32), np.linspace(0.0, 0.1, 32)]]
CONFIG = """
[sweep]
kind = "joint"
chunk_size = {chunk}
[axes]
combine = "zip"
sqrt_esl = {a}
damping = {d}
[quantities]
compute = ["min_time"]
[quantities.min_time]
states = {states}
problem = ["reach", "brake"]
"""


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mt")
    (_, _, (v_max, p_max)) = mintime_bench.JOINT_SETS["deep"]
    states = mintime_bench._states(v_max, p_max, 4)
    out = {}
    for chunk in (64, 24):
        cfg = tmp / f"c{chunk}.toml"
        cfg.write_text(CONFIG.format(chunk=chunk, a=SQRT_ESL, d=DAMPING, states=states))
        run_sweep(str(cfg), str(tmp / f"c{chunk}.nc"), progress=False)
        out[chunk] = xr.load_dataset(tmp / f"c{chunk}.nc")
    return out


@pytest.mark.slow
def test_min_time_equals_the_solver_of_reachset_solve(swept):
    ds = swept[64]
    v, p = ds.state_qdot.values, ds.state_phi.values
    deep = 0
    for problem in ("reach", "brake"):
        got = ds[f"min_time_{problem}"].values
        for i, (a, d) in enumerate(zip(ds.sqrt_esl.values, ds.damping.values, strict=True)):
            sol = solve_batch.solve(problem, v, p, float(a), float(d))
            want = np.where(sol.feasible, sol.t_f, np.nan)
            np.testing.assert_array_equal(np.isnan(got[i]), np.isnan(want))
            np.testing.assert_allclose(got[i], want, rtol=1e-12, atol=1e-12)
            h = math.pi / math.sqrt(1.0 - d * d)
            deep += int(np.sum(want > time_optimal.WINDOW_STEP * h))
        assert np.isfinite(got).sum() > 100 and np.isnan(got).sum() > 100
    assert deep > 0  # some states were searched in later windows


@pytest.mark.slow
def test_min_time_chunking_changes_no_bit(swept):
    for name in ("min_time_reach", "min_time_brake"):
        a, b = swept[64][name].values, swept[24][name].values
        assert a.tobytes() == b.tobytes(), name


def test_joint_slots_cover_every_state_once_one_joint_a_slot():
    from sweeps.studies.joint_quantities import _joint_slots

    a = np.array([1.0, 2.0, 1.0, 1.0, 2.0, 1.0, 1.0, 3.0, 1.0, 1.0])
    d = np.array([0.0, 0.1, 0.0, -0.0, 0.1, 0.0, 0.0, 0.2, 0.0, 0.0])
    lanes, valid = _joint_slots(a, d, 4)
    assert lanes.shape[1] == 4 and valid[:, 0].all()
    assert sorted(lanes[valid].tolist()) == list(range(a.size))
    for row in lanes:  # one joint per slot, by bits (-0.0 apart from 0.0)
        assert len({(a[i], np.signbit(d[i]), d[i]) for i in row}) == 1
    # 6 states of (1, 0.0): two slots; (1, -0.0), (2, 0.1), (3, 0.2): one each
    assert lanes.shape[0] == 5 and valid.sum() == a.size


@pytest.mark.slow
def test_later_windows_grouped_by_joint_equal_the_solvers_windows():
    """The sweep's later windows (states grouped by joint, MIN_TIME_SLOT a slot:
    `_later_windows_grouped`) against the solver of `reachset solve`
    (`solve_batch.later_windows`: one joint per call, shared), window by window, at the edges
    of the supported joints and with 1 to 9 states a joint (slots partly used), reaching and
    braking mixed in one call."""
    from sweeps.studies.joint_quantities import _later_windows_grouped

    rng = np.random.default_rng(5)
    joints = [(0.01, 0.0), (0.01, 0.97), (50.0, 0.0), (50.0, 0.97), (0.93, 0.16), (4.7, 0.01)]
    v, p, a_col, d_col = [], [], [], []
    for k, (a, d) in enumerate(joints):
        for sign, n in ((1.0, 1 + k), (-1.0, 9 - k)):
            v += list(rng.uniform(-2.0, 2.0, n))
            p += list(rng.uniform(-a, a, n))
            a_col += [a] * n
            d_col += [sign * d] * n
    v, p, a_col, d_col = map(np.asarray, (v, p, a_col, d_col))
    order = rng.permutation(v.size)  # the joints interleaved
    v, p, a_col, d_col = v[order], p[order], a_col[order], d_col[order]
    feasible = 0
    for j0 in time_optimal.WINDOW_OFFSETS[:3]:
        got = _later_windows_grouped(v, p, a_col, d_col, float(j0))
        sign = np.signbit(d_col)  # reaching at D = 0: delta = -0.0, apart from braking's 0.0
        for a, d, s in {(x, y, z) for x, y, z in zip(a_col, d_col, sign, strict=True)}:
            at = np.nonzero((a_col == a) & (d_col == d) & (sign == s))[0]
            want = solve_batch.later_windows(v[at], p[at], a, d, float(j0))
            np.testing.assert_array_equal(got.feasible[at], want.feasible)
            ok = want.feasible
            np.testing.assert_allclose(got.t_f[at][ok], want.t_f[ok], rtol=1e-12, atol=1e-12)
            feasible += int(ok.sum())
    assert feasible > 10
