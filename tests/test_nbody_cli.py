"""`reachset brake`: options, NetCDF output, --json summary, bad input.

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
from sweeps.cli import cli, main
from tests.test_nbody_feedback_double import bang_bang_brake_d0

if "brake" not in cli.commands:  # until sweeps/cli/__init__.py registers it
    cli.add_command(brake_cmd.brake)

BASE = ["brake", "--batch", "2", "--duration", "0.4", "--activation-time", "0.15",
        "--push", "2", "--seed", "3"]


@pytest.fixture(autouse=True)
def double(monkeypatch):
    monkeypatch.setattr(brake_cmd, "resolve_feedback", lambda: bang_bang_brake_d0)


def test_json_summary_and_netcdf(tmp_path, capsys):
    out = tmp_path / "runs.nc"
    assert main(BASE + ["--engine", "native", "--json", "--out", str(out)]) == 0
    s = json.loads(capsys.readouterr().out)
    assert set(s) == {"runs", "never_braked", "braking_time", "max_motor_velocity_ratio"}
    assert s["runs"] == 2 and s["never_braked"] == 0
    assert set(s["braking_time"]) == {"median", "p90", "max"}
    assert 0 < s["max_motor_velocity_ratio"] <= 1.0 + 1e-9
    ds = xr.open_dataset(out)
    assert ds.q.dims == ("run", "time", "joint") and ds.q.shape == (2, 40, 7)
    assert np.allclose(ds.phi, ds.theta_d - ds.q)
    cmd = shlex.split(ds.attrs["command_line"])
    assert cmd[:2] == ["reachset", "brake"] and "--controller" in cmd
    ctx = brake_cmd.brake.make_context("brake", cmd[2:])  # the recorded line parses back
    assert ctx.params["seed"] == 3 and ctx.params["controller"] == "decoupled"
    assert ds.attrs["feedback"].endswith("bang_bang_brake_d0")
    assert json.loads(ds.attrs["parameters"])["batch"] == 2
    assert ds.attrs["reachset_version"]
    assert np.allclose(ds.braking_time, [s["braking_time"]["median"]] * 2, atol=0.2)
    assert [f.name for f in tmp_path.iterdir()] == ["runs.nc"]


def test_text_summary(capsys):
    assert main(BASE + ["--engine", "native", "--controller", "off"]) == 0
    out = capsys.readouterr().out
    assert "2 never braked" in out and "max motor velocity ratio 0" in out


@pytest.mark.parametrize("args, word", [
    (["--batch", "0"], "--batch"),
    (["--stiffness", "-1"], "--stiffness"),
    (["--activation-time", "2"], "--activation-time"),
    (["--push-direction", "1,2"], "--push-direction"),
    (["--out", "x.txt"], "--out"),
    (["--controller", "fast"], "--controller"),
    (["--duration", "nan"], "--duration"),
    (["--stiffness", "2000", "--engine", "native"], "--stiffness"),
])
def test_bad_input_is_one_line_exit_2(args, word, capsys):
    assert main(BASE + args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("reachset: error:") and word in err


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


def test_json_stdout_is_pure_json_in_a_fresh_process(tmp_path):
    """MJX prints 'Failed to import warp' on stdout at import; --json output must still parse.
    Runs the product law in a subprocess (the command registered as in sweeps/cli/__init__.py)."""
    import subprocess
    import sys

    code = ("import sys; from sweeps import xla_env; from sweeps.cli import cli, main; "
            "from sweeps import brake_cmd; "
            "'brake' in cli.commands or cli.add_command(brake_cmd.brake); "
            "sys.exit(main(sys.argv[1:]))")
    args = ["brake", "--engine", "native", "--batch", "1", "--duration", "0.05",
            "--activation-time", "0.02", "--json"]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                         check=False, timeout=300, cwd=tmp_path, env=env)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["runs"] == 1
