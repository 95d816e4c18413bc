"""n-DOF near time-optimal braking (Sec. IV): decoupling, modal input bounds, the controller of
Fig. 12 and the batched MJX simulation of an elastic LWR4-like arm.

Modules: ``decouple`` (31)-(32), ``bounds`` (33)-(35) and Algorithm 1, ``controller`` (Fig. 12
and the controller registry, ``register_controller``), ``lwr4`` (the model, ``mass_matrix``, DT,
the step-stability limit and the valid range), ``scenario`` (the types of a run),
``simulate`` (batched MJX), ``native`` (the C-engine twin), ``braking_metrics`` (braking time,
run status and the other per-run metrics); for the braking study
(issue 7) ``damping`` (the damping-injection baseline), ``lp_bound`` (the coupled linearized
optimum, an exact-ZOH LP) and ``decoupled_time`` (the decoupled problem's own optimum); for
braking within joint deflection limits (issue 16, docs/nbody.md) ``controller_limited``
("decoupled-limited", registered on import) and ``lp_bound.braking_bound_limited``.

The 1-DOF braking law is injected (``feedback(v, p, sqrt_esl, damping) -> s``); the product law is
``reachset.feedback.brake_feedback``. Importing nbody enables float64, as importing reachset
or sweeps does (``REACHSET_X64=0`` opts out, see ``reachset._precision``), and keeps MJX's
"Failed to import warp" lines off the terminal (``nbody._mjx_quiet``). The MJX-on-CPU XLA flag
must be set before jax is imported (``sweeps.engine.xla_env``).
"""

# isort: off
from reachset import _precision  # first: the float64 policy before any nbody module runs
from nbody import _mjx_quiet

# isort: on
from nbody import lwr4
from nbody.bounds import algorithm1, modal_input_bounds, predicted_braking_time
from nbody.controller import (
    CONTROLLERS,
    BrakeState,
    Command,
    Controller,
    brake_command,
    impedance_torque,
    initial_state,
    register_controller,
)
from nbody.decouple import decouple, modal_frequencies, modal_inverse

# The constructor `scenario` shares its name with its module nbody.scenario: bound here, after
# the module is imported, so that `nbody.scenario` is the function (as before the types moved)
# and `import nbody.scenario` / `from nbody.scenario import Scenario` still reach the module.
from nbody.scenario import Scenario, Trajectory, scenario  # noqa: E402  (isort: skip)
from nbody import controller_limited  # noqa: E402, F401  (isort: skip) registers "decoupled-limited"

_precision.apply()  # float64 whichever of reachset, nbody, sweeps is imported first
_mjx_quiet.install()  # before MJX is first imported (nbody.simulate, tests, figures)

# The simulation modules import MJX (slow, and it prints to stdout); they load on first use, so
# that `import nbody` (e.g. by the CLI's other commands) stays light.
_LAZY = {
    "Metrics": "nbody.braking_metrics",
    "braking_time": "nbody.braking_metrics",
    "metrics": "nbody.braking_metrics",
    "run_status": "nbody.braking_metrics",
    "STATUS_NAMES": "nbody.braking_metrics",
    "rollout_native": "nbody.native",
    "rollout": "nbody.simulate",
    "rollout_batch": "nbody.simulate",
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'nbody' has no attribute {name!r}")


__all__ = [
    "CONTROLLERS",
    "STATUS_NAMES",
    "BrakeState",
    "Command",
    "Controller",
    "Metrics",
    "Scenario",
    "Trajectory",
    "algorithm1",
    "brake_command",
    "braking_time",
    "decouple",
    "impedance_torque",
    "initial_state",
    "lwr4",
    "metrics",
    "modal_frequencies",
    "modal_input_bounds",
    "modal_inverse",
    "predicted_braking_time",
    "rollout",
    "rollout_batch",
    "register_controller",
    "rollout_native",
    "run_status",
    "scenario",
]
