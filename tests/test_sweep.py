"""`reachset sweep`, in process: results against independent per-point computations, chunking
independence, no-op re-runs, resume checks and provenance."""

import os
import re

import jax
import numpy as np
import pytest
import xarray as xr

from reachset import Joint, closed_forms, regions, sets
from sweeps.cli import main
from tests.tiers import slow

NORMALIZED = """
[sweep]
kind = "joint"
seed = 11
chunk_size = {chunk}

[axes]
combine = "product"
sqrt_esl = {{ min = 0.05, max = 20.0, n = 13, log = true }}
damping = [0.0, 0.05, 0.3, 0.6, 0.95]

[quantities]
compute = ["labels", "eps_max", "areas"]
"""

PHYSICAL_ZIP = """
[sweep]
kind = "joint"

[axes]
combine = "zip"
stiffness = [50.0, 300.0, 1000.0, 5000.0]
joint_damping = [0.0, 1.0, 5.0, 20.0]
phi_max = [0.2, 0.05, 0.02, 0.01]

[joint]
inertia = 0.5
u_max = 2.0

[quantities]
compute = ["labels", "qdot_max", "areas"]
"""


def sweep(tmp_path, text, name="out.nc", *extra):
    cfg = tmp_path / f"{name}.toml"
    cfg.write_text(text)
    out = tmp_path / name
    rc = main(["sweep", str(cfg), "--out", str(out), "--no-progress", *extra])
    return rc, out


@pytest.fixture(scope="module")
def normalized(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("norm")
    rc, out = sweep(tmp, NORMALIZED.format(chunk=7))
    assert rc == 0
    with xr.open_dataset(out) as ds:
        return ds.load(), tmp


def _shoelace(poly):
    x, y = np.asarray(poly).T
    return 0.5 * np.sum(x[:-1] * y[1:] - x[1:] * y[:-1])


def test_labels_and_eps_max_match_per_point_loop(normalized):
    ds, _ = normalized
    label, eps_max = jax.jit(regions.label), jax.jit(closed_forms.eps_max)  # one point per call
    assert ds.region.dims == ("sqrt_esl", "damping") and ds.region.shape == (13, 5)
    for a in ds.sqrt_esl.values:
        for d in ds.damping.values:
            at = ds.sel(sqrt_esl=a, damping=d)
            r, b, s, reg = (int(x) for x in label(a, d))
            assert (int(at.reach_case), int(at.brake_case), int(at.r_subset_b), int(at.region)) == (
                r,
                b,
                s,
                reg,
            )
            assert float(at.eps_max) == pytest.approx(float(eps_max(a, d)), rel=1e-15)
    assert set(np.unique(ds.region.values)) >= {1, 2, 3, 5, 7}  # a map, not a constant


@slow  # another sweep kernel (~6 s cold each)
def test_areas_match_shoelace(normalized):
    ds, _ = normalized
    for i, j in [(0, 0), (6, 2), (12, 4), (9, 1), (3, 3)]:
        a, d = float(ds.sqrt_esl[i]), float(ds.damping[j])
        ref_r = _shoelace(sets.reachable_boundary(a, d, 4096))
        ref_b = _shoelace(sets.brakable_boundary(a, d, 4096))
        assert float(ds.reach_area[i, j]) == pytest.approx(ref_r, rel=1e-6)
        assert float(ds.brake_area[i, j]) == pytest.approx(ref_b, rel=1e-6)


@slow  # another sweep kernel (~6 s cold each)
def test_chunking_does_not_change_a_bit(normalized, tmp_path):
    ds, _ = normalized
    for chunk in (1, 64, 1000):
        rc, out = sweep(tmp_path, NORMALIZED.format(chunk=chunk), f"c{chunk}.nc")
        assert rc == 0
        with xr.open_dataset(out) as other:
            for name in ds.data_vars:
                assert other[name].values.tobytes() == ds[name].values.tobytes(), name


def test_provenance_and_seed(normalized):
    ds, _ = normalized
    assert ds.attrs["seed"] == 11 and ds.attrs["study"] == "joint"
    assert ds.attrs["config"] == NORMALIZED.format(chunk=7)
    assert ds.attrs["command_line"].startswith("reachset sweep ")
    assert ds.attrs["reachset_version"]


@slow  # another sweep kernel (~6 s cold each)
def test_physical_zip_sweep(tmp_path):
    rc, out = sweep(tmp_path, PHYSICAL_ZIP)
    assert rc == 0
    with xr.open_dataset(out) as ds:
        assert ds.qdot_max.dims == ("point",) and ds.sizes["point"] == 4
        for i in range(4):
            j = Joint.physical(
                float(ds.stiffness[i]),
                0.5,
                float(ds.phi_max[i]),
                2.0,
                joint_damping=float(ds.joint_damping[i]),
            )
            assert float(ds.sqrt_esl[i]) == pytest.approx(float(j.sqrt_esl), rel=1e-14)
            eps = float(closed_forms.eps_max(j.sqrt_esl, j.damping))
            assert float(ds.qdot_max[i]) == pytest.approx(2.0 * eps, rel=1e-14)
            poly = np.column_stack(
                j.to_physical_state(*sets.reachable_boundary(j.sqrt_esl, j.damping, 4096).T)
            )
            assert float(ds.reach_area_phys[i]) == pytest.approx(_shoelace(poly), rel=1e-6)


def test_rerun_is_noop_and_mismatched_resume_is_refused(normalized, tmp_path, capsys):
    _, tmp = normalized
    out = tmp / "out.nc"
    stamp = os.stat(out).st_mtime_ns
    rc, _ = sweep(tmp, NORMALIZED.format(chunk=7), "out.nc", "--resume")
    assert rc == 0 and "nothing to do" in capsys.readouterr().out
    assert os.stat(out).st_mtime_ns == stamp
    # the same output path with another config: exit 2, nothing touched
    rc, _ = sweep(tmp, NORMALIZED.format(chunk=7).replace("n = 13", "n = 14"), "out.nc", "--resume")
    err = capsys.readouterr().err
    assert rc == 2 and "different config" in err and err.count("\n") == 1
    assert os.stat(out).st_mtime_ns == stamp


def test_partial_run_needs_resume_and_bad_blocks_are_redone(normalized, tmp_path, capsys):
    """A NetCDF sweep left unfinished (its working store): a damaged block, a block whose
    digest was never written (killed between data and digest) and a stale zarr temporary."""
    import zarr

    ds, _ = normalized
    text = NORMALIZED.format(chunk=7)
    out = tmp_path / "out.nc"
    stop = RuntimeError("stopped")

    def after(k):
        if k == 8:
            raise stop

    from sweeps.engine.runner import run_sweep

    (tmp_path / "c.toml").write_text(text)
    with pytest.raises(RuntimeError):
        run_sweep(str(tmp_path / "c.toml"), str(out), progress=False, after_block=after)
    work = tmp_path / "out.nc.partial.zarr"
    assert work.is_dir() and not out.exists()
    group = zarr.open_group(work, mode="r+")
    group["eps_max"][3] = 123.0  # block 3: other numbers, same size
    group["_blocks/sha256"][5] = 0  # block 5: digest never written
    (work / "eps_max" / "c" / "0" / "0.1234.partial").write_bytes(b"junk")  # a killed write
    rc, _ = sweep(tmp_path, text)
    assert rc == 2 and "--resume" in capsys.readouterr().err
    rc, _ = sweep(tmp_path, text, "out.nc", "--resume")
    captured = capsys.readouterr()
    assert rc == 0 and "6 computed now" in captured.out  # 3, 5 and the four never computed
    warnings = [ln for ln in captured.err.splitlines() if "warning" in ln]
    assert len(warnings) == 1 and "block 3 " in warnings[0] and "checksum" in warnings[0]
    assert not work.exists()
    with xr.open_dataset(out) as again:
        for name in ds.data_vars:
            assert again[name].values.tobytes() == ds[name].values.tobytes()


RANDOM = """
[sweep]
kind = "joint"
seed = {seed}
chunk_size = 50

[axes]
combine = "zip"
sqrt_esl = {{ min = 0.01, max = 100.0, n = 200, random = "log-uniform" }}
damping = {{ min = 0.0, max = 0.99, n = 200, random = "uniform" }}

[quantities]
compute = ["labels", "eps_max"]
"""


@slow  # another sweep kernel (~6 s cold each)
def test_random_axes_are_reproducible_from_the_seed(tmp_path):
    runs = {}
    for name, seed in (("a.nc", 7), ("b.nc", 7), ("c.nc", 8)):
        rc, out = sweep(tmp_path, RANDOM.format(seed=seed), name)
        assert rc == 0
        with xr.open_dataset(out) as ds:
            runs[name] = ds.load()
    a, b, c = runs["a.nc"], runs["b.nc"], runs["c.nc"]
    for name in a.variables:
        assert a[name].values.tobytes() == b[name].values.tobytes()
    assert not np.array_equal(a.sqrt_esl.values, c.sqrt_esl.values)
    assert a.attrs["seed"] == 7 and c.attrs["seed"] == 8
    assert 0.01 <= a.sqrt_esl.min() and a.sqrt_esl.max() <= 100.0
    assert np.all((0.0 <= a.damping) & (a.damping < 0.99))
    # the axes are independent streams: sqrt_esl does not change when damping's range does
    rc, out = sweep(tmp_path, RANDOM.format(seed=7).replace("max = 0.99", "max = 0.5"), "d.nc")
    with xr.open_dataset(out) as d:
        assert np.array_equal(d.sqrt_esl.values, a.sqrt_esl.values)
        assert not np.array_equal(d.damping.values, a.damping.values)


def test_progress_bar_shows_rate_and_eta(tmp_path, capsys):
    cfg = tmp_path / "p.toml"
    cfg.write_text(NORMALIZED.format(chunk=13))
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "p.nc"), "--progress"]) == 0
    err = capsys.readouterr().err
    assert "sweep: 100%" in err and "65.0/65.0" in err and "pt/s" in err  # rate
    assert re.search(r"\[\d\d:\d\d<\d\d:\d\d", err)  # elapsed < remaining (ETA)
