"""Per-run metrics of a braking run (issue 6): braking time, status, maximum deflection, maximum
motor-velocity ratio and energy. Written for one run; vmap for a batch.

Status of a run (``STATUS_NAMES``, stored as int8 with CF ``flag_values``/``flag_meanings``):

* ``braked`` (0): inside the valid range at every step and settled (``braking_time`` finite);
* ``never_braked`` (1): inside the valid range at every step, still above the threshold at
  the end of the run (``braking_time`` inf);
* ``diverged`` (2): some step left the valid range of ``nbody.lwr4.valid_state`` (non-finite,
  |qdot_i| > QDOT_MAX or |phi_i| > PHI_MAX); its braking time is NaN, never a number, and it is
  excluded from every statistic;
* ``at_rest`` (3): valid, and the reference peaks are below the rest floors (REST_QDOT,
  REST_PHI): nothing moved, nothing to brake; braking time 0.

A diverged run is never braked, whatever its envelopes look like after the divergence.

Deflection limits (issue 16): ``deflection_ratio`` is max_i,t |phi_i| / phi_max,i of a run (from
its full-rate states), ``limit_counts`` counts the runs past a limit (ratio > 1).
"""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from nbody import lwr4

BRAKED_FRACTION = 0.01  # "below 1% of their peak"
BRAKED, NEVER_BRAKED, DIVERGED, AT_REST = 0, 1, 2, 3
STATUS_NAMES = ("braked", "never_braked", "diverged", "at_rest")
REST_QDOT = 1e-6  # rad/s: a reference peak below it (and REST_PHI) is an arm at rest
REST_PHI = 1e-6  # rad


def status_attrs() -> dict:
    """CF flag attributes of a status variable (int8)."""
    return {
        "flag_values": np.arange(len(STATUS_NAMES), dtype=np.int8),
        "flag_meanings": " ".join(STATUS_NAMES),
        "long_name": "run status: braked, never braked within the run, diverged (left the "
        f"valid range: non-finite, |qdot_i| > {lwr4.QDOT_MAX:g} rad/s or "
        f"|phi_i| > {lwr4.PHI_MAX:.4g} rad), at rest (nothing to brake)",
    }


def status_counts(status) -> dict:
    """{name: count} of an array of statuses, every name present (the counts sum to its size)."""
    status = np.asarray(status).ravel()
    return {name: int(np.sum(status == i)) for i, name in enumerate(STATUS_NAMES)}


class Metrics(NamedTuple):
    """braking_time [s after activation] (inf: never braked within the run, NaN: diverged, 0:
    at rest), status (int8, module docstring), max_deflection max_i,t |phi_i| [rad],
    max_motor_velocity_ratio max_i,t |theta_dot_d,i| / theta_dot_max,i, energy_at_activation
    and energy_final: kinetic + elastic energy [J], max_command_excess: the largest
    max_i |u_i| / u_max,i - 1 before the safety clip (<= 0 up to rounding)."""

    braking_time: jnp.ndarray
    status: jnp.ndarray
    max_deflection: jnp.ndarray
    max_motor_velocity_ratio: jnp.ndarray
    energy_at_activation: jnp.ndarray
    energy_final: jnp.ndarray
    max_command_excess: jnp.ndarray


def reference_peaks(qdot_peak, phi_peak, activation_time, dt):
    """(qdot, phi) references of the braked threshold: max_i,t |qdot_i| and max_i,t |phi_i|
    over the steps before activation (k dt < activation_time), i.e. of the push and the free
    oscillation after it. The same for every controller of a scenario, and a braking that
    first swings the arm wider does not earn itself a laxer threshold. Args: full-rate
    envelopes (n_steps,)."""
    before = jnp.arange(qdot_peak.shape[-1]) * dt < activation_time
    return jnp.max(jnp.where(before, qdot_peak, 0.0)), jnp.max(jnp.where(before, phi_peak, 0.0))


def settle_step(qdot_peak, phi_peak, activation_time, dt, fraction=BRAKED_FRACTION, peaks=None):
    """The step from which the run stays braked (``braking_time`` = settle_step dt -
    activation_time); n_steps if it never settles. Same arguments as ``braking_time``."""
    n = qdot_peak.shape[-1]
    k = jnp.arange(n)
    if peaks is None:
        peaks = reference_peaks(qdot_peak, phi_peak, activation_time, dt)
    above = (qdot_peak >= fraction * peaks[0]) | (phi_peak >= fraction * peaks[1])
    above = above | (k * dt < activation_time)
    return jnp.max(jnp.where(above, k, -1)) + 1


def braking_time(qdot_peak, phi_peak, activation_time, dt, fraction=BRAKED_FRACTION, peaks=None):
    """First time after activation [s] from which max_i |qdot_i| and max_i |phi_i| both stay
    below ``fraction`` of their peaks before activation (``reference_peaks``); inf if the last
    sample is still above (never braked, as far as the run shows).

    The peaks are taken over all joints together: a joint the push hardly moved does not get a
    threshold of its own at the noise level. Args: full-rate envelopes (n_steps,); peaks:
    optional (qdot, phi) reference peaks replacing ``reference_peaks``.

    This is the settling time of the envelopes only; ``run_status`` says whether it means
    anything (a diverged run's envelopes are not a braking).
    """
    n = qdot_peak.shape[-1]
    last = settle_step(qdot_peak, phi_peak, activation_time, dt, fraction, peaks) - 1
    return jnp.where(last < n - 1, (last + 1) * dt - activation_time, jnp.inf)


def run_status(settle_time, qdot_peak, phi_peak, peaks):
    """(status int8, braking time) of one run from its settling time (``braking_time``), its
    full-rate envelopes and its reference peaks (``reference_peaks``): diverged if any step is
    outside ``lwr4.valid_state`` (NaN time), else at rest if the reference peaks are below the
    rest floors (time 0: nothing moved before activation), else braked (finite time) or never
    braked (inf)."""
    valid = jnp.all(lwr4.valid_state(qdot_peak, phi_peak, jnp))
    ref_qdot, ref_phi = peaks
    rest = (ref_qdot <= REST_QDOT) & (ref_phi <= REST_PHI)
    status = jnp.where(
        ~valid,
        DIVERGED,
        jnp.where(rest, AT_REST, jnp.where(jnp.isfinite(settle_time), BRAKED, NEVER_BRAKED)),
    )
    time = jnp.where(~valid, jnp.nan, jnp.where(rest, 0.0, settle_time))
    return status.astype(jnp.int8), time


def metrics(traj, activation_time, dt) -> Metrics:
    """Metrics of one run from its Trajectory (``nbody.scenario.Trajectory``)."""
    k_act = jnp.clip(jnp.round(activation_time / dt).astype(int), 0, traj.energy.shape[-1] - 1)
    peaks = reference_peaks(traj.qdot_peak, traj.phi_peak, activation_time, dt)
    settle = braking_time(traj.qdot_peak, traj.phi_peak, activation_time, dt, peaks=peaks)
    status, time = run_status(settle, traj.qdot_peak, traj.phi_peak, peaks)
    return Metrics(
        time,
        status,
        jnp.max(traj.phi_peak),
        jnp.max(traj.ratio),
        traj.energy[k_act],
        traj.energy[-1],
        jnp.max(traj.excess),
    )


# --- deflection limits (issue 16) ---------------------------------------------------------------


def deflection_ratio(q, theta_d, phi_max, from_step=0):
    """max_i,t |phi_i| / phi_max,i of a run from its full-rate states q, theta_d (n_steps, n)
    (phi = theta_d - q, as ``Trajectory`` records them), over the steps k >= from_step; > 1: a
    joint went past its limit. phi_max: (n,) [rad] or a number. NaN if a state is not finite."""
    phi = theta_d - q
    ratio = jnp.max(
        jnp.abs(phi) / jnp.broadcast_to(jnp.asarray(phi_max, float), phi.shape), axis=-1
    )
    k = jnp.arange(ratio.shape[-1])
    worst = jnp.max(jnp.where(k >= from_step, ratio, 0.0))
    return jnp.where(jnp.all(jnp.isfinite(ratio)), worst, jnp.nan)


def limit_counts(ratio) -> dict:
    """{"exceeded": runs with a ratio > 1, "within": runs <= 1, "undefined": NaN (diverged)}."""
    ratio = np.asarray(ratio, dtype=float).ravel()
    return {
        "exceeded": int(np.sum(ratio > 1.0)),
        "within": int(np.sum(ratio <= 1.0)),
        "undefined": int(np.sum(np.isnan(ratio))),
    }
