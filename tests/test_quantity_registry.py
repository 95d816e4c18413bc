"""The joint-quantity registry drives `reachset map` and `reachset sweep`: one `register` adds a
variable (with its dtype and attributes) to both, and the built-in entries are what they say."""

import contextlib

import numpy as np
import pytest
import xarray as xr

from reachset import closed_forms
from sweeps.cli import main
from sweeps.studies import joint_quantities as jq
from sweeps.studies import region_map
from tests.tiers import slow


@contextlib.contextmanager
def registered(*quantities):
    for q in quantities:
        jq.register(q)
    try:
        yield
    finally:
        for q in quantities:
            jq.unregister(q.name)


TWICE = jq.Quantity(
    "test_twice_eps",
    lambda j, _: {"twice_eps": 2.0 * closed_forms.eps_max(j.sqrt_esl, j.damping)},
    variables=(jq.Variable("twice_eps", "float64", "twice eps_max (test)", units="1"),),
    inputs=("sqrt_esl", "damping"),
    in_map=True,
)
HALF_D = jq.Quantity(
    "test_half_d",
    lambda j, _: {"half_d": 0.5 * j.damping},
    variables=(jq.Variable("half_d", "float32", "half the damping (test)"),),
    inputs=("damping",),
    in_map=True,
)

SWEEP = """
[sweep]
kind = "joint"
[axes]
sqrt_esl = {{ min = 0.1, max = 5.0, n = 5, log = true }}
damping = {{ min = 0.0, max = 0.9, n = 4 }}
[quantities]
compute = {compute}
"""


def _sweep(tmp_path, compute) -> xr.Dataset:
    cfg = tmp_path / "s.toml"
    cfg.write_text(SWEEP.format(compute=compute))
    out = tmp_path / "s.nc"
    assert main(["sweep", str(cfg), "--out", str(out), "--no-progress"]) == 0
    with xr.open_dataset(out) as ds:
        return ds.load()


@slow  # a map and a sweep with the new quantity (~8 s cold)
def test_one_registration_adds_a_variable_to_map_and_sweep(tmp_path):
    with registered(TWICE, HALF_D):
        out = tmp_path / "m.nc"
        assert (
            main(
                [
                    "map",
                    "--sqrt-esl",
                    "0.1:5:5",
                    "--log-sqrt-esl",
                    "--damping",
                    "0:0.9:4",
                    "--out",
                    str(out),
                ]
            )
            == 0
        )
        with xr.open_dataset(out) as ds:
            assert ds.twice_eps.dims == ("sqrt_esl", "damping")
            assert ds.twice_eps.attrs["long_name"] == "twice eps_max (test)"
            np.testing.assert_array_equal(ds.twice_eps.values, 2.0 * ds.eps_max.values)
            assert ds.half_d.dims == ("damping",) and ds.half_d.dtype == np.float32
            np.testing.assert_array_equal(
                ds.half_d.values, (0.5 * ds.damping.values).astype(np.float32)
            )
            map_eps = ds.eps_max.values
        swept = _sweep(tmp_path, '["eps_max", "test_twice_eps", "test_half_d"]')
        assert swept.twice_eps.attrs["long_name"] == "twice eps_max (test)"
        np.testing.assert_array_equal(swept.twice_eps.values, 2.0 * swept.eps_max.values)
        np.testing.assert_array_equal(swept.eps_max.values, map_eps)  # same function, same bits
        np.testing.assert_array_equal(
            swept.half_d.values,
            np.broadcast_to((0.5 * swept.damping.values).astype(np.float32), (5, 4)),
        )
    assert "test_twice_eps" not in jq.REGISTRY
    assert "twice_eps" not in region_map.map_variables()


def test_an_unregistered_name_is_refused_with_the_registered_ones(tmp_path, capsys):
    cfg = tmp_path / "s.toml"
    cfg.write_text(SWEEP.format(compute='["nope"]'))
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "s.nc")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "quantities.compute[0]" in err
    assert all(name in err for name in jq.REGISTRY)


def test_names_must_be_new():
    with pytest.raises(ValueError, match="already registered"):
        jq.register(jq.REGISTRY["eps_max"])
    clash = jq.Quantity(
        "test_clash",
        lambda j, _: {"region": j.damping},
        variables=(jq.Variable("region", "int8", "clash"),),
    )
    with pytest.raises(ValueError, match="region"):
        jq.register(clash)
    assert "test_clash" not in jq.REGISTRY


def test_map_contract_comes_from_the_registry():
    variables = region_map.map_variables()
    assert list(variables) == [
        "reach_case",
        "brake_case",
        "r_subset_b",
        "region",
        "eps_max",
        "r12",
        "r23",
        "b12",
        "rsubb",
    ]
    for name in region_map.LABELS:
        dims, var = variables[name]
        assert dims == ("sqrt_esl", "damping") and var.dtype == "int8"
        assert len(var.flag_values) == len(var.flag_meanings.split())
    assert variables["eps_max"][1].dtype == "float64"
    for name in region_map.CURVES:
        assert variables[name][0] == ("damping",)


@pytest.mark.parametrize(
    "name",
    [
        pytest.param(name, marks=pytest.mark.slow) if name == "min_time" else name
        for name in jq.REGISTRY
    ],
)  # min_time traces the window solver (a minute)
def test_registered_dtypes_are_what_the_functions_give(name):
    """Every variable is cast to its registered dtype (the stores need NetCDF-3 dtypes)."""
    import jax

    options = jq.Options(True, ((0.1, 0.2),), ("reach", "brake"))
    q = jq.REGISTRY[name]
    fn = jq.point_function((q.name,), options.physical, options.states, options.problems)
    out = jax.eval_shape(fn, *[jax.ShapeDtypeStruct((), np.float64)] * 4)
    for var in q.variables_for(options):
        assert np.dtype(out[var.name].dtype) == np.dtype(var.dtype), var.name
        assert len(out[var.name].shape) == len(var.extra_dims), var.name
