"""`reachset map`: axis SPECs, the batched labeller (D = 0 row, edges, batched = looped,
sharded = unsharded, 2 processes = 1 process, bit for bit) and the command end to end."""

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import click
import jax
import numpy as np
import pytest
import xarray as xr

import reachset
from reachset import api_cf
from sweeps.cli import main
from sweeps.engine import grid
from sweeps.studies import joint_quantities as jq
from sweeps.studies import region_map as labeller
from tests.tiers import slow, tiered

ROOT = Path(__file__).resolve().parents[1]
SMALL_A = np.geomspace(0.05, 20.0, 23)
SMALL_D = np.linspace(0.0, 0.95, 17)
BLOCK = 60  # 391 points: 7 blocks, so 2 processes get 4 and 3 (the last one padded)


@pytest.fixture(scope="module")
def small_map():
    return labeller.label_grid(SMALL_A, SMALL_D, block_per_device=BLOCK), labeller.boundary_curves(
        SMALL_D
    )


# --- SPECs -----------------------------------------------------------------------------------


def test_list_spec_is_exact():
    values = grid.parse_axis("0.1, 0.5,2", grid.SQRT_ESL)
    assert values.dtype == np.float64 and values.tolist() == [0.1, 0.5, 2.0]


@pytest.mark.parametrize("n", [1, 2, 7, 1000])
def test_range_specs_hit_both_ends_exactly(n):
    hi = 20.0 if n > 1 else 0.05
    lin = grid.parse_axis(f"0.05:{hi}:{n}", grid.SQRT_ESL)
    log = grid.parse_axis(f"0.05:{hi}:{n}", grid.SQRT_ESL, log=True)
    for values, ref in [(lin, np.linspace(0.05, hi, n)), (log, np.geomspace(0.05, hi, n))]:
        assert values.size == n and values[0] == 0.05 and values[-1] == hi
        np.testing.assert_array_equal(values, ref)


@pytest.mark.parametrize(
    "axis, spec",
    [
        (grid.SQRT_ESL, "0"),
        (grid.SQRT_ESL, "-1:2:3"),
        (grid.SQRT_ESL, "inf"),
        (grid.SQRT_ESL, "nan,1"),
        (grid.SQRT_ESL, "abc"),
        (grid.SQRT_ESL, "1:2"),
        (grid.SQRT_ESL, "1:2:0"),
        (grid.SQRT_ESL, "1:2:2.5"),
        (grid.SQRT_ESL, "2:1:3"),
        (grid.SQRT_ESL, "0.5,0.1"),
        (grid.SQRT_ESL, "1:2:1"),
        (grid.DAMPING, "1"),
        (grid.DAMPING, "-0.1,0.5"),
        (grid.DAMPING, "0:1:5"),
        (grid.DAMPING, "0.2,0.2"),
    ],
)
def test_bad_specs_name_the_option_and_the_allowed_range(axis, spec):
    with pytest.raises(click.UsageError) as err:
        grid.parse_axis(spec, axis)
    message = err.value.format_message()
    assert message.startswith(axis.option) and axis.allowed in message


# --- the map study (sweeps.studies.region_map) ---------------------------------------------


def test_d0_row_matches_its_analytic_limit():
    """At D = 0: no limit cycle (r12 = inf), r23 = b12 = 1, B is R mirrored by p -> -p so the
    two are never nested (rsubb = inf), and eps_max = 1 + sqrt(e_SL) (eq. 22 with F3 = 1)."""
    a = np.array([1e-3, 0.05, 0.3, 0.999, 1.001, 3.0, 40.0, 1e3])
    out = labeller.label_grid(a, [0.0], block_per_device=BLOCK)
    below = a < 1
    np.testing.assert_array_equal(out["reach_case"][:, 0], np.where(below, 3, 2))
    np.testing.assert_array_equal(out["brake_case"][:, 0], np.where(below, 2, 1))
    np.testing.assert_array_equal(out["r_subset_b"][:, 0], 0)
    np.testing.assert_array_equal(out["region"][:, 0], np.where(below, 1, 5))  # I and V
    np.testing.assert_allclose(out["eps_max"][:, 0], 1.0 + a, rtol=1e-14)
    curves = labeller.boundary_curves([0.0])
    assert {k: float(v[0]) for k, v in curves.items()} == {
        "r12": np.inf,
        "r23": 1.0,
        "b12": 1.0,
        "rsubb": np.inf,
    }


def test_edges_give_no_nan_and_valid_labels():
    a = np.geomspace(1e-3, 1e3, 25)
    d = np.array([0.0, 1e-9, 1e-4, 0.5, 0.99, 0.999])
    out = labeller.label_grid(a, d, block_per_device=BLOCK)
    curves = labeller.boundary_curves(d)
    for value in [*out.values(), *curves.values()]:
        assert not np.isnan(value).any()
    assert set(np.unique(out["reach_case"])) <= {1, 2, 3}
    assert set(np.unique(out["brake_case"])) <= {1, 2}
    assert set(np.unique(out["region"])) <= set(range(1, 9))
    assert np.all(out["eps_max"] >= 1.0) and np.all(np.isfinite(out["eps_max"]))
    assert np.all(curves["rsubb"] >= 0) and np.all(curves["r23"] > 0)


def test_grid_equals_points_equals_looped_single_joints(small_map):
    labels, _ = small_map
    rng = np.random.default_rng(7)
    i, j = rng.integers(0, SMALL_A.size, 9), rng.integers(0, SMALL_D.size, 9)
    points = labeller.label_points(SMALL_A[i], SMALL_D[j], block_per_device=7)  # 2 blocks
    single = jax.jit(labeller.point_function())
    for k in range(i.size):
        one = single(SMALL_A[i[k]], SMALL_D[j[k]])
        for name in labeller.POINT_FIELDS:
            assert labels[name][i[k], j[k]] == points[name][k] == one[name], name


def test_block_size_and_padding_do_not_change_a_bit(small_map):
    labels, _ = small_map
    other = labeller.label_grid(SMALL_A, SMALL_D, block_per_device=7)
    for name in labeller.POINT_FIELDS:
        assert other[name].dtype == labels[name].dtype
        np.testing.assert_array_equal(other[name], labels[name])


def test_region_zero_is_reported_with_its_count():
    with pytest.warns(labeller.RegionZeroWarning, match="2 of 5 points"):
        jq.warn_region_zero({"region": np.array([0, 3, 0, 8, 1], np.int8)})


def _python_env(**extra) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT), **extra)
    env.pop("JAX_PLATFORMS", None)
    return env


_SHARDED = textwrap.dedent("""
    import sys
    import numpy as np
    import jax
    from sweeps.studies import region_map as labeller
    assert len(jax.local_devices()) == 2, jax.local_devices()
    a, d = np.geomspace(0.05, 20.0, 23), np.linspace(0.0, 0.95, 17)
    out = labeller.label_grid(a, d, block_per_device={block})
    out.update({{"curve_" + k: v for k, v in labeller.boundary_curves(d).items()}})
    np.savez(sys.argv[1], **out)
""")


@slow  # 2 host devices in a subprocess; tests/test_batching.py checks the device count
def test_sharded_over_two_host_devices_equals_unsharded(small_map, tmp_path):
    flags = "--xla_cpu_use_fusion_emitters=false --xla_force_host_platform_device_count=2"
    result = subprocess.run(
        [sys.executable, "-c", _SHARDED.format(block=BLOCK // 2), str(tmp_path / "sharded.npz")],
        check=False,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env=_python_env(XLA_FLAGS=flags),
    )
    assert result.returncode == 0, result.stderr[-2000:]
    sharded = np.load(tmp_path / "sharded.npz")
    labels, curves = small_map
    for name in labeller.POINT_FIELDS:
        assert sharded[name].dtype == labels[name].dtype
        np.testing.assert_array_equal(sharded[name], labels[name])
    for name in labeller.CURVES:
        np.testing.assert_array_equal(sharded["curve_" + name], curves[name])


# --- the command -----------------------------------------------------------------------------

SPECS = [
    "--sqrt-esl",
    "0.05:20:23",
    "--log-sqrt-esl",
    "--damping",
    "0:0.95:17",
    "--block-per-device",
    str(BLOCK),
]


def _written(folder) -> list:
    """The files in `folder`, less the outputs' lock files (`sweeps.engine.output.lock_path`)."""
    return sorted(p.name for p in folder.iterdir() if not p.name.endswith(".lock"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@slow  # two map processes (~40 s)
def test_two_processes_write_what_one_process_writes(tmp_path):
    assert main(["map", *SPECS, "--out", str(tmp_path / "one.nc")]) == 0
    dist = ["--coordinator", f"127.0.0.1:{_free_port()}", "--num-processes", "2"]
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "sweeps",
                "map",
                *SPECS,
                "--out",
                str(tmp_path / "two.nc"),
                *dist,
                "--process-id",
                str(i),
            ],
            cwd=ROOT,
            env=_python_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in (0, 1)
    ]
    try:
        outs = [p.communicate(timeout=180) for p in procs]
    finally:
        for p in procs:
            p.kill()
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-2000:]
    with xr.open_dataset(tmp_path / "one.nc") as one, xr.open_dataset(tmp_path / "two.nc") as two:
        assert list(one.variables) == list(two.variables)
        for name in one.variables:
            assert one[name].dtype == two[name].dtype and one[name].dims == two[name].dims
            np.testing.assert_array_equal(one[name].values, two[name].values)
        assert json.loads(two.attrs["parameters"])["num_processes"] == 2
    assert _written(tmp_path) == ["one.nc", "two.nc"]


@slow  # a whole map with its figure (~6 s); the map pieces are checked one by one
def test_map_end_to_end(tmp_path):
    out, png = tmp_path / "m.nc", tmp_path / "m.png"
    assert (
        main(
            [
                "map",
                "--sqrt-esl",
                "0.1,0.5,2,7.5",
                "--damping",
                "0:0.9:4",
                "--out",
                str(out),
                "--plot",
                str(png),
            ]
        )
        == 0
    )
    with xr.open_dataset(out) as ds:
        assert ds.region.dims == ("sqrt_esl", "damping")
        assert ds.sqrt_esl.values.tolist() == [0.1, 0.5, 2.0, 7.5]
        np.testing.assert_array_equal(ds.damping.values, np.linspace(0.0, 0.9, 4))
        assert ds.damping.values[-1] == 0.9
        for name in labeller.LABELS:
            assert ds[name].dtype == np.int8 and ds[name].shape == (4, 4)
        assert ds.eps_max.dtype == np.float64
        for name in labeller.CURVES:
            assert ds[name].dims == ("damping",) and ds[name].dtype == np.float64
        assert ds.rsubb.values[0] == np.inf and ds.r12.values[0] == np.inf
        assert ds.attrs["reachset_version"] == reachset.__version__
        assert "map" in ds.attrs["command_line"]
        params = json.loads(ds.attrs["parameters"])
        assert params["sqrt_esl"] == "0.1,0.5,2,7.5" and params["damping"] == "0:0.9:4"
        assert api_cf.problems(ds) == []  # CF: units and long_name everywhere, flags
        for name in ds.data_vars:  # xarray's own plot works on every variable
            ds[name].plot()
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert _written(tmp_path) == ["m.nc", "m.png"]  # no temp files left
    # `reachset plot` draws the map file as Fig. 10; `reachset table` lists its points
    again = tmp_path / "again.png"
    assert main(["plot", str(out), "--out", str(again)]) == 0
    assert again.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "args, option",
    [
        (["--sqrt-esl", "0,1"], "--sqrt-esl"),
        (["--sqrt-esl", "1:0.5:3"], "--sqrt-esl"),
        (["--damping", "0:1:5"], "--damping"),
        (["--damping", "0.5:0.9:0"], "--damping"),
        (["--sqrt-esl", "0.1,0.5", "--log-sqrt-esl"], "--log-sqrt-esl"),
        (["--num-processes", "2"], "--coordinator"),
        (
            ["--num-processes", "2", "--coordinator", "localhost:1234", "--process-id", "2"],
            "--process-id",
        ),
        (["--num-processes", "2", "--coordinator", "localhost:99999"], "--coordinator"),
        (["--num-processes", "0"], "--num-processes"),
        (["--process-id", "-1"], "--process-id"),
        (["--process-id", "1"], "--process-id"),
        (["--block-per-device", "0"], "--block-per-device"),
        (["--block-per-device", str(1 << 30)], "--block-per-device"),
        (["--block-per-device", "2.5"], "--block-per-device"),
        (["--init-timeout", "0"], "--init-timeout"),
        (["--init-timeout", "nan"], "--init-timeout"),
        (["--init-timeout", "-3"], "--init-timeout"),
        (["--sqrt-esl", "1:2:100000", "--damping", "0:0.9:100000"], "--sqrt-esl"),
        (["--sqrt-esl", "1:2:1e3"], "--sqrt-esl"),
        (["--plot", "{tmp}/m.pngx"], "--plot"),
        (["--plot", "{tmp}/missing/m.png"], "--plot"),
        (["--plot", "{tmp}"], "--plot"),
    ],
)
def test_bad_input_exits_2_with_one_line(args, option, tmp_path, capsys):
    args = [a.format(tmp=tmp_path) for a in args]
    code = main(["map", *args, "--out", str(tmp_path / "m.nc")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and option in err, err
    assert "np." not in err and "Traceback" not in err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("out", ["m.txt", "m", "missing/m.nc", "folder.nc"])
def test_bad_out_is_refused_before_any_compute(out, tmp_path, capsys):
    (tmp_path / "folder.nc").mkdir()
    code = main(
        [
            "map",
            "--sqrt-esl",
            "0.1:5:3",
            "--damping",
            "0:0.5:2",
            "--out",
            str(tmp_path / out),
            "--plot",
            str(tmp_path / "m.png"),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "--out" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder.nc"]
    assert not list((tmp_path / "folder.nc").iterdir())


def test_a_map_beyond_the_memory_limit_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("REACHSET_MEMORY_LIMIT", "1M")  # 1000 x 1000 points: 12 MB of labels
    code = main(
        [
            "map",
            "--sqrt-esl",
            "0.1:5:1000",
            "--damping",
            "0:0.9:1000",
            "--out",
            str(tmp_path / "m.nc"),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "1000 x 1000" in err and "limit" in err, err
    assert not list(tmp_path.iterdir())


@slow  # a peer timeout (~8 s each)
@pytest.mark.parametrize("process_id", tiered([0, 1], [1]))
def test_a_missing_peer_is_named_and_times_out(process_id, tmp_path):
    """Process 0 (the coordinator) or 1 (its client) alone: it says on stderr what it waits for
    (the coordinator and the process count), then exits 2 with one line at --init-timeout."""
    import time

    address = f"127.0.0.1:{_free_port()}"
    start = time.monotonic()
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "sweeps",
            "map",
            "--sqrt-esl",
            "1",
            "--damping",
            "0",
            "--out",
            str(tmp_path / "m.nc"),
            "--coordinator",
            address,
            "--num-processes",
            "2",
            "--process-id",
            str(process_id),
            "--init-timeout",
            "4",
        ],
        cwd=ROOT,
        env=_python_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert any("waiting" in ln and address in ln and "of 2" in ln for ln in lines[:-1]), lines
    assert lines[-1].startswith("Error:") and address in lines[-1] and "4 s" in lines[-1], lines
    assert "Traceback" not in done.stderr and "Check failure" not in done.stderr
    assert time.monotonic() - start < 90
    assert not list(tmp_path.iterdir())


def test_missing_out_exits_2(capsys):
    assert main(["map", "--sqrt-esl", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out" in err


SLURM_STEP = {
    "SLURM_JOB_ID": "4242",
    "SLURM_STEP_ID": "0",
    "SLURM_NTASKS": "2",
    "SLURM_STEP_NUM_TASKS": "2",
    "SLURM_PROCID": "0",
    "SLURM_LOCALID": "0",
    "SLURM_STEP_NODELIST": "localhost",
    "SLURM_NODELIST": "localhost",
}


def test_cluster_launchers_are_detected(monkeypatch):
    from sweeps.engine import distributed

    for name in [
        *SLURM_STEP,
        "OMPI_COMM_WORLD_SIZE",
        "OMPI_COMM_WORLD_RANK",
        "SLURM_STEPID",
        "SLURM_NPROCS",
    ]:
        monkeypatch.delenv(name, raising=False)
    assert distributed.cluster() is None
    monkeypatch.setenv("SLURM_JOB_ID", "1")
    monkeypatch.setenv("SLURM_NTASKS", "4")
    assert distributed.cluster() is None  # a batch script, not an srun step
    for name, value in SLURM_STEP.items():
        monkeypatch.setenv(name, value)
    assert distributed.cluster() == ("SLURM", 2, 0)
    monkeypatch.setenv("SLURM_STEP_NUM_TASKS", "1")
    monkeypatch.setenv("SLURM_NTASKS", "1")
    assert distributed.cluster() is None  # one task: nothing to join
    monkeypatch.setenv("OMPI_COMM_WORLD_SIZE", "3")
    monkeypatch.setenv("OMPI_COMM_WORLD_RANK", "2")
    assert distributed.cluster() == ("Open MPI", 3, 2)


@slow  # a peer timeout like the missing-peer test (~8 s)
def test_an_srun_step_without_its_peers_is_named_and_times_out(tmp_path):
    """No flags under a (fake) 2-task srun step: jax.distributed.initialize() with no arguments
    reads SLURM's variables; alone, the task says so and exits 2 at --init-timeout."""
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "sweeps",
            "map",
            "--sqrt-esl",
            "1",
            "--damping",
            "0",
            "--out",
            str(tmp_path / "m.nc"),
            "--init-timeout",
            "4",
        ],
        cwd=ROOT,
        env=_python_env(**SLURM_STEP),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert any("SLURM task 0 of 2: waiting" in ln for ln in lines[:-1]), lines
    assert lines[-1].startswith("Error:") and "SLURM" in lines[-1], lines
    assert not list(tmp_path.iterdir())
