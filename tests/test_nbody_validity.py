"""The valid range of the braking simulation, the run status and the controller registry.

References: native MuJoCo stepping (``mujoco.batch`` through ``nbody.native``; the C engine
resets a diverged simulation, which the twin reports as NaN), MuJoCo's own ``mj_mulM``, and
numpy re-implementations of the status rule. Native runs here are short (0.4-0.6 s, 2-4 runs)
and use the test double of the 1-DOF law, so no MJX compile is needed.
"""

import json

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nbody import lwr4
from nbody.braking_metrics import (
    AT_REST,
    BRAKED,
    DIVERGED,
    NEVER_BRAKED,
    braking_time,
    metrics,
    reference_peaks,
    run_status,
    status_counts,
)
from nbody.controller import CONTROLLERS, brake_command, register_controller, unregister_controller
from nbody.native import rollout_native
from nbody.scenario import scenario
from tests.test_nbody_feedback_double import bang_bang_brake_d0
from tests.tiers import slow


@pytest.fixture(scope="module")
def model():
    return lwr4.model()


@pytest.fixture(scope="module")
def configs():
    return lwr4.random_configurations(np.random.default_rng(7), 3)


def native(
    model,
    q0,
    *,
    stiffness,
    push,
    controller="off",
    joint_damping=0.0,
    n_steps=500,
    push_duration=0.02,
    activation=0.3,
):
    scs = jax.vmap(
        lambda q, p, k, c: scenario(
            q,
            p,
            stiffness=k,
            joint_damping=c,
            activation_time=activation,
            push_duration=push_duration,
        )
    )(
        jnp.asarray(q0),
        jnp.asarray(push),
        jnp.asarray(np.broadcast_to(stiffness, len(q0))),
        jnp.asarray(np.broadcast_to(joint_damping, len(q0))),
    )
    traj = rollout_native(
        model,
        scs,
        controller=controller,
        feedback=bang_bang_brake_d0,
        n_steps=n_steps,
        record_every=10,
    )
    met = jax.vmap(lambda tr: metrics(tr, activation, lwr4.DT))(jax.tree.map(jnp.asarray, traj))
    return traj, jax.tree.map(np.asarray, met)


# --- the model ---------------------------------------------------------------------------------


def test_mass_matrix_equals_mujoco_mulm(model, configs):
    """lwr4.mass_matrix (mj_fullM) column by column against M e_i from mj_mulM, batched too."""
    M = lwr4.mass_matrix(configs)
    assert M.shape == (3, 7, 7)
    d = mujoco.MjData(model)
    for q, Mq in zip(configs, M, strict=True):
        d.qpos[:] = q
        mujoco.mj_forward(model, d)
        ref = np.zeros((7, 7))
        for i in range(7):
            e, col = np.zeros(7), np.zeros(7)
            e[i] = 1.0
            mujoco.mj_mulM(model, d, col, e)
            ref[:, i] = col
        np.testing.assert_allclose(Mq, ref, rtol=0, atol=1e-14)
        np.testing.assert_array_equal(Mq, Mq.T)
    np.testing.assert_array_equal(lwr4.mass_matrix(configs[0]), M[0])


def test_fastest_mode_is_the_generalized_eigenvalue(configs):
    M = lwr4.mass_matrix(configs[0])
    w = np.sqrt(np.max(np.linalg.eigvals(np.linalg.solve(M, 300.0 * np.eye(7))).real))
    assert float(lwr4.fastest_mode(configs[0], 300.0)) == pytest.approx(w, rel=1e-12)
    k_max = float(lwr4.max_stable_stiffness(configs[0]))
    assert float(lwr4.step_number(configs[0], k_max)) == pytest.approx(lwr4.MAX_OMEGA_DT)
    d_max = float(lwr4.max_stable_damping(configs[0], 200.0))
    assert float(lwr4.step_number(configs[0], 200.0, d_max)) == pytest.approx(lwr4.MAX_OMEGA_DT)


FAST = []  # every registered controller in the slow run (an MJX program each, ~12 s cold)


@pytest.mark.parametrize(
    "controller",
    [pytest.param(c, marks=() if c in FAST else pytest.mark.slow) for c in CONTROLLERS],
)
def test_below_the_step_stability_limit_every_controller_stays_valid(model, configs, controller):
    """Just below MAX_OMEGA_DT (native MuJoCo) no controller leaves the valid range."""
    push = np.array([[2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [1.0, 1.0, 1.0]])
    below = (0.98 * lwr4.MAX_OMEGA_DT / lwr4.DT / lwr4.fastest_mode(configs, 1.0)) ** 2
    _, met = native(model, configs, stiffness=below, push=push, controller=controller)
    assert np.all(met.status != DIVERGED)


@slow  # native MuJoCo rollouts at many step sizes (~14 s)
def test_step_stability_limit_against_native_mujoco(model, configs):
    """Beyond the integrator's limit omega_max dt = 2 the arm diverges (and is reported so,
    never braked)."""
    push = np.array([[2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [1.0, 1.0, 1.0]])
    per_sqrt_k = lwr4.fastest_mode(configs, 1.0)
    beyond = (2.05 / lwr4.DT / per_sqrt_k) ** 2
    _, met = native(model, configs, stiffness=beyond, push=push, controller="decoupled")
    assert np.all(met.status == DIVERGED) and np.all(np.isnan(met.braking_time))


def test_damping_lowers_the_step_limit_as_derived(model, configs):
    """The Jury condition h^2 (1 + 2 D / (K dt)) < 4 for the explicit impedance damping:
    5 % below its D the free arm stays bounded, 5 % above it diverges (native MuJoCo)."""
    k = 200.0
    h = lwr4.fastest_mode(configs, k) * lwr4.DT
    d_theory = k * lwr4.DT / 2 * ((2.0 / h) ** 2 - 1.0)
    push = np.tile([1.0, 0.0, 1.0], (3, 1))
    _, met = native(model, configs, stiffness=k, push=push, joint_damping=0.95 * d_theory)
    assert np.all(met.status != DIVERGED)
    _, met = native(model, configs, stiffness=k, push=push, joint_damping=1.05 * d_theory)
    assert np.all(met.status == DIVERGED)
    assert np.all(lwr4.max_stable_damping(configs, k) < 0.95 * d_theory)  # the margin


@pytest.mark.parametrize(
    "stiffness, duration", [(50.0, 0.02), (200.0, 0.02), (200.0, 0.1), (450.0, 0.05)]
)
def test_pushes_beyond_the_refusal_bound_leave_the_valid_range(model, configs, stiffness, duration):
    """lwr4.max_push: a push 10 % beyond it leaves the valid range in native MuJoCo, and the
    run is diverged; the energy per unit push is the linearized one (independent check: the
    energy the native arm holds right after a short push)."""
    rng = np.random.default_rng(int(stiffness))
    d = rng.normal(size=(3, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    bound = lwr4.max_push(configs, d, stiffness, duration)
    traj, met = native(
        model,
        configs,
        stiffness=stiffness,
        push=1.1 * bound[:, None] * d,
        push_duration=duration,
        activation=0.5,
    )
    assert np.all(met.status == DIVERGED), met.status
    small = 0.05 * bound[:, None] * d  # linear regime
    traj, _ = native(
        model,
        configs,
        stiffness=stiffness,
        push=small,
        push_duration=duration,
        n_steps=200,
        activation=0.5,
    )
    k_end = round((0.05 + duration) / lwr4.DT) + 5
    e_lin = lwr4.push_energy(configs, d, stiffness, duration) * np.sum(small**2, axis=1)
    np.testing.assert_allclose(traj.energy[:, k_end], e_lin, rtol=0.15)


# --- the status --------------------------------------------------------------------------------


def _numpy_status(qdot_peak, phi_peak, k_act, fraction=0.01):
    """The status rule re-implemented with numpy loops (the reference): the thresholds are 1 %
    of the peaks before activation (docs/data.md)."""
    valid = np.isfinite(qdot_peak) & np.isfinite(phi_peak)
    valid &= np.nan_to_num(qdot_peak, nan=np.inf) <= lwr4.QDOT_MAX
    valid &= np.nan_to_num(phi_peak, nan=np.inf) <= lwr4.PHI_MAX
    if not valid.all():
        return DIVERGED, np.nan
    rq, rp = (qdot_peak[:k_act].max(), phi_peak[:k_act].max()) if k_act else (0.0, 0.0)
    if rq <= 1e-6 and rp <= 1e-6:
        return AT_REST, 0.0
    last = -1
    for k in range(qdot_peak.size):
        if k < k_act or qdot_peak[k] >= fraction * rq or phi_peak[k] >= fraction * rp:
            last = k
    if last == qdot_peak.size - 1:
        return NEVER_BRAKED, np.inf
    return BRAKED, (last + 1) * lwr4.DT - k_act * lwr4.DT


envelope = st.lists(
    st.one_of(
        st.floats(0.0, 2.0), st.just(0.0), st.just(np.nan), st.just(np.inf), st.floats(400.0, 1e4)
    ),
    min_size=12,
    max_size=12,
)


@settings(max_examples=60, deadline=None)
@given(envelope, envelope, st.integers(0, 11), st.floats(0.0, 1.0))
def test_status_rule_against_numpy(qdot, phi, k_act, scale):
    """Random envelopes (finite, NaN, inf, beyond the range, at rest): the status and time of
    run_status equal the numpy reference; a diverged run's time is NaN, never a number."""
    with np.errstate(invalid="ignore"):  # inf * 0 is NaN: a non-finite state too
        qdot = np.asarray(qdot) * scale
        phi = np.asarray(phi) * scale
    qdot, phi = jnp.asarray(qdot), jnp.asarray(phi)
    peaks = reference_peaks(qdot, phi, k_act * lwr4.DT, lwr4.DT)
    settle = braking_time(qdot, phi, k_act * lwr4.DT, lwr4.DT)
    status, time = run_status(settle, qdot, phi, peaks)
    ref_status, ref_time = _numpy_status(qdot, phi, k_act)
    assert int(status) == ref_status
    if np.isnan(ref_time):
        assert np.isnan(float(time))
    else:
        assert float(time) == pytest.approx(ref_time, abs=1e-12)


def test_status_counts_sum_to_runs():
    s = np.array([0, 1, 2, 3, 2, 0, 0], np.int8)
    counts = status_counts(s)
    assert counts == {"braked": 3, "never_braked": 1, "diverged": 2, "at_rest": 1}
    assert sum(counts.values()) == s.size


def test_native_reset_is_reported_as_nan(model, configs):
    """The C engine resets a diverged simulation to qpos0 (which would look like rest); the
    twin writes NaN from that step on."""
    beyond = (2.3 / lwr4.DT / lwr4.fastest_mode(configs, 1.0)) ** 2
    traj, met = native(model, configs, stiffness=beyond, push=np.tile([1.0, 0, 0], (3, 1)))
    assert np.all(np.isnan(traj.q[:, -1])) and np.all(met.status == DIVERGED)


# --- the registry ------------------------------------------------------------------------------


@pytest.fixture
def dummy():
    def law(step):
        return 0.5 * step.u_max * jnp.sign(-step.phi), step.state

    register_controller("test-dummy", law, color="#123456", description="a test controller")
    yield "test-dummy"
    unregister_controller("test-dummy")


def test_a_registered_controller_is_everywhere(dummy, capsys, tmp_path):
    """One registration: brake_command runs it (checked and clipped), `reachset brake` offers
    and runs it, the braking study accepts it (and lists it by default), the figure colours it."""
    import tomllib

    from figures import fig_braking_study
    from sweeps.cli import brake as brake_cmd
    from sweeps.cli import main
    from sweeps.studies import braking as bs

    cmd, _ = brake_command(
        dummy,
        None,
        jnp.eye(2),
        jnp.zeros(2),
        jnp.array([0.1, -0.1]),
        jnp.full(2, 200.0),
        jnp.zeros(2),
        jnp.ones(2),
        lwr4.DT,
    )
    np.testing.assert_allclose(cmd.u, [-0.5, 0.5])
    assert dummy in CONTROLLERS and dummy in bs.ALL_CONTROLLERS
    assert fig_braking_study.colors()[dummy] == "#123456"
    assert main(["brake", "--help"]) == 0
    assert dummy in capsys.readouterr().out
    brake_cmd_rf = brake_cmd.resolve_feedback
    brake_cmd.resolve_feedback = lambda: bang_bang_brake_d0
    try:
        assert (
            main(
                [
                    "brake",
                    "--controller",
                    dummy,
                    "--engine",
                    "native",
                    "--batch",
                    "1",
                    "--duration",
                    "0.1",
                    "--activation-time",
                    "0.08",
                    "--json",
                ]
            )
            == 0
        )
    finally:
        brake_cmd.resolve_feedback = brake_cmd_rf
    assert json.loads(capsys.readouterr().out)["runs"] == 1
    doc = tomllib.loads('[sweep]\nkind = "braking"\n[study]\ncontrollers = ["test-dummy"]\n')
    assert bs.BrakingStudy().parse(doc).controllers == (dummy,)
    default = bs.BrakingStudy().parse(tomllib.loads('[sweep]\nkind = "braking"\n'))
    assert dummy in default.controllers
    unregister_controller(dummy)
    assert main(["brake", "--controller", dummy]) == 2
    assert "--controller" in capsys.readouterr().err


# --- the one-device fallback of the braking programs -------------------------------------------


def _eig_point(a, b, c):
    """A per-point LAPACK program (batched eigh and cholesky under vmap), as in the controllers."""
    m = jnp.array([[2.0 + a, b, 0.0], [b, 3.0, c], [0.0, c, 4.0 + a * a]])
    return {"w": jnp.linalg.eigh(m)[0], "l": jnp.linalg.cholesky(m)[2, 2]}


def test_one_device_fallback_equals_the_batching_layer(monkeypatch):
    """sweeps.studies.braking.evaluate on one device (its path on several CPU devices with
    jaxlib < 0.11: batching's max_devices=1) gives the bits of batching.evaluate on every device
    at the same block size."""
    from sweeps.engine import batching
    from sweeps.studies import braking as bs

    rng = np.random.default_rng(0)
    cols = [rng.uniform(0, 1, 37) for _ in range(3)]
    ref = batching.evaluate(_eig_point, *cols, block_per_device=16, progress=False)
    monkeypatch.setattr(bs, "lapack_safe_devices", lambda: False)
    out = bs.evaluate(_eig_point, cols, 16)
    for name in ref:
        np.testing.assert_array_equal(out[name], ref[name])
    monkeypatch.undo()
    if len(jax.local_devices()) == 1:
        assert bs.lapack_safe_devices()


# --- the push ----------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 300),
    st.integers(1, 100),
    st.lists(st.floats(-50.0, 50.0), min_size=3, max_size=3),
    st.booleans(),
)
def test_the_push_delivers_its_impulse_on_its_whole_steps(start, steps, push, as_numpy):
    """Summed over the steps, the force is the configured impulse, on exactly `steps` steps from
    step `start` (k dt against push_start + push_duration took one step more for many pairs:
    0.05 + 0.01 s gave 11 steps, 1.1 times the impulse; found by an audit)."""
    from nbody.scenario import push_force

    sc = scenario(lwr4.HOME, push, push_start=start * lwr4.DT, push_duration=steps * lwr4.DT)
    if as_numpy:  # the native engine's leaves
        sc = type(sc)(*(np.asarray(x)[None] for x in sc))
    k = np.arange(420)[:, None] if as_numpy else jnp.arange(420)  # every step at once
    forces = np.asarray(push_force(sc, k, lwr4.DT)).reshape(420, 3)
    on = np.flatnonzero(np.any(forces != 0.0, axis=1))
    if np.any(np.asarray(push) != 0.0):
        assert on.tolist() == list(range(start, start + steps))
    np.testing.assert_allclose(forces.sum(axis=0) * lwr4.DT, push, rtol=1e-12, atol=1e-12)


def test_native_push_against_a_plain_mj_step_loop(model):
    """The native twin with a 10-step push from 0.05 s (the pair that took 11 steps) against
    MuJoCo's own mj_step with the force on steps 50-59 (free oscillation, no braking)."""
    sc = scenario(
        lwr4.HOME, [1.5, -0.5, 2.0], push_start=0.05, push_duration=0.01, activation_time=1.0
    )
    sc = jax.tree.map(lambda x: x[None], sc)
    nat = rollout_native(model, sc, controller="off", feedback=bang_bang_brake_d0, n_steps=150)
    d = mujoco.MjData(model)
    d.qpos[:] = lwr4.HOME
    mujoco.mj_forward(model, d)
    ee = model.nbody - 1
    for k in range(150):
        np.testing.assert_allclose(nat.q[0, k], d.qpos, rtol=0, atol=1e-12)
        d.ctrl[:] = lwr4.STIFFNESS * (lwr4.HOME - d.qpos)  # theta_d held at q0
        d.xfrc_applied[:] = 0.0
        if 50 <= k < 60:
            d.xfrc_applied[ee, :3] = np.array([1.5, -0.5, 2.0]) / 0.01
        mujoco.mj_step(model, d)
