"""`reachset brake`: options, NetCDF output, --json summary, statuses, bad input.

Most tests monkeypatch sweeps.cli.brake.resolve_feedback to the test double (so that the CLI's
contract is tested apart from the product law); test_product_feedback runs the product law
reachset.feedback.brake_feedback. The fast tests use the native engine (no MJX compile); the
MJX engine runs in a slow test.
"""

import json
import os
import shlex
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sweeps.cli import brake as brake_cmd
from sweeps.cli import main
from tests.test_nbody_feedback_double import bang_bang_brake_d0
from tests.tiers import slow, tiered

BASE = [
    "brake",
    "--batch",
    "2",
    "--duration",
    "0.4",
    "--activation-time",
    "0.15",
    "--push",
    "2",
    "--seed",
    "3",
]


@pytest.fixture(autouse=True)
def double(monkeypatch):
    monkeypatch.setattr(brake_cmd, "resolve_feedback", lambda: bang_bang_brake_d0)


def rc(args) -> int:
    """The exit status of `reachset ARGS` in-process (a diverged batch raises SystemExit(3))."""
    try:
        return main(args)
    except SystemExit as done:
        return done.code


def test_json_summary_and_netcdf(tmp_path, capsys):
    out = tmp_path / "runs.nc"
    assert main(BASE + ["--engine", "native", "--json", "--out", str(out)]) == 0
    s = json.loads(capsys.readouterr().out)
    assert set(s) == {
        "runs",
        "status",
        "never_braked",
        "diverged",
        "at_rest",
        "braking_time",
        "max_motor_velocity_ratio",
        "run_status",
        "run_braking_time",
        "scenario",
        "units",
    }
    sc = s["scenario"]
    assert sc["controller"] == "decoupled" and sc["model"] == "lwr4_like" and sc["batch"] == 2
    assert sc["stiffness"] == [200.0] * 7 and sc["push"] == 2.0 and sc["dt"] == 1e-3
    assert sc["feedback"].endswith("bang_bang_brake_d0") and sc["model_file"] is None
    assert s["units"]["braking_time"] == "s" and s["units"]["stiffness"] == "Nm/rad"
    assert s["runs"] == 2 and s["never_braked"] == 0
    assert s["status"] == {"braked": 2, "never_braked": 0, "diverged": 0, "at_rest": 0}
    assert s["run_status"] == ["braked", "braked"]
    assert set(s["braking_time"]) == {"median", "p90", "max"}
    assert 0 < s["max_motor_velocity_ratio"] <= 1.0 + 1e-9
    ds = xr.open_dataset(out)
    assert ds.q.dims == ("run", "time", "joint") and ds.q.shape == (2, 40, 7)
    assert np.allclose(ds.phi, ds.theta_d - ds.q)
    typed = BASE + ["--engine", "native", "--json", "--out", str(out)]
    assert ds.attrs["command_line"] == shlex.join(["reachset", *typed])  # exactly as typed
    cmd = shlex.split(ds.attrs["command_line_expanded"])  # every option spelled out
    assert cmd[:2] == ["reachset", "brake"] and "--controller" in cmd
    ctx = brake_cmd.brake.make_context("brake", cmd[2:])  # the recorded line parses back
    assert ctx.params["seed"] == 3 and ctx.params["controller"] == "decoupled"
    assert ds.attrs["feedback"].endswith("bang_bang_brake_d0")
    assert json.loads(ds.attrs["parameters"])["batch"] == 2
    assert ds.attrs["reachset_version"]
    assert np.allclose(ds.braking_time, [s["braking_time"]["median"]] * 2, atol=0.2)
    assert ds.status.dtype == np.int8 and list(ds.status.values) == [0, 0]
    assert ds.status.attrs["flag_meanings"] == "braked never_braked diverged at_rest"
    assert list(ds.status.attrs["flag_values"]) == [0, 1, 2, 3]
    # no temporary left behind (the output's lock file of sweeps.engine.output may stay)
    assert {f.name for f in tmp_path.iterdir()} - {"runs.nc.lock"} == {"runs.nc"}


def test_text_summary(capsys):
    assert main(BASE + ["--engine", "native", "--controller", "off"]) == 0
    out = capsys.readouterr().out
    assert "0 braked, 2 never braked, 0 diverged, 0 at rest" in out
    assert "no run braked: no braking-time statistics" in out
    assert main(BASE + ["--engine", "native", "--push", "0"]) == 0
    assert "2 runs at rest (nothing moved): braking time 0" in capsys.readouterr().out


def test_push_0_is_at_rest(tmp_path, capsys):
    """An arm at rest is at_rest with braking time 0, not never braked; no statistics."""
    out = tmp_path / "rest.nc"
    assert main(BASE + ["--engine", "native", "--push", "0", "--json", "--out", str(out)]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["status"] == {"braked": 0, "never_braked": 0, "diverged": 0, "at_rest": 2}
    assert s["braking_time"] is None and s["max_motor_velocity_ratio"] is None
    assert s["run_braking_time"] == [0.0, 0.0] and s["run_status"] == ["at_rest"] * 2
    ds = xr.open_dataset(out)
    assert list(ds.status.values) == [3, 3] and list(ds.braking_time.values) == [0.0, 0.0]


@slow  # another MJX program (~15 s cold)
@pytest.mark.parametrize(
    "stiffness, push", tiered([(200.0, 100.0), (50.0, 45.0), (400.0, 110.0)], [(50.0, 45.0)])
)
def test_diverged_batch_is_reported_and_exits_3(stiffness, push, tmp_path, capsys):
    """Pushes below the refusal bound that still blow the arm up: every run whose state left the
    valid range is diverged (checked against the recorded samples themselves), never braked;
    the statistics are over braked runs only; exit 3 with one line on stderr; strict JSON."""
    from nbody import lwr4

    out = tmp_path / "d.nc"
    code = rc(
        BASE
        + [
            "--engine",
            "native",
            "--json",
            "--batch",
            "3",
            "--duration",
            "0.6",
            "--activation-time",
            "0.3",
            "--stiffness",
            str(stiffness),
            "--push",
            str(push),
            "--record-every",
            "1",
            "--out",
            str(out),
        ]
    )
    captured = capsys.readouterr()
    s = json.loads(captured.out)  # strict JSON: json.loads would accept NaN, so check the text
    assert "NaN" not in captured.out and "Infinity" not in captured.out
    assert sum(s["status"].values()) == s["runs"] == 3
    ds = xr.open_dataset(out)
    phi = np.abs(ds.phi.values).max(axis=(1, 2))
    qdot = np.abs(ds.qdot.values).max(axis=(1, 2))
    left = ~(np.isfinite(phi) & np.isfinite(qdot)) | (phi > lwr4.PHI_MAX) | (qdot > lwr4.QDOT_MAX)
    left |= np.isnan(ds.phi.values).any(axis=(1, 2))
    diverged = ds.status.values == 2
    assert np.all(diverged[left]), (ds.status.values, phi, qdot)
    assert np.all(np.isnan(ds.braking_time.values[diverged]))
    assert s["status"]["diverged"] == int(diverged.sum()) >= 1
    assert all(
        t is None
        for t, st in zip(s["run_braking_time"], s["run_status"], strict=True)
        if st == "diverged"
    )
    assert code == 3
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "diverged" in err[0] and err[0].startswith("reachset: error:")
    braked = ds.status.values == 0
    if braked.any():
        assert s["braking_time"]["max"] == pytest.approx(float(ds.braking_time[braked].max()))
    else:
        assert s["braking_time"] is None and s["max_motor_velocity_ratio"] is None


@pytest.mark.parametrize(
    "args, word",
    [
        (["--batch", "0"], "--batch"),
        (["--batch", "10000000"], "--batch"),
        (["--stiffness", "-1"], "--stiffness"),
        (["--stiffness", "inf"], "--stiffness"),
        (["--activation-time", "2"], "--activation-time"),
        (["--push-direction", "1,2"], "--push-direction"),
        (["--push-direction", "0,0,0"], "--push-direction"),
        (["--out", "x.txt"], "--out"),
        (["--out", "."], "--out"),
        (["--out", "missing/folder/x.nc"], "--out"),
        (["--controller", "fast"], "--controller"),
        (["--duration", "nan"], "--duration"),
        (["--duration", "1e300"], "--duration"),
        (["--duration", "0"], "--duration"),
        (["--record-every", "1000000000"], "--record-every"),
        (["--record-every", "401"], "--record-every"),
        (["--seed", "-1"], "--seed"),
        (["--velocity-limit-scale", "0"], "--velocity-limit-scale"),
        (["--push-duration", "0"], "--push-duration"),
        (["--push", "-1"], "--push"),
        (["--push", "1e3"], "--push"),
        (["--push", "1e3", "--stiffness", "50"], "--push"),
        (["--push", "400", "--stiffness", "500"], "--push"),
        (["--push", "150", "--push-duration", "0.005"], "--push"),
        (["--stiffness", "2000", "--engine", "native"], "--stiffness"),
        (["--stiffness", "600"], "--stiffness"),
        (["--joint-damping", "1"], "--joint-damping"),
        (["--joint-damping", "0.1", "--stiffness", "500"], "--joint-damping"),
        (["--batch", "1000000", "--record-every", "1", "--out", "big.nc"], "memory"),
    ],
)
def test_bad_input_is_one_line_exit_2(args, word, capsys, tmp_path, monkeypatch):
    """Refused before any compute: exit 2, one line naming the option (and its range), nothing
    written (the command runs in an empty folder, which stays empty)."""
    monkeypatch.chdir(tmp_path)
    assert main(BASE + args) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("reachset: error:") and word in err
    assert captured.out == "" and list(tmp_path.iterdir()) == []


def test_refusals_give_the_allowed_range(capsys):
    assert main(BASE + ["--push", "1e3"]) == 2
    err = capsys.readouterr().err
    assert "allowed: [0, " in err and "N s" in err
    assert main(BASE + ["--stiffness", "600"]) == 2
    assert "allowed: (0, " in capsys.readouterr().err


def test_memory_limit_is_enforced(monkeypatch, capsys, tmp_path):
    monkeypatch.setenv("REACHSET_MEMORY_LIMIT", "1M")
    assert main(BASE + ["--batch", "20000", "--out", str(tmp_path / "m.nc")]) == 2
    err = capsys.readouterr().err
    assert "--batch" in err and "memory" in err and "limit is 1 MiB" in err
    assert list(tmp_path.iterdir()) == []


@slow  # another MJX program (~10 s cold each)
def test_batches_larger_than_a_block(tmp_path, capsys):
    """Runs are simulated in blocks of BLOCK_PER_DEVICE; the blocks join seamlessly: the first
    runs equal those of a one-block batch drawn from the same seed (fixed push direction, so the
    configurations are the first rows of the same draw)."""
    n = brake_cmd.BLOCK_PER_DEVICE + 3
    short = [
        "brake",
        "--engine",
        "native",
        "--duration",
        "0.05",
        "--activation-time",
        "0.03",
        "--push-start",
        "0.01",
        "--push-direction",
        "1,0,0",
        "--record-every",
        "5",
        "--seed",
        "4",
    ]
    a, b = tmp_path / "a.nc", tmp_path / "b.nc"
    assert main(short + ["--batch", str(n), "--out", str(a)]) == 0
    assert main(short + ["--batch", "2", "--out", str(b)]) == 0
    da, db = xr.open_dataset(a), xr.open_dataset(b)
    assert da.sizes["run"] == n and int(da.status.size) == n
    np.testing.assert_allclose(da.q.values[:2], db.q.values, rtol=0, atol=1e-12)
    np.testing.assert_allclose(da.q0.values[:2], db.q0.values, rtol=0, atol=0)


def test_help_names_the_exit_status_and_the_controllers(capsys):
    assert main(["brake", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "3 some run diverged" in out
    for name in brake_cmd.CONTROLLERS:
        assert name in out


@slow  # another MJX program (~10 s cold each)
def test_product_feedback(monkeypatch, tmp_path, capsys):
    monkeypatch.undo()
    out = tmp_path / "p.nc"
    assert main(BASE + ["--engine", "native", "--json", "--out", str(out)]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["never_braked"] == 0 and s["max_motor_velocity_ratio"] <= 1.0 + 1e-9
    assert xr.open_dataset(out).attrs["feedback"] == "reachset.feedback.brake_feedback"


@pytest.mark.slow
def test_mjx_engine_equals_native(tmp_path):
    a, b = tmp_path / "mjx.nc", tmp_path / "native.nc"
    assert main(BASE + ["--engine", "mjx", "--out", str(a)]) == 0
    assert main(BASE + ["--engine", "native", "--out", str(b)]) == 0
    da, db = xr.open_dataset(a), xr.open_dataset(b)
    assert np.allclose(da.q, db.q, rtol=0, atol=1e-9)
    assert np.allclose(da.braking_time, db.braking_time, rtol=0, atol=1e-12)


@pytest.mark.slow
def test_mjx_engine_reports_divergence_like_native(tmp_path, capsys):
    """MJX's state itself goes NaN where the C engine resets; both give the same statuses."""
    args = BASE + ["--push", "100", "--json", "--batch", "3"]
    assert rc(args + ["--engine", "mjx", "--out", str(tmp_path / "m.nc")]) == 3
    mjx_status = json.loads(capsys.readouterr().out)["run_status"]
    assert rc(args + ["--engine", "native"]) == 3
    assert json.loads(capsys.readouterr().out)["run_status"] == mjx_status
    assert "diverged" in mjx_status
    ds = xr.open_dataset(tmp_path / "m.nc")
    assert np.all(np.isnan(ds.braking_time.values[ds.status.values == 2]))


@slow  # another MJX program (~10 s cold each)
def test_console_script_exits_3_on_divergence(tmp_path):
    """The installed console script's exit status (not only the in-process SystemExit)."""
    import subprocess
    import sys

    code = "import sys; from sweeps.cli import main; sys.exit(main(sys.argv[1:]))"
    args = [
        "brake",
        "--engine",
        "native",
        "--batch",
        "1",
        "--duration",
        "0.2",
        "--activation-time",
        "0.1",
        "--push",
        "100",
        "--seed",
        "3",
        "--json",
    ]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    out = subprocess.run(
        [sys.executable, "-c", code, *args],
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
        cwd=tmp_path,
        env=env,
    )
    assert out.returncode == 3, out.stderr
    assert json.loads(out.stdout)["status"]["diverged"] == 1
    assert len(out.stderr.strip().splitlines()) == 1 and "diverged" in out.stderr
    assert list(tmp_path.iterdir()) == []  # no MUJOCO_LOG.TXT either


@slow  # another MJX program (~10 s cold each)
def test_json_stdout_is_pure_json_in_a_fresh_process(tmp_path):
    """MJX prints 'Failed to import warp' on stdout at import; --json output must still parse.
    Runs the product law in a subprocess (the command registered as in sweeps/cli/__init__.py)."""
    import subprocess
    import sys

    code = "import sys; from sweeps.cli import main; sys.exit(main(sys.argv[1:]))"
    args = [
        "brake",
        "--engine",
        "native",
        "--batch",
        "1",
        "--duration",
        "0.05",
        "--activation-time",
        "0.02",
        "--push-start",
        "0",
        "--json",
    ]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    out = subprocess.run(
        [sys.executable, "-c", code, *args],
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
        cwd=tmp_path,
        env=env,
    )
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["runs"] == 1


def test_plot_draws_run_0(tmp_path, capsys):
    """--plot writes a PNG of Fig. 13-style traces (and nothing else without --out)."""
    out = tmp_path / "run0.png"
    assert main(BASE + ["--engine", "native", "--plot", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run0.png"]


def test_braking_figure_of_a_file(tmp_path, capsys):
    from sweeps.plots_braking import braking_figure

    out = tmp_path / "r.nc"
    assert main(BASE + ["--engine", "native", "--out", str(out)]) == 0
    ds = xr.open_dataset(out)
    fig = braking_figure(ds)
    axes = fig.get_axes()
    assert len(axes) == 4 and len(axes[0].get_lines()) >= 4  # 4 joints (+ activation lines)
    for name, var in ds.variables.items():
        if name != "joint_name":
            unitless = "flag_values" in var.attrs or var.dtype.kind in "USO"  # labels, names
            assert "long_name" in var.attrs and ("units" in var.attrs or unitless), name
    assert ds.attrs["Conventions"] == "CF-1.10"


def _recomputed_from_the_file(ds):
    """Energy at activation and at the end, and the braking time, recomputed from the recorded
    states of every step with native MuJoCo's mass matrix at each state's own q (mj_forward,
    mj_fullM) and numpy loops: the definitions of docs/data.md, not the package's code."""
    import mujoco

    from nbody import lwr4

    m = lwr4.model()
    d = mujoco.MjData(m)
    t = ds.time.values
    k_act = int(np.sum(t < ds.attrs["activation_time"] - 1e-12))

    def energy(i, k):
        d.qpos[:] = ds.q.values[i, k]
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        qdot, phi = ds.qdot.values[i, k], ds.phi.values[i, k]
        return 0.5 * qdot @ M @ qdot + 0.5 * np.sum(ds.stiffness.values[i] * phi**2)

    out = []
    for i in range(ds.sizes["run"]):
        qdot = np.abs(ds.qdot.values[i]).max(axis=1)
        phi = np.abs(ds.phi.values[i]).max(axis=1)
        ref_qdot, ref_phi = qdot[:k_act].max(), phi[:k_act].max()
        last = max(
            k
            for k in range(len(t))
            if k < k_act or qdot[k] >= 0.01 * ref_qdot or phi[k] >= 0.01 * ref_phi
        )
        time = (last + 1) * 1e-3 - ds.attrs["activation_time"] if last < len(t) - 1 else np.nan
        out.append((energy(i, k_act), energy(i, len(t) - 1), time))
    return np.array(out)


@pytest.mark.parametrize("engine", tiered(["native", "mjx"], default=["native"]))
def test_energy_and_braking_time_from_the_recorded_states(engine, tmp_path):
    """The energies use M(q) at the state's own q (the controller's M is one step behind: it
    put energy_at_activation 0.2 % off), and the braking time's 1 % thresholds are of the peaks
    before activation, not over the run."""
    out = tmp_path / "runs.nc"
    args = BASE + ["--engine", engine, "--record-every", "1", "--push", "4", "--out", str(out)]
    assert main(args) == 0
    ds = xr.open_dataset(out)
    ref = _recomputed_from_the_file(ds)
    np.testing.assert_allclose(ds.energy_at_activation.values, ref[:, 0], rtol=1e-10)
    np.testing.assert_allclose(ds.energy_final.values, ref[:, 1], rtol=1e-10)
    assert np.all(ds.status.values == 0)
    np.testing.assert_allclose(ds.braking_time.values, ref[:, 2], rtol=0, atol=1e-12)


def test_activation_before_the_push_ends_is_refused(capsys):
    assert rc(BASE + ["--push-start", "0.1", "--push-duration", "0.06"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--activation-time" in err[0] and "0.16 s" in err[0]


@pytest.mark.parametrize(
    "args, word",
    [
        (["--push-duration", "0.0155"], "--push-duration"),
        (["--push-start", "0.0305"], "--push-start"),
        (["--activation-time", "0.1505"], "--activation-time"),
    ],
)
def test_times_are_whole_steps(args, word, capsys):
    """The push and the activation are counted in 1 ms steps: a fraction of a step is refused,
    not dropped or added (a 15.5-step push delivered 1.03 times its impulse)."""
    assert rc(BASE + args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and word in err[0] and "whole number of 1 ms steps" in err[0]


def test_activation_at_the_push_end_is_accepted(capsys):
    """0.05 + 0.01 s is 60 steps, although 0.05 + 0.01 > 0.06 in floating point."""
    args = ["--push-start", "0.05", "--push-duration", "0.01", "--activation-time", "0.06"]
    assert rc(BASE + ["--engine", "native", *args]) == 0
