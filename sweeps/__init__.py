"""Command line, grids and output of reachset. Depends on `reachset` and `nbody`, never the
other way round."""

# isort: off
from sweeps.engine import xla_env  # noqa: F401  (must run before jax is first imported)
from reachset import _precision
# isort: on

_precision.apply()  # float64 whichever of reachset, nbody, sweeps is imported first
