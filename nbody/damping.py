"""Damping injection through the motor: the tuned classical baseline of the braking study (issue 7).

Law ("damping-injection" in ``controller.CONTROLLERS``). Per joint, the motor yields to the joint
torque like a damper in series with the spring:

    theta_dot_d,i = -k_i phi_i,   k_i = min(2 zeta omega_i, 0.5 / dt),   omega_i = sqrt(K_i / M_ii),

clipped to |theta_dot_d,i| <= u_max,i. Why this law: velocity feedback u = -k qdot through the
motor only stiffens the joint (phi' = -(1 + k) qdot, no dissipation), while u = -k phi dissipates:
with E = 1/2 qdot^T M qdot + 1/2 phi^T K phi and (30), dE/dt = sum_i K_i phi_i u_i <= 0 for any
u_i of sign -phi_i, so the clipped law is passive too. On one joint of inertia M_ii, unclipped,
M_ii qdd = K_i phi and phi' = -k_i phi - qdot give w'' + k_i w' + omega_i^2 w = 0 for w = qdot:
damping ratio zeta. The cap k_i dt <= 1/2 is for the sampled loop: on one joint stepped like the
simulator (1 kHz, semi-implicit Euler, command held), the non-rigid eigenvalues have modulus 1 at
k dt = 1 whatever omega dt (a limit cycle: with k dt capped at 1 the flange joint of the
LWR4-like arm, omega dt ~ 0.9 at 200 Nm/rad, kept oscillating at 1.7 rad/s for zeta >= 0.6),
and at most 0.71 per step at k dt = 1/2 for omega dt >= 0.66.

The gain zeta is the one tuning knob. It is tuned once per stiffness (``TUNED_ZETA``) by
``sweeps.studies.tune_damping`` (a grid search minimizing the median braking time, never-braked runs
counted as the horizon, on scenarios drawn like the braking study's but from a different seed);
between the tuned stiffnesses it is interpolated in log K, and held constant beyond them.
"""

import jax.numpy as jnp

# (stiffness K_J [Nm/rad], zeta): `python -m sweeps.studies.tune_damping` (64 scenarios per
# stiffness, seed 12345, LWR4 velocity limits 1x, push 1-5 N s, activation 0.3 s, horizon
# 1.5 s), run on 2026-12-14. Median / p90 braking time [ms] over the zeta grid (inf: not braked
# in 1.5 s):
#
#   K_J   zeta 0.4    0.5         0.6         0.7         0.8         1.0        best
#    50   1477/inf    1201/1417   1090/1306   959/1191    878/1094    934/1289   0.8
#   100   1190/1412   976/1257    756/947     782/943     837/984     922/1038   0.6
#   200   862/986     750/917     583/677     609/711     662/793     786/959    0.6
#   400   608/858     559/660     394/569     442/522     510/620     628/785    0.6
#
# (zeta 0.1-0.3 and 1.2-2.0 were worse at every stiffness.)
TUNED_ZETA = ((50.0, 0.8), (100.0, 0.6), (200.0, 0.6), (400.0, 0.6))


def tuned_zeta(stiffness):
    """zeta(K) [-]: the tuned gain, interpolated in log K (constant beyond the table)."""
    k, z = (jnp.asarray(c) for c in zip(*TUNED_ZETA, strict=True))
    return jnp.interp(jnp.log(stiffness), jnp.log(k), z)


def damping_injection(M, phi, stiffness, u_max, dt, zeta=None):
    """theta_dot_d (n,) [rad/s] of the law above, before the caller's safety clip.

    M (n, n) [kg m^2]; phi (n,) deflection theta_d - q [rad]; stiffness, u_max (n,);
    dt [s]; zeta: scalar or (n,), default ``tuned_zeta(stiffness)``.
    """
    zeta = tuned_zeta(stiffness) if zeta is None else zeta
    omega = jnp.sqrt(stiffness / jnp.diagonal(M))
    gain = jnp.minimum(2.0 * zeta * omega, 0.5 / dt)
    return jnp.clip(-gain * phi, -u_max, u_max)
