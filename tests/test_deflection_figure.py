"""figures/fig_braking_limits.py draws a study with a phi_max axis (both rows), from a small
synthetic dataset of the study's layout (a drawing check; the numbers come from the study)."""

import json

import numpy as np
import xarray as xr

from figures import fig_braking_limits


def _dataset(controllers, rng):
    dims = ("phi_max", "replicate")
    shape = (3, 5)
    c = (*dims, "controller")
    full = (*shape, len(controllers))
    time = rng.uniform(0.05, 0.4, full)
    time[0, 0, 0] = np.inf  # never braked
    time[1, 1, -1] = np.nan  # diverged
    lp = rng.uniform(0.04, 0.1, shape)
    lim = lp * rng.uniform(1.0, 2.0, shape)
    return xr.Dataset(
        {
            "braking_time": (c, time, {"units": "s"}),
            "max_deflection_ratio": (c, rng.uniform(0.3, 3.0, full), {"units": "1"}),
            "deflection_ratio_activation": (dims, rng.uniform(0.1, 2.0, shape), {"units": "1"}),
            "lp_bound": (dims, lp, {"units": "s"}),
            "lp_bound_limited": (dims, lim, {"units": "s"}),
            "gap_limited": (c, time / lim[..., None], {"units": "1"}),
        },
        coords={
            "phi_max": ("phi_max", [0.05, 0.1, 0.2], {"units": "rad"}),
            "replicate": np.arange(5),
            "controller": list(controllers),
        },
        attrs={"parameters": json.dumps({"scenarios": {"horizon": 0.4}})},
    )


def test_figure_draws_both_rows(tmp_path):
    rng = np.random.default_rng(0)
    a, b = tmp_path / "a.nc", tmp_path / "b.nc"
    _dataset(["damping-injection", "decoupled"], rng).to_netcdf(a)
    _dataset(["decoupled", "decoupled-limited"], rng).to_netcdf(b)
    path = fig_braking_limits.main(out_dir=str(tmp_path), data=str(a), controllers_data=str(b))
    assert path.name == "fig_braking_limits.png"
    assert path.read_bytes().startswith(b"\x89PNG") and path.stat().st_size > 10_000
