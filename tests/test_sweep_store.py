"""The sweep store and its guards: Zarr written in place and opened lazily, per-block checksums
(a changed block is redone), the config hash and version in the output, the output's lock,
stale temporaries, and bad output names refused before any compute."""

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import zarr

from sweeps.cli import main
from sweeps.engine import output, runner
from sweeps.engine.store import Grid, Store
from tests.tiers import slow

ROOT = Path(__file__).resolve().parents[1]

CONFIG = """
[sweep]
kind = "joint"
seed = 4
chunk_size = 12
{out}

[axes]
sqrt_esl = {{ min = 0.05, max = 20.0, n = 11, log = true }}
damping = [0.0, 0.1, 0.4, 0.7, 0.9]

[quantities]
compute = ["labels", "eps_max", "areas"]
"""


def _cfg(tmp_path, out_line="", name="c.toml", text=CONFIG) -> Path:
    cfg = tmp_path / name
    cfg.write_text(text.format(out=out_line))
    return cfg


def _run(cfg, *args):
    return main(["sweep", str(cfg), "--no-progress", *args])


def _same(a: xr.Dataset, b: xr.Dataset) -> None:
    assert sorted(a.data_vars) == sorted(b.data_vars)
    for name in a.data_vars:
        assert a[name].dims == b[name].dims and a[name].dtype == b[name].dtype, name
        assert a[name].values.tobytes() == b[name].values.tobytes(), name


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted NetCDF run of CONFIG, in memory."""
    tmp = tmp_path_factory.mktemp("ref")
    cfg = _cfg(tmp)
    assert _run(cfg, "--out", str(tmp / "ref.nc")) == 0
    with xr.open_dataset(tmp / "ref.nc") as ds:
        return ds.load()


# --- the grid --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "shape, chunk",
    [
        ((11, 5), 12),
        ((11, 5), 3),
        ((11, 5), 1000),
        ((4, 3, 100), 256),
        ((4, 3, 100), 512),
        ((7,), 3),
        ((2, 3, 4, 5), 7),
        ((2, 3, 4, 5), 1),
    ],
)
def test_blocks_tile_the_grid_in_flat_order(shape, chunk):
    """Brute force: blocks are contiguous flat ranges covering every point once, each exactly
    its region of the C-ordered array, at most chunk_size points, equal to the zarr chunks."""
    grid = Grid(tuple(f"d{i}" for i in range(len(shape))), shape, chunk)
    flat = np.arange(grid.n_points).reshape(shape)
    seen, end = np.zeros(grid.n_points, int), 0
    for k in range(grid.n_blocks):
        lo, hi, region = grid.block(k)
        assert lo == end and 0 < hi - lo <= chunk or hi - lo == 1
        assert np.array_equal(flat[region].ravel(), np.arange(lo, hi))
        starts = [s.start or 0 for s in region]
        # on a chunk boundary
        assert all(st % c == 0 for st, c in zip(starts, grid.chunks, strict=True))
        assert all(n <= c for n, c in zip(grid.block_shape(k), grid.chunks, strict=True))
        seen[lo:hi] += 1
        end = hi
    assert end == grid.n_points and np.all(seen == 1)


# --- the zarr store --------------------------------------------------------------------------


class FakeStudy:
    """A study without jax: string coordinates, trailing dims, int32/bool/float results, a dim
    without a coordinate of its own (sizes from the others), and values from the flat index."""

    def parse(self, doc):
        return doc["sweep"]["seed"]

    def size(self, spec):
        return 3 * 7

    def dims(self, spec):
        return ("cell", "replicate")

    def coords(self, spec):
        return {
            "cell": ("cell", np.array([10.0, 20.0, 30.0])),
            "controller": ("controller", np.array(["off", "per-joint"]), {"long_name": "law"}),
            "label": ((), "fake"),
        }

    def chunk_size(self, spec):
        return 5

    def variables(self, spec):
        return {"time": (("controller",), {"units": "s"}), "flag": ((), {})}

    def attrs(self, spec):
        return {"about": "a fake study"}

    def summary(self, spec, ds):
        return f"count: {int(ds['count'].sum())} in all"

    def failures(self, spec, ds):
        odd = int((~ds.flag).sum())
        return f"{odd} of {ds.flag.size} points are odd" if spec == 3 else None

    def compute(self, spec, lo, hi):
        i = np.arange(lo, hi)
        return {
            "time": np.stack([i * 0.5 + spec, -i * 1.0], axis=1),
            "count": (i * 3).astype(np.int32),
            "flag": i % 2 == 0,
        }


@pytest.mark.parametrize("fmt", ["zarr", "nc"])
def test_study_protocol_round_trip(tmp_path, monkeypatch, fmt):
    from sweeps import studies

    monkeypatch.setitem(studies.STUDIES, "fake", "tests.test_sweep_store:FakeStudy")
    cfg = tmp_path / "f.toml"
    cfg.write_text('[sweep]\nkind = "fake"\nseed = 2\n')
    out = tmp_path / f"f.{fmt}"
    message = runner.run_sweep(str(cfg), str(out), progress=False)
    assert "6 blocks" in message  # 3 x (5 + 2)
    assert message.endswith(f"\ncount: {3 * sum(range(21))} in all")
    ds = _load_any(out)
    assert ds.time.dims == ("cell", "replicate", "controller") and ds.time.shape == (3, 7, 2)
    i = np.arange(21).reshape(3, 7)
    np.testing.assert_array_equal(ds.time.values[..., 0], i * 0.5 + 2)
    np.testing.assert_array_equal(ds["count"].values, i * 3)
    assert ds["count"].dtype == np.int32 and ds.flag.dtype == bool
    assert list(ds.controller.values) == ["off", "per-joint"] and ds.time.attrs["units"] == "s"
    assert ds.controller.attrs["long_name"] == "law"  # a string coordinate's too (NetCDF lost it)
    assert ds.attrs["about"] == "a fake study" and ds.attrs["study"] == "fake"
    assert "nothing to do" in runner.run_sweep(str(cfg), str(out), progress=False)


def test_study_failures_exit_3_with_one_line_and_keep_the_output(tmp_path, monkeypatch, capsys):
    from sweeps import studies

    monkeypatch.setitem(studies.STUDIES, "fake", "tests.test_sweep_store:FakeStudy")
    for seed, rc in ((2, 0), (3, 3)):
        cfg = tmp_path / f"f{seed}.toml"
        cfg.write_text(f'[sweep]\nkind = "fake"\nseed = {seed}\n')
        capsys.readouterr()
        assert main(["sweep", str(cfg), "--out", str(tmp_path / f"f{seed}.zarr")]) == rc
        err = capsys.readouterr().err
        assert err == ("" if rc == 0 else "reachset: error: 10 of 21 points are odd\n")
        assert Store(tmp_path / f"f{seed}.zarr").attrs()["complete"] == 1


def _load_any(out: Path) -> xr.Dataset:
    if out.suffix == ".zarr":
        with xr.open_zarr(out) as ds:
            return ds.load()
    with xr.open_dataset(out) as ds:
        return ds.load()


def test_default_zarr_store_is_written_in_place_and_opens_lazily(tmp_path, reference):
    cfg = _cfg(tmp_path, 'out = "s.zarr"')
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        assert _run(cfg) == 0  # sweep.out, format from its suffix
    finally:
        os.chdir(cwd)
    store = tmp_path / "s.zarr"
    assert (store / "zarr.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "s.zarr", "s.zarr.lock"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = xr.open_zarr(store)
    import dask.array

    assert isinstance(ds.eps_max.data, dask.array.Array)
    assert ds.eps_max.data.chunksize == (2, 5)  # one block: 2 rows of 5 (chunk_size 12)
    _same(ds.load(), reference)
    attrs = ds.attrs
    assert attrs["config_hash"] == reference.attrs["config_hash"] and attrs["seed"] == 4
    assert attrs["reachset_version"] and attrs["command_line"].startswith("reachset sweep ")
    assert attrs["config"] == CONFIG.format(out='out = "s.zarr"') and attrs["complete"] == 1
    assert json.loads(attrs["parameters"])["sweep"]["seed"] == 4
    assert all(s == "ok" for s in Store(store).verify().values())


def _corrupt_zarr(store: Path, name: str, k: int, value) -> None:
    grid = Store(store).grid()
    _, _, region = grid.block(k)
    arr = zarr.open_group(store, mode="r+")[name]
    arr[region] = np.full(grid.block_shape(k), value, arr.dtype)


def test_changed_block_of_a_finished_store_is_redone(tmp_path, reference, capsys):
    cfg = _cfg(tmp_path)
    out = tmp_path / "s.zarr"
    assert _run(cfg, "--out", str(out)) == 0
    _corrupt_zarr(out, "eps_max", 2, 123.0)
    _corrupt_zarr(out, "region", 4, 7)
    capsys.readouterr()
    assert _run(cfg, "--out", str(out)) == 2  # without --resume: refused, nothing touched
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "fail their checksum" in err and "--resume" in err
    assert _run(cfg, "--out", str(out), "--resume") == 0
    captured = capsys.readouterr()
    assert "2 computed now" in captured.out
    lines = captured.err.splitlines()
    assert len(lines) == 2 and all("checksum" in ln and "recomputing" in ln for ln in lines)
    assert "block 2 " in lines[0] and "block 4 " in lines[1]
    with xr.open_zarr(out) as ds:
        _same(ds.load(), reference)


def test_finished_store_is_unfinished_while_its_blocks_are_redone(tmp_path, reference):
    cfg = _cfg(tmp_path)
    out = tmp_path / "s.zarr"
    assert _run(cfg, "--out", str(out)) == 0
    _corrupt_zarr(out, "reach_area", 5, 0.5)
    seen = []
    summary = runner.run_sweep(
        str(cfg),
        str(out),
        resume=True,
        progress=False,
        after_block=lambda k: seen.append(Store(out).attrs()["complete"]),
    )
    assert seen == [0] and "1 computed now" in summary
    assert Store(out).attrs()["complete"] == 1
    with xr.open_zarr(out) as ds:
        _same(ds.load(), reference)


def test_store_killed_while_created_or_finished(tmp_path, reference):
    """A kill inside `create` (before the digest array exists) starts the store again; a kill
    inside `finish` (before the metadata were consolidated) is finished on the next run."""
    import shutil

    cfg = _cfg(tmp_path)
    out = tmp_path / "s.zarr"

    def stop(k):
        raise RuntimeError

    with pytest.raises(RuntimeError):
        runner.run_sweep(str(cfg), str(out), progress=False, after_block=stop)
    shutil.rmtree(out / "_blocks")
    assert "6 computed now" in runner.run_sweep(str(cfg), str(out), progress=False)
    meta = json.loads((out / "zarr.json").read_text())
    meta.pop("consolidated_metadata")
    (out / "zarr.json").write_text(json.dumps(meta))
    assert "nothing to do" in runner.run_sweep(str(cfg), str(out), progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with xr.open_zarr(out) as ds:
            _same(ds.load(), reference)


def test_changed_block_of_a_finished_netcdf_is_redone(tmp_path, reference, capsys):
    cfg = _cfg(tmp_path)
    out = tmp_path / "s.nc"
    assert _run(cfg, "--out", str(out)) == 0
    with xr.open_dataset(out) as ds:
        bad = ds.load()
    bad["eps_max"][3, 1] = -1.0  # inside block 1 (rows 2-3)
    bad.to_netcdf(out, engine="scipy")
    assert _run(cfg, "--out", str(out)) == 2
    assert "fail their checksum" in capsys.readouterr().err
    assert _run(cfg, "--out", str(out), "--resume") == 0
    captured = capsys.readouterr()
    assert "1 computed now" in captured.out and "block 1 " in captured.err
    with xr.open_dataset(out) as ds:
        _same(ds, reference)
    assert not (tmp_path / "s.nc.partial.zarr").exists()


# --- config hash and version -----------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["zarr", "nc"])
def test_other_config_is_refused_whatever_is_left(tmp_path, capsys, fmt):
    cfg = _cfg(tmp_path)
    other = _cfg(tmp_path, name="other.toml", text=CONFIG.replace("n = 11", "n = 12"))
    out = tmp_path / f"s.{fmt}"
    assert _run(cfg, "--out", str(out)) == 0

    def stamps():  # the lock file holds the note of the last holder; all else stays
        return {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.suffix != ".lock"}

    before = stamps()
    for extra in ((), ("--resume",)):
        capsys.readouterr()
        assert _run(other, "--out", str(out), *extra) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "different config" in err
    assert stamps() == before


def test_unfinished_netcdf_of_another_config_is_refused(tmp_path, capsys):
    """Only the working store is left (the output was never written, or was deleted)."""
    cfg = _cfg(tmp_path)
    other = _cfg(tmp_path, name="other.toml", text=CONFIG.replace("seed = 4", "seed = 5"))
    out = tmp_path / "s.nc"

    def stop(k):
        raise RuntimeError

    with pytest.raises(RuntimeError):
        runner.run_sweep(str(cfg), str(out), progress=False, after_block=stop)
    assert (tmp_path / "s.nc.partial.zarr").is_dir()
    assert _run(other, "--out", str(out), "--resume") == 2
    assert "different config" in capsys.readouterr().err
    out.write_bytes(b"not a netcdf file")  # something else at the output: never overwritten
    assert _run(cfg, "--out", str(out), "--resume") == 2
    err = capsys.readouterr().err
    assert "is not a NetCDF output" in err and err.count("\n") == 1
    assert out.read_bytes() == b"not a netcdf file"


def test_resume_across_versions_is_refused(tmp_path, capsys):
    cfg = _cfg(tmp_path)
    out = tmp_path / "s.zarr"

    def stop(k):
        if k == 1:
            raise RuntimeError

    with pytest.raises(RuntimeError):
        runner.run_sweep(str(cfg), str(out), progress=False, after_block=stop)
    zarr.open_group(out, mode="r+").attrs["reachset_version"] = "0.0.1"
    assert _run(cfg, "--out", str(out), "--resume") == 2
    err = capsys.readouterr().err
    assert "written by reachset 0.0.1" in err and "mix" in err and err.count("\n") == 1


# --- the lock and stale temporaries ----------------------------------------------------------

HOLD = """
import sys, time
from sweeps.engine import output
with output.output_lock(sys.argv[1]):
    print("held", flush=True)
    time.sleep(60)
"""


def _holder(path: Path):
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(path)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_second_process_on_the_same_output_is_refused(tmp_path, capsys):
    cfg = _cfg(tmp_path)
    out = tmp_path / "s.zarr"
    proc = _holder(out)
    try:
        assert _run(cfg, "--out", str(out)) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"pid {proc.pid}" in err and "s.zarr.lock" in err
        assert not out.exists()
        # the atomic writer of map/sets/brake takes the same lock
        with pytest.raises(output.OutputBusy, match=f"pid {proc.pid}"):
            output.write_netcdf(xr.Dataset({"x": ("i", [1.0])}), out, {})
    finally:
        proc.kill()
        proc.wait()
    assert _run(cfg, "--out", str(out)) == 0  # the kernel dropped the lock with its holder


def test_stale_temporaries_are_removed_under_the_lock(tmp_path):
    target = tmp_path / "k.nc"
    stale = [tmp_path / ".k.nc.tmpab12", tmp_path / ".k.nc.tmp_x"]
    keep = [tmp_path / ".other.nc.tmpab12", tmp_path / "k.nc.tmp"]
    for p in stale + keep:
        p.write_bytes(b"CDF")
    output.write_netcdf(xr.Dataset({"x": ("i", [1.0, 2.0])}), target, {"a": 1})
    assert not any(p.exists() for p in stale) and all(p.exists() for p in keep)
    with xr.open_dataset(target) as ds:
        assert ds.x.values.tolist() == [1.0, 2.0]


def test_map_removes_the_temporary_of_a_killed_earlier_run(tmp_path, capsys):
    out = tmp_path / "k.nc"
    (tmp_path / ".k.nc.tmpzz9").write_bytes(b"CDF\x01 half")
    assert main(["map", "--sqrt-esl", "0.5,1,2", "--damping", "0,0.5", "--out", str(out)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["k.nc", "k.nc.lock"]
    proc = _holder(out)
    try:
        capsys.readouterr()
        rc = main(["map", "--sqrt-esl", "0.5,1,2", "--damping", "0,0.5", "--out", str(out)])
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and f"pid {proc.pid}" in err
    finally:
        proc.kill()
        proc.wait()


def test_sweep_removes_stale_temporaries(tmp_path, reference):
    cfg = _cfg(tmp_path)
    (tmp_path / ".s.nc.tmp1234").write_bytes(b"CDF")
    assert _run(cfg, "--out", str(tmp_path / "s.nc")) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "s.nc", "s.nc.lock"]


# --- bad output names: refused before any compute, nothing left -----------------------------


def _bad_outputs(tmp_path):
    (tmp_path / "adir.nc").mkdir()
    (tmp_path / "plain.zarr").mkdir()
    (tmp_path / "afile.zarr").write_bytes(b"x")
    return [
        ("adir.nc", (), "is a folder"),
        ("plain.zarr", (), "holds no Zarr store"),
        ("afile.zarr", (), "is a file"),
        ("out.txt", (), "must end in .zarr"),
        ("out.nc", ("--format", "zarr"), "needs a name ending in .zarr"),
        ("out.zarr", ("--format", "netcdf"), "needs a name ending in .nc"),
        ("missing/out.zarr", (), "does not exist"),
        ("missing/out.nc", (), "does not exist"),
    ]


@pytest.mark.parametrize("where", ["--out", "sweep.out"])
def test_bad_output_is_refused_before_any_compute(tmp_path, capsys, monkeypatch, where):
    def no_compute(*a, **k):
        raise AssertionError("computed")

    monkeypatch.setattr(runner, "_run", no_compute)
    for name, extra, expected in _bad_outputs(tmp_path):
        before = sorted(str(p) for p in tmp_path.rglob("*"))
        path = tmp_path / name
        if where == "--out":
            cfg = _cfg(tmp_path)
            rc = _run(cfg, "--out", str(path), *extra)
        else:
            cfg = _cfg(tmp_path, f'out = "{path}"')
            rc = _run(cfg, *extra)
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, (name, err)
        assert expected in err, (name, err)
        assert where in err, (name, err)
        (tmp_path / "c.toml").unlink()
        assert sorted(str(p) for p in tmp_path.rglob("*")) == [
            p for p in before if not p.endswith("c.toml")
        ], name


@slow  # two sweep processes, each importing and compiling (~50 s)
def test_concurrent_sweeps_never_both_compute(tmp_path):
    """Two real processes started together on one output: one computes every block; the other
    is refused (exit 2, one line) or, if it came after, finds nothing to do."""
    cfg = _cfg(tmp_path)
    out = tmp_path / "s.zarr"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [
        sys.executable,
        "-m",
        "sweeps",
        "sweep",
        str(cfg),
        "--out",
        str(out),
        "--resume",
        "--no-progress",
    ]
    procs = [
        subprocess.Popen(
            cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for _ in range(2)
    ]
    results = [p.communicate(timeout=300) for p in procs]
    computed = 0
    for p, (out_text, err) in zip(procs, results, strict=True):
        if p.returncode == 2:
            assert err.count("\n") == 1 and "is being written by another process" in err
        else:
            assert p.returncode == 0, err[-1500:]
            if "computed now" in out_text:
                computed += int(out_text.split(" computed now")[0].rsplit(", ", 1)[1])
    assert computed == Store(out).grid().n_blocks  # no block computed twice
