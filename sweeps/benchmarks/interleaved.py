"""Two source trees timed in interleaved rounds on the solver's bench row (a developer's tool).

    python -m sweeps.benchmarks.interleaved OLD_TREE NEW_TREE [--rounds 30]

Each tree (a checkout, e.g. `git worktree add /tmp/old HEAD~1`) runs in a process of its own,
with that tree first on PYTHONPATH and an empty cache folder. Each compiles first (one after
the other), then the two take turns, the first of each round alternating, to solve the bench's
1e4 braking states (`braking_bench`: sqrt(e_SL) = 0.43, D = 0.21, every local device). The
ratio new / old of each round is steadier than separate medians on a machine whose speed
changes within minutes (docs/performance.md, "The chain's peaks up to its length")."""

import os
import statistics
import subprocess
import sys
import tempfile

import click

SQRT_ESL = 0.43


# The worker, as source: the old tree need not have this module. One solve per line read on
# stdin, its seconds printed (the first line: the first call, compile included).
WORKER = f"""
import os, sys, tempfile, time
os.environ["REACHSET_CACHE_DIR"] = tempfile.mkdtemp()
from sweeps.engine import xla_env  # (before jax) the CLI's devices: one per core
xla_env.use_all_cores()
import numpy as np
from sweeps.benchmarks.braking_bench import DAMPING, _states_in_b
from sweeps.engine import programs
from sweeps.engine.solve_batch import solve
pts = _states_in_b(np.random.default_rng(0), 10_000, {SQRT_ESL})
def once():
    t0 = time.perf_counter()
    solve("brake", pts[:, 0], pts[:, 1], {SQRT_ESL}, DAMPING, progress=False)
    return time.perf_counter() - t0
first = once()
programs.wait_for_loads()  # the cache's background work: not in the rounds
print(f"{{first:.5f}}", flush=True)
for _ in sys.stdin:
    print(f"{{once():.5f}}", flush=True)
"""


def _worker(tree: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=os.path.abspath(tree))
    return subprocess.Popen(
        [sys.executable, "-c", WORKER], env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        text=True, cwd=tempfile.gettempdir(),
    )  # fmt: skip


def _turn(proc: subprocess.Popen) -> float:
    proc.stdin.write("go\n")
    proc.stdin.flush()
    return float(proc.stdout.readline())


@click.command()
@click.argument("old", type=click.Path(exists=True, file_okay=False))
@click.argument("new", type=click.Path(exists=True, file_okay=False))
@click.option("--rounds", type=click.IntRange(1, 1000), default=30, show_default=True)
def main(old: str, new: str, rounds: int) -> None:
    """Time the solver of OLD and NEW in interleaved rounds; print medians and ratios."""
    procs = []
    for tree in (old, new):
        proc = _worker(tree)
        first = proc.stdout.readline()
        if not first:
            raise click.ClickException(f"the worker of {tree} failed (see its error above)")
        click.echo(f"{tree}: first call {float(first):.2f} s")
        procs.append(proc)
    times: list[list[float]] = [[], []]
    for r in range(rounds):
        for i in (0, 1) if r % 2 == 0 else (1, 0):
            times[i].append(_turn(procs[i]))
    for proc in procs:
        proc.stdin.close()
        proc.wait()
    for tree, ts in zip((old, new), times, strict=True):
        click.echo(f"{tree}: median {statistics.median(ts):.4f} s, min {min(ts):.4f} s")
    ratios = [b / a for a, b in zip(*times, strict=True)]
    click.echo(
        f"new / old per round: median {statistics.median(ratios):.3f}, "
        f"range {min(ratios):.3f}-{max(ratios):.3f} ({rounds} rounds)"
    )


if __name__ == "__main__":
    main()
