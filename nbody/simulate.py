"""Batched MJX simulation of the braking experiment (Sec. IV-C), with a native MuJoCo twin.

One run: the arm rests at q0 with theta_d = q0 (phi = 0, gravity compensated), is pushed at the
end effector by a force impulse (xfrc_applied, constant force push / push_duration from
push_start), and the braking controller takes over theta_d from activation_time on. Before
that theta_d is held (the robot is an undamped spring-mass chain for D = 0).

Time convention at step k (t_k = k dt, dt = 1 ms): the controller reads (q_k, qdot_k, theta_d,k)
and the mass matrix of the simulator's last forward pass (M(q_{k-1}); M(q_0) at k = 0), the
motor command is integrated, theta_d,k+1 = theta_d,k + u_k dt, and the impedance torque
tau_k = K_J (theta_d,k+1 - q_k) - D_J qdot_k is applied over the step. Recorded signals are those
at t_k.

``rollout`` is written for one run; ``rollout_batch`` vmaps it over Scenario leaves (initial
configurations, pushes, stiffnesses, dampings, velocity limits, times), so a sweep never
recompiles. Nothing here is jitted; callers jit at the edge. ``nbody.native.rollout_native`` is
the C-engine twin; ``nbody.braking_metrics`` turns a Trajectory into per-run metrics.
"""

import contextlib
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

with contextlib.redirect_stdout(sys.stderr):  # MJX prints "Failed to import warp" on stdout
    from mujoco import mjx

from nbody import lwr4
from nbody.controller import brake_command, impedance_torque, initial_state


class Scenario(NamedTuple):
    """One run's parameters (leaves may carry a leading batch axis for ``rollout_batch``).

    q0 (n,) [rad]; push (3,) end-effector impulse [N s] in world axes; stiffness (n,) K_J
    [Nm/rad]; joint_damping (n,) D_J [Nms/rad]; u_max (n,) theta_dot_max [rad/s];
    activation_time, push_start, push_duration () [s].
    """

    q0: jnp.ndarray
    push: jnp.ndarray
    stiffness: jnp.ndarray
    joint_damping: jnp.ndarray
    u_max: jnp.ndarray
    activation_time: jnp.ndarray
    push_start: jnp.ndarray
    push_duration: jnp.ndarray


class Trajectory(NamedTuple):
    """Full-rate envelopes (n_steps,) and subsampled states (n_steps // record_every, n).

    qdot_peak, phi_peak: max_i |qdot_i|, max_i |phi_i| at every step; energy: kinetic + elastic
    energy [J]; ratio: max_i |u_i| / u_max,i of the command sent; excess: the same of the command
    before the safety clip, minus 1 (<= 0 up to rounding). 0 while inactive. q, qdot, theta_d,
    u: every record_every-th step, starting at step 0.
    """

    qdot_peak: jnp.ndarray
    phi_peak: jnp.ndarray
    energy: jnp.ndarray
    ratio: jnp.ndarray
    excess: jnp.ndarray
    q: jnp.ndarray
    qdot: jnp.ndarray
    theta_d: jnp.ndarray
    u: jnp.ndarray


def scenario(q0, push, *, stiffness=lwr4.STIFFNESS, joint_damping=0.0, u_max=None,
             activation_time=0.5, push_start=0.05, push_duration=0.02) -> Scenario:
    """A Scenario with LWR4 defaults (K_J = 200 Nm/rad, D = 0, LWR4 velocity limits)."""
    n = lwr4.N_JOINTS
    u_max = lwr4.velocity_limits() if u_max is None else u_max
    full = lambda x: jnp.broadcast_to(jnp.asarray(x, dtype=float), (n,))
    return Scenario(jnp.asarray(q0, dtype=float), jnp.asarray(push, dtype=float),
                    full(stiffness), full(joint_damping), full(u_max),
                    jnp.asarray(activation_time, dtype=float), jnp.asarray(push_start, dtype=float),
                    jnp.asarray(push_duration, dtype=float))


def _mjx(fn, *args):
    """Call an MJX function with implicit rank promotion allowed: MJX relies on it internally,
    while this project's tests set jax_numpy_rank_promotion = "raise" for its own code."""
    with jax.numpy_rank_promotion("allow"):
        return fn(*args)


def _push_force(mx, sc, t, ee_body):
    on = (t >= sc.push_start) & (t < sc.push_start + sc.push_duration)
    force = jnp.where(on, sc.push / sc.push_duration, 0.0)
    return jnp.zeros((mx.nbody, 6)).at[ee_body, :3].set(force)


def _energy(M, qdot, phi, stiffness):
    return 0.5 * qdot @ (M @ qdot) + 0.5 * jnp.sum(stiffness * phi * phi)


def rollout(mx, sc, *, controller, feedback, n_steps, record_every=1, ee_body=None,
            sampled=True, discretization="euler", damping_gain=None) -> Trajectory:
    """Simulate one run for n_steps steps (n_steps a multiple of record_every).

    damping_gain: passed to ``brake_command`` (zeta of "damping-injection", may be traced)."""
    if n_steps % record_every:
        raise ValueError(f"n_steps ({n_steps}) must be a multiple of record_every ({record_every})")
    ee_body = mx.nbody - 1 if ee_body is None else ee_body
    dt = mx.opt.timestep
    d = _mjx(mjx.make_data, mx).replace(qpos=sc.q0)
    d = _mjx(mjx.forward, mx, d)

    def step(carry, k):
        d, theta_d, memory = carry
        t = k * dt
        q, qdot = d.qpos, d.qvel
        M = _mjx(mjx.full_m, mx, d)
        phi = theta_d - q
        cmd, new_memory = brake_command(controller, feedback, M, qdot, phi, sc.stiffness,
                                        sc.joint_damping, sc.u_max, dt, memory, sampled=sampled,
                                        discretization=discretization,
                                        damping_gain=damping_gain)
        active = t >= sc.activation_time
        memory = jax.tree.map(lambda a, b: jnp.where(active, a, b), new_memory, memory)
        u = jnp.where(active, cmd.u, 0.0)
        theta_next = theta_d + u * dt
        tau = impedance_torque(theta_next, q, qdot, sc.stiffness, sc.joint_damping)
        d_next = _mjx(mjx.step, mx, d.replace(ctrl=tau, xfrc_applied=_push_force(mx, sc, t, ee_body)))
        out = (jnp.max(jnp.abs(qdot)), jnp.max(jnp.abs(phi)), _energy(M, qdot, phi, sc.stiffness),
               jnp.where(active, cmd.ratio, 0.0), jnp.where(active, cmd.excess, 0.0),
               q, qdot, theta_d, u)
        return (d_next, theta_next, memory), out

    def block(carry, k0):
        carry, outs = jax.lax.scan(step, carry, k0 + jnp.arange(record_every))
        envelopes = outs[:5]
        states = tuple(x[0] for x in outs[5:])
        return carry, (envelopes, states)

    starts = jnp.arange(0, n_steps, record_every)
    init = (d, sc.q0, initial_state(sc.q0.shape[0]))
    _, (env, states) = jax.lax.scan(block, init, starts)
    env = tuple(x.reshape(-1) for x in env)
    return Trajectory(*env, *states)


def rollout_batch(mx, scenarios, **kw) -> Trajectory:
    """``rollout`` vmapped over the leading axis of every Scenario leaf."""
    return jax.vmap(lambda sc: rollout(mx, sc, **kw))(scenarios)


# --- benchmark -------------------------------------------------------------------------------

def _timed(fn, *args):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0


def bench_braking(feedback, *, batch=256, n_steps=1000, controller="decoupled", seed=0,
                  native_threads=0, gravity=True, breakdown=True) -> dict:
    """Closed-loop batched MJX braking (7 DOF, 1 kHz) vs native MuJoCo, in one process.

    Measures env-steps/s (batch * n_steps / wall time of a warm run; compile time apart) of:
    MJX closed loop (jit(vmap(scan)) with the controller inside); the native closed loop
    (``nbody.native``: mujoco.batch.Batch on native_threads threads, 0 = all cores, with the
    same jitted controller between steps; its largest deviation from MJX is reported); native
    open-loop ``mujoco.rollout`` of the same model and configurations on all cores (zero torque:
    the cost does not depend on the values); and with ``breakdown`` MJX with controller "off"
    (the simulator alone). ``feedback`` is the injected 1-DOF law.
    """
    import os

    from mujoco import rollout as native_rollout

    from nbody.native import rollout_native

    m = lwr4.model(gravity)
    mx = mjx.put_model(m)
    rng = np.random.default_rng(seed)
    q0 = lwr4.random_configurations(rng, batch)
    push = rng.normal(size=(batch, 3)) * 2.0
    scs = jax.vmap(lambda q, p: scenario(q, p))(jnp.asarray(q0), jnp.asarray(push))
    steps = batch * n_steps
    result = {"batch": batch, "n_steps": n_steps, "controller": controller,
              "dtype": str(jnp.asarray(1.0).dtype), "cpu_count": os.cpu_count()}

    def mjx_run(name):
        run = jax.jit(lambda s: rollout_batch(mx, s, controller=name, feedback=feedback,
                                              n_steps=n_steps, record_every=n_steps // 10))
        t0 = time.perf_counter()
        compiled = run.lower(scs).compile()
        compile_s = time.perf_counter() - t0
        _timed(compiled, scs)
        traj, run_s = _timed(compiled, scs)
        return traj, compile_s, run_s

    traj, compile_s, run_s = mjx_run(controller)
    result |= {"mjx_compile_s": compile_s, "mjx_run_s": run_s, "mjx_env_steps_per_s": steps / run_s}
    if breakdown:
        _, c_off, r_off = mjx_run("off")
        result |= {"mjx_off_compile_s": c_off, "mjx_off_env_steps_per_s": steps / r_off}

    threads = native_threads or os.cpu_count()
    t0 = time.perf_counter()
    nat = rollout_native(m, scs, controller=controller, feedback=feedback, n_steps=n_steps,
                         record_every=n_steps // 10, nthread=threads)
    nat_s = time.perf_counter() - t0
    result |= {"native_closed_loop_threads": threads, "native_closed_loop_run_s": nat_s,
               "native_closed_loop_env_steps_per_s": steps / nat_s,
               "native_vs_mjx_max_abs_q": float(np.abs(nat.q - np.asarray(traj.q)).max())}

    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.zeros((batch, mujoco.mj_stateSize(m, spec)))
    d = mujoco.MjData(m)
    for i in range(batch):
        d.qpos[:] = q0[i]
        mujoco.mj_getState(m, d, state0[i], spec)
    ctrl = np.zeros((batch, n_steps, m.nu))
    data = [mujoco.MjData(m) for _ in range(threads)]
    native_rollout.rollout(m, data, state0, ctrl)  # warm the thread pool
    t0 = time.perf_counter()
    native_rollout.rollout(m, data, state0, ctrl)
    open_s = time.perf_counter() - t0
    result |= {"native_open_loop_threads": threads, "native_open_loop_run_s": open_s,
               "native_open_loop_env_steps_per_s": steps / open_s}
    result["ratio_mjx_to_native_open_loop"] = result["mjx_env_steps_per_s"] / (steps / open_s)
    return result
