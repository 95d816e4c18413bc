"""Bad `reachset sweep` configs exit 2 with one line naming the key (through the CLI's main);
the pydantic schema tools give the same one-line dotted-key errors."""

import pytest

from sweeps.cli import main

GOOD = """
[sweep]
kind = "joint"
seed = 3
chunk_size = 10

[axes]
combine = "product"
sqrt_esl = { min = 0.1, max = 5.0, n = 4, log = true }
damping = [0.0, 0.3]

[quantities]
compute = ["labels", "eps_max"]
"""

PHYSICAL = """
[sweep]
kind = "joint"

[axes]
stiffness = { min = 100.0, max = 1000.0, n = 3 }

[joint]
inertia = 1.0
joint_damping = 2.0
phi_max = 0.05
u_max = 2.0

[quantities]
compute = ["qdot_max"]
"""

BAD = [
    # (replace this, with this, expected key in the message)
    ("min = 0.1", "min = -1", "axes.sqrt_esl.min: must be in [0.001, 1000]"),
    ("min = 0.1", "min = 1e-4", "axes.sqrt_esl.min: must be in [0.001, 1000]"),
    ("max = 5.0", "max = 2e3", "axes.sqrt_esl.max: must be in [0.001, 1000]"),
    ("n = 4", "n = 0", "axes.sqrt_esl.n: must be from 1"),
    ("n = 4", 'n = "4"', "axes.sqrt_esl.n: must be an integer"),
    ("max = 5.0", "max = 0.05", "axes.sqrt_esl.max: must be above min"),
    ("log = true", "log = true, step = 2", "axes.sqrt_esl.step: unknown key"),
    ("[0.0, 0.3]", "[0.0, 1.0]", "axes.damping[1]: must be in [0, 0.999]"),
    ("[0.0, 0.3]", "[0.0, 0.9995]", "axes.damping[1]: must be in [0, 0.999]"),
    ("log = true", 'random = "uniform"', 'axes.sqrt_esl.random: random axes need combine = "zip"'),
    ("log = true", 'random = "normal"', "axes.sqrt_esl.random: must be"),
    ("[0.0, 0.3]", "[0.3, 0.0]", "axes.damping: values of a product axis must be strictly"),
    ('"product"', '"cartesian"', "axes.combine: must be"),
    ('"product"', '"zip"', "axes.combine: zip needs axes of equal length"),
    ("seed = 3", "seed = 3\ncolour = 1", "sweep.colour: unknown key"),
    ("seed = 3", "seed = -3", "sweep.seed: must be from 0"),
    ("seed = 3", "seed = 3.5", "sweep.seed: must be an integer"),
    ("chunk_size = 10", "chunk_size = 0", "sweep.chunk_size: must be from 1"),
    ('kind = "joint"', 'kind = "planet"', "sweep.kind: must be one of"),
    ('kind = "joint"', "", "sweep.kind: missing"),
    ("seed = 3", "seed = true", "sweep.seed: must be an integer, got a boolean"),
    ("seed = 3", 'seed = 3\nformat = "hdf5"', "sweep.format: must be one of zarr, netcdf"),
    ("seed = 3", 'seed = 3\nout = ""', "sweep.out: must not be empty"),
    ("seed = 3", "seed = 3\nout = 5", "sweep.out: must be a string, got an integer 5"),
    ("min = 0.1", 'min = "0.1"', "axes.sqrt_esl.min: must be a number, got a string"),
    ("min = 0.1", "min = true", "axes.sqrt_esl.min: must be a number, got a boolean"),
    ("log = true", "log = 1", "axes.sqrt_esl.log: must be a boolean"),
    ("[0.0, 0.3]", "[0.0, true]", "axes.damping[1]: must be a number"),
    ('combine = "product"', "combine = 1", "axes.combine: must be a string"),
    (
        'combine = "product"',
        'combine = "product"\nstiff = 1.0',
        "axes.stiff: unknown key; allowed here: ",
    ),
    ('"eps_max"]', '"eps_max", "energy"]', "quantities.compute[2]: unknown quantity"),
    ('"eps_max"]', '"eps_max", "min_time"]', "quantities.min_time: missing"),
    (
        "[quantities]",
        "[quantities]\nmin_time = { states = [[0.1, 0.0]] }",
        'quantities.min_time: given but "min_time" is not',
    ),
    ("[quantities]", "[extra]\n[quantities]", "extra: unknown key"),
    ("[axes]", "[joint]\nsqrt_esl = 1.0\n[axes]", "joint.sqrt_esl: is also an axis"),
    ("damping = [0.0, 0.3]", "stiffness = [1.0]", "joint.sqrt_esl: normalized sqrt_esl cannot"),
    ("damping = [0.0, 0.3]", "", "joint.damping: missing"),
]

BAD_PHYSICAL = [
    ("joint_damping = 2.0", "", "joint.damping: give exactly one of"),
    ("joint_damping = 2.0", "joint_damping = 2.0\ndamping = 0.1", "joint.damping: give exactly"),
    ("joint_damping = 2.0", "joint_damping = 30.0", "joint.joint_damping: gives a damping ratio"),
    ("u_max = 2.0", "", "joint.u_max: missing"),
    # derived sqrt(e_SL) = sqrt(K/M) phi_max / u_max at the corners of the stiffness axis
    ("phi_max = 0.05", "phi_max = 1e-5", "joint.phi_max: gives sqrt(e_SL)"),
    ("phi_max = 0.05", "phi_max = 80.0", "joint.phi_max: gives sqrt(e_SL)"),
    ("max = 1000.0", "max = 1e12", "joint.phi_max: gives sqrt(e_SL)"),
    ("phi_max = 0.05", "phi_max = [0.05]", "joint.phi_max: must be a single number"),
]

MIN_TIME = (
    GOOD.replace('"eps_max"]', '"eps_max", "min_time"]')
    + """
[quantities.min_time]
states = [[0.5, 0.1]]
problem = "reach"
"""
)

BAD_MIN_TIME = [
    ('"reach"', '"stop"', "quantities.min_time.problem: must be"),
    ('"reach"', "[]", "quantities.min_time.problem: must be"),  # exit 0 with no data before
    ('"reach"', '["reach", 1]', "quantities.min_time.problem: must be"),
    ("[[0.5, 0.1]]", "[[0.5]]", "quantities.min_time.states[0]: must be [qdot, phi]"),
    ("[[0.5, 0.1]]", "[]", "quantities.min_time.states: must hold 1 to"),
]


def _run(tmp_path, capsys, text):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    rc = main(["sweep", str(cfg), "--out", str(tmp_path / "o.nc"), "--no-progress"])
    return rc, capsys.readouterr().err


@pytest.mark.parametrize(
    "base, old, new, expected",
    [(GOOD, *b) for b in BAD]
    + [(PHYSICAL, *b) for b in BAD_PHYSICAL]
    + [(MIN_TIME, *b) for b in BAD_MIN_TIME],
)
def test_bad_config_exits_2_naming_the_key(tmp_path, capsys, base, old, new, expected):
    assert old in base
    rc, err = _run(tmp_path, capsys, base.replace(old, new, 1))
    assert rc == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"config: {expected}" in err, err
    assert not (tmp_path / "o.nc").exists()


def test_schema_tools_name_the_dotted_key():
    """The base model and `validate` that the studies use for their own tables."""
    from typing import Annotated

    from sweeps.engine.config import ConfigError, StrictModel, between, validate

    class Inner(StrictModel):
        n: Annotated[int, between(1, 9, "must be from 1 to 9")]
        x: float = 0.0

    class Table(StrictModel):
        inner: Inner
        items: list[Inner] = []

    cases = [
        ({"inner": {"n": 0}}, "study.inner.n", "must be from 1 to 9, got 0"),
        ({"inner": {"n": 1, "y": 2}}, "study.inner.y", "unknown key; allowed here: n, x"),
        (
            {"inner": {"n": 1}, "items": [{"n": 1}, {"n": "2"}]},
            "study.items[1].n",
            "must be an integer, got a string '2'",
        ),
        ({}, "study.inner", "missing (required)"),
        ({"inner": {"n": 2, "x": True}}, "study.inner.x", "must be a number, got a boolean True"),
    ]
    for data, key, message in cases:
        with pytest.raises(ConfigError) as err:
            validate(Table, data, "study")
        assert (err.value.key, err.value.message) == (key, message)
        assert str(err.value) == f"config: {key}: {message}"
    assert validate(Table, {"inner": {"n": 3, "x": 2}}, "study").inner.x == 2.0


def test_not_toml_and_missing_file(tmp_path, capsys):
    rc, err = _run(tmp_path, capsys, "[sweep\nkind = 1\n")
    assert rc == 2 and "not valid TOML" in err and err.count("\n") == 1
    rc = main(["sweep", str(tmp_path / "none.toml")])
    assert rc == 2 and "cannot read" in capsys.readouterr().err


def test_missing_out(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(GOOD)
    assert main(["sweep", str(cfg)]) == 2
    assert "config: sweep.out: missing" in capsys.readouterr().err


def test_good_configs_parse(tmp_path, capsys):
    """The bases of the cases above are valid (so each case fails for its own edit)."""
    for i, text in enumerate((GOOD, PHYSICAL)):
        (tmp_path / str(i)).mkdir()
        rc, err = _run(tmp_path / str(i), capsys, text)
        assert rc == 0, err
