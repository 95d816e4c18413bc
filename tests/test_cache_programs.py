"""`reachset._programs.jit` (issue 14 item 1): reachset's own whole-array programs (the exact
polygons, the switching curves, the extremal raster of `reachset sets`) are traced once per
machine. A second call finds the exported program on disk instead of tracing; the bits are
the same with the cache, without it and in a second process. The programs are checked against
the undecorated functions run eagerly, op by op (not bitwise: XLA folds the constants of an
eager call differently from one program, a few ulps)."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from reachset import _cache, _programs
from reachset.manifolds import _curves
from reachset.sets import brakable_boundary, reachable_boundary
from tests.tiers import tiered

ROOT = Path(__file__).resolve().parents[1]
JOINTS = [(1.0, 0.0), (0.05, 0.5), (20.0, 0.3), (1.0, 0.97)]  # D = 0, small/large sqrt_esl, D 0.97


@pytest.fixture
def folder(tmp_path, monkeypatch):
    """A fresh program folder and no program in memory (before and after)."""
    monkeypatch.setattr(_cache, "programs_folder", lambda: tmp_path)
    _programs._compiled.cache_clear()
    yield tmp_path
    _programs._compiled.cache_clear()


def _no_export(*_):
    raise AssertionError("traced again: the program should come from the disk")


def test_second_call_loads_the_program_and_gets_the_same_bits(folder, monkeypatch):
    first = np.asarray(reachable_boundary(1.0, 0.3, 16))
    assert len(list(folder.glob("*.pkl"))) == 1, "the program was not saved"
    _programs._compiled.cache_clear()
    with monkeypatch.context() as m:
        m.setattr(_programs, "export", _no_export)
        again = np.asarray(reachable_boundary(1.0, 0.3, n=16))  # n by keyword: same program
    _programs._compiled.cache_clear()
    monkeypatch.setattr(_cache, "programs_folder", lambda: None)  # the cache off
    off = np.asarray(reachable_boundary(1.0, 0.3, 16))
    np.testing.assert_array_equal(again, first)
    np.testing.assert_array_equal(off, first)
    assert len(list(folder.glob("*.pkl"))) == 1


def test_executable_names_follow_the_devices_and_the_xla_flags(monkeypatch):
    devices = jax.local_devices()
    name = _programs.executable_name("p", devices[:1])
    assert _programs.executable_name(None, devices[:1]) is None
    assert _programs.executable_name("q", devices[:1]) != name
    assert _programs.executable_name("p", devices[:1], (("opt", 1),)) != name
    if len(devices) > 1:
        assert _programs.executable_name("p", devices[1:2]) != name
    monkeypatch.setenv(
        "XLA_FLAGS", os.environ.get("XLA_FLAGS", "") + " --xla_cpu_enable_fast_math=false"
    )
    assert _programs.executable_name("p", devices[:1]) != name


# one process: reachable_boundary's bits (hex). argv[1]: "plain"; "no-lowering" (tracing or
# lowering fails); "both" (JAX's cache is written too, as a version without the guard of
# `compile_kept` would)
BOUNDARY = """
import sys, contextlib, numpy as np
from reachset import _programs
from reachset.sets import reachable_boundary
def refuse(*_):
    raise AssertionError("traced or lowered again: the executable should come from the disk")
if sys.argv[1] == "no-lowering":
    _programs.program = _programs.export = _programs.compile_kept = refuse
if sys.argv[1] == "both":
    _programs._not_in_jax_cache = contextlib.nullcontext
print(np.asarray(reachable_boundary(1.5, 0.4, 16)).tobytes().hex())
"""


def test_executables_are_kept_and_never_from_jax_cache(tmp_path):
    """Whole processes, each with the bits of the first:
    - the first keeps the executable beside the program; the second loads it, neither tracing
      nor lowering; a corrupt executable is a miss;
    - JAX's cache holds the program (written by an older version) but the folder lacks its
      executable: the program is lowered and JAX's executable used, and not serialized again
      (an executable read from JAX's cache loses its object code: the next process would fail,
      "Function ... not found")."""
    cache = tmp_path / "cache"
    exe = cache / "programs"

    def run(mode):
        done = subprocess.run(
            [sys.executable, "-c", BOUNDARY, mode],
            env=_env(cache),
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert done.returncode == 0, done.stderr[-3000:]
        return done.stdout.strip()

    first = run("plain")
    assert len(list(exe.glob("*.exe"))) == 1, "the executable was not kept"
    assert run("no-lowering") == first
    for path in exe.glob("*.exe"):
        path.write_bytes(b"not an executable")
    assert run("plain") == first
    shutil.rmtree(cache)
    assert run("both") == first
    assert list(exe.glob("*.exe")) and list((cache / "jax").iterdir()), "both should hold it"
    for path in exe.glob("*.exe"):
        path.unlink()
    assert run("plain") == first
    assert not list(exe.glob("*.exe")), "an executable read from JAX's cache was kept"
    assert run("plain") == first


# one process: a program with LAPACK custom calls (Cholesky, triangular solves, eigh)
DECOUPLE = """
import numpy as np
from nbody.decouple import decouple
from reachset._programs import jit
M = np.array([[2.0, 0.3, 0.1], [0.3, 1.5, 0.2], [0.1, 0.2, 1.0]])
Q, m_q = jit(decouple)(M, np.diag([3.0, 2.0, 1.0]))
print(np.asarray(Q).tobytes().hex() + np.asarray(m_q).tobytes().hex())
"""


def test_an_executable_with_lapack_calls_runs_in_a_second_process(tmp_path):
    """The second process loads the executable without lowering, which is what initializes
    jaxlib's LAPACK kernels: loaded alone, its LAPACK calls jumped to a null pointer (a
    segfault of `reachset brake`'s second call). The same bits in both processes."""
    cache = tmp_path / "cache"

    def run():
        done = subprocess.run(
            [sys.executable, "-c", DECOUPLE],
            env=_env(cache),
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert done.returncode == 0, f"exit {done.returncode}: {done.stderr[-3000:]}"
        return done.stdout.strip()

    first = run()
    assert list((cache / "programs").glob("*.exe")), "the executable was not kept"
    assert run() == first


def test_one_program_for_every_joint_and_one_per_static_value(folder):
    for a, d in JOINTS:
        reachable_boundary(a, d, 16)
    reachable_boundary(1.0, 0.3, 32)
    assert len(list(folder.glob("*.pkl"))) == 2


@pytest.mark.parametrize(("sqrt_esl", "damping"), tiered(JOINTS, [(1.0, 0.97)]))
def test_programs_equal_the_functions_run_eagerly(folder, sqrt_esl, damping):
    """The program is the function: the same values as its op-by-op run (few ulps)."""
    for fn in (reachable_boundary, brakable_boundary):
        got = np.asarray(fn(sqrt_esl, damping, 64))
        want = np.asarray(fn.__wrapped__(sqrt_esl, damping, 64))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * np.abs(want).max())
    # the switching curves (sign, curve, point, xy): backward in time (S_b) they grow like
    # exp(D t), so each curve is compared on its own scale
    for direction in (1.0, -1.0):
        got = np.asarray(_curves(damping, direction, 4, 32))
        want = np.asarray(_curves.__wrapped__(damping, direction, 4, 32))
        scale = np.abs(want).max(axis=(2, 3), keepdims=True)
        assert np.all(np.abs(got - want) <= 1e-13 * scale)


def test_inside_another_trace_the_function_is_inlined(folder):
    """A tracer argument: no program of its own (nothing saved), the function traced inline."""
    got = jax.jit(lambda a: reachable_boundary(a, 0.3, 16))(1.0)
    assert not list(folder.glob("*.pkl"))
    want = np.asarray(reachable_boundary.__wrapped__(1.0, 0.3, 16))
    np.testing.assert_allclose(np.asarray(got), want, rtol=0, atol=1e-13 * np.abs(want).max())


# --- whole processes: `reachset sets` ---------------------------------------------------------


def _env(cache: Path, **extra) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env.update(
        PYTHONPATH=os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]),
        REACHSET_CACHE_DIR=str(cache),
        **extra,
    )
    return env


# every variable's bytes; a string coordinate (an object array: its bytes would be pointers) as
# fixed-width unicode
READ = (
    "import json, sys, xarray as xr, numpy as np; ds = xr.open_dataset(sys.argv[1]); "
    "b = lambda v: np.ascontiguousarray(v.astype(str) if v.dtype == object else v); "
    "print(json.dumps({k: b(ds[k].values).tobytes().hex() for k in sorted(ds.variables)}))"
)


def _sets(cache: Path, out: Path, joint, *flags) -> dict:
    """Run `reachset sets` in its own process; every variable of its file, as bytes (hex)."""
    a, d = joint
    argv = ["-m", "sweeps", *flags, "sets", "--sqrt-esl", str(a), "--damping", str(d)]
    done = subprocess.run(
        [sys.executable, *argv, "--out", str(out)],
        env=_env(cache),
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    read = subprocess.run(
        [sys.executable, "-c", READ, str(out)], capture_output=True, text=True, timeout=600
    )
    assert read.returncode == 0, read.stderr[-3000:]
    return json.loads(read.stdout)


def _same_bits(got: dict, want: dict, what: str) -> None:
    assert got.keys() == want.keys()
    differ = [k for k in want if got[k] != want[k]]
    assert not differ, f"{what}: {differ} differ"


@pytest.mark.slow
@pytest.mark.parametrize(("sqrt_esl", "damping"), JOINTS)
def test_sets_second_call_and_no_cache_give_the_bits_of_the_first(tmp_path, sqrt_esl, damping):
    """`reachset sets` (default options, extremal raster): the first call (empty cache), the
    second (programs and executables from the cache, no tracing) and `--no-cache` write the
    same bits in every variable."""
    cache, joint = tmp_path / "cache", (sqrt_esl, damping)
    first = _sets(cache, tmp_path / "first.nc", joint)
    assert list((cache / "programs").glob("*.pkl")), "no program was saved"
    second = _sets(cache, tmp_path / "second.nc", joint)
    off = _sets(tmp_path / "unused", tmp_path / "off.nc", joint, "--no-cache")
    assert not (tmp_path / "unused").exists(), "--no-cache wrote a cache"
    _same_bits(second, first, "second call")
    _same_bits(off, first, "--no-cache")


@pytest.mark.parametrize(("sqrt_esl", "damping"), [(2.0, 0.3), (20.0, 0.3)])
def test_clipping_of_the_switching_curves_equals_the_full_polygon_test(sqrt_esl, damping):
    """`manifolds._contains` (box, inscribed polygon, then the full test near the boundary)
    gives matplotlib's full point-in-polygon answer on every point of the curves."""
    from matplotlib.path import Path

    from reachset.manifolds import _contains

    seen = set()
    for fn, direction in ((reachable_boundary, 1.0), (brakable_boundary, -1.0)):
        polygon = np.asarray(fn(sqrt_esl, damping))
        points = np.asarray(_curves(damping, direction, 24, 256)).reshape(-1, 2)
        radius = 1e-9 * float(np.abs(polygon).max())
        want = Path(polygon).contains_points(points, radius=radius)
        np.testing.assert_array_equal(_contains(polygon, points, radius), want)
        seen |= set(want.tolist())
    assert seen == {False, True}  # points on both sides were tested


# one process: a batching-layer result (hex) and the programs kept before and after waiting.
# argv[1]: "quantities" (the joint quantities of 37 joints) or "solve" (brake and reach);
# argv[2]: "trace" or "from-export" (tracing here fails: the program must come from the disk)
BATCHED = """
import json, sys, numpy as np, jax
from reachset import _cache
from sweeps.engine import batching, programs
sys.path.insert(0, {tests!r})
from test_batching import QUANTITIES, _points, _states
from sweeps.studies import joint_quantities as jq
from sweeps.engine.solve_batch import solve
def refuse(*_):
    raise AssertionError("traced here: the program should come from the disk")
if sys.argv[2] == "from-export":
    programs.traced = refuse
if sys.argv[1] == "quantities":
    fn = jq.point_function(QUANTITIES, physical=True)
    out = batching.evaluate(fn, *_points(), block_per_device=8)
else:
    v, p = _states()
    out = [solve("brake", v, p, 0.43, 0.21, block_per_device=8),
           solve("reach", v, p, 2.5, 0.03, block_per_device=8)]
kept = lambda: len(list((_cache.programs_folder()).glob("*.pkl")))
before = kept()
programs.wait_for_loads()
bits = "".join(np.asarray(x).tobytes().hex() for x in jax.tree_util.tree_leaves(out))
print(json.dumps({{"before": before, "after": kept(), "bits": bits}}))
"""


@pytest.mark.parametrize("what", tiered(["quantities", "solve"], ["quantities"]))
def test_a_program_traced_here_and_one_from_its_export_give_the_same_bits(tmp_path, what):
    """The batching layer compiles a program traced in this process from its own lowering and
    exports it for later processes only when it waits for its background work
    (`programs.export_later`); a later process without the executable compiles the export. Both
    give the same bits (the time-optimal solver's in the slow tier)."""
    cache = tmp_path / "cache"
    code = BATCHED.format(tests=str(ROOT / "tests"))

    def run(mode):
        done = subprocess.run(
            [sys.executable, "-c", code, what, mode], env=_env(cache), capture_output=True,
            text=True, timeout=900,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr[-3000:]
        return json.loads(done.stdout.strip().splitlines()[-1])

    first = run("trace")
    assert first["before"] == 0 and first["after"] >= 1, first  # exported after the result
    for path in (cache / "programs").glob("*.exe"):
        path.unlink()  # a later process with the export only (other devices or flags)
    again = run("from-export")
    assert again["bits"] == first["bits"]
