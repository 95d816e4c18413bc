"""Latency of whole `reachset` processes (issue 14): the first call, with an empty compilation
cache, and the second call, which finds its programs in the cache, side by side with the
whole-process time of ``python -c "import jax; jax.numpy.zeros(1).block_until_ready()"``.

The first row is that baseline, so the ratio column is each call's time in baselines (the
target of a second call is at most 3x). Medians over `REPEATS` processes for the baseline and
the second calls; each first call gets its own empty cache folder (``REACHSET_CACHE_DIR``).
"""

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sweeps.benchmarks.timing import Row

REPEATS = 3
FIRST_REPEATS = 1  # a first call costs the full compile (minutes on 2 loaded cores)
BASELINE = [sys.executable, "-c", "import jax; jax.numpy.zeros(1).block_until_ready()"]
JOINT = ["--damping", "0.3", "--sqrt-esl", "2"]


def commands(work: Path) -> dict[str, list[str]]:
    """The timed command lines (argv after `reachset`), by name."""
    states = work / "one_state.csv"
    states.write_text("qdot,phi\n0.5,0.1\n")
    return {
        "reachset solve (1 state)": [
            "solve",
            *JOINT,
            "--problem",
            "brake",
            "--states",
            str(states),
        ],
        "reachset sets": ["sets", *JOINT, "--out", str(work / "sets.nc")],
        # the same without the raster: what the raster's own run costs is the difference
        "reachset sets --no-raster": ["sets", *JOINT, "--no-raster", "--out", str(work / "s.nc")],
        "reachset info": ["info", *JOINT],
        "reachset brake --batch 4": ["brake", "--batch", "4", "--json"],
    }


def _time(argv: list[str], env: dict) -> float:
    t0 = time.perf_counter()
    subprocess.run(argv, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    return time.perf_counter() - t0


def _script(args: list[str]) -> list[str]:
    return [sys.executable, "-m", "sweeps", *args]


def run(repeats: int = REPEATS, first_repeats: int = FIRST_REPEATS) -> list[Row]:
    env = dict(os.environ)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)  # the script's own cache policy, nothing else
    rows = []
    base = statistics.median(_time(BASELINE, env) for _ in range(repeats))
    rows.append(Row("latency (whole process)", "python -c 'import jax; zeros(1)'", 1, None, base))
    with tempfile.TemporaryDirectory(prefix="reachset-latency-") as tmp:
        work = Path(tmp)
        for name, args in commands(work).items():
            firsts = []
            for i in range(first_repeats):
                cache = work / f"cache-{'-'.join(name.split()[1:3])}-{i}"
                firsts.append(_time(_script(args), {**env, "REACHSET_CACHE_DIR": str(cache)}))
            warm = {**env, "REACHSET_CACHE_DIR": str(cache)}
            second = statistics.median(_time(_script(args), warm) for _ in range(repeats))
            rows.append(
                Row(
                    "latency (whole process)",
                    f"{name}: first call",
                    1,
                    None,
                    statistics.median(firsts),
                    "empty cache",
                )
            )
            rows.append(
                Row(
                    "latency (whole process)",
                    f"{name}: second call",
                    1,
                    None,
                    second,
                    f"cache warm; target <= 3x ({second / base:.2g}x)",
                )
            )
    return rows
