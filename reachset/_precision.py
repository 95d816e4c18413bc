"""The precision policy of reachset, nbody and sweeps: float64 on import.

Importing any of the three packages calls `apply()`, so the result does not depend on which one
is imported first: boundary roots, containment tests and the generalized eigenproblem of the
n-DOF decoupling need float64 (in float32, Q^T K Q = I holds only to ~5e-7).

float32 where it is wanted (e.g. MJX rollouts on an accelerator) is an explicit choice:

- set the environment variable ``REACHSET_X64=0`` before the import: the packages then leave
  JAX's own setting alone (float32 unless ``JAX_ENABLE_X64`` is set);
- or turn it off after the import, before any array is made or function traced:
  ``jax.config.update("jax_enable_x64", False)``.

The 1-DOF theory is validated in float64 only.
"""

import os

import jax

ENV = "REACHSET_X64"
_ON = {"", "1", "true", "yes", "on"}
_OFF = {"0", "false", "no", "off"}


def wanted() -> bool:
    """Whether the policy asks for float64: ``REACHSET_X64`` unset or one of 1/true/yes/on."""
    value = os.environ.get(ENV, "").strip().lower()
    if value in _ON:
        return True
    if value in _OFF:
        return False
    raise ValueError(
        f"{ENV} must be 1 (float64, the default) or 0 (leave JAX's setting), "
        f"got {os.environ[ENV]!r}"
    )


def apply() -> None:
    """Enable float64 in JAX unless ``REACHSET_X64=0``."""
    if wanted():
        jax.config.update("jax_enable_x64", True)
