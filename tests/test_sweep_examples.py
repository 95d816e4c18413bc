"""The example configs in sweeps/examples/ run, the design-study figure draws from a sweep, and
minimum times in a sweep equal the solver called per point (with the unit conversion)."""

import math
import tomllib
from pathlib import Path

import jax
import numpy as np
import pytest
import xarray as xr

from reachset import Joint, time_optimal
from sweeps.cli import main
from tests.tiers import slow

EXAMPLES = Path(__file__).resolve().parents[1] / "sweeps" / "examples"


def _run(tmp_path, cfg: Path, name="out.nc"):
    out = tmp_path / name
    assert main(["sweep", str(cfg), "--out", str(out), "--no-progress"]) == 0
    with xr.open_dataset(out) as ds:
        return ds.load()


def test_every_example_parses():
    """Config, study tables and output name of every example (`runner.prepare`: all that is
    checked before a run); the 1-DOF examples write Zarr stores by default."""
    from sweeps.engine import runner

    names = sorted(p.name for p in EXAMPLES.glob("*.toml"))
    assert {"joint_map.toml", "design_study.toml", "min_time.toml"} <= set(names)
    for path in EXAMPLES.glob("*.toml"):
        plan = runner.prepare(path)
        assert plan.grid.n_points == plan.study.size(plan.spec) > 0
        assert plan.fmt == ("netcdf" if plan.table.kind == "braking" else "zarr"), path.name


@slow  # a map from the example config (~6 s)
def test_joint_map_example_runs(tmp_path):
    ds = _run(tmp_path, EXAMPLES / "joint_map.toml")
    assert ds.region.shape == (200, 100) and set(np.unique(ds.region.values)) >= set(range(1, 9))
    assert np.all(ds.brake_area.values > 0) and np.all(np.isfinite(ds.reach_area.values))


@slow  # a design sweep (~8 s)
def test_design_figure_from_a_small_design_sweep(tmp_path):
    """The design-study config with shorter axes, drawn by the figure script."""
    from figures import fig_design_study

    text = (EXAMPLES / "design_study.toml").read_text()
    text = text.replace("n = 61", "n = 9").replace("n = 41", "n = 7")
    cfg = tmp_path / "design.toml"
    cfg.write_text(text)
    ds = _run(tmp_path, cfg, "design.nc")
    assert ds.region.dims == ("stiffness", "inertia", "joint_damping", "phi_max", "u_max")
    k, m, dj = 100.0, 0.2, 5.0
    j = Joint.physical(k, m, 0.01, 1.0, joint_damping=dj)
    at = ds.sel(stiffness=k, inertia=m, joint_damping=dj, phi_max=0.01, u_max=1.0)
    assert float(at.damping) == pytest.approx(float(j.damping), rel=1e-15)
    path = fig_design_study.main(out_dir=str(tmp_path), data=str(tmp_path / "design.nc"))
    assert path.exists() and path.stat().st_size > 10_000


@pytest.mark.slow
def test_min_time_sweep_equals_solver_per_point(tmp_path):
    """A physical sweep of 3 joints and 3 states: t [s] = tau / omega of the solver at the
    normalized state (NaN where infeasible); the solver itself is tested against the LP."""
    text = """
[sweep]
kind = "joint"
chunk_size = 2
[axes]
combine = "zip"
stiffness = [100.0, 400.0, 900.0]
phi_max = [0.05, 0.02, 0.1]
[joint]
inertia = 1.0
damping = 0.2
u_max = 2.0
[quantities]
compute = ["min_time"]
[quantities.min_time]
states = [[1.0, 0.01], [-0.5, 0.0], [30.0, 0.0]]
problem = ["reach", "brake"]
"""
    cfg = tmp_path / "mt.toml"
    cfg.write_text(text)
    ds = _run(tmp_path, cfg)
    doc = tomllib.loads(text)
    states = doc["quantities"]["min_time"]["states"]
    for problem, solve in (
        ("reach", time_optimal.reach_time_optimal),
        ("brake", time_optimal.brake_time_optimal),
    ):
        got = ds[f"min_time_{problem}"].values
        assert got.shape == (3, 3) and np.isnan(got[:, 2]).all()  # 30 rad/s: outside both sets
        assert np.isfinite(got[:, :2]).all()
        solve = jax.jit(solve)
        cells = zip([100.0, 400.0, 900.0], [0.05, 0.02, 0.1], strict=True)
        for i, (k, phi_max) in enumerate(cells):
            j = Joint.physical(k, 1.0, phi_max, 2.0, damping=0.2)
            for s, (qdot, phi) in enumerate(states[:2]):
                v, p = j.to_normalized_state(qdot, phi)
                sol = solve(v, p, j.sqrt_esl, j.damping)
                assert bool(sol.feasible)
                assert got[i, s] == pytest.approx(float(sol.t_f) / math.sqrt(k), rel=1e-9)


@pytest.mark.slow
def test_min_time_example_runs(tmp_path):
    ds = _run(tmp_path, EXAMPLES / "min_time.toml")
    assert ds.min_time_reach.dims == ("damping", "state")
    assert np.isfinite(ds.min_time_brake.values).sum() > 30
