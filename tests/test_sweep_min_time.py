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
