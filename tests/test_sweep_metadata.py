"""CF metadata of sweep outputs (issue 14): `Conventions`, units and long_name on every
coordinate and variable (labels: flag_values of the variable's type and flag_meanings),
provenance, in both formats, normalized and physical, and in the studies' declared coordinates
(min_time states, braking studies) without computing them."""

import json

import numpy as np
import pytest
import xarray as xr

from sweeps.cli import main
from sweeps.engine import config as sweep_config
from tests.tiers import slow

NORMALIZED = """
[sweep]
kind = "joint"

[axes]
combine = "product"
sqrt_esl = { min = 0.5, max = 3.0, n = 3 }
damping = [0.0, 0.3]

[quantities]
compute = ["labels", "eps_max", "areas"]
"""

PHYSICAL = """
[sweep]
kind = "joint"

[axes]
combine = "zip"
stiffness = [50.0, 300.0]
phi_max = [0.2, 0.05]

[joint]
inertia = 0.5
u_max = 2.0
damping = 0.1

[quantities]
compute = ["labels", "qdot_max"]
"""

MIN_TIME = """
[sweep]
kind = "joint"

[axes]
damping = [0.0, 0.5]

[joint]
{joint}

[quantities]
compute = ["labels", "qdot_max", "min_time"]

[quantities.min_time]
states = [[0.5, 0.0], [1.0, 0.5]]
problem = ["reach", "brake"]
"""

BRAKING = """
[sweep]
kind = "braking"

[axes]
stiffness = [200.0, 400.0]

[study]
controllers = ["off", "decoupled"]
"""


def check_cf(ds: xr.Dataset) -> None:
    """Every coordinate and variable has long_name and (numbers) units, or is a label with
    flag_values of its own type and one flag meaning per value."""
    assert ds.attrs["Conventions"] == "CF-1.10"
    for key in ("command_line", "reachset_version", "parameters"):
        assert key in ds.attrs, key
    for name, var in ds.variables.items():
        assert var.attrs.get("long_name"), f"{name} has no long_name"
        if "flag_values" in var.attrs:
            values = np.asarray(var.attrs["flag_values"])
            assert len(var.attrs["flag_meanings"].split()) == values.size, name
            assert values.dtype == var.dtype or isinstance(var.attrs["flag_values"], list), name
            assert np.isin(np.unique(var.values), values).all(), name
        elif var.dtype.kind in "biuf":
            assert "units" in var.attrs, f"{name} has no units"


def _sweep(tmp_path, text, out):
    cfg = tmp_path / f"{out}.toml"
    cfg.write_text(text)
    assert main(["sweep", str(cfg), "--out", str(tmp_path / out), "--no-progress"]) == 0
    return tmp_path / out


@pytest.mark.parametrize(
    "text",
    [pytest.param(NORMALIZED, id="normalized"), pytest.param(PHYSICAL, id="physical", marks=slow)],
)
def test_netcdf_and_zarr_outputs_are_cf(tmp_path, text):
    nc = _sweep(tmp_path, text, "out.nc")
    with xr.open_dataset(nc) as ds:
        check_cf(ds)
        nc_labels = ds.region.values
        assert ds.region.attrs["flag_values"].dtype == np.int8
    store = _sweep(tmp_path, text, "out.zarr")
    with xr.open_zarr(store) as ds:
        check_cf(ds)
        np.testing.assert_array_equal(ds.region.values, nc_labels)
        assert json.loads(ds.attrs["parameters"])["sweep"]["kind"] == "joint"


def _declared(text: str) -> tuple:
    """The study's coordinates and variable attributes as the runner would write them."""
    import tomllib

    from sweeps import studies

    doc = tomllib.loads(text)
    study = studies.load(doc["sweep"]["kind"])
    spec = study.parse(doc)
    return study.coords(spec), study.variables(spec)


@pytest.mark.parametrize(
    "joint, physical",
    [
        ("sqrt_esl = 1.5", False),
        ("stiffness = 100.0\ninertia = 0.5\nphi_max = 0.1\nu_max = 2.0", True),
    ],
)
def test_min_time_coordinates_and_units_follow_the_mode(joint, physical):
    coords, variables = _declared(MIN_TIME.format(joint=joint))
    for name, (_, _, attrs) in coords.items():
        assert attrs.get("long_name") and attrs.get("units"), name
    assert coords["state_qdot"][2]["units"] == ("rad/s" if physical else "1")
    assert coords["state_phi"][2]["units"] == ("rad" if physical else "1")
    assert variables["min_time_brake"][1]["units"] == ("s" if physical else "1")
    assert variables["qdot_max"][1]["units"] == ("rad/s" if physical else "1")  # was rad/s
    assert "normalized" not in variables["min_time_reach"][1]["units"]


def test_braking_study_coordinates_have_cf_attributes():
    coords, variables = _declared(BRAKING)
    for name, (_, values, attrs) in coords.items():
        assert attrs.get("long_name"), name
        if np.asarray(values).dtype.kind in "biuf":
            assert attrs.get("units"), name
    assert coords["stiffness"][2]["units"] == "N m/rad"


def test_axes_coords_keep_their_attributes():
    axes = sweep_config.parse_axes({"damping": [0.0, 0.5]}, {"damping": sweep_config.DAMPING})
    dims, values, attrs = axes.coords({"damping": {"units": "1"}})["damping"]
    assert dims == "damping" and attrs == {"units": "1"} and list(values) == [0.0, 0.5]
