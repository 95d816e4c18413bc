"""`reachset plot` and `sweeps.plots.figure_for`: the right figure for each kind of output, on
small datasets in the documented layouts (docs/data.md); bad input one line, exit 2."""

import matplotlib
import numpy as np
import pytest
import xarray as xr
from matplotlib.collections import QuadMesh

from sweeps import plots
from sweeps.cli import main

matplotlib.use("Agg")

PNG = b"\x89PNG\r\n\x1a\n"


def sweep(n_dims: int) -> xr.Dataset:
    """A joint sweep over 1-4 axes (product), with a label and a float variable."""
    axes = {
        "sqrt_esl": np.geomspace(0.1, 10.0, 5),
        "damping": np.linspace(0.0, 0.9, 4),
        "u_max": np.array([1.0, 2.0, 3.0]),
        "phi_max": np.array([0.1, 0.2]),
    }
    names = list(axes)[:n_dims]
    shape = tuple(axes[n].size for n in names)
    rng = np.random.default_rng(0)
    region = rng.integers(1, 9, shape).astype(np.int8)
    ds = xr.Dataset(
        {
            "region": (
                names,
                region,
                {
                    "long_name": "design region",
                    "units": "1",
                    "flag_values": np.arange(9, dtype=np.int8),
                    "flag_meanings": "none I II III IV V VI VII VIII",
                },
            ),
            "eps_max": (names, rng.uniform(1, 3, shape), {"long_name": "eps_max", "units": "1"}),
        },
        coords={n: (n, axes[n], {"long_name": n, "units": "1"}) for n in names},
        attrs={"study": "joint"},
    )
    return ds


def braking_run() -> xr.Dataset:
    t = np.arange(50) * 0.002
    wave = np.exp(-t / 0.03)[None, :, None] * np.ones((2, 1, 7))
    var = lambda units: (("run", "time", "joint"), wave, {"units": units, "long_name": "x"})  # noqa: E731
    return xr.Dataset(
        {
            "q": var("rad"),
            "qdot": var("rad/s"),
            "theta_d": var("rad"),
            "phi": var("rad"),
            "u": var("rad/s"),
            "braking_time": (("run",), np.array([0.05, np.nan]), {"units": "s", "long_name": "x"}),
            "stiffness": (("run", "joint"), np.full((2, 7), 100.0), {"units": "Nm/rad"}),
            "status": (
                ("run",),
                np.array([0, 1], np.int8),
                {
                    "flag_values": [0, 1, 2, 3],
                    "flag_meanings": "braked never_braked diverged at_rest",
                },
            ),
        },
        coords={"time": ("time", t, {"units": "s", "long_name": "time"})},
        attrs={"activation_time": 0.02, "controller": "decoupled", "model": "test arm"},
    )


@pytest.mark.parametrize("n_dims", [1, 2, 3, 4])
def test_sweeps_are_lines_images_and_facets(n_dims):
    ds = sweep(n_dims)
    assert plots.file_kind(ds) == "sweep"
    fig = plots.figure_for(ds)
    panels_ = [a for a in fig.axes if not hasattr(a, "_colorbar")]  # (colour bars apart)
    images = [a for a in panels_ if any(isinstance(c, QuadMesh) for c in a.collections)]
    lines = [a for a in fig.axes if a.lines]
    if n_dims == 1:
        assert lines and not images
    elif n_dims == 2:
        assert len(images) == 1 and images[0].get_xscale() == "log"
    else:  # one panel per value of the third (and fourth) axis, plus the colour bar
        panels = 3 if n_dims == 3 else 3 * 2
        assert len(images) == panels
        assert {a.get_xscale() for a in images} == {"log"}  # the facets too (found by an audit)
    fig.savefig(__import__("io").BytesIO(), format="png")


@pytest.mark.parametrize("n_dims", [2, 3, 4])
def test_label_colour_bar_is_named_by_flag_meanings(n_dims):
    fig = plots.figure_for(sweep(n_dims))
    bar = [a for a in fig.axes if a.get_ylabel().startswith("design region")][0]
    assert [t.get_text() for t in bar.get_yticklabels()][:3] == ["none", "I", "II"]


@pytest.mark.parametrize(
    "values, log",
    [([0.1, 0.2], False), ([0.1, 0.31], True), ([50.0, 400.0], True), ([0.0, 5.0], False),
     ([-1.0, 5.0], False), ([1.0, 2.0, 4.0], True), ([1.0, 2.0, 3.0], False)],
)  # fmt: skip
def test_log_axes_where_linear_cells_would_reach_zero(values, log):
    """Two positive values drawn linearly put a cell edge at v0 - (v1 - v0) / 2, at or below 0
    from v1 >= 3 v0 (an inertia axis [0.23, 4.4] was drawn from -1)."""
    assert plots._is_log(values) is log
    if len(values) == 2 and min(values) > 0:
        lo, hi = sorted(values)
        assert (lo - (hi - lo) / 2 <= 0) is log


def test_a_variable_with_one_value_is_refused():
    ds = sweep(2).isel(sqrt_esl=[0], damping=[0])
    with pytest.raises(ValueError, match="single value"):
        plots.figure_for(ds, "eps_max")


def test_braking_run_is_traces_over_time():
    ds = braking_run()
    assert plots.file_kind(ds) == "braking_run"
    fig = plots.figure_for(ds)  # the Fig. 13 traces of sweeps.plots_braking (run 0)
    # 4 panels (theta_d, q, phi, qdot), the first 4 joints each, the activation and the end
    assert [len(a.lines) for a in fig.axes] == [4 + 2] * 4
    assert "braked (1% of peak) 50 ms after activation" in fig.get_suptitle()


def test_plot_command_writes_the_figure_and_refuses_bad_input(tmp_path, capsys):
    path = tmp_path / "sweep.nc"
    sweep(2).to_netcdf(path)
    out = tmp_path / "f.png"
    assert main(["plot", str(path), "--var", "eps_max", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG
    assert main(["plot", str(path)]) == 0 and (tmp_path / "sweep.png").exists()
    for args, words in [
        ([str(path), "--var", "nope"], "--var"),
        ([str(tmp_path / "missing.nc")], "does not exist"),
        ([str(path), "--out", str(tmp_path / "f.txt")], "--out"),
        ([str(tmp_path / "f.png")], "NetCDF"),
    ]:
        capsys.readouterr()
        assert main(["plot", *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0] and "Traceback" not in err[0]
    broken = tmp_path / "broken.nc"
    broken.write_text("not netcdf")
    assert main(["plot", str(broken)]) == 2
    assert "cannot be read" in capsys.readouterr().err


def test_a_variable_over_a_label_dim_is_one_line_per_label():
    """A polygon over (vertex, xy), xy = [qdot, phi] (the sets file's `*_boundary`): one line
    per column; it was "could not convert string to float: 'qdot'" (exit 2)."""
    poly = np.stack([np.cos(np.linspace(0, 6.3, 50)), np.sin(np.linspace(0, 6.3, 50))], 1)
    ds = xr.Dataset(
        {"reachable_boundary": (("vertex", "xy"), poly, {"units": "1", "long_name": "R"})},
        coords={"xy": ("xy", np.array(["qdot", "phi"], dtype=object))},
    )
    fig = plots.figure_for(ds, "reachable_boundary")
    assert [len(a.lines) for a in fig.axes if a.lines] == [2]
