"""Command line, grids and output of reachset. Depends on `reachset` and `nbody`, never the
other way round."""

from sweeps.engine import xla_env  # noqa: F401  (must run before jax is first imported)
