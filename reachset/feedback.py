"""Braking feedback u = kappa(x) (Sec. III-B), for the controllers that call it every step.

`brake_feedback` is the unconstrained time-optimal synthesis of `switching` (bang-bang across
S_b), which is exact while the deflection limit is inactive: always when sqrt(e_SL) = inf (the
paper's n-DOF experiment), and in practice in case b1 away from the set boundary. On the
deflection limit it switches to boundary control u = qdot (Sec. II-D-2), clipped to the motor
limit, whenever the bang input would push the deflection outward.

Sampled at dt, a pure bang-bang law chatters across the final arc C_1 (a trajectory of its own
input), which slows the approach. `band` > 0 (about 2 dt |B| = 2 dt sqrt(1 + 4D^2)) keeps the
final arc's input for states within that margin above C_1, so the sampled loop follows it.
"""

import jax.numpy as jnp

from reachset.switching import locate


def brake_feedback(v, p, sqrt_esl, damping, band=0.0):
    """Normalized motor velocity s in [-1, 1] for the normalized state (v, p).

    Args:
        v, p: normalized link velocity and deflection.
        sqrt_esl: deflection limit A (jnp.inf: no limit).
        damping: D in [0, 1).
        band: margin above C_1 treated as on it (0 for the ideal continuous-time law).
    """
    here = locate(v, p, damping)
    y = v - 2.0 * damping * p
    final = (here.k == 1) & (here.margin > 0) & (here.margin <= band)
    on_curve = (here.margin == 0) | final
    bang = jnp.where(on_curve, jnp.sign(y), -here.sign * jnp.sign(here.margin))
    bang = jnp.where((v == 0) & (p == 0), 0.0, bang)
    outward = (p >= sqrt_esl) & (bang > v) | (p <= -sqrt_esl) & (bang < v)
    return jnp.where(outward, jnp.clip(v, -1.0, 1.0), bang)


def sampled_band(damping, dt):
    """The `band` that suits a loop sampled every dt (normalized time)."""
    return 2.0 * dt * jnp.sqrt(1.0 + 4.0 * damping * damping)
