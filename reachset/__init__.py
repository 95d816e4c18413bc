"""reachset: reachable and brakable sets of visco-elastic joints (Mansfeld & Haddadin, IROS 2014).

All 1-DOF theory works in the normalized coordinates of ``docs/theory.md``: tau = omega t,
v = qdot / u_max, p = omega phi / u_max, s = u / u_max, so that eq. (8) reads
v' = 2D (s - v) + p, p' = s - v with |p| <= sqrt(e_SL) and |s| <= 1.

float64 is enabled on import (as by ``import nbody`` and ``import sweeps``): boundary roots and
containment tests need it. ``REACHSET_X64=0`` opts out (see ``reachset._precision``).
"""

from importlib import metadata as _metadata

from reachset import _cache, _precision

_precision.apply()
_cache.apply()  # JAX's persistent compilation cache in the user cache folder

from reachset.api import Joint  # noqa: E402  (the physical joint; results: reachset.api)
from reachset.closed_forms import (  # noqa: E402
    BrakeCase,
    ReachCase,
    brake_case,
    deflection_at_max_velocity,
    eps_max,
    f1,
    f2,
    f3,
    qdot_max_deflection,
    qdot_max_limit_cycle,
    reach_case,
    sqrt_esl_b12,
    sqrt_esl_r12,
    sqrt_esl_r23,
)
from reachset.flow import (  # noqa: E402
    flow,
    time_to_deflection,
    time_to_velocity,
    time_to_velocity_extremum,
)
from reachset.joint import (  # noqa: E402
    DAMPING_RANGE,
    SQRT_ESL_RANGE,
    JointParams,
    check_damping,
    check_sqrt_esl,
    check_state,
)

try:
    __version__ = _metadata.version("reachset")  # the one version source: pyproject.toml
except _metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

__all__ = [
    "DAMPING_RANGE",
    "SQRT_ESL_RANGE",
    "BrakeCase",
    "Joint",
    "JointParams",
    "ReachCase",
    "brake_case",
    "check_damping",
    "check_sqrt_esl",
    "check_state",
    "deflection_at_max_velocity",
    "eps_max",
    "f1",
    "f2",
    "f3",
    "flow",
    "qdot_max_deflection",
    "qdot_max_limit_cycle",
    "reach_case",
    "sqrt_esl_b12",
    "sqrt_esl_r12",
    "sqrt_esl_r23",
    "time_to_deflection",
    "time_to_velocity",
    "time_to_velocity_extremum",
]
