"""The types of a braking run, shared by the MJX simulation (``simulate``), its native MuJoCo twin
(``native``) and the metrics (``braking_metrics``): ``Scenario`` (one run's parameters),
``Trajectory`` (what a run records) and the ``scenario`` constructor with the LWR4 defaults.

Nothing here imports MuJoCo or MJX, so the engines depend on this module and not on each other.
"""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from nbody import lwr4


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
    u: every record_every-th step, starting at step 0. A step whose state is not finite shows
    NaN (the native engine, which resets a diverged simulation, writes NaN from that step on,
    as MJX's state itself becomes); ``lwr4.valid_state`` of the envelopes tells the valid steps.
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


def scenario(
    q0,
    push,
    *,
    stiffness=lwr4.STIFFNESS,
    joint_damping=0.0,
    u_max=None,
    activation_time=0.5,
    push_start=0.05,
    push_duration=0.02,
) -> Scenario:
    """A Scenario with LWR4 defaults (K_J = 200 Nm/rad, D = 0, LWR4 velocity limits)."""
    n = lwr4.N_JOINTS
    u_max = lwr4.velocity_limits() if u_max is None else u_max
    full = lambda x: jnp.broadcast_to(jnp.asarray(x, dtype=float), (n,))  # noqa: E731
    return Scenario(
        jnp.asarray(q0, dtype=float),
        jnp.asarray(push, dtype=float),
        full(stiffness),
        full(joint_damping),
        full(u_max),
        jnp.asarray(activation_time, dtype=float),
        jnp.asarray(push_start, dtype=float),
        jnp.asarray(push_duration, dtype=float),
    )


def push_force(sc: Scenario, k, dt):
    """The push's constant force [N] (3,) at step k (t = k dt): push / (n dt) on the n steps
    from round(push_start / dt) on, n = round(push_duration / dt), else 0. Counted in steps,
    not by comparing k dt with push_start + push_duration, whose rounding took one step more
    for many pairs (0.05 + 0.01 = 0.060000000000000005: 11 steps, 1.1 times the impulse). So
    the delivered impulse is `push` (the CLI and the study take whole steps only). numpy for
    numpy leaves (the native engine's, with a batch axis), else jnp."""
    xp = np if isinstance(sc.push, np.ndarray) else jnp
    k0 = xp.round(sc.push_start / dt)
    n = xp.round(sc.push_duration / dt)
    on = (k >= k0) & (k < k0 + n)
    return xp.where(xp.expand_dims(on, -1), sc.push / xp.expand_dims(n * dt, -1), 0.0)


# Scenario <-> the scalar columns of the batching layer (``sweeps.engine.batching.evaluate``
# vmaps a function of scalars): each (n,)-leaf becomes n columns, in field order.
def _field_sizes(n: int = lwr4.N_JOINTS):
    return (
        ("q0", n),
        ("push", 3),
        ("stiffness", n),
        ("joint_damping", n),
        ("u_max", n),
        ("activation_time", 0),
        ("push_start", 0),
        ("push_duration", 0),
    )


def n_columns(n: int = lwr4.N_JOINTS) -> int:
    """The number of scalar columns of an n-joint Scenario."""
    return sum(max(1, size) for _, size in _field_sizes(n))


_FIELD_SIZES = _field_sizes()
N_COLUMNS = n_columns()  # of the 7-joint arm


def scenario_columns(batch: Scenario) -> list:
    """The ``n_columns(n)`` 1-D columns (length = batch size) of a batched n-joint Scenario."""
    import numpy as np

    cols = []
    for name, size in _field_sizes(np.shape(batch.q0)[-1]):
        leaf = np.asarray(getattr(batch, name), dtype=float)
        cols += [leaf] if size == 0 else [leaf[:, i] for i in range(size)]
    return cols


def scenario_from_scalars(*scalars, n: int = lwr4.N_JOINTS) -> Scenario:
    """One n-joint run's Scenario from its ``n_columns(n)`` scalars (the inverse of
    ``scenario_columns``)."""
    if len(scalars) != n_columns(n):
        raise ValueError(f"a Scenario of {n} joints has {n_columns(n)} scalars, got {len(scalars)}")
    leaves, at = {}, 0
    for name, size in _field_sizes(n):
        if size == 0:
            leaves[name] = jnp.asarray(scalars[at])
            at += 1
        else:
            leaves[name] = jnp.stack(scalars[at : at + size])
            at += size
    return Scenario(**leaves)
