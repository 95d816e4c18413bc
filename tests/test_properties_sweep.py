"""Property tests of the sweep store: a resumed sweep equals an uninterrupted one for random kill
points and random corruption of stored blocks, in both formats; two sweeps on one output never
both compute. Bounded examples here; the `slow` variants run many more."""

import tempfile
import threading
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import zarr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sweeps.cli import main
from sweeps.engine import runner
from sweeps.engine.store import Store
from tests.tiers import slow

CONFIG = """
[sweep]
kind = "joint"
seed = 9
chunk_size = 8

[axes]
sqrt_esl = { min = 0.05, max = 20.0, n = 9, log = true }
damping = [0.0, 0.2, 0.5, 0.9]

[quantities]
compute = ["labels", "eps_max", "qdot_max", "areas"]
"""
N_BLOCKS = 5  # 9 x 4 points, 2 rows of 4 per block
VARIABLES = ("eps_max", "region", "reach_area", "qdot_max", "brake_case")

QUIET = [HealthCheck.too_slow, HealthCheck.function_scoped_fixture]  # capsys: read per example
FAST = settings(max_examples=6, deadline=None, derandomize=True, suppress_health_check=QUIET)
MANY = settings(max_examples=60, deadline=None, suppress_health_check=QUIET)


class Stop(Exception):
    pass


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ref")
    (tmp / "c.toml").write_text(CONFIG)
    runner.run_sweep(str(tmp / "c.toml"), str(tmp / "ref.zarr"), progress=False)
    assert Store(tmp / "ref.zarr").grid().n_blocks == N_BLOCKS
    with xr.open_zarr(tmp / "ref.zarr") as ds:
        return ds.load()


def _load(out: Path) -> xr.Dataset:
    if out.suffix == ".zarr":
        with xr.open_zarr(out) as ds:
            return ds.load()
    with xr.open_dataset(out) as ds:
        return ds.load()


def _assert_equal(out: Path, reference: xr.Dataset) -> None:
    got = _load(out)
    assert sorted(got.data_vars) == sorted(reference.data_vars)
    for name in reference.data_vars:
        assert got[name].dtype == reference[name].dtype, name
        assert got[name].values.tobytes() == reference[name].values.tobytes(), name


def _killed_runs(cfg: Path, out: Path, kills: list[int]) -> None:
    """One run per entry of `kills`, each stopped after that many blocks of its own (a run that
    has fewer blocks left finishes)."""
    for i, after in enumerate(kills):
        done = []

        def hook(k, done=done, after=after):
            done.append(k)
            if len(done) > after:
                raise Stop

        try:
            runner.run_sweep(str(cfg), str(out), resume=i > 0, progress=False, after_block=hook)
        except Stop:
            pass


def _check_kills(reference, fmt: str, kills: list[int]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "c.toml"
        cfg.write_text(CONFIG)
        out = Path(tmp) / f"s.{fmt}"
        _killed_runs(cfg, out, kills)
        summary = runner.run_sweep(str(cfg), str(out), resume=True, progress=False)
        assert "wrote" in summary or "nothing to do" in summary
        _assert_equal(out, reference)
        assert sorted(p.name for p in Path(tmp).iterdir()) == [
            "c.toml",
            f"s.{fmt}",
            f"s.{fmt}.lock",
        ]


kill_lists = st.lists(st.integers(0, N_BLOCKS - 1), min_size=1, max_size=3)


@FAST
@given(fmt=st.sampled_from(["zarr", "nc"]), kills=kill_lists)
def test_resume_after_random_kills_equals_uninterrupted(reference, fmt, kills):
    _check_kills(reference, fmt, kills)


@pytest.mark.slow
@MANY
@given(fmt=st.sampled_from(["zarr", "nc"]), kills=kill_lists)
def test_resume_after_random_kills_equals_uninterrupted_many(reference, fmt, kills):
    _check_kills(reference, fmt, kills)


@st.composite
def corruptions(draw):
    """(variable, block, [row slice, column slice] inside the block, seed of the new values)."""
    name = draw(st.sampled_from(VARIABLES))
    k = draw(st.integers(0, N_BLOCKS - 1))
    r0 = draw(st.integers(0, 1))
    r1 = draw(st.integers(r0 + 1, 2))
    c0 = draw(st.integers(0, 3))
    c1 = draw(st.integers(c0 + 1, 4))
    special = draw(st.sampled_from([None, np.nan, np.inf, -0.0, 1e300]))
    return name, k, (slice(r0, r1), slice(c0, c1)), draw(st.integers(0, 2**31)), special


def _new_values(old: np.ndarray, seed: int, special) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if old.dtype.kind == "f":
        new = rng.normal(size=old.shape) * 10.0 ** rng.integers(-5, 5)
        if special is not None:
            new.flat[0] = special
        return new.astype(old.dtype)
    return rng.integers(-128, 128, old.shape).astype(old.dtype)


def _corrupt(out: Path, fmt: str, partial: bool, change) -> bool:
    """Overwrite part of one block of the store (zarr), of the working store (a partial NetCDF
    run) or of the finished NetCDF file; returns whether the bytes changed."""
    name, k, (rows, cols), seed, special = change
    grid_rows = slice(2 * k + rows.start, min(2 * k + rows.stop, 9))
    if grid_rows.start >= grid_rows.stop:
        return False
    if fmt == "nc" and not partial:
        ds = _load(out)
        old = ds[name].values[grid_rows, cols].copy()
        new = _new_values(old, seed, special)
        ds[name].values[grid_rows, cols] = new
        ds.to_netcdf(out, engine="scipy")
        return old.tobytes() != new.tobytes()
    store = out if fmt == "zarr" else out.with_name(out.name + ".partial.zarr")
    arr = zarr.open_group(store, mode="r+")[name]
    old = np.asarray(arr[grid_rows, cols])
    new = _new_values(old, seed, special)
    arr[grid_rows, cols] = new
    return old.tobytes() != new.tobytes()


def _check_corruption(reference, fmt, partial, change, capsys):
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "c.toml"
        cfg.write_text(CONFIG)
        out = Path(tmp) / f"s.{fmt}"
        name, k = change[0], change[1]
        if partial:  # every block but the last written, then the run stopped
            _killed_runs(cfg, out, [N_BLOCKS - 2])
            if k == N_BLOCKS - 1:
                k = 0
                change = (name, 0, *change[2:])
        else:
            runner.run_sweep(str(cfg), str(out), progress=False)
        changed = _corrupt(out, fmt, partial, change)
        capsys.readouterr()
        assert main(["sweep", str(cfg), "--out", str(out), "--resume", "--no-progress"]) == 0
        captured = capsys.readouterr()
        warned = [ln for ln in captured.err.splitlines() if "fails its checksum" in ln]
        assert len(warned) == int(changed), captured.err
        if changed:
            assert f"block {k} " in warned[0]
        _assert_equal(out, reference)


@slow  # hypothesis over sweep resumes (~12 s)
@FAST
@given(fmt=st.sampled_from(["zarr", "nc"]), partial=st.booleans(), change=corruptions())
def test_resume_after_random_corruption_equals_uninterrupted(
    reference, capsys, fmt, partial, change
):
    _check_corruption(reference, fmt, partial, change, capsys)


@pytest.mark.slow
@MANY
@given(fmt=st.sampled_from(["zarr", "nc"]), partial=st.booleans(), change=corruptions())
def test_resume_after_random_corruption_equals_uninterrupted_many(
    reference, capsys, fmt, partial, change
):
    _check_corruption(reference, fmt, partial, change, capsys)


@pytest.mark.parametrize("fmt", ["zarr", "nc"])
def test_second_sweep_on_a_running_output_is_refused(reference, tmp_path, capsys, fmt):
    """Sweep A stops inside its run (after block 1, holding the lock); sweep B on the same
    output, with or without --resume, exits 2 with one line and computes nothing; A then
    finishes alone and equals the uninterrupted run."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / f"s.{fmt}"
    paused, go, blocks, summary = threading.Event(), threading.Event(), [], []

    def hook(k):
        blocks.append(k)
        if len(blocks) == 2:
            paused.set()
            assert go.wait(120)

    a = threading.Thread(
        target=lambda: summary.append(
            runner.run_sweep(str(cfg), str(out), progress=False, after_block=hook)
        )
    )
    a.start()
    try:
        assert paused.wait(120)
        before = Store(out if fmt == "zarr" else tmp_path / "s.nc.partial.zarr").digests().copy()
        for extra in ((), ("--resume",)):
            capsys.readouterr()
            assert main(["sweep", str(cfg), "--out", str(out), "--no-progress", *extra]) == 2
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and "is being written by another process" in err
            assert f"{out.name}.lock" in err
        after = Store(out if fmt == "zarr" else tmp_path / "s.nc.partial.zarr").digests()
        assert np.array_equal(before, after)  # B wrote nothing
    finally:
        go.set()
        a.join(120)
    assert sorted(blocks) == list(range(N_BLOCKS))  # every block computed once, by A
    assert f"{N_BLOCKS} computed now" in summary[0]
    _assert_equal(out, reference)
