"""Real `reachset sweep` subprocesses: SIGKILL mid-run then --resume (a Zarr store), 2 host
devices, and two jax.distributed processes on localhost writing disjoint blocks of one store;
each must equal the uninterrupted in-process run bit for bit."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import xarray as xr
import zarr

from sweeps.cli import main
from tests.tiers import slow

ROOT = Path(__file__).resolve().parents[1]
FLAG = "--xla_cpu_use_fusion_emitters=false"

# 12 chunks of one full block (2^14 points) each: ~0.1 s a chunk, a few seconds in all.
LONG = """
[sweep]
kind = "joint"
seed = 5
chunk_size = 16384

[axes]
sqrt_esl = { min = 0.01, max = 100.0, n = 384, log = true }
damping = { min = 0.0, max = 0.99, n = 512 }

[quantities]
compute = ["labels", "eps_max", "areas"]
"""

SMALL = """
[sweep]
kind = "joint"
chunk_size = 9

[axes]
combine = "zip"
sqrt_esl = { min = 0.02, max = 50.0, n = 61, log = true }
damping = { min = 0.0, max = 0.97, n = 61 }

[quantities]
compute = ["labels", "eps_max", "qdot_max", "areas"]
"""


def _env(devices: int = 1) -> dict:
    env = dict(
        os.environ,
        PYTHONPATH=str(ROOT),
        XLA_FLAGS=f"{FLAG} --xla_force_host_platform_device_count={devices}",
    )
    env.pop("JAX_PLATFORMS", None)
    return env


def _cmd(cfg, out, *extra):
    return [
        sys.executable,
        "-m",
        "sweeps",
        "sweep",
        str(cfg),
        "--out",
        str(out),
        "--no-progress",
        *extra,
    ]


def _chunks(store: Path) -> int:
    """Blocks whose digest is written (one zarr chunk file each under _blocks/sha256)."""
    folder = store / "_blocks" / "sha256" / "c"
    return (
        sum(1 for p in folder.iterdir() if not p.name.endswith(".partial"))
        if folder.is_dir()
        else 0
    )


def _kill_after(cmd, folder: Path, at_least: int, timeout: float = 240.0) -> int:
    """Start `cmd`, SIGKILL it once `at_least` blocks are stored; returns how many were."""
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    deadline = time.monotonic() + timeout
    try:
        while _chunks(folder) < at_least:
            assert proc.poll() is None, f"finished before the kill: {proc.stderr.read()[-800:]}"
            assert time.monotonic() < deadline
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        proc.kill()
    return _chunks(folder)


def _assert_same(a: Path, b: Path) -> None:
    with xr.open_dataset(a, chunks=None) as x, xr.open_dataset(b, chunks=None) as y:
        assert sorted(x.data_vars) == sorted(y.data_vars)
        for name in x.variables:
            assert x[name].dims == y[name].dims and x[name].dtype == y[name].dtype
            assert x[name].values.tobytes() == y[name].values.tobytes(), name
        assert x.attrs["config_hash"] == y.attrs["config_hash"]


# three sweep processes (~35 s); tests/test_properties_sweep.py resumes after random kills in
# the default suite
@slow
def test_sigkill_then_resume_equals_uninterrupted(tmp_path):
    cfg = tmp_path / "long.toml"
    cfg.write_text(LONG)
    out = tmp_path / "killed.zarr"
    first = _kill_after(_cmd(cfg, out), out, 1)
    assert 1 <= first < 12 and not zarr.open_group(out).attrs["complete"]
    second = _kill_after(_cmd(cfg, out, "--resume"), out, first + 2)  # killed again
    assert second < 12 and not zarr.open_group(out).attrs["complete"]
    done = subprocess.run(
        _cmd(cfg, out, "--resume"),
        check=False,
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"{12 - second} computed now" in done.stdout
    again = subprocess.run(
        _cmd(cfg, out, "--resume"),
        check=False,
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert again.returncode == 0 and "nothing to do" in again.stdout
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "straight.nc"), "--no-progress"]) == 0
    _assert_same(out, tmp_path / "straight.nc")
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "killed.zarr",
        "killed.zarr.lock",
        "long.toml",
        "straight.nc",
        "straight.nc.lock",
    ]
    assert not list(out.rglob("*.partial"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@slow  # four sweep processes
def test_two_devices_and_two_processes_equal_one(tmp_path):
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL)
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "one.nc"), "--no-progress"]) == 0
    two_dev = subprocess.run(
        _cmd(cfg, tmp_path / "dev2.nc"),
        check=False,
        cwd=ROOT,
        env=_env(2),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert two_dev.returncode == 0, two_dev.stderr[-2000:]
    assert "2 device(s)" in two_dev.stdout
    dist = ["--coordinator", f"127.0.0.1:{_free_port()}", "--num-processes", "2"]
    procs = [
        subprocess.Popen(
            _cmd(cfg, tmp_path / "proc2.zarr", *dist, "--process-id", str(i)),
            cwd=ROOT,
            env=_env(2),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in (0, 1)
    ]
    try:
        outs = [p.communicate(timeout=240) for p in procs]
    finally:
        for p in procs:
            p.kill()
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-2000:]
    assert "2 process(es) x 2 device(s)" in outs[0][0]
    assert "process 1: computed 3 blocks" in outs[1][0]  # 7 blocks: 0, 2, 4, 6 and 1, 3, 5
    _assert_same(tmp_path / "one.nc", tmp_path / "dev2.nc")
    _assert_same(tmp_path / "one.nc", tmp_path / "proc2.zarr")
    with xr.open_dataset(tmp_path / "one.nc") as ds:
        assert ds.eps_max.dims == ("point",) and np.unique(ds.region.values).size >= 4
