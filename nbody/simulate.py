"""Batched MJX simulation of the braking experiment (Sec. IV-C), with a native MuJoCo twin.

One run: the arm rests at q0 with theta_d = q0 (phi = 0, gravity compensated), is pushed at the
end effector by a force impulse (xfrc_applied, constant force push / push_duration from
push_start), and the braking controller takes over theta_d from activation_time on. Before
that theta_d is held (the robot is an undamped spring-mass chain for D = 0).

Time convention at step k (t_k = k dt, dt = 1 ms): the controller reads (q_k, qdot_k, theta_d,k)
and the mass matrix of the simulator's last forward pass (M(q_{k-1}); M(q_0) at k = 0), the
motor command is integrated, theta_d,k+1 = theta_d,k + u_k dt, and the impedance torque
tau_k = K_J (theta_d,k+1 - q_k) - D_J qdot_k is applied over the step. Recorded signals are those
at t_k; the energy at t_k takes the state's own mass matrix M(q_k) (computed by the step's
forward pass), not the controller's.

``rollout`` is written for one run; ``rollout_batch`` vmaps it over Scenario leaves (initial
configurations, pushes, stiffnesses, dampings, velocity limits, times), so a sweep never
recompiles. Nothing here is jitted; callers jit at the edge. The types live in
``nbody.scenario``; ``nbody.native.rollout_native`` is the C-engine twin; ``nbody.braking_metrics``
turns a Trajectory into per-run metrics and a status; the benchmark is
``sweeps.benchmarks.nbody_bench``.
"""

import contextlib
import sys

import jax
import jax.numpy as jnp

with contextlib.redirect_stdout(sys.stderr):  # MJX prints "Failed to import warp" on stdout
    from mujoco import mjx

from nbody.controller import (
    brake_command,
    impedance_torque,
    initial_state,
    keep_active,
    tracked_state,
)
from nbody.scenario import Scenario, Trajectory, push_force, scenario

__all__ = ["Scenario", "Trajectory", "mjx", "rollout", "rollout_batch", "scenario"]


def _mjx(fn, *args):
    """Call an MJX function with implicit rank promotion allowed: MJX relies on it internally,
    while this project's tests set jax_numpy_rank_promotion = "raise" for its own code."""
    with jax.numpy_rank_promotion("allow"):
        return fn(*args)


def _push_force(mx, sc, k, dt, ee_body):
    return jnp.zeros((mx.nbody, 6)).at[ee_body, :3].set(push_force(sc, k, dt))


def _energy(M, qdot, phi, stiffness):
    return 0.5 * qdot @ (M @ qdot) + 0.5 * jnp.sum(stiffness * phi * phi)


def rollout(
    mx,
    sc,
    *,
    controller,
    feedback,
    n_steps,
    record_every=1,
    ee_body=None,
    sampled=True,
    discretization="euler",
    damping_gain=None,
    phi_max=None,
    fast=True,
) -> Trajectory:
    """Simulate one run for n_steps steps (n_steps a multiple of record_every).

    damping_gain: passed to ``brake_command`` (zeta of "damping-injection", may be traced);
    phi_max: passed to ``brake_command`` ((n,) deflection limits of "decoupled-limited")."""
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
        cmd, new_memory = brake_command(
            controller,
            feedback,
            M,
            qdot,
            phi,
            sc.stiffness,
            sc.joint_damping,
            sc.u_max,
            dt,
            memory,
            sampled=sampled,
            discretization=discretization,
            fast=fast,
            damping_gain=damping_gain,
            phi_max=phi_max,
        )
        active = t >= sc.activation_time
        memory = keep_active(active, new_memory, memory)
        u = jnp.where(active, cmd.u, 0.0)
        theta_next = theta_d + u * dt
        tau = impedance_torque(theta_next, q, qdot, sc.stiffness, sc.joint_damping)
        push = _push_force(mx, sc, k, dt, ee_body)
        d_next = _mjx(mjx.step, mx, d.replace(ctrl=tau, xfrc_applied=push))
        # M is the mass matrix of the last forward pass, at the previous step's q (what the
        # controller reads). The energy takes M(q) of this step's forward pass, done by
        # mjx.step at q before it integrates: d_next's qM
        M_at_q = _mjx(mjx.full_m, mx, d_next)
        out = (
            jnp.max(jnp.abs(qdot)),
            jnp.max(jnp.abs(phi)),
            _energy(M_at_q, qdot, phi, sc.stiffness),
            jnp.where(active, cmd.ratio, 0.0),
            jnp.where(active, cmd.excess, 0.0),
            q,
            qdot,
            theta_d,
            u,
        )
        return (d_next, theta_next, memory), out

    def block(carry, k0):
        carry, outs = jax.lax.scan(step, carry, k0 + jnp.arange(record_every))
        envelopes = outs[:5]
        states = tuple(x[0] for x in outs[5:])
        return carry, (envelopes, states)

    starts = jnp.arange(0, n_steps, record_every)
    n = sc.q0.shape[0]
    memory = tracked_state(_mjx(mjx.full_m, mx, d), sc.stiffness) if fast else initial_state(n)
    init = (d, sc.q0, memory)
    _, (env, states) = jax.lax.scan(block, init, starts)
    env = tuple(x.reshape(-1) for x in env)
    return Trajectory(*env, *states)


def rollout_batch(mx, scenarios, **kw) -> Trajectory:
    """``rollout`` vmapped over the leading axis of every Scenario leaf."""
    return jax.vmap(lambda sc: rollout(mx, sc, **kw))(scenarios)
