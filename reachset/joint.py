"""Joint parameters in physical and normalized form (docs/theory.md, "Normalization").

Two classes:

* :class:`JointParams`, a NamedTuple (sqrt_esl, damping, omega, u_max) of arrays: the pytree the
  numerical code takes, so a sweep over joints is a ``vmap`` over its leaves and never
  recompiles;
* ``reachset.Joint`` (:class:`reachset.api.Joint`), the user-facing joint: built from
  physical parameters by keyword, ``Joint(stiffness=K_J, inertia=M, joint_damping=D_J,
  phi_max=..., u_max=...)`` (or ``damping=D`` instead of ``joint_damping``), or
  ``Joint.normalized(sqrt_esl, damping)``. It holds a JointParams (``.params``) and the
  physical values it was given, has the same fields and conversions, and its methods
  ``.info()``, ``.sets()``, ``.brake(state)``, ``.reach(state)`` and ``.region`` return the
  result objects of ``reachset.api``. (Within this module the old name ``Joint`` remains an
  alias of JointParams.)

Validation happens in the constructors, on concrete values: every error is a ValueError whose
message starts with the name of the parameter at fault.

Supported range (docs/guarantees.md): sqrt_esl in SQRT_ESL_RANGE = [1e-3, 1e3] and D in
DAMPING_RANGE = [0, 0.999], both ends included. Every function of the package is checked on that
whole range (tests/test_properties_theory.py); outside it some constructions lose accuracy, so
the constructors refuse it: the R polygon's tangency test is relative, so below sqrt_esl ~ 4e-13
it spans |p| ~ 1e-6; areas overflow near sqrt_esl ~ 1e155; for D > 1 - 1e-6 the backward flow
that bounds B grows like exp(pi D / wd) and the B polygon is wrong, and from D ~ 0.9999 the
time-optimal solver misses brakable states. Functions called directly with other values are
not checked. States must be finite (`check_state`); a state outside R or B is reported
infeasible (t_f = inf, never NaN), as is one whose optimum needs more than MAX_HALF half
periods (`reachset.time_optimal`).
"""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

SQRT_ESL_RANGE = (1e-3, 1e3)  # supported sqrt(e_SL) = omega phi_max / u_max, both ends included
DAMPING_RANGE = (0.0, 0.999)  # supported damping ratio D (underdamped), both ends included


def _fmt(value) -> str:
    """A number or array for a message: 6 significant digits, never a numpy repr."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        return f"{float(arr):.6g}"
    bad = arr.ravel()
    return "[" + ", ".join(f"{float(x):.6g}" for x in bad[:4]) + (", ...]" if bad.size > 4 else "]")


def _array(name: str, value) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None


def _check_positive(name: str, value) -> np.ndarray:
    arr = _array(name, value)
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(
            f"{name} must be positive and finite (0 < {name} < inf), got {_fmt(value)}"
        )
    return arr


def _check_damping(name: str, value, derived: str = "") -> np.ndarray:
    arr = _array(name, value)
    lo, hi = DAMPING_RANGE
    if not np.all(np.isfinite(arr)) or np.any(arr < lo) or np.any(arr > hi):
        what = f"{name}: {derived}" if derived else name
        raise ValueError(
            f"{what} must lie in [{lo:g}, {hi:g}] (underdamped joints, the "
            f"supported range), got {_fmt(arr)}"
        )
    return arr


def check_sqrt_esl(value, name: str = "sqrt_esl", derived: str = "") -> np.ndarray:
    """sqrt_esl as a float64 array, or a ValueError starting with `name` if any value is not in
    SQRT_ESL_RANGE (for array inputs too: sweeps check their grids with it). `derived` names
    the quantity when `name` is the physical parameter it comes from."""
    arr = _array(name, value)
    lo, hi = SQRT_ESL_RANGE
    if not np.all(np.isfinite(arr)) or np.any(arr < lo) or np.any(arr > hi):
        what = f"{name}: {derived}" if derived else name
        raise ValueError(
            f"{what} must lie in [{lo:g}, {hi:g}] (the supported range), got {_fmt(arr)}"
        )
    return arr


def check_damping(value, name: str = "damping") -> np.ndarray:
    """The damping ratio D as a float64 array, or a ValueError starting with `name`."""
    return _check_damping(name, value)


def check_state(v, p, name: str = "state") -> tuple[np.ndarray, np.ndarray]:
    """A (normalized or physical) state as float64 arrays; a ValueError starting with `name`
    if any component is not finite. States outside the sets are valid: the solvers report
    them infeasible."""
    v, p = _array(name, v), _array(name, p)
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(p))):
        raise ValueError(f"{name} must be finite, got ({_fmt(v)}, {_fmt(p)})")
    return v, p


class JointParams(NamedTuple):
    """One visco-elastic joint (or a batch of them, leaves broadcast together), as the numerical
    code takes it.

    Attributes:
        sqrt_esl: energy ratio sqrt(e_SL) = omega phi_max / u_max (dimensionless).
        damping: damping ratio D = D_J / (2 sqrt(K_J M)), in DAMPING_RANGE = [0, 0.999].
        omega: undamped eigenfrequency sqrt(K_J / M) [rad/s]; 1 in normalized form.
        u_max: maximum motor velocity [rad/s]; 1 in normalized form.
    """

    sqrt_esl: jnp.ndarray
    damping: jnp.ndarray
    omega: jnp.ndarray
    u_max: jnp.ndarray

    @classmethod
    def normalized(cls, sqrt_esl, damping) -> "JointParams":
        """JointParams with omega = 1 and u_max = 1, so phi_max = sqrt_esl (docs/theory.md)."""
        a = check_sqrt_esl(sqrt_esl)
        d = _check_damping("damping", damping)
        one = np.ones(np.broadcast(a, d).shape)
        # numpy leaves (validated, concrete): the unit conversions of a result are numpy
        # arithmetic, not eager jax ops (a new process lowers each one); jit takes them as any
        # array
        return cls(np.asarray(a * one), np.asarray(d * one), one, one.copy())

    @classmethod
    def physical(
        cls, stiffness, inertia, phi_max, u_max, damping=None, joint_damping=None
    ) -> "JointParams":
        """JointParams from K_J [Nm/rad], M [kg m^2], phi_max [rad], u_max [rad/s] and either the
        damping ratio D or the joint damping D_J [Nms/rad]."""
        k = _check_positive("stiffness", stiffness)
        m = _check_positive("inertia", inertia)
        phi = _check_positive("phi_max", phi_max)
        u = _check_positive("u_max", u_max)
        if (damping is None) == (joint_damping is None):
            raise ValueError("give exactly one of damping (ratio D) or joint_damping (D_J)")
        if joint_damping is not None:
            dj = _array("joint_damping", joint_damping)
            if not np.all(np.isfinite(dj)) or np.any(dj < 0):
                raise ValueError(f"joint_damping must be >= 0 and finite, got {_fmt(dj)}")
            with np.errstate(all="ignore"):
                ratio = dj / (2.0 * np.sqrt(k) * np.sqrt(m))  # (no overflow of K M)
            d = _check_damping(
                "joint_damping", ratio, "the damping ratio D = D_J / (2 sqrt(K_J M))"
            )
        else:
            d = _check_damping("damping", damping)
        with np.errstate(all="ignore"):
            omega = np.sqrt(k / m)
            a = omega * phi / u
        if not np.all(np.isfinite(omega)) or np.any(omega <= 0):
            raise ValueError(
                "stiffness / inertia must give a finite eigenfrequency omega = "
                f"sqrt(K_J / M) > 0, got omega = {_fmt(omega)}"
            )
        a = check_sqrt_esl(a, "phi_max", "sqrt_esl = omega phi_max / u_max")
        shape = np.broadcast(a, d, omega, u).shape
        b = lambda x: np.array(np.broadcast_to(x, shape), float)  # noqa: E731 (numpy leaves)
        return cls(b(a), b(d), b(omega), b(u))

    # --- conversions between physical and normalized units (docs/theory.md) ------------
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


# The name of this pytree before the physical API: `reachset.joint.Joint` stays the normalized
# parameters (scripts written against it keep working). `reachset.Joint` is the physical joint
# of `reachset.api`, which holds one of these as `.params`.
Joint = JointParams
