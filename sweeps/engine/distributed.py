"""Multi-process runs (`jax.distributed`) for map and sweep: one setup, explicit or from a cluster.

* Explicit: ``--coordinator HOST:PORT --num-processes N --process-id I`` (or the env variables
  REACHSET_COORDINATOR, REACHSET_NUM_PROCESSES, REACHSET_PROCESS_ID), checked by `check` before
  any compute.
* From the cluster: with none of them given, a process started by ``srun`` (SLURM) or ``mpirun``
  (Open MPI) with more than one task calls ``jax.distributed.initialize()`` without arguments,
  which reads the coordinator, the process count and this process's rank from the cluster's
  variables. Example: ``srun -n 4 reachset sweep study.toml``.

A process that waits for its peers says so on stderr (coordinator, process count, timeout), and
after `timeout_s` (``--init-timeout``, default DEFAULT_INIT_TIMEOUT) exits with status 2 and one
line instead of waiting forever (XLA's own deadline would abort the process with a stack trace).
"""

from __future__ import annotations

import os
import sys
import threading

import click

DEFAULT_INIT_TIMEOUT = 300.0  # seconds a process waits for all its peers
MAX_PROCESSES = 1 << 16
NOTICE_AFTER_S = 2.0  # say what we wait for once the peers are this late
EXIT_TIMEOUT = 2


class DistributedError(click.UsageError):
    """A bad combination of distributed flags (one line, exit 2)."""


def check(coordinator: str | None, num_processes: int, process_id: int) -> None:
    """Refuse inconsistent flags (before any compute); names the option."""
    if not 1 <= num_processes <= MAX_PROCESSES:
        raise DistributedError(
            f"--num-processes {num_processes}: must be from 1 to {MAX_PROCESSES}"
        )
    if process_id < 0:
        raise DistributedError(f"--process-id {process_id}: must be >= 0")
    if num_processes == 1:  # a --coordinator alone (e.g. from the env) is not used
        if process_id != 0:
            raise DistributedError(f"--process-id {process_id}: must be below --num-processes 1")
        return
    if coordinator is None:
        raise DistributedError("--num-processes > 1 needs --coordinator HOST:PORT")
    host, _, port = coordinator.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise DistributedError(
            f"--coordinator {coordinator!r}: expected HOST:PORT with a port from 1 to 65535"
        )
    if process_id >= num_processes:
        raise DistributedError(
            f"--process-id {process_id}: must be below --num-processes {num_processes}"
        )


def _int_env(*names: str) -> int | None:
    for name in names:
        value = os.environ.get(name, "").strip()
        if value.isdigit():
            return int(value)
    return None


def cluster() -> tuple[str, int, int | None] | None:
    """(name, process count, this process's rank) when a cluster launcher started this process
    with more than one task (SLURM's srun, Open MPI's mpirun), else None."""
    slurm_step = "SLURM_STEP_ID" in os.environ or "SLURM_STEPID" in os.environ
    n = _int_env("SLURM_STEP_NUM_TASKS", "SLURM_NTASKS", "SLURM_NPROCS")
    if "SLURM_JOB_ID" in os.environ and slurm_step and n and n > 1:
        return "SLURM", n, _int_env("SLURM_PROCID")
    n = _int_env("OMPI_COMM_WORLD_SIZE")
    if n and n > 1:
        return "Open MPI", n, _int_env("OMPI_COMM_WORLD_RANK")
    return None


def _restart_backends() -> None:
    """`reachset.regions` builds a jnp lookup table at import, which starts the XLA backend
    before a command can call `jax.distributed.initialize`. That table is only read as a jit
    constant, so the backends are dropped (and the compiled blocks forgotten) and restarted
    under the distributed client."""
    import jax.extend.backend

    from sweeps.engine import batching

    jax.extend.backend.clear_backends()
    batching.clear_cache()


def initialize(
    coordinator: str | None = None,
    num_processes: int = 1,
    process_id: int = 0,
    timeout_s: float = DEFAULT_INIT_TIMEOUT,
) -> bool:
    """Join the run described by the flags, or by the cluster environment when none is given.
    Returns whether this is a multi-process run. Exits 2 after `timeout_s` without all peers."""
    import jax

    explicit = num_processes > 1
    found = None if explicit or coordinator is not None else cluster()
    if not explicit and found is None:
        return False
    if explicit:
        where = (
            f"process {process_id} of {num_processes}: waiting for the other "
            f"{num_processes - 1} process(es) at coordinator {coordinator}"
        )
        hint = "is every process started with the same --coordinator and --num-processes?"
        kwargs = {
            "coordinator_address": coordinator,
            "num_processes": num_processes,
            "process_id": process_id,
        }
    else:
        name, n, rank = found
        where = (
            f"{name} task {'?' if rank is None else rank} of {n}: waiting for the other "
            f"{n - 1} task(s) at the coordinator that {name} names (jax.distributed)"
        )
        hint = f"does every task of the {name} job step run this command?"
        kwargs = {}
    deadline = max(1, int(timeout_s))

    def notice():
        print(f"{where} (up to {timeout_s:g} s, --init-timeout)", file=sys.stderr, flush=True)

    def give_up():
        print(
            f"Error: {where}: not all there after {timeout_s:g} s (--init-timeout); {hint}",
            file=sys.stderr,
            flush=True,
        )
        os._exit(EXIT_TIMEOUT)  # the native client blocks this thread: nothing else can stop it

    timers = [
        threading.Timer(min(NOTICE_AFTER_S, timeout_s / 2), notice),
        threading.Timer(timeout_s, give_up),
    ]
    for t in timers:
        t.daemon = True
        t.start()
    try:
        # XLA's deadline later than ours, so that ours speaks first
        kwargs["initialization_timeout"] = deadline + 60
        try:
            jax.distributed.initialize(**kwargs)
        except RuntimeError as err:
            if "must be called before" not in str(err):
                raise
            _restart_backends()
            jax.distributed.initialize(**kwargs)
    except (RuntimeError, ValueError) as err:  # a port in use, a bad address
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        who = where.split(":")[0]
        raise click.ClickException(
            f"{who}: could not join the run at {coordinator or 'the cluster coordinator'}: {first}"
        ) from None
    finally:
        for t in timers:
            t.cancel()
    return True
