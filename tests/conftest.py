"""Strict JAX options for every test (STYLE.md): float64 and no silent rank promotion.

XLA_FLAGS must be set before jax is imported (ENVIRONMENT.md: the MJX-on-CPU slowdown).
"""

import os

from sweeps.engine import xla_env  # noqa: F401  (sets XLA_FLAGS before jax is imported)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")

assert "--xla_cpu_use_fusion_emitters=false" in os.environ.get("XLA_FLAGS", "")
