"""The paper's closed forms (eqs. 19-28), in normalized units (u_max = 1, omega = 1).

Each is a pure function of the damping ratio D (and sqrt(e_SL) where needed), vectorizes by
broadcasting, and is finite or +inf (never NaN) on all of 0 <= D < 1, including the D = 0 limit.
"""

from enum import IntEnum

import jax.numpy as jnp


class ReachCase(IntEnum):
    """Reaching cases of Sec. III-A."""

    R1 = 1  # bounded by the limit cycle
    R2 = 2  # bounded by the deflection, bang-bang everywhere
    R3 = 3  # bounded by the deflection, quasi-singular (boundary) arcs


class BrakeCase(IntEnum):
    """Braking cases of Sec. III-B."""

    B1 = 1  # bang-bang everywhere
    B2 = 2  # quasi-singular (boundary) arcs


def _ratio(damping):
    """D / sqrt(1 - D^2), the decay per radian of damped phase; 0 at D = 0."""
    return damping / jnp.sqrt(1.0 - damping * damping)


def _arccos_d(damping):
    """atan(sqrt(1 - D^2) / D) = arccos D, written with atan2 so that D = 0 gives pi/2."""
    return jnp.arctan2(jnp.sqrt(1.0 - damping * damping), damping)


def f1(damping):
    """F1(D), eq. (20). (Equal to F3(D)^2; the tests check this identity.)"""
    wd = jnp.sqrt(1.0 - damping * damping)
    angle = jnp.pi - jnp.arctan2(2.0 * damping * wd, 1.0 - 2.0 * damping * damping)
    return jnp.exp(-_ratio(damping) * angle)


def f2(damping):
    """F2(D), eq. (21): the amplitude decay over one half period pi / wd."""
    return jnp.exp(-jnp.pi * _ratio(damping))


def f3(damping):
    """F3(D), eq. (23)."""
    return jnp.exp(-_arccos_d(damping) * _ratio(damping))


def _one_minus_f2(damping):
    return -jnp.expm1(-jnp.pi * _ratio(damping))  # accurate as D -> 0


def qdot_max_limit_cycle(damping):
    """Maximum link velocity of the limit cycle / u_max, eq. (19); +inf at D = 0."""
    return jnp.where(damping > 0, 1.0 + 2.0 * f1(damping) / _one_minus_f2(damping), jnp.inf)


def qdot_max_deflection(sqrt_esl, damping):
    """Maximum link velocity bounded by the deflection limit / u_max, eq. (22)."""
    return 1.0 + sqrt_esl * f3(damping)


def deflection_at_max_velocity(sqrt_esl, damping):
    """Normalized deflection p at the maximum velocity of eq. (22), eq. (24): 2D (v_max - 1)."""
    return 2.0 * damping * (qdot_max_deflection(sqrt_esl, damping) - 1.0)


def sqrt_esl_r12(damping):
    """Boundary between reaching cases r1 and r2, eq. (25); +inf at D = 0 (no limit cycle).

    The formula is evaluated at a stand-in damping where D = 0, so that its 0/0 there is not
    in the derivative either (a NaN in the branch `where` drops still propagates)."""
    positive = damping > 0
    d = jnp.where(positive, damping, 0.5)
    safe = 2.0 * f1(d) / (_one_minus_f2(d) * f3(d))
    return jnp.where(positive, safe, jnp.inf)


def sqrt_esl_r23(damping):
    """Boundary between reaching cases r2 and r3, eq. (27): the maximum deflection of the first
    arc of S_r, eq. (26)."""
    return f3(damping)


def sqrt_esl_b12(damping):
    """Boundary between braking cases b1 and b2, eq. (28): the maximum deflection of the first
    backward arc of S_b. Overflows to +inf (no b1 region) only for D within ~1e-5 of 1."""
    return jnp.exp(_ratio(damping) * (jnp.pi - _arccos_d(damping)))


def eps_max(sqrt_esl, damping):
    """Maximum velocity increase qdot_max / u_max (eqs. 19 and 22): the smaller of the two."""
    return jnp.minimum(qdot_max_limit_cycle(damping), qdot_max_deflection(sqrt_esl, damping))


def reach_case(sqrt_esl, damping):
    """Reaching case as an int (1, 2, 3 = r1, r2, r3) from boundaries (25) and (27)."""
    r1 = sqrt_esl >= sqrt_esl_r12(damping)
    r3 = sqrt_esl < sqrt_esl_r23(damping)
    return jnp.where(r1, ReachCase.R1, jnp.where(r3, ReachCase.R3, ReachCase.R2)).astype(jnp.int8)


def brake_case(sqrt_esl, damping):
    """Braking case as an int (1, 2 = b1, b2) from boundary (28)."""
    b1 = sqrt_esl >= sqrt_esl_b12(damping)
    return jnp.where(b1, BrakeCase.B1, BrakeCase.B2).astype(jnp.int8)
