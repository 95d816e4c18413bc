"""Strict JAX options for every test: float64 and no silent rank promotion; a persistent
compilation cache (`.jax_cache/`).

XLA_FLAGS must be set before jax is imported: without `--xla_cpu_use_fusion_emitters=false`, MJX
on CPU runs ~50x slower (docs/performance.md). Importing nbody installs the finder that keeps
MJX's "Failed to import warp" lines quiet, for tests that import MJX directly.
"""

import os
from pathlib import Path

from tests import one_core_per_worker  # noqa: F401  (before jax: one core per xdist worker)

# JAX's persistent compilation cache, shared by the xdist workers, the subprocesses the tests
# start (they inherit the variables) and later runs: the solver and MJX compile once per machine
# instead of once per worker. Set JAX_COMPILATION_CACHE_DIR yourself to move it.
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".jax_cache")
)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")

# isort: off
from sweeps.engine import xla_env  # noqa: F401  (sets XLA_FLAGS before jax is imported)
import hypothesis
import jax
import nbody  # noqa: F401  (float64 policy, and MJX's warp noise silenced)
# isort: on

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")

assert "--xla_cpu_use_fusion_emitters=false" in os.environ.get("XLA_FLAGS", "")

# Property tests: JIT compiles make a per-example deadline meaningless. Each test bounds its own
# max_examples for the default suite; HYPOTHESIS_PROFILE=thorough raises the default for the rest.
hypothesis.settings.register_profile("default", deadline=None, print_blob=True)
hypothesis.settings.register_profile(
    "thorough", parent=hypothesis.settings.get_profile("default"), max_examples=1000
)
hypothesis.settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
