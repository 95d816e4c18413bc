"""`reachset brake --phi-max` (issue 16): bad limits exit 2 before any compute; the JSON's
max_deflection_ratio and deflection_limit record against the deflections recorded at every step
in the --out file (max_i,t |theta_d - q|_i / phi_max,i computed here from the file, a separate
path from the metric), one limit for all joints or one per joint. Native engine, the paper's
"decoupled" law with the test double of tests/test_nbody_feedback_double.py (fast, no MJX).
"""

import json

import numpy as np
import pytest
import xarray as xr

from sweeps.cli import brake as brake_cmd
from sweeps.cli import main
from tests.test_nbody_feedback_double import bang_bang_brake_d0
from tests.tiers import tiered

BASE = ["brake", "--batch", "2", "--duration", "0.3", "--activation-time", "0.1", "--push", "2"]
BASE += ["--seed", "5", "--engine", "native", "--controller", "decoupled", "--record-every", "1"]


@pytest.fixture(autouse=True)
def double(monkeypatch):
    monkeypatch.setattr(brake_cmd, "resolve_feedback", lambda: bang_bang_brake_d0)


@pytest.mark.parametrize(
    "value", ["0", "-0.1", "2.0", "0.1,0.2", "abc", "nan", "0.1,0.1,0.1,0.1,0.1,0.1,inf"]
)
def test_bad_limits_are_one_line_exit_2_nothing_written(value, tmp_path, capsys):
    out = tmp_path / "o.nc"
    assert main([*BASE, "--phi-max", value, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    allowed = "for the 7 joints" if value == "0.1,0.2" else "(0, pi/2] rad"  # count or range
    assert err.count("\n") == 1 and "--phi-max" in err and allowed in err, err
    assert "Traceback" not in err and not out.exists()


@pytest.mark.parametrize(
    "limits",
    tiered(["0.02", "0.05,0.05,0.03,0.03,0.03,0.01,0.01"], ["0.05,0.05,0.03,0.03,0.03,0.01,0.01"]),
)
def test_ratio_is_the_recorded_deflection_over_the_limit(limits, tmp_path, capsys):
    out = tmp_path / "o.nc"
    assert main([*BASE, "--phi-max", limits, "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    phi_max = np.array([float(x) for x in limits.split(",")]) * np.ones(7)
    with xr.open_dataset(out) as ds:
        ratio = np.abs(ds.phi.values / phi_max).max(axis=(1, 2))  # (run,)
        np.testing.assert_allclose(ds.max_deflection_ratio.values, ratio, rtol=1e-12)
        np.testing.assert_array_equal(ds.phi_max.values, phi_max)
        assert ds.max_deflection_ratio.attrs["units"] == "1" and ds.phi_max.attrs["units"] == "rad"
        k = round(0.1 / 1e-3)
        while_braking = np.abs(ds.phi.values[:, k:] / phi_max).max(axis=(1, 2))
        at = np.abs(ds.phi.values[:, k] / phi_max).max(axis=1)  # (run,), the activation step
        np.testing.assert_allclose(ds.deflection_ratio_activation.values, at, rtol=1e-12)
    lim = s["deflection_limit"]
    np.testing.assert_allclose(lim["run_deflection_ratio_activation"], at, rtol=1e-12)
    assert lim["runs_over_limit_at_activation"] == int(np.sum(at > 1))
    assert lim["runs_exceeding_from_within_at_activation"] == int(
        np.sum((at <= 1) & (while_braking > 1))
    )
    assert s["max_deflection_ratio"] == pytest.approx(ratio.max(), rel=1e-12)
    np.testing.assert_allclose(lim["run_max_deflection_ratio"], ratio, rtol=1e-12)
    assert lim["phi_max"] == list(phi_max)
    assert lim["runs_exceeding"] == int(np.sum(ratio > 1))
    assert lim["runs_exceeding_while_braking"] == int(np.sum(while_braking > 1))
    assert lim["max_deflection_ratio_while_braking"] == pytest.approx(while_braking.max())
    assert lim["runs_exceeding"] >= 1  # limits this small are exceeded by the push itself


def test_without_limits_the_fields_are_absent(capsys):
    assert main([*BASE, "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert "max_deflection_ratio" not in s and "deflection_limit" not in s
