"""Minimum times of `reachset sweep` (the first half-period window traced per block, the later
windows on the host for the states that need them) against the per-point solver: every window
in one traced while loop (`time_optimal.brake_time_optimal_windows`, jitted for one state), a
different driver of the same window kernels (the kernels themselves are checked against the
exact-discretization LP in tests/test_time_optimal.py). And the chunking changes no bit.
Slow: three solver compiles (the sweep's two kernels and the per-point one)."""

import math

import jax
import numpy as np
import pytest
import xarray as xr

from reachset import time_optimal
from sweeps.engine.runner import run_sweep

# shallow joints (every optimum in the first window) and deep ones (sqrt(e_SL) 5, D <= 0.05:
# reaching near the limit cycle needs later windows), states inside and outside the sets
CONFIG = """
[sweep]
kind = "joint"
chunk_size = {chunk}
[axes]
combine = "zip"
sqrt_esl = [0.8, 5.0, 5.0, 2.0, 1.5]
damping = [0.3, 0.05, 0.02, 0.5, 0.0]
[quantities]
compute = ["labels", "min_time"]
[quantities.min_time]
states = [[0.5, 0.0], [1.0, 0.5], [1.5, -0.5], [-0.8, 1.2], [2.5, 0.0], [1.9, 4.5], [-1.2, -4.0]]
problem = ["reach", "brake"]
"""


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mt")
    out = {}
    for chunk in (2, 5):
        cfg = tmp / f"c{chunk}.toml"
        cfg.write_text(CONFIG.format(chunk=chunk))
        run_sweep(str(cfg), str(tmp / f"c{chunk}.nc"), progress=False)
        out[chunk] = xr.load_dataset(tmp / f"c{chunk}.nc")
    return out


@pytest.mark.slow
def test_min_time_equals_the_per_point_window_solver(swept):
    ds = swept[5]
    # one jitted per-point solver for both problems: reaching (v, p) with damping D is braking
    # (v, -p) with -D (what `reach_time_optimal_windows` computes)
    brake = jax.jit(time_optimal.brake_time_optimal_windows)
    per_point = {
        "reach": lambda v, p, a, d: brake(v, -p, a, -d),
        "brake": brake,
    }
    deep = 0
    for problem, solve in per_point.items():
        got = ds[f"min_time_{problem}"].values
        want = np.full_like(got, np.nan)
        for i, (a, d) in enumerate(zip(ds.sqrt_esl.values, ds.damping.values, strict=True)):
            h = math.pi / math.sqrt(1.0 - d * d)
            for s, (v, p) in enumerate(zip(ds.state_qdot.values, ds.state_phi.values, strict=True)):
                sol = solve(v, p, a, d)
                want[i, s] = float(sol.t_f) if bool(sol.feasible) else np.nan
                deep += bool(sol.feasible) and float(sol.t_f) > time_optimal.WINDOW_STEP * h
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        assert np.isfinite(got).sum() > 10 and np.isnan(got).sum() > 3
    assert deep > 0  # some states were solved in later windows


@pytest.mark.slow
def test_min_time_chunking_changes_no_bit(swept):
    for name in ("min_time_reach", "min_time_brake"):
        a, b = swept[2][name].values, swept[5][name].values
        assert a.tobytes() == b.tobytes(), name
