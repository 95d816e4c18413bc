"""The braking study (sweeps.studies.braking) and its damping-injection baseline (nbody.damping).

Baseline: the law's command equals -2 zeta omega_i phi_i within the limits and is clipped
beyond; on the linear constant-M plant of tests/test_nbody_linear.py (exact ZOH) it never adds
energy (the passivity argument of nbody.damping, sampled at 1 kHz) and brings the coupled 2-DOF
to 1 % of its initial state.

Study: a tiny study (2 cells x 3 scenarios, blocks of 4, 0.25 s horizon, two controllers) is
computed once per module; the same seed gives identical arrays, any chunking gives identical
arrays, another seed gives others, the gap is braking time / LP bound, and `reachset sweep` runs
it end to end (dims, coordinates, provenance, figure). Bad braking configs exit 2 naming the key.
"""

import itertools
import math

import jax.numpy as jnp
import numpy as np
import pytest

from nbody import brake_command, damping
from nbody.controller_limited import LIMITED
from sweeps.cli import main
from sweeps.studies import braking as bs
from tests.test_nbody_linear import DT, plant, simulate, two_dof
from tests.test_sweep_metadata import check_cf
from tests.tiers import slow

# --- the baseline ------------------------------------------------------------------------------


def test_damping_injection_command_is_the_law_and_clipped():
    M = jnp.diag(jnp.array([2.0, 0.5]))
    k = jnp.array([200.0, 200.0])
    u_max = jnp.array([1.0, 1.0])
    omega = jnp.sqrt(k / jnp.diagonal(M))
    zeta = float(damping.tuned_zeta(200.0))
    phi = jnp.array([1e-4, -2e-4])
    cmd, _ = brake_command(
        "damping-injection", None, M, jnp.zeros(2), phi, k, jnp.zeros(2), u_max, DT
    )
    np.testing.assert_allclose(cmd.u, -2.0 * zeta * omega * phi, rtol=1e-12)
    big, _ = brake_command(
        "damping-injection",
        None,
        M,
        jnp.zeros(2),
        jnp.array([0.5, -0.5]),
        k,
        jnp.zeros(2),
        u_max,
        DT,
    )
    np.testing.assert_array_equal(big.u, [-1.0, 1.0])
    assert float(big.ratio) == 1.0 and float(big.excess) <= 0.0


def test_tuned_zeta_table_and_gain_cap():
    for k, z in damping.TUNED_ZETA:
        assert float(damping.tuned_zeta(k)) == pytest.approx(z)
    lo, hi = damping.TUNED_ZETA[0], damping.TUNED_ZETA[-1]
    assert float(damping.tuned_zeta(lo[0] / 10)) == pytest.approx(lo[1])
    assert float(damping.tuned_zeta(hi[0] * 10)) == pytest.approx(hi[1])
    # a stiff, light joint: 2 zeta omega dt would exceed 1/2, the cap of the sampled loop
    M, phi = jnp.eye(1) * 1e-3, jnp.array([1e-6])
    u = damping.damping_injection(M, phi, jnp.array([400.0]), jnp.array([10.0]), DT, 0.6)
    np.testing.assert_allclose(u, -0.5 / DT * phi)


def test_damping_injection_brakes_the_linear_two_dof_without_adding_energy():
    M, K, u_max, x0 = two_dof()
    n = 2
    xs, _, ratios = simulate("damping-injection", M, K, u_max, x0, 1500)
    assert ratios.max() <= 1.0
    energy = 0.5 * np.einsum("ti,ij,tj->t", xs[:, :n], M, xs[:, :n]) + 0.5 * np.einsum(
        "ti,ij,tj->t", xs[:, n:], K, xs[:, n:]
    )
    assert np.all(np.diff(energy) <= 1e-12 * energy[0])
    assert np.abs(xs[-1]).max() < 0.01 * np.abs(x0).max()


def test_damping_injection_is_a_passive_continuous_law():
    """dE/dt = (K phi) . u <= 0 for the clipped command, at random states (no simulation)."""
    rng = np.random.default_rng(5)
    M, K, u_max, _ = two_dof()
    for _ in range(50):
        phi = rng.normal(size=2) * 0.05
        cmd, _ = brake_command(
            "damping-injection",
            None,
            jnp.asarray(M),
            jnp.zeros(2),
            jnp.asarray(phi),
            jnp.asarray(np.diag(K)),
            jnp.zeros(2),
            jnp.asarray(u_max),
            DT,
        )
        assert float((K @ phi) @ np.asarray(cmd.u)) <= 0.0


def test_zoh_plant_of_the_baseline_test_is_the_lp_plant():
    from nbody import lp_bound

    M, K, _, _ = two_dof()
    Ad, Bd = plant(M, K)
    Ad2, Bd2 = lp_bound.plant(M, np.diag(K), np.zeros(2), DT)
    np.testing.assert_allclose(Ad, Ad2, atol=1e-13)
    np.testing.assert_allclose(Bd, Bd2, atol=1e-13)


# --- the study ---------------------------------------------------------------------------------

TINY = """
[sweep]
kind = "braking"
seed = 11
chunk_size = 4

[axes]
stiffness = [100.0, 400.0]
velocity_limit_scale = 1.0

[scenarios]
per_cell = 3
block = 4
activation_time = 0.1
horizon = 0.25
push = { min = 1.0, max = 3.0 }

[study]
controllers = ["decoupled", "damping-injection"]
lp_threads = 2
lp_rest_every = 4
"""


def _spec(text=TINY):
    import tomllib

    return bs.BrakingStudy().parse(tomllib.loads(text))


@pytest.fixture(scope="module")
def tiny():
    study = bs.BrakingStudy()
    spec = _spec()
    return study, spec, study.compute(spec, 0, study.size(spec))


def _equal(a: dict, b: dict):
    assert a.keys() == b.keys()
    for name, value in a.items():
        np.testing.assert_array_equal(value, b[name], err_msg=name)


@slow  # the study kernels of two controllers (~1.5 min cold)
def test_same_seed_gives_identical_arrays(tiny):
    study, spec, out = tiny
    _equal(out, study.compute(spec, 0, study.size(spec)))


@slow  # the tiny study: MJX kernels of two controllers (~1.5 min cold)
def test_chunking_does_not_change_a_bit(tiny):
    study, spec, out = tiny
    cuts = [0, 1, 5, 6]  # misaligned with the blocks of 4 on purpose
    parts = [study.compute(spec, a, b) for a, b in itertools.pairwise(cuts)]
    _equal(out, {n: np.concatenate([p[n] for p in parts]) for n in out})


@slow  # the tiny study: MJX kernels of two controllers (~1.5 min cold)
def test_another_seed_gives_other_scenarios(tiny):
    _, spec, out = tiny
    other = spec._replace(seed=12)
    assert not np.array_equal(bs.scenario_arrays(other, np.arange(6))["q0"], out["q0"])


@slow  # the tiny study: MJX kernels of two controllers (~1.5 min cold)
def test_statuses_of_a_calm_study(tiny):
    study, spec, out = tiny
    from nbody.braking_metrics import status_counts

    assert out["status"].dtype == np.int8 and out["status"].shape == out["braking_time"].shape
    counts = status_counts(out["status"])
    assert sum(counts.values()) == out["status"].size and counts["diverged"] == 0
    np.testing.assert_array_equal(out["status"] == 0, np.isfinite(out["braking_time"]))


@slow  # the tiny study: MJX kernels of two controllers (~1.5 min cold)
def test_diverged_scenarios_are_never_braked(tiny):
    """Pushes below the refusal bound that blow the arm up (the tiny study's shape, so its
    executables are reused): such runs are diverged with NaN braking time and gap, never
    braked; the status counts sum to the runs; the LP is skipped where the state at activation
    is not finite. The reference: the recorded state at activation and the run's peaks."""
    from nbody import lwr4
    from nbody.braking_metrics import DIVERGED, status_counts

    study, spec, _ = tiny
    wild = _spec(
        TINY.replace("push = { min = 1.0, max = 3.0 }", "push = { min = 150.0, max = 150.0 }")
    )
    out = study.compute(wild, 0, study.size(wild))
    counts = status_counts(out["status"])
    assert sum(counts.values()) == out["status"].size and counts["diverged"] >= 1
    diverged = out["status"] == DIVERGED
    assert np.all(np.isnan(out["braking_time"][diverged]))
    assert np.all(np.isnan(out["gap"][diverged]))
    assert not np.any(diverged & np.isfinite(out["braking_time"]))
    # a state beyond the range before activation is diverged for every controller
    left = (
        (out["qdot_peak"] > lwr4.QDOT_MAX)
        | (out["phi_peak"] > lwr4.PHI_MAX)
        | ~np.isfinite(out["qdot_peak"])
        | ~np.isfinite(out["phi_peak"])
    )
    assert np.all(diverged[left])
    bad_state = ~np.isfinite(out["q_activation"]).all(axis=1)
    assert np.all(np.isnan(out["lp_bound"][bad_state]))
    # past the range before activation, finite or not: no state to bound, no bound at all
    for name in ("lp_bound", "decoupled_optimum", "lp_rest"):
        assert np.all(np.isnan(out[name][left])), name


@slow  # the tiny study: MJX kernels of two controllers (~1.5 min cold)
def test_results_are_consistent(tiny):
    study, spec, out = tiny
    n = study.size(spec)
    assert out["braking_time"].shape == (n, 2) and out["q0"].shape == (n, 7)
    bound = out["lp_bound"][:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        want = np.where(np.isfinite(bound), out["braking_time"] / bound, np.nan)
    np.testing.assert_array_equal(out["gap"], want)
    assert np.all(out["lp_bound"] > 0) and np.all(out["lp_solves"] >= 1)
    assert np.all(out["max_motor_velocity_ratio"] <= 1.0)
    assert np.all(out["max_command_excess"] <= 1e-9)
    # the stored scenario is the drawn one, and the cells follow the product of the axes
    q0, push = bs.draw(spec.seed, 4, spec.push_min, spec.push_max)
    np.testing.assert_array_equal(out["q0"][4], q0)
    np.testing.assert_array_equal(out["push"][4], push)
    assert 1.0 <= np.linalg.norm(push) <= 3.0
    ax = bs._axis_values(spec, np.arange(n))
    np.testing.assert_array_equal(ax["stiffness"], [100.0] * 3 + [400.0] * 3)


@slow  # the tiny study: MJX kernels of two controllers (~1.5 min cold)
def test_sweep_cli_end_to_end_and_figure(tiny, tmp_path, capsys):
    import xarray as xr

    from figures import fig_braking_study

    out = tiny[2]
    cfg = tmp_path / "b.toml"
    cfg.write_text(TINY)
    nc = tmp_path / "b.nc"
    assert main(["sweep", str(cfg), "--out", str(nc), "--no-progress"]) == 0
    with xr.open_dataset(nc) as ds:
        assert ds.braking_time.dims == (
            "stiffness",
            "velocity_limit_scale",
            "replicate",
            "controller",
        )
        assert list(ds.controller.values) == ["decoupled", "damping-injection"]
        np.testing.assert_array_equal(ds.braking_time.values.reshape(6, 2), out["braking_time"])
        np.testing.assert_array_equal(ds.lp_bound.values.ravel(), out["lp_bound"])
        assert ds.attrs["study"] == "braking" and ds.attrs["seed"] == 11
        assert "reachset sweep" in ds.attrs["command_line"]
        check_cf(ds)  # every variable and coordinate of the written file (q0, push, ... had none)
    path = fig_braking_study.main(out_dir=str(tmp_path), data=str(nc))
    assert path.name == "fig_braking_study.png" and path.read_bytes().startswith(b"\x89PNG")


@slow  # the tiny study's shape: its executables
def test_sweep_with_diverged_runs_exits_3_with_one_line(tiny, tmp_path, capsys):
    cfg = tmp_path / "wild.toml"
    cfg.write_text(
        TINY.replace("push = { min = 1.0, max = 3.0 }", "push = { min = 150.0, max = 150.0 }")
    )
    capsys.readouterr()
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "w.nc"), "--no-progress"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        len(err) == 1 and err[0].startswith("reachset: error: runs diverged") and "of 6" in err[0]
    )
    assert (tmp_path / "w.nc").exists()


GOOD = TINY.replace("chunk_size = 4", 'chunk_size = 4\nout = "x.nc"')

BAD = [
    (
        "velocity_limit_scale = 1.0",
        "velocity_limit_scale = 1.0\nphi_max = 2.0",
        "axes.phi_max: must be in (0, 1.571] rad",
    ),
    ("velocity_limit_scale = 1.0", "velocity_limit_scale = 1.0\nphi_max = 0.0", "axes.phi_max"),
    ("per_cell = 3", "per_cell = 0", "scenarios.per_cell: must be from 1"),
    ("per_cell = 3", "per_cells = 3", "scenarios.per_cells: unknown key"),
    ("horizon = 0.25", "horizon = 0.2505", "scenarios.horizon: must be a whole number of 1 ms"),
    ("horizon = 0.25", "horizon = -1.0", "scenarios.horizon: must be > 0"),
    (
        "activation_time = 0.1",
        "activation_time = 0.06",
        "scenarios.activation_time: must be at least the push's end",
    ),
    (
        "activation_time = 0.1",
        "activation_time = 0.1\npush_duration = 0.0155",  # 15.5 steps: 1.03 x the push
        "scenarios.push_duration: must be a whole number of 1 ms",
    ),
    (
        "activation_time = 0.1",
        "activation_time = 0.1\npush_start = 0.0305",
        "scenarios.push_start: must be a whole number of 1 ms",
    ),
    (
        "push = { min = 1.0, max = 3.0 }",
        "push = { min = 3.0, max = 1.0 }",
        "scenarios.push.max: must be >= push.min",
    ),
    (
        "push = { min = 1.0, max = 3.0 }",
        "push = { min = 1.0, top = 3.0 }",
        "scenarios.push.top: unknown key",
    ),
    ("push = { min = 1.0, max = 3.0 }", "push = 0.0", "scenarios.push: the push must not be 0"),
    (
        "push = { min = 1.0, max = 3.0 }",
        "push = { min = 1000.0, max = 1000.0 }",
        "scenarios.push: min = 1000 N s is certain to leave the model's valid range",
    ),
    ("block = 4", "push_duration = 0.0001\nblock = 4", "scenarios.push_duration: must be at least"),
    (
        "velocity_limit_scale = 1.0",
        "velocity_limit_scale = 1.0\njoint_damping = 1.0",
        "axes.joint_damping: 1 Nms/rad at stiffness 400",
    ),
    ("block = 4", "block = 4.5", "scenarios.block: must be an integer"),
    ('"damping-injection"]', '"pid"]', "study.controllers[1]: unknown controller"),
    (
        '["decoupled", "damping-injection"]',
        '["decoupled", "decoupled"]',
        "study.controllers: lists a controller twice",
    ),
    ("lp_threads = 2", 'lp_threads = "2"', "study.lp_threads: must be an integer"),
    ("lp_threads = 2", "lp_bound = 1", "study.lp_bound: must be a boolean"),
    ("[100.0, 400.0]", "[100.0, 1000.0]", "axes.stiffness: the arm's fastest mode"),
    ("[100.0, 400.0]", "[400.0, 100.0]", "axes.stiffness: values of a product axis"),
    (
        "velocity_limit_scale = 1.0",
        "velocity_limit_scale = -1.0",
        "axes.velocity_limit_scale: must be > 0",
    ),
    ("velocity_limit_scale = 1.0", "inertia = 1.0", "axes.inertia: unknown key"),
    ("[study]", "[joint]\n[study]", "joint: unknown key"),
]


@pytest.mark.parametrize("old, new, expected", BAD)
def test_bad_braking_config_exits_2_naming_the_key(tmp_path, capsys, old, new, expected):
    assert old in GOOD
    cfg = tmp_path / "c.toml"
    cfg.write_text(GOOD.replace(old, new, 1))
    rc = main(["sweep", str(cfg), "--out", str(tmp_path / "o.nc"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"config: {expected}" in err, err
    assert not (tmp_path / "o.nc").exists()


def test_example_config_parses_and_has_1000_scenarios():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "sweeps/examples/braking_study.toml").read_text()
    spec = _spec(text)
    study = bs.BrakingStudy()
    assert study.size(spec) >= 1000
    assert len(spec.axes.values["stiffness"]) >= 3
    assert len(spec.axes.values["velocity_limit_scale"]) >= 3
    # every controller but the deflection-limited ones (their own example, braking_limits.toml)
    assert set(spec.controllers) == set(bs.ALL_CONTROLLERS) - set(LIMITED) and spec.lp_bound
    assert not spec.limits
    assert study.chunk_size(spec) % spec.block == 0
    assert math.isfinite(spec.horizon)


@slow  # the bench kernels
def test_study_bench_rows_on_the_tiny_study(tiny, tmp_path):
    """The bench's code path (compile apart, whole study, native baseline) on the tiny config;
    its executables are the fixture's, so this adds no compile."""
    from sweeps.benchmarks import study_bench

    cfg = tmp_path / "b.toml"
    cfg.write_text(TINY)
    rows = study_bench.run(config=cfg, sample=2)
    assert [r.items for r in rows] == [12, 12, 6]
    assert rows[0].compile_s is not None and all(r.run_s > 0 for r in rows)
    assert "braking study (2 controllers x 6 scenarios" in rows[0].capability


# --- deflection limits (issue 16) -------------------------------------------------------------


@pytest.mark.parametrize("name", ["braking_limits", "braking_limits_controllers"])
def test_limits_examples_parse_with_a_phi_max_axis(name):
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / f"sweeps/examples/{name}.toml"
    spec = _spec(path.read_text())
    assert spec.limits and len(spec.axes.values["phi_max"]) >= 3
    assert max(spec.axes.values["phi_max"]) <= math.pi / 2
    expected = {"damping-injection", "decoupled"} if name == "braking_limits" else set(LIMITED)
    assert expected <= set(spec.controllers) and "decoupled" in spec.controllers
    variables = bs.BrakingStudy().variables(spec)
    for var in ("max_deflection_ratio", "deflection_ratio_activation", "lp_bound_limited"):
        assert var in variables and "units" in variables[var][1]
    assert "max_deflection_ratio" not in bs.BrakingStudy().variables(_spec())


TINY_LIMITS = (
    TINY.replace("stiffness = [100.0, 400.0]", "stiffness = 200.0\nphi_max = [0.03, 0.3]")
    .replace("per_cell = 3", "per_cell = 2")
    .replace("block = 4", "block = 2")
    .replace('"damping-injection"]', '"decoupled-limited"]')
)


@pytest.mark.slow
def test_limits_study_ratios_and_the_limited_bound():
    """A tiny study with a phi_max axis: the ratio from activation on is at least the ratio at
    activation (the same step and more), the limited controller stays within the generous limit
    where the paper's law has room too, and the LP within the limits is never below the LP."""
    study = bs.BrakingStudy()
    spec = _spec(TINY_LIMITS)
    out = study.compute(spec, 0, study.size(spec))
    ratio, at = out["max_deflection_ratio"], out["deflection_ratio_activation"]
    assert ratio.shape == (4, 2) and np.all(np.isfinite(ratio))
    assert np.all(ratio >= at[:, None] * (1 - 1e-12))
    generous = out["phi_peak"] < 0.3  # the 0.3 rad cell is the second one (points 2, 3)
    assert np.all(ratio[2:, 1][generous[2:]] <= 1.0 + 1e-2)
    lim, free = out["lp_bound_limited"], out["lp_bound"]
    assert np.all(lim[np.isfinite(lim)] >= free[np.isfinite(lim)])
    with np.errstate(divide="ignore", invalid="ignore"):
        expected = np.where(np.isfinite(lim)[:, None], out["braking_time"] / lim[:, None], np.nan)
    np.testing.assert_allclose(out["gap_limited"], expected)


def test_gap_is_nan_without_a_bound():
    """t / inf is 0, which read as infinitely better than the optimum (found by an audit)."""
    t = np.array([[0.2, np.inf, np.nan], [0.3, 0.1, np.inf], [0.4, 0.5, 0.6]])
    g = bs.gap(t, np.array([0.1, np.inf, np.nan]))
    np.testing.assert_array_equal(g[0], [2.0, np.inf, np.nan])
    assert np.all(np.isnan(g[1:]))


def test_diverged_runs_are_a_failure_line():
    import xarray as xr

    status = np.array([[0, 2], [2, 2], [1, 0]], np.int8)
    ds = xr.Dataset(
        {"status": (("replicate", "controller"), status)},
        coords={"controller": ["decoupled", "off"]},
    )
    line = bs.BrakingStudy().failures(None, ds)
    assert "decoupled 1 of 3" in line and "off 2 of 3" in line and "\n" not in line
    assert bs.BrakingStudy().failures(None, ds.where(ds.status != 2, 0)) is None


def test_random_axes_take_the_sweep_seed():
    """A zip sweep of random stiffnesses (it was refused: "needs a seed", with the seed set)."""
    text = GOOD.replace(  # GOOD has sweep.seed = 11
        "stiffness = [100.0, 400.0]",
        'combine = "zip"\nstiffness = { min = 100.0, max = 400.0, n = 4, random = "uniform" }',
    ).replace("velocity_limit_scale = 1.0", "velocity_limit_scale = [0.5, 1.0, 1.5, 2.0]")
    assert "[axes]" in text and "random" in text
    spec = _spec(text)
    values = np.asarray(spec.axes.coords({})["stiffness"][1])
    assert values.shape == (4,) and np.all((100.0 <= values) & (values <= 400.0))
    again = _spec(text)
    np.testing.assert_array_equal(np.asarray(again.axes.coords({})["stiffness"][1]), values)
