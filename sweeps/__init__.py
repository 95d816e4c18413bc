"""Command line, grids and output of reachset. Depends on `reachset` and `nbody`, never the
other way round."""

# isort: off
from sweeps.engine import interrupts, xla_env  # noqa: F401  (xla_env: before jax is first imported)

interrupts.redeliver_swallowed_interrupts()  # before jax's gc callback can swallow a Ctrl-C
from reachset import _precision  # noqa: E402
# isort: on

_precision.apply()  # float64 whichever of reachset, nbody, sweeps is imported first
