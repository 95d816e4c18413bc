"""Per-run metrics of a braking run (issue 6): braking time, maximum deflection, maximum
motor-velocity ratio and energy. Written for one run; vmap for a batch."""

from typing import NamedTuple

import jax.numpy as jnp

BRAKED_FRACTION = 0.01  # "below 1% of their peak"


class Metrics(NamedTuple):
    """braking_time [s after activation] (inf: never braked within the run), max_deflection
    max_i,t |phi_i| [rad], max_motor_velocity_ratio max_i,t |theta_dot_d,i| / theta_dot_max,i,
    energy_at_activation and energy_final: kinetic + elastic energy [J], max_command_excess:
    the largest max_i |u_i| / u_max,i - 1 before the safety clip (<= 0 up to rounding)."""

    braking_time: jnp.ndarray
    max_deflection: jnp.ndarray
    max_motor_velocity_ratio: jnp.ndarray
    energy_at_activation: jnp.ndarray
    energy_final: jnp.ndarray
    max_command_excess: jnp.ndarray


def braking_time(qdot_peak, phi_peak, activation_time, dt, fraction=BRAKED_FRACTION, peaks=None):
    """First time after activation [s] from which max_i |qdot_i| and max_i |phi_i| both stay
    below ``fraction`` of their peaks over the whole run (push included); inf if the last sample
    is still above (never braked, as far as the run shows).

    The peaks are taken over all joints together: a joint the push hardly moved does not get a
    threshold of its own at the noise level. Args: full-rate envelopes (n_steps,); peaks:
    optional (qdot, phi) reference peaks replacing the run's own maxima (the braking study uses
    the peaks before activation, the same for every controller of a scenario).
    """
    n = qdot_peak.shape[-1]
    k = jnp.arange(n)
    ref_qdot, ref_phi = (jnp.max(qdot_peak), jnp.max(phi_peak)) if peaks is None else peaks
    above = (qdot_peak >= fraction * ref_qdot) | (phi_peak >= fraction * ref_phi)
    above = above | (k * dt < activation_time)
    last = jnp.max(jnp.where(above, k, -1))
    return jnp.where(last < n - 1, (last + 1) * dt - activation_time, jnp.inf)


def metrics(traj, activation_time, dt) -> Metrics:
    """Metrics of one run from its Trajectory (``simulate.Trajectory``)."""
    k_act = jnp.clip(jnp.round(activation_time / dt).astype(int), 0, traj.energy.shape[-1] - 1)
    return Metrics(braking_time(traj.qdot_peak, traj.phi_peak, activation_time, dt),
                   jnp.max(traj.phi_peak), jnp.max(traj.ratio), traj.energy[k_act],
                   traj.energy[-1], jnp.max(traj.excess))
