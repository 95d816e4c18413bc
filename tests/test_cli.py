"""The console script: JSON contract of `info`, `sets` and `solve` output, and one-line errors
(exit 2, nothing written) for bad joints, paths and CSVs, checked before any compute."""

import errno
import io
import json
import subprocess
import sys

import click
import numpy as np
import pytest
import xarray as xr

from reachset import api_cf
from sweeps.cli import cli, main
from tests.tiers import slow

REGION_NAMES = ["none", "I", "II", "III", "IV", "V", "VI", "VII", "VIII"]
PHYS = ["--phi-max", "1", "--u-max", "1"]


def run(args):
    proc = subprocess.run(
        [sys.executable, "-m", "sweeps", *args], capture_output=True, text=True, timeout=600
    )
    return proc.returncode, proc.stdout, proc.stderr


def strict_loads(text):
    """json.loads that refuses NaN and Infinity (Python's json accepts them by default)."""

    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def one_error_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "Traceback" not in err[0] and "np.float" not in err[0]
    return err[0]


@pytest.fixture
def no_compute(monkeypatch):
    """Any solve, set or map computation fails the test: errors must come before compute."""
    import sweeps.cli.sets  # (imported before patching, so that it binds the real function)
    import sweeps.engine.solve_batch

    def boom(*a, **k):
        raise AssertionError("computed before validating")

    monkeypatch.setattr(sweeps.engine.solve_batch, "solve", boom)
    monkeypatch.setattr(sweeps.cli.sets, "compute_sets", boom)


# --- info ----------------------------------------------------------------------------------
def test_info_json_has_the_interface_keys(capsys):
    assert main(["info", "--json", "--damping", "0.083", "--sqrt-esl", "2.9"]) == 0
    out = strict_loads(capsys.readouterr().out)
    for key in (
        "omega",
        "damping",
        "sqrt_esl",
        "reach_case",
        "brake_case",
        "r_subset_b",
        "region",
        "region_name",
        "qdot_max",
        "eps_max",
        "boundaries",
    ):
        assert key in out
    assert set(out["boundaries"]) == {"r12", "r23", "b12", "rsubb"}
    assert out["reach_case"] == "r2" and out["brake_case"] == "b1"
    assert out["region_name"] == REGION_NAMES[out["region"]]


def test_info_physical_units_and_d0_null_boundary(capsys):
    assert (
        main(
            [
                "info",
                "--json",
                "--stiffness",
                "210",
                "--inertia",
                "0.7",
                "--joint-damping",
                "0",
                "--phi-max",
                "0.05",
                "--u-max",
                "1.9",
            ]
        )
        == 0
    )
    out = strict_loads(capsys.readouterr().out)
    omega = np.sqrt(210 / 0.7)
    assert out["omega"] == pytest.approx(omega)
    assert out["sqrt_esl"] == pytest.approx(omega * 0.05 / 1.9)
    assert out["qdot_max"] == pytest.approx(1.9 * (1 + omega * 0.05 / 1.9))  # D = 0: 1 + A
    assert out["boundaries"]["r12"] is None and out["boundaries"]["rsubb"] is None


def test_info_out_writes_the_cf_summary(tmp_path, capsys):
    out = tmp_path / "info.nc"
    assert main(["info", "--damping", "0.083", "--sqrt-esl", "2.9", "--out", str(out)]) == 0
    ds = xr.open_dataset(out)
    assert api_cf.problems(ds) == []
    assert int(ds.region) == 5 and list(ds.boundary.values) == ["r12", "r23", "b12", "rsubb"]
    assert "info" in ds.attrs["command_line"]
    assert main(["info", "--out", str(tmp_path / "x.txt")]) == 2  # not a NetCDF suffix


def test_info_text_prints_short_numbers(capsys):
    # 0.15 * 1 / 1 round trips to 0.15000000000000002 through sqrt_esl u_max / omega
    assert (
        main(
            [
                "info",
                "--stiffness",
                "3",
                "--inertia",
                "3",
                "--phi-max",
                "0.15",
                "--u-max",
                "1",
                "--damping",
                "0.1",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "phi_max = 0.15 rad" in out
    assert "0000000" not in out and "np." not in out


@pytest.mark.parametrize(
    "args,name",
    [
        (["--damping", "1.0", "--sqrt-esl", "1"], "--damping"),
        (["--damping", "-0.1", "--sqrt-esl", "1"], "--damping"),
        (["--damping", "0.1", "--sqrt-esl", "0"], "--sqrt-esl"),
        (["--damping", "0.1", "--sqrt-esl", "nan"], "--sqrt-esl"),
        (["--damping", "0.1", "--sqrt-esl", "inf"], "--sqrt-esl"),
        (["--stiffness", "-3", "--inertia", "1", "--damping", "0.1", *PHYS], "--stiffness"),
        (["--stiffness", "3", "--inertia", "inf", "--damping", "0.1", *PHYS], "--inertia"),
        (["--stiffness", "3", "--inertia", "1", "--damping", "0.1", "--phi-max", "1"], "--u-max"),
        (["--stiffness", "3", "--inertia", "1", "--joint-damping", "-1", *PHYS], "--joint-damping"),
        (["--damping", "zero"], "--damping"),
        (["--sqrt-esl", "1", "--stiffness", "1"], "--sqrt-esl"),
        (["--stiffness", "3", "--inertia", "1", *PHYS], "--joint-damping"),
    ],
)
def test_bad_joint_input_is_one_line_and_exit_2(args, name, capsys):
    assert main(["info", *args]) == 2
    assert name in one_error_line(capsys)


@pytest.mark.parametrize(
    "args,names,derived",
    [
        # omega = sqrt(K/M) overflows / underflows
        (
            ["--stiffness", "1e300", "--inertia", "1e-300", "--damping", "0.1", *PHYS],
            ["--stiffness", "--inertia"],
            "omega = sqrt(K_J/M) = 1e+300",
        ),
        (
            ["--stiffness", "1e-300", "--inertia", "1e300", "--damping", "0.1", *PHYS],
            ["--stiffness", "--inertia"],
            "omega = sqrt(K_J/M) = 1e-300",
        ),
        # D = D_J / (2 sqrt(K M)) out of [0, 1), also where K M overflows
        (
            ["--stiffness", "1", "--inertia", "1", "--joint-damping", "1000", *PHYS],
            ["--joint-damping", "--stiffness 1", "--inertia 1"],
            "D = D_J/(2 sqrt(K_J M)) = 500",
        ),
        (
            ["--stiffness", "1e200", "--inertia", "1e200", "--joint-damping", "1e201", *PHYS],
            ["--joint-damping"],
            "= 5 with",
        ),
        (
            ["--stiffness", "1e-200", "--inertia", "1e-200", "--joint-damping", "1e-10", *PHYS],
            ["--joint-damping"],
            "= 5e+189 with",
        ),
        # sqrt_esl = omega phi_max / u_max overflows / underflows
        (
            [
                "--stiffness",
                "1e100",
                "--inertia",
                "1e-100",
                "--damping",
                "0.1",
                "--phi-max",
                "1e200",
                "--u-max",
                "1e-100",
            ],
            ["--phi-max", "--u-max"],
            "sqrt_esl = omega phi_max/u_max = inf",
        ),
        (
            [
                "--stiffness",
                "1",
                "--inertia",
                "1",
                "--damping",
                "0.1",
                "--phi-max",
                "1e-300",
                "--u-max",
                "1e300",
            ],
            ["--phi-max", "--u-max"],
            "sqrt_esl = omega phi_max/u_max = 0",
        ),
        # ... or leaves the supported range of the theory (reachset.joint.SQRT_ESL_RANGE, D range)
        (
            [
                "--stiffness",
                "4",
                "--inertia",
                "1",
                "--damping",
                "0.1",
                "--phi-max",
                "1e4",
                "--u-max",
                "2",
            ],
            ["--phi-max", "--u-max", "supported range"],
            "sqrt_esl = omega "
            "phi_max/u_max = 10000 with --stiffness 4, --inertia 1, --phi-max 10000, --u-max 2",
        ),
        (
            [
                "--stiffness",
                "1",
                "--inertia",
                "1",
                "--damping",
                "0.1",
                "--phi-max",
                "1e-4",
                "--u-max",
                "1",
            ],
            ["--phi-max"],
            "= 0.0001 with",
        ),
        (
            ["--stiffness", "1", "--inertia", "4", "--joint-damping", "3.9992", *PHYS],
            ["--joint-damping", "[0, 0.999]"],
            "D = D_J/(2 sqrt(K_J M)) = 0.9998 with",
        ),
    ],
)
def test_overflowing_physical_joint_names_the_options_and_the_derived_value(
    args, names, derived, capsys
):
    assert main(["info", "--json", *args]) == 2
    line = one_error_line(capsys)
    assert all(n in line for n in names), line
    assert derived in line, line
    assert "Infinity" not in line and "NaN" not in line


def test_joint_damping_message_as_documented(capsys):
    assert (
        main(["info", "--stiffness", "1", "--inertia", "1", "--joint-damping", "1000", *PHYS]) == 2
    )
    assert one_error_line(capsys) == (
        "reachset: error: --joint-damping: gives D = D_J/(2 sqrt(K_J M)) = 500 with "
        "--stiffness 1, --inertia 1; D must lie in [0, 0.999]"
    )


def test_joint_damping_where_k_times_m_overflows_is_computed_exactly(capsys):
    # D = 1e300 / (2 sqrt(1e300 1e300)) = 0.5, not 0 (K M overflows in floats)
    assert (
        main(
            [
                "info",
                "--json",
                "--stiffness",
                "1e300",
                "--inertia",
                "1e300",
                "--joint-damping",
                "1e300",
                "--phi-max",
                "1",
                "--u-max",
                "1",
            ]
        )
        == 0
    )
    assert strict_loads(capsys.readouterr().out)["damping"] == pytest.approx(0.5)


def test_bad_input_through_the_installed_entry_point():
    code, _, err = run(["info", "--damping", "1.5", "--sqrt-esl", "1"])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "[0, 0.999]" in err


# --- output paths, before any compute --------------------------------------------------------
def _states(tmp_path, text="qdot,phi\n0.6,-0.43\n0.2,0.1\n5,0\n", name="s.csv"):
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


JOINT = ["--damping", "0.21", "--sqrt-esl", "0.43"]


@pytest.mark.parametrize("command", ["solve", "sets"])
@pytest.mark.parametrize(
    "option,value,words",
    [
        ("--plot", "{tmp}/p.pnx", ["--plot", "must end in", ".png"]),
        ("--plot", "{tmp}/p", ["--plot", "must end in"]),
        ("--plot", "{tmp}/missing/p.png", ["--plot", "does not exist"]),
        ("--plot", "{tmp}", ["--plot", "folder"]),
        ("--out", "{tmp}/missing/o.nc", ["--out", "does not exist"]),
        ("--out", "{tmp}", ["--out", "folder"]),
    ],
)
def test_bad_output_path_is_one_line_before_compute(
    command, option, value, words, tmp_path, capsys, no_compute
):
    states = _states(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    args = [command, *JOINT, option, value.format(tmp=tmp_path)]
    if command == "solve":
        args += ["--problem", "brake", "--states", str(states)]
    if command == "sets" and option != "--out":
        args += ["--out", str(tmp_path / "o.nc")]
    assert main(args) == 2
    line = one_error_line(capsys)
    assert all(w in line for w in words), line
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_unwritable_folder_is_one_line(tmp_path, capsys, no_compute):
    import os

    if os.geteuid() == 0:
        pytest.skip("root writes anywhere")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    assert main(["sets", *JOINT, "--out", str(ro / "o.nc")]) == 2
    assert "not writable" in one_error_line(capsys)


def test_sets_out_needs_a_netcdf_suffix(tmp_path, capsys, no_compute):
    assert main(["sets", *JOINT, "--out", str(tmp_path / "o.txt")]) == 2
    assert ".nc" in one_error_line(capsys)


@pytest.mark.parametrize("extent", ["all", "0,1", "1,nan", "1,2,3", "inf,1", "-1,1", ","])
def test_sets_extent_is_checked_before_compute(tmp_path, capsys, no_compute, extent):
    assert main(["sets", *JOINT, "--out", str(tmp_path / "o.nc"), "--extent", extent]) == 2
    assert "--extent" in one_error_line(capsys)


@pytest.mark.parametrize(
    "option", [["--extent", "reachable"], ["--cells", "32"], ["--method", "random"]]
)
def test_raster_options_need_the_raster(tmp_path, capsys, no_compute, option):
    """Not silently ignored (--cells was, found by an audit)."""
    out = tmp_path / "o.nc"
    assert main(["sets", *JOINT, "--out", str(out), *option, "--no-raster"]) == 2
    assert f"{option[0]} applies to the rasters only" in one_error_line(capsys)
    assert not out.exists()


def test_bench_json_path_checked_first(tmp_path, capsys):
    assert main(["bench", "--only", "flow", "--json", str(tmp_path / "missing" / "b.json")]) == 2
    assert "--json" in one_error_line(capsys)
    assert main(["bench", "--only", "flow", "--json", str(tmp_path / "b.txt")]) == 2
    assert ".json" in one_error_line(capsys)


@pytest.mark.parametrize(
    "value,words",
    [
        ("{tmp}/none.csv", ["--states", "does not exist"]),
        ("{tmp}", ["--states", "folder"]),
    ],
)
def test_bad_states_path(value, words, tmp_path, capsys, no_compute):
    assert (
        main(["solve", *JOINT, "--problem", "reach", "--states", value.format(tmp=tmp_path)]) == 2
    )
    line = one_error_line(capsys)
    assert all(w in line for w in words), line


def test_states_csv_bounded_by_the_memory_limit(tmp_path, capsys, monkeypatch, no_compute):
    states = _states(tmp_path, "qdot,phi\n" + "0.1,0.1\n" * 1000)
    monkeypatch.setenv("REACHSET_MEMORY_LIMIT", "4K")
    assert main(["solve", *JOINT, "--problem", "brake", "--states", str(states)]) == 2
    line = one_error_line(capsys)
    assert "--states" in line and "the limit is" in line and "KiB" in line


# --- CSV contents -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "text,words",
    [
        ("x,y\n1,2\n", ["qdot,phi"]),
        ("", ["qdot,phi"]),
        ("qdot,phi\n", ["no data rows"]),
        ("qdot,phi\n1,2\n3,4,5\n", ["line 3", "3 fields", "header has 2"]),
        ("qdot,phi\n1,2\n3\n", ["line 3", "1 fields"]),
        ("qdot,phi\n1,2\n3,abc\n", ["line 3", "numbers", "abc"]),
        ("qdot,phi\n1,2\n1_0,0.1\n", ["line 3", "numbers", "1_0"]),  # not Python's 10
        ("qdot,phi\n1,2\n\n3,inf\n", ["line 4", "finite"]),
        ("qdot,phi\n1,2\n3,nan\n", ["line 3", "finite"]),
        (b"qdot,phi\n1,2\n0.5,0.\xe91\n", ["line 3", "UTF-8", "0xe9", "s.csv"]),
        (b"\xff\xfeq\x00d\x00", ["line 1", "UTF-8", "0xff"]),  # UTF-16
        (b"qdot,phi\n1,2\x00\n", ["line 2"]),
    ],
)
def test_bad_csv_is_one_line_naming_the_line(text, words, tmp_path, capsys, no_compute):
    states = _states(tmp_path, text)
    assert main(["solve", *JOINT, "--problem", "reach", "--states", str(states)]) == 2
    line = one_error_line(capsys)
    assert "--states" in line and all(w in line for w in words), line


def test_csv_accepts_bom_blank_lines_spaces_and_column_order(tmp_path):
    from sweeps.cli.solve import read_states

    path = _states(tmp_path, b"\xef\xbb\xbf PHI , qdot,note\r\n0.1, 0.6,a\r\n\r\n-0.2,0.3,b\r\n")
    assert read_states(path).tolist() == [[0.6, 0.1], [0.3, -0.2]]


# --- solve: output contract, vectorized records against the per-row reference -------------------
@slow  # two cold compiles of the solver blocks (~1.5 min)
def test_solve_writes_json_lines_in_order(tmp_path, capsys):
    states = _states(tmp_path)
    out = tmp_path / "out.jsonl"
    assert (
        main(["solve", *JOINT, "--problem", "brake", "--states", str(states), "--out", str(out)])
        == 0
    )
    rows = [strict_loads(line) for line in out.read_text().splitlines()]
    assert [r["qdot"] for r in rows] == [0.6, 0.2, 5.0]
    assert rows[0]["feasible"] and rows[0]["arcs"][0]["u"] == "boundary"
    assert rows[2] == {
        "qdot": 5.0,
        "phi": 0.0,
        "feasible": False,
        "t_f": None,
        "reason": rows[2]["reason"],
    }
    assert sum(a["duration"] for a in rows[1]["arcs"]) == pytest.approx(rows[1]["t_f"])
    assert [p.name for p in tmp_path.iterdir() if ".tmp" in p.name] == []
    # stdout gives the same lines
    assert main(["solve", *JOINT, "--problem", "brake", "--states", str(states)]) == 0
    assert capsys.readouterr().out == out.read_text()


@slow  # the solver blocks of `reachset solve` (~1.5 min cold)
def test_solve_with_a_plot(tmp_path):
    states = _states(tmp_path)
    out, svg = tmp_path / "out.jsonl", tmp_path / "t.svg"
    assert (
        main(
            [
                "solve",
                *JOINT,
                "--problem",
                "reach",
                "--states",
                str(states),
                "--out",
                str(out),
                "--plot",
                str(svg),
            ]
        )
        == 0
    )
    assert len(out.read_text().splitlines()) == 3 and svg.read_text().lstrip().startswith("<")


@slow  # the solver blocks of `reachset solve` (~1.5 min cold)
@pytest.mark.parametrize(
    "sqrt_esl,damping,problem",
    [
        (0.43, 0.21, "brake"),
        (2.9, 0.083, "reach"),
        (0.15, 0.0, "brake"),
        (1.2, 0.6, "reach"),
    ],
)
def test_vectorized_records_equal_the_per_row_reference(sqrt_esl, damping, problem):
    """record_lines gives, row by row, the record of the API's one-state Solution
    (`reachset.api.solution_from(...).to_record()`, scalar flows per arc), including the
    origin, states outside, and physical units; the inputs in rad/s agree to 1e-12."""
    import jax

    from reachset import Joint, api
    from sweeps.cli import solve as S

    joint = Joint.physical(7.0, 0.3, sqrt_esl * 1.7 / np.sqrt(7.0 / 0.3), 1.7, damping=damping)
    rng = np.random.default_rng(3)
    qdot = rng.uniform(-2.5, 2.5, 300) * 1.7
    phi = rng.uniform(-1.3, 1.3, 300) * float(joint.phi_max)
    states = np.stack([qdot, phi], 1)
    states[:3] = [[0.0, 0.0], [1e-3, 0.0], [0.0, 1e-4]]
    sols, inside = S.solve_chunk(joint, problem, states)
    lines = S.record_lines(joint, problem, states, sols, inside)
    assert 0.1 < np.mean(sols.feasible) < 0.95
    for i, (q, p) in enumerate(states):
        row = jax.tree_util.tree_map(lambda a, i=i: a[i], sols)
        ref = api.solution_from(joint, problem, (q, p), row, bool(inside[i])).to_record()
        got = strict_loads(lines[i])
        u_got = [(a.pop("u_start"), a.pop("u_end")) for a in got.get("arcs", [])]
        u_ref = [(a.pop("u_start"), a.pop("u_end")) for a in ref.get("arcs", [])]
        assert json.dumps(got) == json.dumps(ref), i
        np.testing.assert_allclose(u_got, u_ref, rtol=1e-12, atol=1e-12 * 1.7)
        for k, (u0, u1) in zip([a["u"] for a in got.get("arcs", [])], u_got, strict=True):
            if k != "boundary":  # bang arcs: +-u_max exactly; boundary arcs: |qdot| <= u_max
                assert u0 == u1 == (1.7 if k == "+max" else -1.7)
            else:  # within the bound itself, not rounding beyond it
                assert max(abs(u0), abs(u1)) <= 1.7


# slow: ~60 s cold; chunking bits are also checked by tests/test_batching.py
@pytest.mark.slow
def test_chunked_solve_equals_one_call():
    from reachset import Joint
    from sweeps.cli import solve as S

    joint = Joint.normalized(0.7, 0.15)
    rng = np.random.default_rng(5)
    states = np.stack([rng.uniform(-2, 2, 700), rng.uniform(-0.8, 0.8, 700)], 1)
    whole = list(S.solve_lines(joint, "reach", states, progress=False))
    chunked = list(S.solve_lines(joint, "reach", states, chunk=256, progress=False))
    assert chunked == whole


@slow  # the solver blocks of `reachset solve` (~1.5 min cold)
def test_states_beyond_float_range_are_outside(tmp_path, capsys):
    # phi / (u_max / omega) overflows: the state is outside R, and the line is strict JSON
    states = _states(tmp_path, "qdot,phi\n1e308,1e308\n0.001,0\n")
    assert (
        main(
            [
                "solve",
                "--stiffness",
                "1e4",
                "--inertia",
                "1e-4",
                "--phi-max",
                "1e-5",
                "--u-max",
                "1e-2",
                "--damping",
                "0.2",
                "--problem",
                "reach",
                "--states",
                str(states),
            ]
        )
        == 0
    )
    rows = [strict_loads(line) for line in capsys.readouterr().out.splitlines()]
    assert rows[0]["feasible"] is False and "outside" in rows[0]["reason"]
    assert rows[1]["feasible"] is True


# --- progress -------------------------------------------------------------------------------
def test_progress_logs_lines_when_not_a_terminal():
    from sweeps.cli.progress import Progress

    buf = io.StringIO()
    with Progress(
        100, "solve (brake)", "states", delay=0, interval=0, stream=buf, heartbeat=False
    ) as bar:
        for _ in range(4):
            bar.update(25)
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("reachset: solve (brake): 25/100 states (25%)")
    assert "left" in lines[0] and lines[-1].startswith("reachset: solve (brake): 100/100")
    quiet = io.StringIO()
    with Progress(100, "x", delay=60, stream=quiet) as bar:  # a short job says nothing
        bar.update(100)
    assert quiet.getvalue() == ""


def test_progress_heartbeat_while_one_step_runs_long():
    import time

    from sweeps.cli.progress import Progress

    buf = io.StringIO()
    with Progress(10, "solve (reach)", "states", delay=0, interval=0.05, stream=buf) as bar:
        time.sleep(0.3)  # (a compile)
        bar.update(10)
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("reachset: solve (reach): 0/10 states (0%)")
    assert lines[-1].startswith("reachset: solve (reach): 10/10 states done")


def test_progress_is_a_bar_on_a_terminal():
    from sweeps.cli.progress import Progress

    buf = io.StringIO()
    with Progress(10, "solve", "states", delay=0, stream=buf, tty=True) as bar:
        bar.update(10)
    assert "solve:" in buf.getvalue() and "0/10 " in buf.getvalue()


# --- main: user OSErrors are one line ------------------------------------------------------------
@pytest.mark.parametrize(
    "code,words",
    [
        (errno.ENOSPC, ["out.nc", "No space left"]),
        (errno.EACCES, ["out.nc", "Permission denied"]),
    ],
)
def test_user_oserror_is_one_line_exit_2(code, words, capsys):
    import os

    @click.command("fail-os")
    def fail():
        raise OSError(code, os.strerror(code), "out.nc")

    cli.add_command(fail)
    try:
        assert main(["fail-os"]) == 2
    finally:
        cli.commands.pop("fail-os")
    line = one_error_line(capsys)
    assert all(w in line for w in words), line


@slow  # the solver blocks of `reachset solve` (~1.5 min cold)
def test_broken_pipe_is_quiet(tmp_path, monkeypatch, capsys):
    """`reachset solve ... | head -n 1`: the reader left; exit quietly, no traceback."""

    class ClosedPipe(io.StringIO):
        def write(self, text):
            raise BrokenPipeError(errno.EPIPE, "Broken pipe")

    path = _states(tmp_path)
    monkeypatch.setattr(sys, "stdout", ClosedPipe())
    assert main(["solve", *JOINT, "--problem", "brake", "--states", str(path)]) in (1, 141)
    assert "Traceback" not in capsys.readouterr().err


# --- sets -------------------------------------------------------------------------------------
def test_sets_sequences_need_the_random_method(tmp_path, capsys):
    out = tmp_path / "o.nc"
    assert main(["sets", *JOINT, "--out", str(out), "--sequences", "5000"]) == 2
    assert "--sequences applies to --method random only" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_sets_default_raster_is_extremal_and_covers_the_exact_sets(tmp_path):
    """The default raster (extremal families) against the exact polygons: IoU of the masks with
    the cells whose centres lie inside the exact R and B (matplotlib's Path, not our code)."""
    out = tmp_path / "sets.nc"
    assert main(["sets", "--damping", "0.7", "--sqrt-esl", "2.0", "--out", str(out)]) == 0
    ds = xr.open_dataset(out)
    for name, iou in _iou_against_exact_polygons(ds).items():
        assert iou >= 0.99, name
    assert json.loads(ds.attrs["parameters"])["method"] == "extremal"


def _iou_against_exact_polygons(ds) -> dict:
    """{set: IoU of its mask with the cells whose centres lie inside its exact polygon} of a
    `reachset sets` file (matplotlib's Path, not our code)."""
    from matplotlib.path import Path as MplPath

    qq, pp = np.meshgrid(ds.qdot.values, ds.phi.values, indexing="ij")
    centres = np.stack([qq.ravel(), pp.ravel()], axis=1)
    out = {}
    for name in ("reachable", "brakable"):
        poly = np.stack([ds[f"{name}_qdot"].values, ds[f"{name}_phi"].values], axis=1)
        exact = MplPath(poly).contains_points(centres).reshape(qq.shape)
        mask = ds[f"{name}_mask"].values.astype(bool)
        out[name] = (mask & exact).sum() / (mask | exact).sum()
    return out


@pytest.mark.slow
def test_sets_extent_gives_a_small_set_its_own_grid(tmp_path):
    """At large sqrt(e_SL) R spans a few cells of the shared grid; `--extent reachable` gives
    it the whole raster, still against the exact polygon (matplotlib's Path), and B's mask
    fills that window."""
    joint = ["--damping", "0.57", "--sqrt-esl", "36.1"]
    for extent, r_cells in (("both", (1, 200)), ("reachable", (20_000, 65_536))):
        out = tmp_path / f"{extent}.nc"
        assert main(["sets", *joint, "--extent", extent, "--out", str(out)]) == 0
        ds = xr.open_dataset(out)
        for name, iou in _iou_against_exact_polygons(ds).items():
            assert iou >= 0.99, (extent, name)
        assert r_cells[0] <= ds.reachable_mask.values.sum() <= r_cells[1], extent
        assert json.loads(ds.attrs["parameters"])["extent"] == extent
    assert ds.brakable_mask.values.all()  # R's box lies inside B there
    assert np.isfinite(ds.min_time_brake.values).all()


@slow  # a `reachset sets` run with its plot (~45 s cold)
def test_sets_writes_the_interface_layout(tmp_path):
    out = tmp_path / "sets.nc"
    png = tmp_path / "sets.png"
    assert (
        main(
            [
                "sets",
                "--damping",
                "0.21",
                "--sqrt-esl",
                "0.43",
                "--out",
                str(out),
                "--plot",
                str(png),
                "--cells",
                "32",
                "--method",
                "random",
                "--sequences",
                "2000",
            ]
        )
        == 0
    )
    ds = xr.open_dataset(out)
    for name in ("reachable", "brakable"):
        assert ds[f"{name}_qdot"].dims == ds[f"{name}_phi"].dims == ("vertex",)
        assert not np.isnan(ds[f"{name}_qdot"]).any()
    for name in ("reachable_mask", "brakable_mask", "min_time_reach", "min_time_brake"):
        assert ds[name].dims == ("qdot", "phi")
    assert api_cf.problems(ds) == []  # CF: units and long_name everywhere, flags
    for name in ds.data_vars:  # xarray's own plot works on every variable
        if "xy" in ds[name].dims:  # a polygon's columns (labels qdot, phi): one line each
            ds[name].plot.line(x="vertex", hue="xy")
        else:
            ds[name].plot()
    assert "sets" in ds.attrs["command_line"] and ds.attrs["reachset_version"]
    assert json.loads(ds.attrs["parameters"])["damping"] == pytest.approx(0.21)
    assert png.stat().st_size > 0


# --- the process entry point: `run` ends the process without Python's teardown ------------------

RUN = """
import atexit, sys, threading
out, mode = sys.argv[1], sys.argv[2]
atexit.register(lambda: open(out, "w").write("atexit ran"))
if mode == "thread":  # a non-daemon thread still running: the normal exit
    threading.Thread(target=__import__("time").sleep, args=(0.5,)).start()
sys.argv = ["reachset", "info", "--sqrt-esl", sys.argv[3], "--damping", "0.3", "--json"]
from sweeps.cli import run
run()
"""


@pytest.mark.parametrize("mode", ["plain", "thread"])
@pytest.mark.parametrize(("sqrt_esl", "code"), [("1.3", 0), ("-1", 2)])
def test_run_keeps_the_exit_code_the_output_and_the_atexit_handlers(tmp_path, mode, sqrt_esl, code):
    flag = tmp_path / "flag"
    done = subprocess.run(
        [sys.executable, "-c", RUN, str(flag), mode, sqrt_esl],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == code, done.stderr[-2000:]
    assert flag.read_text() == "atexit ran"
    if code == 0:
        assert json.loads(done.stdout)["sqrt_esl"] == 1.3  # the whole output, flushed
    else:
        assert done.stderr.count("\n") == 1 and "--sqrt-esl" in done.stderr


def test_sets_file_has_the_interface_polygons(tmp_path):
    """`reachable_boundary` and `brakable_boundary` over (vertex, xy), as the interface names
    them: closed counter-clockwise polygons (shoelace area > 0) in physical units, equal to the
    qdot/phi pair, spanning |phi| <= phi_max exactly."""
    out = tmp_path / "sets.nc"
    phys = ["--stiffness", "31", "--inertia", "0.6", "--damping", "0.37"]
    phys += ["--phi-max", "0.042", "--u-max", "1.3"]
    assert main(["sets", *phys, "--out", str(out), "--no-raster"]) == 0
    ds = xr.open_dataset(out)
    assert api_cf.problems(ds) == []
    assert list(ds.xy.values) == ["qdot", "phi"]
    for name in ("reachable", "brakable"):
        poly = ds[f"{name}_boundary"]
        assert poly.dims == ("vertex", "xy")
        np.testing.assert_array_equal(poly.sel(xy="qdot"), ds[f"{name}_qdot"])
        np.testing.assert_array_equal(poly.sel(xy="phi"), ds[f"{name}_phi"])
        q, p = poly.values.T
        np.testing.assert_array_equal(poly.values[0], poly.values[-1])
        assert 0.5 * np.sum(q[:-1] * p[1:] - q[1:] * p[:-1]) > 0
        assert np.max(np.abs(p)) == pytest.approx(0.042, rel=1e-9)


@pytest.mark.parametrize(
    "args, option",
    [
        (["info", "--sqrt-esl", "1_5"], "--sqrt-esl"),
        (["info", "--stiffness", "1_000", "--inertia", "1", "--damping", "0.1",
          "--phi-max", "0.1", "--u-max", "1"], "--stiffness"),
        (["map", "--sqrt-esl", "0.1,1_0", "--out", "m.nc"], "--sqrt-esl"),
        (["map", "--damping", "0:0.5:1_0", "--out", "m.nc"], "--damping"),
        (["sets", "--cells", "1_024", "--out", "s.nc"], "--cells"),
        (["sets", "--method", "random", "--seed", "1_0", "--out", "s.nc"], "--seed"),
        (["sets", "--extent", "1_0,2", "--out", "s.nc"], "--extent"),
        (["brake", "--phi-max", "0_1"], "--phi-max"),
        (["brake", "--push-direction", "1,0,1_0"], "--push-direction"),
        (["brake", "--stiffness", "2_00"], "--stiffness"),
        (["brake", "--batch", "1_6"], "--batch"),
        (["design", "--minimize", "brake_time", "--state", "1_0,0", "--out", "d.nc"], "--state"),
    ],
)  # fmt: skip
def test_digit_separators_are_refused_everywhere(args, option, tmp_path, capsys, no_compute,
                                                 monkeypatch):  # fmt: skip
    """Python reads "1_5" as 15 (`reachset info --sqrt-esl 1_5` gave sqrt(e_SL) = 15, found by
    an audit): every number a user types is refused with a separator, one line naming it."""
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    line = one_error_line(capsys)
    assert option in line, line
