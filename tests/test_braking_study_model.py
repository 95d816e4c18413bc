"""The braking study on a user's arm: ``[scenarios] model = "FILE.xml"`` (issue 16, item 5).

Checks:

* the built-in LWR4-like arm loaded from its file (nbody/models/lwr4.xml) gives the same
  scenarios and point columns as the built-in arm (default suite) and, computed, bit-identical
  study arrays (slow: two MJX compiles);
* the 2-link planar arm of tests/test_mjcf.py: its per-joint stiffness (120, 60) Nm/rad, motor
  limits (2, 3) rad/s and deflection limit 0.2 rad reach the scenarios, the limits turn on the
  deflection variables, and (slow) the study's LP bound and decoupled optimum at activation
  equal those computed from the textbook closed-form mass matrix (not MuJoCo's), with the
  decoupling by scipy's generalized eigh;
* a bad model is one line naming scenarios.model, exit 2, before any compute.
"""

import tomllib

import numpy as np
import pytest

from nbody import mjcf
from sweeps.cli import main
from sweeps.studies import braking as bs
from tests.test_braking_study import TINY
from tests.test_mjcf import closed_form_m, two_link

ONE = TINY.replace('["decoupled", "damping-injection"]', '["decoupled"]').replace(
    "stiffness = [100.0, 400.0]", "stiffness = 200.0"
)


def _with_model(text, path, drop_stiffness=False):
    text = text.replace("[scenarios]", f'[scenarios]\nmodel = "{path}"')
    return text.replace("stiffness = 200.0\n", "") if drop_stiffness else text


def _spec(text):
    return bs.BrakingStudy().parse(tomllib.loads(text))


@pytest.fixture(scope="module")
def two_link_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("arm") / "two_link.xml"
    path.write_text(two_link())
    return path


def test_builtin_file_gives_the_builtin_scenarios():
    default = _spec(ONE)
    from_file = _spec(_with_model(ONE, mjcf.builtin_path()))
    assert from_file.n_joints == default.n_joints == 7 and not from_file.limits
    index = np.arange(bs.BrakingStudy().size(default))
    a, b = bs.scenario_arrays(default, index), bs.scenario_arrays(from_file, index)
    for key in ("q0", "push", "u_max"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    for x, y in zip(bs.columns(default, a), bs.columns(from_file, b), strict=True):
        np.testing.assert_array_equal(x, y)
    # the same compiled arm (what the point functions simulate)
    m0, m1 = bs._native_model(True), bs._native_model(True, from_file.model)
    for field in ("body_mass", "body_inertia", "body_pos", "jnt_axis", "body_gravcomp"):
        np.testing.assert_array_equal(getattr(m0, field), getattr(m1, field), err_msg=field)


def test_two_link_scenarios_carry_its_joint_data(two_link_file):
    spec = _spec(_with_model(ONE, two_link_file, drop_stiffness=True))
    assert spec.n_joints == 2 and spec.limits  # the file's deflection limit turns them on
    index = np.arange(6)
    arrays = bs.scenario_arrays(spec, index)
    np.testing.assert_array_equal(arrays["stiffness"], np.tile([120.0, 60.0], (6, 1)))
    np.testing.assert_array_equal(arrays["u_max"], np.tile([2.0, 3.0], (6, 1)))
    np.testing.assert_array_equal(arrays["phi_max"], np.full((6, 2), 0.2))
    assert np.all(np.abs(arrays["q0"] - [0.3, 0.9]) <= np.pi / 4)  # around the home keyframe
    sc = bs.scenarios_of(spec, arrays)
    assert sc.stiffness.shape == (6, 2) and sc.q0.shape == (6, 2)
    # a stiffness axis sets all joints
    spec2 = _spec(_with_model(ONE, two_link_file))
    np.testing.assert_array_equal(bs.scenario_arrays(spec2, index)["stiffness"], np.full(6, 200.0))
    assert bs.BrakingStudy().coords(spec)["joint"][1].tolist() == [1, 2]
    import hashlib

    attrs = bs.BrakingStudy().attrs(spec)
    assert attrs["model_sha256"] == hashlib.sha256(two_link_file.read_bytes()).hexdigest()
    assert attrs["model_joints"] == "shoulder, elbow" and "two_link" in attrs["model"]


@pytest.mark.parametrize(
    "content, expected",
    [
        (None, "cannot be read"),
        ("<mujoco><worldbody/></mujoco>", "has no joints"),
        (
            two_link(custom='<numeric name="reachset_stiffness" data="120 60"/>'),
            'missing <custom><numeric name="reachset_velocity_limit"',
        ),
        (
            two_link(
                custom='<numeric name="reachset_stiffness" data="1e7"/>'
                '<numeric name="reachset_velocity_limit" data="2"/>'
            ),
            "has a step number",
        ),
        (
            two_link(
                custom='<numeric name="reachset_stiffness" data="100"/>'
                '<numeric name="reachset_velocity_limit" data="2"/>'
                '<numeric name="reachset_deflection_limit" data="2.0"/>'
            ),
            "reachset_deflection_limit must be in (0, 1.571]",
        ),
    ],
)
def test_bad_model_exits_2_naming_the_key(tmp_path, capsys, content, expected):
    path = tmp_path / "arm.xml"
    if content is not None:
        path.write_text(content)
    cfg = tmp_path / "c.toml"
    cfg.write_text(_with_model(ONE, path, drop_stiffness=True))
    rc = main(["sweep", str(cfg), "--out", str(tmp_path / "o.nc"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert "config: scenarios.model: " in err and expected in err, err
    assert not (tmp_path / "o.nc").exists()


@pytest.mark.slow
def test_builtin_file_gives_bit_identical_study_results():
    study = bs.BrakingStudy()
    default = _spec(ONE)
    from_file = _spec(_with_model(ONE, mjcf.builtin_path()))
    n = 4
    a, b = study.compute(default, 0, n), study.compute(from_file, 0, n)
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.mark.slow
def test_two_link_study_against_the_closed_form_arm(two_link_file):
    """The study on the 2-link arm: runs brake, deflection ratios are recorded, and the LP bound
    and the decoupled optimum at activation are those of the closed-form mass matrix."""
    import jax.numpy as jnp
    import scipy.linalg

    from nbody import lp_bound
    from nbody.decoupled_time import decoupled_braking_time

    text = _with_model(ONE, two_link_file, drop_stiffness=True).replace("gravity", "gravity")
    spec = _spec(text)
    study = bs.BrakingStudy()
    out = study.compute(spec, 0, 4)
    assert out["braking_time"].shape == (4, 1)
    assert np.all(np.isfinite(out["braking_time"])), out["braking_time"]
    assert np.all(np.isfinite(out["max_deflection_ratio"]))
    k = np.array([120.0, 60.0])
    for i in range(4):
        q, qd, ph = (out[f"{x}_activation"][i] for x in ("q", "qdot", "phi"))
        M = closed_form_m(q[1])
        # the decoupling by hand: M Q = K Q diag(m_q), Q^T K Q = I (scipy's generalized eigh)
        m_q, Q = scipy.linalg.eigh(M, np.diag(k))
        np.testing.assert_allclose(Q.T @ np.diag(k) @ Q, np.eye(2), atol=1e-12)
        np.testing.assert_allclose(Q.T @ M @ Q, np.diag(m_q), atol=1e-12)
        tol = (0.01 * out["qdot_peak"][i], 0.01 * out["phi_peak"][i])
        bound = lp_bound.braking_bound(
            M, k, np.zeros(2), np.array([2.0, 3.0]), qd, ph, 1e-3,
            tol_qdot=tol[0], tol_phi=tol[1], t_max=spec.horizon,
        )  # fmt: skip
        assert out["lp_bound"][i] == pytest.approx(bound, abs=1e-12)
        t_dec = float(decoupled_braking_time(jnp.asarray(M), k, jnp.array([2.0, 3.0]), qd, ph))
        assert out["decoupled_optimum"][i] == pytest.approx(t_dec, rel=1e-6)
        assert out["braking_time"][i, 0] >= out["lp_bound"][i] - 1e-3
