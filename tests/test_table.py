"""`reachset table`: a sweep as rows, filtered and sorted by pandas, checked against numpy on
the same arrays; bad --where / --sort / --var: one line, exit 2."""

import numpy as np
import pytest
import xarray as xr

from sweeps.cli import main
from sweeps.cli.table import to_frame


def sweep() -> xr.Dataset:
    a, d = np.geomspace(0.1, 10.0, 6), np.linspace(0.0, 0.9, 5)
    rng = np.random.default_rng(1)
    subset = rng.integers(0, 2, (6, 5)).astype(np.int8)
    qdot = rng.uniform(0, 5, (6, 5))
    t = rng.uniform(0, 2, (6, 5, 2))
    return xr.Dataset(
        {
            "r_subset_b": (("sqrt_esl", "damping"), subset),
            "qdot_max": (("sqrt_esl", "damping"), qdot),
            "min_time_brake": (("sqrt_esl", "damping", "state"), t),
        },
        coords={"sqrt_esl": a, "damping": d},
        attrs={"study": "joint"},
    )


def test_frame_has_one_row_per_point_and_a_column_per_state():
    ds = sweep()
    f = to_frame(ds)
    assert len(f) == 30
    assert {"sqrt_esl", "damping", "r_subset_b", "qdot_max"} <= set(f.columns)
    assert {"min_time_brake[state=0]", "min_time_brake[state=1]"} <= set(f.columns)
    row = f[(f.sqrt_esl == ds.sqrt_esl.values[2]) & (f.damping == ds.damping.values[3])]
    assert float(row.qdot_max.iloc[0]) == ds.qdot_max.values[2, 3]
    assert float(row["min_time_brake[state=1]"].iloc[0]) == ds.min_time_brake.values[2, 3, 1]


def test_var_selects_columns_and_keeps_the_rows():
    """--var of a variable with further dims: the same rows (the file's points) and that
    variable's columns per value, not a long table over its own dims (found by an audit)."""
    ds = sweep()
    f = to_frame(ds, ["min_time_brake"])
    assert len(f) == 30
    assert set(f.columns) == {"sqrt_esl", "damping"} | {
        f"min_time_brake[state={k}]" for k in (0, 1)
    }
    np.testing.assert_array_equal(
        f["min_time_brake[state=1]"].values, ds.min_time_brake.values[:, :, 1].ravel()
    )


def test_where_and_sort_match_numpy(tmp_path, capsys):
    ds = sweep()
    path = tmp_path / "s.nc"
    ds.to_netcdf(path)
    assert main(["table", str(path), "--where", "r_subset_b == 1", "--sort", "-qdot_max"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    header = lines[0].split()
    col = header.index("qdot_max")
    got = [float(x.split()[col]) for x in lines[1:]]
    want = np.sort(ds.qdot_max.values[ds.r_subset_b.values == 1])[::-1]
    np.testing.assert_allclose(got, want, rtol=1e-5)  # printed at 6 significant digits
    assert (
        main(["table", str(path), "--var", "qdot_max", "--limit", "3", "--sort", "qdot_max"]) == 0
    )
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 4 and "r_subset_b" not in lines[0]


@pytest.mark.parametrize(
    "args, words",
    [
        (["--where", "r_subset_b === 1"], "--where"),
        (["--where", "nope > 1"], "--where"),
        (["--sort", "nope"], "--sort"),
        (["--var", "nope"], "--var"),
        (["--limit", "0"], "--limit"),
    ],
)
def test_bad_options_are_one_line_exit_2(args, words, tmp_path, capsys):
    path = tmp_path / "s.nc"
    sweep().to_netcdf(path)
    assert main(["table", str(path), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0] and "Traceback" not in err[0]


def test_where_and_sort_see_every_column_and_scalar_coordinates_are_columns(tmp_path, capsys):
    """--where / --sort on a variable that --var leaves out, and a fixed joint parameter (a
    scalar coordinate) as a column (both were missing, found by an audit)."""
    ds = sweep().assign_coords(u_max=2.5)
    path = tmp_path / "s.nc"
    ds.to_netcdf(path)
    args = ["table", str(path), "--where", "r_subset_b == 1 and u_max == 2.5"]
    assert main([*args, "--sort", "-min_time_brake[state=1]", "--var", "qdot_max"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split() == ["sqrt_esl", "damping", "u_max", "qdot_max"]
    keep = ds.r_subset_b.values == 1
    order = np.argsort(-ds.min_time_brake.values[:, :, 1][keep], kind="stable")
    want = ds.qdot_max.values[keep][order]
    got = [float(x.split()[3]) for x in lines[1:]]
    np.testing.assert_allclose(got, want, rtol=1e-5)
    assert {float(x.split()[2]) for x in lines[1:]} == {2.5}
