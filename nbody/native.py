"""The native MuJoCo twin of ``simulate.rollout_batch``: the same runs stepped by the C engine
(``mujoco.batch.Batch``, all runs on a thread pool), with the same controller code (the JAX
``brake_command``, vmapped and jitted once) called between steps.

It follows the time convention of ``simulate`` exactly, including the mass matrix of the last
forward pass (Batch's derived fields are, like mj_step's, one substep behind the state), so its
results equal MJX's to rounding (tests: 1e-9). It is the cross-check of the MJX simulation and
an engine option of ``reachset brake``.

Divergence. Where MJX's state becomes NaN, MuJoCo's C engine warns (mjWARN_BADQACC) and resets
the simulation to the model's default state, which would then look like an arm at rest. From
the step a simulation's warning counter rises, its recorded values are NaN, exactly as MJX's,
so that the metrics (``nbody.braking_metrics.run_status``) report it as diverged.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import batch as mj_batch

from nbody.controller import (
    brake_command,
    impedance_torque,
    initial_state,
    keep_active,
    tracked_state,
)
from nbody.scenario import Scenario, Trajectory, push_force


def _dense_m(m, packed):
    """(nsim, nv, nv) symmetric mass matrices from MuJoCo's packed lower rows (M, M_colind)."""
    rows = np.repeat(np.arange(m.nv), m.M_rownnz)
    dense = np.zeros((packed.shape[0], m.nv, m.nv))
    dense[:, rows, m.M_colind] = packed
    return dense + np.tril(dense, -1).transpose(0, 2, 1)


def rollout_native(
    m,
    scenarios: Scenario,
    *,
    controller,
    feedback,
    n_steps,
    record_every=1,
    ee_body=None,
    sampled=True,
    discretization="euler",
    nthread=0,
    phi_max=None,
    fast=True,
) -> Trajectory:
    """Simulate a batch of runs (Scenario leaves with a leading batch axis) natively.

    Returns a Trajectory of numpy arrays with the layout of ``simulate.rollout_batch``.
    phi_max: (n,) deflection limits [rad] of "decoupled-limited" (the same for every run).
    """
    if n_steps % record_every:
        raise ValueError(f"n_steps ({n_steps}) must be a multiple of record_every ({record_every})")
    sc = Scenario(*(np.asarray(x, dtype=float) for x in scenarios))
    nsim, nv, dt = sc.q0.shape[0], m.nv, m.opt.timestep
    ee_body = m.nbody - 1 if ee_body is None else ee_body
    command = jax.jit(
        jax.vmap(
            lambda M, qdot, phi, k, c, u, mem: brake_command(
                controller,
                feedback,
                M,
                qdot,
                phi,
                k,
                c,
                u,
                dt,
                mem,
                sampled=sampled,
                discretization=discretization,
                phi_max=None if phi_max is None else jnp.asarray(phi_max, dtype=float),
                fast=fast,
            )
        )
    )
    batch = mj_batch.Batch(m, nsim=nsim, nthread=nthread)
    qpos, qvel, packed_m = batch.bind("qpos"), batch.bind("qvel"), batch.bind("M")
    ctrl, xfrc = batch.bind("ctrl"), batch.bind("xfrc_applied")
    qpos[:] = sc.q0
    qvel[:] = 0.0
    batch.forward()
    if fast:  # the decoupling basis, tracked from step to step (as simulate.rollout does)
        M0 = jnp.asarray(_dense_m(m, packed_m))
        memory = jax.jit(jax.vmap(tracked_state))(M0, jnp.asarray(sc.stiffness))
    else:
        memory = jax.vmap(lambda _: initial_state(m.nv))(jnp.arange(nsim))
    keep = jax.jit(jax.vmap(keep_active))
    theta_d = sc.q0.copy()
    n_rec = n_steps // record_every
    env = {
        k: np.zeros((nsim, n_steps)) for k in ("qdot_peak", "phi_peak", "energy", "ratio", "excess")
    }
    rec = {k: np.zeros((nsim, n_rec, nv)) for k in ("q", "qdot", "theta_d", "u")}
    bad = [int(getattr(mujoco.mjtWarning, f"mjWARN_BAD{x}")) for x in ("QPOS", "QVEL", "QACC")]
    dead = np.zeros(nsim, dtype=bool)  # reset by the engine after a divergence
    previous = mujoco.get_mju_user_warning()
    # the engine's warning would go to the terminal and to MUJOCO_LOG.TXT in the working folder;
    # the status reports it instead
    mujoco.set_mju_user_warning(lambda message: None)
    try:
        for k in range(n_steps):
            t = k * dt
            q, qdot = qpos.copy(), qvel.copy()
            M = _dense_m(m, packed_m)
            phi = theta_d - q
            cmd, new_memory = command(
                jnp.asarray(M),
                jnp.asarray(qdot),
                jnp.asarray(phi),
                jnp.asarray(sc.stiffness),
                jnp.asarray(sc.joint_damping),
                jnp.asarray(sc.u_max),
                memory,
            )
            u, ratio, excess = (np.asarray(x) for x in cmd)
            active = (t >= sc.activation_time)[:, None]
            memory = keep(jnp.asarray(active[:, 0]), new_memory, memory)
            u = np.where(active, u, 0.0)
            env["qdot_peak"][:, k] = np.abs(qdot).max(axis=1)
            env["phi_peak"][:, k] = np.abs(phi).max(axis=1)
            env["ratio"][:, k] = np.where(active[:, 0], ratio, 0.0)
            env["excess"][:, k] = np.where(active[:, 0], excess, 0.0)
            if dead.any():
                for key in env:
                    env[key][dead, k] = np.nan
            if k % record_every == 0:
                for key, val in (("q", q), ("qdot", qdot), ("theta_d", theta_d), ("u", u)):
                    rec[key][:, k // record_every] = np.where(dead[:, None], np.nan, val)
            theta_d = theta_d + u * dt
            ctrl[:] = impedance_torque(theta_d, q, qdot, sc.stiffness, sc.joint_damping)
            xfrc[:] = 0.0
            xfrc[:, ee_body, :3] = push_force(sc, k, dt)
            batch.step()
            # the energy at q with M(q) of this step's forward pass (as simulate.rollout)
            M_at_q = _dense_m(m, packed_m)
            energy = 0.5 * np.einsum("bi,bij,bj->b", qdot, M_at_q, qdot)
            energy += 0.5 * np.sum(sc.stiffness * phi * phi, axis=1)
            newly_dead = (batch.warning[:, bad, 0] > 0).any(axis=1)
            env["energy"][:, k] = np.where(dead | newly_dead, np.nan, energy)
            dead |= newly_dead
    finally:
        mujoco.set_mju_user_warning(previous)
    return Trajectory(
        env["qdot_peak"],
        env["phi_peak"],
        env["energy"],
        env["ratio"],
        env["excess"],
        rec["q"],
        rec["qdot"],
        rec["theta_d"],
        rec["u"],
    )
