"""Property-based tests of the CLI (hypothesis), in-process through `sweeps.cli.main`:

- random VALID joints (normalized and physical, over many decades) give `info --json` that is
  strict JSON with every number finite, and `solve` lines that are strict JSON with finite
  times whose arcs add up to t_f;
- random INVALID inputs (out-of-range values, physical combinations whose derived omega, D or
  sqrt_esl overflow, bad output paths and extensions, bad CSVs) always exit 2 with exactly one
  line on stderr, no traceback, and no file written.

The default suite runs a bounded number of examples; the `slow` variants run many more.
"""

import contextlib
import io
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from sweeps.cli import main
from sweeps.cli.info import summary_text
from sweeps.cli.validate import PLOT_SUFFIXES
from tests.tiers import slow

# Exit-2 properties cost milliseconds per example; valid ones run the library (info: ~0.3 s,
# solve: ~0.5 s after one compile shared with tests/test_cli.py), so they take fewer.
FAST = settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
INFO = settings(FAST, max_examples=10)
FEW = settings(FAST, max_examples=5)
SLOW = settings(FAST, max_examples=300)
SLOW_FEW = settings(FAST, max_examples=40)


def call(args):
    """(exit code, stdout, stderr) of the console script, in this process."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in args])
    return code, out.getvalue(), err.getvalue()


def strict_loads(text):
    def refuse(name):
        raise AssertionError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def all_numbers_finite(obj) -> bool:
    if isinstance(obj, dict):
        return all(all_numbers_finite(v) for v in obj.values())
    if isinstance(obj, list):
        return all(all_numbers_finite(v) for v in obj)
    if isinstance(obj, float):
        return math.isfinite(obj)
    return True


def assert_one_error_line(code, out, err):
    assert code == 2, (code, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("reachset: error: ")
    assert "Traceback" not in err and "np.float" not in err and "array(" not in err
    return lines[0]


def g(x: float) -> str:
    return repr(float(x))


# --- strategies ---------------------------------------------------------------------------
def log_uniform(lo_exp, hi_exp):
    return st.floats(lo_exp, hi_exp, allow_nan=False).map(lambda e: float(10.0**e))


DAMPING = st.floats(0.0, 0.95, allow_nan=False)
SQRT_ESL = log_uniform(-2, 2)


@st.composite
def physical_joint(draw):
    """Physical options of a joint whose normalized values are well inside the supported
    range, with K, M, u_max over many decades (drawn through omega, sqrt_esl and D)."""
    omega = draw(log_uniform(-4, 4))
    inertia = draw(log_uniform(-6, 6))
    u_max = draw(log_uniform(-4, 4))
    a, d = draw(SQRT_ESL), draw(DAMPING)
    stiffness = omega * omega * inertia
    phi_max = a * u_max / omega
    args = [
        "--stiffness",
        g(stiffness),
        "--inertia",
        g(inertia),
        "--phi-max",
        g(phi_max),
        "--u-max",
        g(u_max),
    ]
    if draw(st.booleans()):
        args += ["--damping", g(d)]
    else:
        args += ["--joint-damping", g(2 * d * math.sqrt(stiffness) * math.sqrt(inertia))]
    return args


@st.composite
def normalized_joint(draw):
    return ["--sqrt-esl", g(draw(SQRT_ESL)), "--damping", g(draw(DAMPING))]


JOINT = st.one_of(normalized_joint(), physical_joint())


# --- valid inputs: strict, finite output --------------------------------------------------------
def _info_is_finite(args):
    code, out, err = call(["info", "--json", *args])
    assert code == 0, err
    summary = strict_loads(out)
    assert all_numbers_finite(summary)
    for key in ("omega", "sqrt_esl", "u_max", "phi_max", "qdot_max", "eps_max", "damping"):
        assert summary[key] is not None and summary[key] >= 0, key
    assert summary["omega"] > 0 and summary["phi_max"] > 0
    text = summary_text(summary)  # (what `info` without --json prints)
    assert "nan" not in text.lower() and "np." not in text


@slow  # hypothesis over `reachset info` (~20 s)
@INFO
@given(JOINT)
def test_valid_joint_gives_finite_strict_info(args):
    _info_is_finite(args)


@pytest.mark.slow
@SLOW
@given(JOINT)
def test_valid_joint_gives_finite_strict_info_thorough(args):
    _info_is_finite(args)


# States in units of (qdot_max, phi_max): the default suite stays near the sets (a few half
# periods, the solver's first window: its one compile is shared with tests/test_cli.py); the
# slow variant goes far outside them (later windows, their own compile).
NEAR_STATE = st.tuples(st.floats(-0.6, 0.6, allow_nan=False), st.floats(-1.0, 1.0, allow_nan=False))
STATE = st.tuples(st.floats(-3, 3, allow_nan=False), st.floats(-1.5, 1.5, allow_nan=False))


def _solve_is_finite(args, states, problem):
    with tempfile.TemporaryDirectory() as tmp:
        code, out, err = call(["info", "--json", *args])
        assert code == 0, err
        info = strict_loads(out)
        scale_q, scale_phi = info["qdot_max"], info["phi_max"]
        path = Path(tmp) / "s.csv"
        path.write_text(
            "qdot,phi\n" + "".join(f"{g(q * scale_q)},{g(p * scale_phi)}\n" for q, p in states)
        )
        code, out, err = call(["solve", *args, "--problem", problem, "--states", path])
        assert code == 0, err
    rows = [strict_loads(line) for line in out.splitlines()]
    assert len(rows) == len(states)
    for row in rows:
        assert all_numbers_finite(row)
        if row["feasible"]:
            assert row["t_f"] >= 0
            total = sum(arc["duration"] for arc in row["arcs"])
            assert total == pytest.approx(row["t_f"], rel=1e-9, abs=1e-12 * (1 + row["t_f"]))
            assert all(arc["u"] in ("+max", "-max", "boundary") for arc in row["arcs"])
        else:
            assert row["t_f"] is None and row["reason"]


@slow  # the solver blocks of `reachset solve`
@FEW
@given(JOINT, st.lists(NEAR_STATE, min_size=1, max_size=4), st.sampled_from(["reach", "brake"]))
def test_valid_solve_gives_finite_strict_lines(args, states, problem):
    _solve_is_finite(args, states, problem)


@pytest.mark.slow
@SLOW_FEW
@given(JOINT, st.lists(STATE, min_size=1, max_size=20), st.sampled_from(["reach", "brake"]))
def test_valid_solve_gives_finite_strict_lines_thorough(args, states, problem):
    _solve_is_finite(args, states, problem)


# --- invalid joints: one line, exit 2 ------------------------------------------------------------
BAD_NUMBER = st.one_of(
    st.just("nan"),
    st.just("inf"),
    st.just("-inf"),
    st.just("1e999"),
    st.floats(max_value=-1e-300, allow_nan=False).map(g),
    st.text("abcxyz,;", min_size=1, max_size=4),
)


@st.composite
def invalid_joint(draw):
    """(args, option the message must name): one bad value, or a physical combination whose
    derived quantity leaves the float or the supported range."""
    kind = draw(st.sampled_from(["value", "damping", "omega", "d_from_dj", "sqrt_esl"]))
    if kind == "value":
        args = draw(st.one_of(normalized_joint(), physical_joint()))
        names = [a for a in args if a.startswith("--")]
        name = draw(st.sampled_from(names))
        i = args.index(name)
        args[i + 1] = draw(BAD_NUMBER)
        return args, name
    if kind == "damping":
        d = draw(st.one_of(st.floats(0.9991, 1e300), st.floats(max_value=-1e-300)))
        return ["--sqrt-esl", "1", "--damping", g(d)], "--damping"
    e_k = draw(st.floats(-300, 300))
    e_m = draw(st.floats(-300, 300))
    if kind == "omega":  # sqrt(K / M) beyond 1e150 either way
        assume(abs(e_k - e_m) / 2 > 150.5)
        return [
            "--stiffness",
            g(10.0**e_k),
            "--inertia",
            g(10.0**e_m),
            "--phi-max",
            "1",
            "--u-max",
            "1",
            "--damping",
            "0.1",
        ], "--stiffness"
    assume(abs(e_k - e_m) / 2 < 149)
    k, m = 10.0**e_k, 10.0**e_m
    if kind == "d_from_dj":  # D_J > 0.999 * 2 sqrt(K M): D beyond the supported range
        factor = draw(log_uniform(-0.0002, 300.0))
        dj = 2 * math.sqrt(k) * math.sqrt(m) * factor
        assume(math.isfinite(dj) and dj > 0)
        omega = math.sqrt(k) / math.sqrt(m)
        return [
            "--stiffness",
            g(k),
            "--inertia",
            g(m),
            "--phi-max",
            g(1.0 / omega),
            "--u-max",
            "1",
            "--joint-damping",
            g(dj),
        ], "--joint-damping"
    # sqrt_esl = omega phi_max / u_max outside the supported range (1e-3, 1e3), or beyond the
    # float range altogether
    omega = math.sqrt(k) / math.sqrt(m)
    e_a = draw(st.one_of(st.floats(3.01, 600), st.floats(-700, -3.01)))
    e_u = draw(st.floats(-300, 300))
    e_phi = e_a + e_u - math.log10(omega)
    assume(-307 < e_phi < 308)
    return [
        "--stiffness",
        g(k),
        "--inertia",
        g(m),
        "--phi-max",
        g(10.0**e_phi),
        "--u-max",
        g(10.0**e_u),
        "--damping",
        "0.2",
    ], "--phi-max"


def _invalid_joint_is_one_line(case, command):
    args, name = case
    with tempfile.TemporaryDirectory() as tmp:
        extra = []
        if command == "sets":
            extra = ["--out", Path(tmp) / "o.nc"]
        elif command == "solve":
            states = Path(tmp) / "s.csv"
            states.write_text("qdot,phi\n0.1,0.1\n")
            extra = ["--problem", "brake", "--states", states, "--out", Path(tmp) / "o.jsonl"]
        before = sorted(os.listdir(tmp))
        line = assert_one_error_line(
            *call(
                [command, *args, *extra, "--json"]
                if command == "info"
                else [command, *args, *extra]
            )
        )
        assert sorted(os.listdir(tmp)) == before
    assert name in line, line
    assert "Infinity" not in line and "NaN" not in line


@FAST
@given(invalid_joint(), st.sampled_from(["info", "sets", "solve"]))
def test_invalid_joint_is_one_line_exit_2(case, command):
    _invalid_joint_is_one_line(case, command)


@pytest.mark.slow
@SLOW
@given(invalid_joint(), st.sampled_from(["info", "sets", "solve"]))
def test_invalid_joint_is_one_line_exit_2_thorough(case, command):
    _invalid_joint_is_one_line(case, command)


# --- invalid paths -------------------------------------------------------------------------
SUFFIX = st.one_of(
    st.text("abcdefghijklmnopqrstuvwxyz0123456789", min_size=0, max_size=5).map(
        lambda s: "." + s if s else ""
    ),
    st.sampled_from(PLOT_SUFFIXES),
)
NAME = st.text("abcdefghijklmnopqrstuvwxyz_-", min_size=1, max_size=8)


@st.composite
def bad_output(draw):
    """(command, option, path relative to a temp folder, words the message must contain)."""
    command = draw(st.sampled_from(["sets", "solve"]))
    option = draw(st.sampled_from(["--out", "--plot"]))
    good = {"--out": ".nc" if command == "sets" else ".jsonl", "--plot": ".png"}[option]
    kind = draw(st.sampled_from(["suffix", "missing", "folder"]))
    if kind == "suffix":
        suffix = draw(SUFFIX)
        allowed = (".nc", ".nc4", ".cdf", ".netcdf") if option == "--out" else PLOT_SUFFIXES
        assume(command == "sets" or option == "--plot")  # solve --out takes any name
        assume(suffix.lower() not in allowed)
        return command, option, draw(NAME) + suffix, "must end in"
    if kind == "missing":
        return command, option, f"{draw(NAME)}/{draw(NAME)}{good}", "does not exist"
    return command, option, ".", "folder"


def _bad_output_is_one_line(case):
    command, option, rel, words = case
    with tempfile.TemporaryDirectory() as tmp:
        states = Path(tmp) / "s.csv"
        states.write_text("qdot,phi\n0.1,0.1\n")
        args = [command, "--sqrt-esl", "0.5", "--damping", "0.2", option, Path(tmp) / rel]
        if command == "solve":
            args += ["--problem", "reach", "--states", states]
        elif option != "--out":
            args += ["--out", Path(tmp) / "o.nc"]
        before = sorted(os.listdir(tmp))
        line = assert_one_error_line(*call(args))
        assert sorted(os.listdir(tmp)) == before
    assert option in line and words in line, line


@FAST
@given(bad_output())
def test_bad_output_path_is_one_line_exit_2(case):
    _bad_output_is_one_line(case)


@pytest.mark.slow
@SLOW
@given(bad_output())
def test_bad_output_path_is_one_line_exit_2_thorough(case):
    _bad_output_is_one_line(case)


# --- invalid CSVs ----------------------------------------------------------------------------
NUMBER_TEXT = st.floats(-10, 10, allow_nan=False).map(g)


@st.composite
def bad_csv(draw):
    """(CSV bytes, 1-based line the message must name): a valid CSV with one defect."""
    n = draw(st.integers(1, 12))
    rows = [f"{draw(NUMBER_TEXT)},{draw(NUMBER_TEXT)}".encode() for _ in range(n)]
    lines = [draw(st.sampled_from([b"qdot,phi", b"\xef\xbb\xbfqdot,phi", b"phi,qdot"]))] + rows
    at = draw(st.integers(1, n))  # index into lines (a data line)
    kind = draw(st.sampled_from(["utf8", "extra", "missing", "word", "nonfinite"]))
    if kind == "utf8":
        pos = draw(st.integers(0, len(lines[at])))
        byte = draw(st.sampled_from([b"\xff", b"\xfe", b"\xc3", b"\x80", b"\xe9", b"\xed\xa0"]))
        lines[at] = lines[at][:pos] + byte + lines[at][pos:]
    elif kind == "extra":
        lines[at] += b"," + draw(NUMBER_TEXT).encode()
    elif kind == "missing":
        lines[at] = lines[at].split(b",")[0]
    elif kind == "word":
        lines[at] = b"1," + draw(st.sampled_from([b"abc", b"1..2", b"--1", b"0x1g", b"e"]))
    else:
        lines[at] = b"1," + draw(st.sampled_from([b"nan", b"inf", b"-inf", b"1e999"]))
    newline = draw(st.sampled_from([b"\n", b"\r\n"]))
    return newline.join(lines) + newline, at + 1


def _bad_csv_is_one_line(case):
    data, line_no = case
    with tempfile.TemporaryDirectory() as tmp:
        states = Path(tmp) / "states.csv"
        states.write_bytes(data)
        out = Path(tmp) / "o.jsonl"
        before = sorted(os.listdir(tmp))
        line = assert_one_error_line(
            *call(
                [
                    "solve",
                    "--sqrt-esl",
                    "0.5",
                    "--damping",
                    "0.2",
                    "--problem",
                    "brake",
                    "--states",
                    states,
                    "--out",
                    out,
                ]
            )
        )
        assert sorted(os.listdir(tmp)) == before
    assert "--states" in line and "states.csv" in line and f"line {line_no}:" in line, line


@FAST
@given(bad_csv())
def test_bad_csv_is_one_line_exit_2(case):
    _bad_csv_is_one_line(case)


@pytest.mark.slow
@SLOW
@given(bad_csv())
def test_bad_csv_is_one_line_exit_2_thorough(case):
    _bad_csv_is_one_line(case)


def test_valid_csv_variants_parse_to_the_same_states():
    """BOM, CRLF, spaces, column order and blank lines do not change the states read."""
    from sweeps.cli.solve import read_states

    rng = np.random.default_rng(0)
    states = rng.uniform(-1, 1, (7, 2))
    plain = "qdot,phi\n" + "".join(f"{g(q)},{g(p)}\n" for q, p in states)
    variants = [
        plain.encode(),
        b"\xef\xbb\xbf" + plain.replace("\n", "\r\n").encode(),
        ("\n phi , QDOT \n" + "".join(f" {g(p)} ,{g(q)}\n\n" for q, p in states)).encode(),
    ]
    with tempfile.TemporaryDirectory() as tmp:
        for i, data in enumerate(variants):
            path = Path(tmp) / f"v{i}.csv"
            path.write_bytes(data)
            assert read_states(path).tolist() == states.tolist(), i


# --- invalid raster extents (`reachset sets --extent`) -------------------------------------
@st.composite
def bad_extent(draw):
    """`--extent` text that names no set and is not two finite half-widths > 0."""
    if draw(st.booleans()):
        word = draw(st.text("abcdefghijklmnopqrstuvwxyz,", min_size=1, max_size=10))
        assume(word not in ("both", "reachable", "brakable"))
        return word
    good = st.floats(1e-6, 1e6)
    bad = st.one_of(st.floats(max_value=0.0), st.sampled_from([math.inf, -math.inf, math.nan]))
    pair = draw(st.sampled_from([(bad, good), (good, bad), (bad, bad)]))
    values = [draw(pair[0]), draw(pair[1])] + draw(st.lists(good, max_size=1))
    assume(len(values) != 2 or not all(math.isfinite(x) and x > 0 for x in values))
    return ",".join(repr(x) for x in values)


@FAST
@given(bad_extent())
def test_bad_extent_is_one_line_exit_2(extent):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "o.nc"
        code, _, err = call(
            ["sets", "--damping", "0.3", "--sqrt-esl", "2", "--out", out, "--extent", extent]
        )
        assert code == 2 and not out.exists()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "--extent" in lines[0] and "Traceback" not in err, err
