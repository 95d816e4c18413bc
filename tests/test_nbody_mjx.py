"""MJX simulation of the LWR4-like arm against native MuJoCo, the motor-velocity guarantee, and
the MJX-on-CPU XLA flag.

RESULTS OF CLOSED-LOOP RUNS HERE DEPEND ON THE TEST DOUBLE for the 1-DOF law.

Tolerance MJX vs native: both integrate the same model in float64 with the same controller code
and time convention; they differ only in summation order, so states agree to 1e-9 (observed
~1e-13) over 0.6 s of push, free oscillation and bang-bang braking. A bang-bang law could
amplify a rounding difference at a switch into one step of different input; 1e-9 holds here.
"""

import os
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from nbody import lwr4, metrics, rollout_batch, rollout_native, scenario
from tests.test_nbody_feedback_double import bang_bang_brake_d0
from tests.tiers import slow

N_STEPS = 600
CONTROLLERS = ["off", "decoupled", "decoupled-balanced", "per-joint"]


def _scenarios():
    qs = np.stack([lwr4.HOME, lwr4.HOME + 0.3, lwr4.HOME - 0.2])
    push = np.array([[0.0, 3.0, 0.0], [2.0, 0.0, 1.0], [0.0, -2.0, 0.5]])
    act = np.array([0.3, 0.25, 10.0])  # the last run never activates: free oscillation
    stiffness = np.array([200.0, 300.0, 150.0])  # runs differ in K_J and velocity limits too
    u_max = lwr4.velocity_limits() * np.array([[1.0], [0.8], [1.2]])
    return jax.vmap(lambda q, p, a, k, u: scenario(q, p, activation_time=a, stiffness=k, u_max=u))(
        jnp.asarray(qs),
        jnp.asarray(push),
        jnp.asarray(act),
        jnp.asarray(stiffness),
        jnp.asarray(u_max),
    )


@pytest.fixture(scope="module")
def model():
    return lwr4.model()


@pytest.fixture(scope="module")
def mjx_decoupled(model):
    mx = mjx.put_model(model)
    run = jax.jit(
        lambda s: rollout_batch(
            mx, s, controller="decoupled", feedback=bang_bang_brake_d0, n_steps=N_STEPS
        )
    )
    return jax.block_until_ready(run(_scenarios()))


@pytest.fixture(scope="module")
def native_runs(model):
    return {
        c: rollout_native(
            model, _scenarios(), controller=c, feedback=bang_bang_brake_d0, n_steps=N_STEPS
        )
        for c in CONTROLLERS
    }


# MJX closed loop compile (~1 min cold); tests/test_nbody_cli.py runs MJX braking in the default
@slow
def test_mjx_matches_native(mjx_decoupled, native_runs):
    nat = native_runs["decoupled"]
    for field in ("q", "qdot", "theta_d", "u", "qdot_peak", "phi_peak", "energy", "excess"):
        a, b = np.asarray(getattr(mjx_decoupled, field)), getattr(nat, field)
        assert np.allclose(a, b, rtol=0, atol=1e-9 * max(1.0, np.abs(b).max())), field


def test_native_batch_equals_plain_mj_step(model):
    """The Batch engine against a plain mj_step loop (free oscillation after a push)."""
    sc = jax.tree.map(lambda x: x[2:3], _scenarios())
    nat = rollout_native(model, sc, controller="off", feedback=bang_bang_brake_d0, n_steps=200)
    d = mujoco.MjData(model)
    d.qpos[:] = np.asarray(sc.q0[0])
    mujoco.mj_forward(model, d)
    ee = model.nbody - 1
    for k in range(200):
        assert np.allclose(nat.q[0, k], d.qpos, rtol=0, atol=1e-12)
        d.ctrl[:] = 150.0 * (np.asarray(sc.q0[0]) - d.qpos)
        d.xfrc_applied[:] = 0.0
        if 50 <= k < 70:  # the push's 20 steps from 0.05 s, counted in steps
            d.xfrc_applied[ee, :3] = np.asarray(sc.push[0]) / 0.02
        mujoco.mj_step(model, d)


@slow  # MJX closed loop compile
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_motor_velocity_never_exceeds_limit(native_runs, controller):
    traj = native_runs[controller]
    u_max = np.asarray(_scenarios().u_max)[:, None, :]
    assert traj.excess.max() <= 1e-9  # the bounds alone keep the limit, before the safety clip
    assert traj.ratio.max() <= 1.0
    assert np.all(np.abs(traj.u) <= u_max)
    if controller != "off":
        assert traj.ratio.max() > 0.5  # the limit is actually used


@slow  # MJX closed loop compile (~1 min cold)
def test_decoupled_brakes_and_off_does_not(mjx_decoupled, native_runs):
    act = np.array([0.3, 0.25, 10.0])
    bt = [
        float(
            metrics(jax.tree.map(lambda x, i=i: x[i], mjx_decoupled), act[i], lwr4.DT).braking_time
        )
        for i in range(3)
    ]
    assert np.isfinite(bt[0]) and np.isfinite(bt[1]) and bt[0] < 0.3
    assert np.isinf(bt[2])
    off = native_runs["off"]
    assert np.isinf(float(metrics(jax.tree.map(lambda x: x[0], off), 0.3, lwr4.DT).braking_time))


@slow  # MJX kinematics compile (~8 s); conftest asserts the flag is set
def test_xla_flag_in_effect_and_kinematics_timing(model, record_property):
    """Regression guard: the XLA CPU flag of sweeps.engine.xla_env (docs/cli.md) is set before
    jax is used. The timing of smooth.kinematics on the 7-link chain is measured and reported,
    never asserted."""
    from mujoco.mjx._src import smooth

    flags = os.environ.get("XLA_FLAGS", "")
    assert "--xla_cpu_use_fusion_emitters=false" in flags.split()
    mx = mjx.put_model(model)
    d = mjx.make_data(mx)
    with jax.numpy_rank_promotion("allow"):
        kin = jax.jit(lambda d: smooth.kinematics(mx, d))
        jax.block_until_ready(kin(d))
        t0 = time.perf_counter()
        for _ in range(20):
            jax.block_until_ready(kin(d))
    ms = (time.perf_counter() - t0) / 20 * 1e3
    record_property("kinematics_ms", ms)
    print(
        f"\nsmooth.kinematics on the 7-link chain: {ms:.2f} ms per call "
        "(sweeps.engine.xla_env: 1.3 ms with the flag, 55 ms without)"
    )


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["decoupled", "decoupled-balanced"])
def test_fast_step_braking_times_within_one_step(model, controller):
    """The fast control step against the reference step (``fast=False``: general decoupling
    and eigh every step, LAPACK deadbeat solve) on the nonlinear arm, product law: every run's
    braking time agrees within one control step."""
    from reachset.feedback import brake_feedback

    sc = _scenarios()
    times = []
    for fast in (False, True):
        tr = rollout_native(
            model, sc, controller=controller, feedback=brake_feedback, n_steps=N_STEPS, fast=fast
        )
        act = np.asarray(sc.activation_time)
        times.append(
            [
                float(metrics(jax.tree.map(lambda x, i=i: x[i], tr), act[i], lwr4.DT).braking_time)
                for i in range(2)
            ]  # the third run never activates
        )
    assert np.all(np.isfinite(times))
    assert np.allclose(times[0], times[1], atol=lwr4.DT + 1e-12), times


@pytest.mark.slow
def test_float32_bench_row_runs_in_float32_and_tracks_float64():
    """The bench's float32 MJX row (``nbody_bench.float32_closed_loop``): a subprocess with
    REACHSET_X64=0 really runs in float32, and its closed loop follows the float64 closed loop
    of the same scenarios (native MuJoCo twin, float64) through the push and the braking."""
    from reachset.feedback import brake_feedback
    from sweeps.benchmarks.nbody_bench import float32_closed_loop

    batch, n_steps = 4, 600  # braking from 0.5 s (the scenario default) on
    r = float32_closed_loop(batch, n_steps, "decoupled")
    assert r["dtype"] == "float32" and r["run_s"] > 0 and r["compile_s"] > 0
    rng = np.random.default_rng(0)  # the bench's scenarios (seed 0)
    q0 = lwr4.random_configurations(rng, batch)
    push = rng.normal(size=(batch, 3)) * 2.0
    sc = jax.vmap(lambda q, p: scenario(q, p))(jnp.asarray(q0), jnp.asarray(push))
    ref = rollout_native(
        lwr4.model(), sc, controller="decoupled", feedback=brake_feedback, n_steps=n_steps,
        record_every=n_steps // 10,
    )  # fmt: skip
    q32 = np.asarray(r["q"])
    assert q32.shape == (batch, 7)
    np.testing.assert_allclose(q32, ref.q[:, -1], atol=1e-3)
