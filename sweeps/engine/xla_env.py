"""Append the XLA CPU flag that avoids the ~50x MJX-on-CPU slowdown (docs/performance.md:
jax-ml/jax#33761, google-deepmind/mujoco#2957). Importing this module must precede jax."""

import os

FLAG = "--xla_cpu_use_fusion_emitters=false"

_flags = os.environ.get("XLA_FLAGS", "")
if FLAG not in _flags:
    os.environ["XLA_FLAGS"] = f"{_flags} {FLAG}".strip()

DEVICES_FLAG = "--xla_force_host_platform_device_count"


def use_all_cores() -> None:
    """Expose one XLA CPU device per available core, unless XLA_FLAGS already sets a count.

    XLA runs one vmapped program on one CPU thread, so a batch only uses every core when it is
    sharded over several devices (`sweeps.engine.batching`). Results do not depend on the
    device count. Must run before jax is imported; the `reachset` script calls
    it, library users choose for themselves."""
    flags = os.environ.get("XLA_FLAGS", "")
    if DEVICES_FLAG not in flags:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        os.environ["XLA_FLAGS"] = f"{flags} {DEVICES_FLAG}={max(1, cores or 1)}".strip()
