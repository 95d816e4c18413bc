"""Joint parameters in physical and normalized form (NOTES.md, "Normalization").

A :class:`Joint` is a pytree whose leaves are arrays, so a sweep over joints is a ``vmap`` over
its leaves and never recompiles. Validation happens in the constructors, on concrete values.
"""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np


def _check_positive(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"{name} must be positive and finite (0 < {name} < inf), got {value!r}")
    return arr


def _check_damping(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)) or np.any(arr < 0) or np.any(arr >= 1):
        raise ValueError(f"{name} must lie in [0, 1) (underdamped joints only), got {value!r}")
    return arr


class Joint(NamedTuple):
    """One visco-elastic joint (or a batch of them, leaves broadcast together).

    Attributes:
        sqrt_esl: energy ratio sqrt(e_SL) = omega phi_max / u_max (dimensionless).
        damping: damping ratio D = D_J / (2 sqrt(K_J M)), in [0, 1).
        omega: undamped eigenfrequency sqrt(K_J / M) [rad/s]; 1 in normalized form.
        u_max: maximum motor velocity [rad/s]; 1 in normalized form.
    """

    sqrt_esl: jnp.ndarray
    damping: jnp.ndarray
    omega: jnp.ndarray
    u_max: jnp.ndarray

    @classmethod
    def normalized(cls, sqrt_esl, damping) -> "Joint":
        """Joint with omega = 1 and u_max = 1, so phi_max = sqrt_esl (INTERFACE.md)."""
        a = _check_positive("sqrt_esl", sqrt_esl)
        d = _check_damping("damping", damping)
        one = np.ones(np.broadcast(a, d).shape)
        return cls(jnp.asarray(a * one), jnp.asarray(d * one), jnp.asarray(one), jnp.asarray(one))

    @classmethod
    def physical(
        cls, stiffness, inertia, phi_max, u_max, damping=None, joint_damping=None
    ) -> "Joint":
        """Joint from K_J [Nm/rad], M [kg m^2], phi_max [rad], u_max [rad/s] and either the
        damping ratio D or the joint damping D_J [Nms/rad]."""
        k = _check_positive("stiffness", stiffness)
        m = _check_positive("inertia", inertia)
        phi = _check_positive("phi_max", phi_max)
        u = _check_positive("u_max", u_max)
        if (damping is None) == (joint_damping is None):
            raise ValueError("give exactly one of damping (ratio D) or joint_damping (D_J)")
        if joint_damping is not None:
            dj = np.asarray(joint_damping, dtype=np.float64)
            if not np.all(np.isfinite(dj)) or np.any(dj < 0):
                raise ValueError(f"joint_damping must be >= 0 and finite, got {joint_damping!r}")
            damping = dj / (2.0 * np.sqrt(k * m))
        d = _check_damping("damping", damping)
        omega = np.sqrt(k / m)
        a = omega * phi / u
        shape = np.broadcast(a, d, omega, u).shape
        b = lambda x: jnp.asarray(np.broadcast_to(x, shape))  # noqa: E731
        return cls(b(a), b(d), b(omega), b(u))

    # --- conversions between physical and normalized units (NOTES.md) -------------------
    @property
    def phi_max(self):
        """Maximum deflection [rad]."""
        return self.sqrt_esl * self.u_max / self.omega

    def to_normalized_state(self, qdot, phi):
        """(qdot [rad/s], phi [rad]) -> (v, p)."""
        return qdot / self.u_max, self.omega * phi / self.u_max

    def to_physical_state(self, v, p):
        """(v, p) -> (qdot [rad/s], phi [rad])."""
        return v * self.u_max, p * self.u_max / self.omega

    def to_normalized_time(self, t):
        """t [s] -> tau = omega t."""
        return self.omega * t

    def to_physical_time(self, tau):
        """tau -> t [s]."""
        return tau / self.omega
