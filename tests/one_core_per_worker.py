"""One core per xdist worker; imported by conftest before jax.

XLA sizes its CPU thread pools (compiles and runs) to every core the process may use, so two
workers that may each use both cores oversubscribe a 2-core machine: the cold default suite
took 6 min 43 s that way and 5 min 36 s with one core per worker (2026-12-18, same tree). A worker
then sees one core, so the CLI it calls uses one XLA device (results do not depend on the
device count: tests/test_batching.py). Subprocesses a test starts inherit the core.
"""

import os

WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")

if WORKER.startswith("gw") and hasattr(os, "sched_setaffinity"):
    _cores = sorted(os.sched_getaffinity(0))
    if len(_cores) >= int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) > 1:
        os.sched_setaffinity(0, {_cores[int(WORKER[2:]) % len(_cores)]})
