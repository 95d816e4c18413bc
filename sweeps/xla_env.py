"""Append the XLA CPU flag that avoids the ~50x MJX-on-CPU slowdown (ENVIRONMENT.md:
jax-ml/jax#33761, google-deepmind/mujoco#2957). Importing this module must precede jax."""

import os

FLAG = "--xla_cpu_use_fusion_emitters=false"

_flags = os.environ.get("XLA_FLAGS", "")
if FLAG not in _flags:
    os.environ["XLA_FLAGS"] = f"{_flags} {FLAG}".strip()
