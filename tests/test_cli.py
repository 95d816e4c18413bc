"""The console script: JSON contract of `info`, `sets` output, and one-line errors (exit 2)."""

import json
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

from sweeps.cli import main


def run(args):
    proc = subprocess.run([sys.executable, "-m", "sweeps", *args], capture_output=True, text=True,
                          timeout=600)
    return proc.returncode, proc.stdout, proc.stderr


def test_info_json_has_the_interface_keys(capsys):
    assert main(["info", "--json", "--damping", "0.083", "--sqrt-esl", "2.9"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("omega", "damping", "sqrt_esl", "reach_case", "brake_case", "r_subset_b",
                "region", "region_name", "qdot_max", "eps_max", "boundaries"):
        assert key in out
    assert set(out["boundaries"]) == {"r12", "r23", "b12", "rsubb"}
    assert out["reach_case"] == "r2" and out["brake_case"] == "b1"
    assert out["region_name"] == ["none", "I", "II", "III", "IV", "V", "VI", "VII", "VIII"][out["region"]]


def test_info_physical_units_and_d0_null_boundary(capsys):
    assert main(["info", "--json", "--stiffness", "210", "--inertia", "0.7", "--joint-damping",
                 "0", "--phi-max", "0.05", "--u-max", "1.9"]) == 0
    out = json.loads(capsys.readouterr().out)
    omega = np.sqrt(210 / 0.7)
    assert out["omega"] == pytest.approx(omega)
    assert out["sqrt_esl"] == pytest.approx(omega * 0.05 / 1.9)
    assert out["qdot_max"] == pytest.approx(1.9 * (1 + omega * 0.05 / 1.9))  # D = 0: 1 + A
    assert out["boundaries"]["r12"] is None and out["boundaries"]["rsubb"] is None


@pytest.mark.parametrize("args,name", [
    (["--damping", "1.0", "--sqrt-esl", "1"], "--damping"),
    (["--damping", "-0.1", "--sqrt-esl", "1"], "--damping"),
    (["--damping", "0.1", "--sqrt-esl", "0"], "--sqrt-esl"),
    (["--damping", "0.1", "--sqrt-esl", "nan"], "--sqrt-esl"),
    (["--stiffness", "-3", "--inertia", "1", "--damping", "0.1", "--phi-max", "1", "--u-max", "1"],
     "--stiffness"),
    (["--stiffness", "3", "--inertia", "inf", "--damping", "0.1", "--phi-max", "1", "--u-max", "1"],
     "--inertia"),
    (["--stiffness", "3", "--inertia", "1", "--damping", "0.1", "--phi-max", "1"], "--u-max"),
    (["--damping", "zero"], "--damping"),
])
def test_bad_joint_input_is_one_line_and_exit_2(args, name, capsys):
    assert main(["info", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and name in err[0] and "Traceback" not in err[0]


def test_bad_input_through_the_installed_entry_point():
    code, _, err = run(["info", "--damping", "1.5", "--sqrt-esl", "1"])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "[0, 1)" in err


def test_sets_writes_the_interface_layout(tmp_path):
    out = tmp_path / "sets.nc"
    png = tmp_path / "sets.png"
    code, _, err = run(["sets", "--damping", "0.21", "--sqrt-esl", "0.43", "--out", str(out),
                        "--plot", str(png), "--cells", "32", "--sequences", "2000"])
    assert code == 0, err
    ds = xr.open_dataset(out)
    assert ds["reachable_boundary"].dims == ("vertex", "xy")
    assert ds["brakable_boundary"].dims == ("vertex", "xy")
    for name in ("reachable_mask", "brakable_mask", "min_time_reach", "min_time_brake"):
        assert ds[name].dims == ("qdot", "phi")
    assert not np.isnan(ds["reachable_boundary"]).any()
    assert "sets" in ds.attrs["command_line"] and ds.attrs["reachset_version"]
    assert json.loads(ds.attrs["parameters"])["damping"] == pytest.approx(0.21)
    assert png.stat().st_size > 0


def test_solve_writes_json_lines_in_order(tmp_path):
    states = tmp_path / "s.csv"
    states.write_text("qdot,phi\n0.6,-0.43\n0.2,0.1\n5,0\n")
    out = tmp_path / "out.jsonl"
    code, _, err = run(["solve", "--damping", "0.21", "--sqrt-esl", "0.43", "--problem", "brake",
                        "--states", str(states), "--out", str(out)])
    assert code == 0, err
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["qdot"] for r in rows] == [0.6, 0.2, 5.0]
    assert rows[0]["feasible"] and rows[0]["arcs"][0]["u"] == "boundary"
    assert rows[2] == {"qdot": 5.0, "phi": 0.0, "feasible": False, "t_f": None,
                       "reason": rows[2]["reason"]}
    assert sum(a["duration"] for a in rows[1]["arcs"]) == pytest.approx(rows[1]["t_f"])


def test_solve_bad_csv_is_one_line(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y\n1,2\n")
    code, _, err = run(["solve", "--damping", "0.2", "--sqrt-esl", "0.5", "--problem", "reach",
                        "--states", str(bad)])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "qdot,phi" in err
