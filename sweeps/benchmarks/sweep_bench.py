"""1-DOF sweep (issue 7): 1e6 joints with labels, eps_max and the areas of R and B through
`reachset sweep` (chunks written and merged), with 1 and 2 forced host devices, each in its own
process (XLA_FLAGS must be set before jax starts), against the independent scipy per-point
reference (tests/reference/slow_labels.py: labels and shoelace areas), extrapolated."""

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from sweeps.benchmarks.timing import Row, load_test_reference

CONFIG = """
[sweep]
kind = "joint"
chunk_size = 131072
[axes]
sqrt_esl = {{ min = 0.01, max = 100.0, n = {n_a}, log = true }}
damping = {{ min = 0.0, max = 0.99, n = {n_d} }}
[quantities]
compute = ["labels", "eps_max", "areas"]
"""


def measure(n_a: int = 1000, n_d: int = 1000) -> dict:
    """Run in a fresh process: compile (timed alone), then the whole sweep into a temp folder."""
    import jax

    from sweeps.engine import batching
    from sweeps.engine.runner import run_sweep
    from sweeps.studies import joint_quantities as jq

    n = n_a * n_d
    quantities = ("labels", "eps_max", "areas")
    block = batching.fixed_block(n, jq.block_per_device(quantities))
    zero = np.float64(0.0)
    compile_s = batching.compiled(
        jq.point_function(quantities, False), zero, zero, zero, zero, block_per_device=block
    ).compile_s
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "bench.toml"
        cfg.write_text(CONFIG.format(n_a=n_a, n_d=n_d))
        start = time.perf_counter()
        run_sweep(str(cfg), str(Path(tmp) / "bench.nc"), progress=False)
        run_s = time.perf_counter() - start
    return {"compile_s": compile_s, "run_s": run_s, "n": n, "devices": jax.local_device_count()}


def _in_subprocess(devices: int, n_a: int, n_d: int, one_core: bool = False) -> dict:
    flags = os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={devices}"
    code = (
        "from sweeps.engine import xla_env; import json, reachset; "
        "from sweeps.benchmarks.sweep_bench import measure; "
        f"print('RESULT', json.dumps(measure({n_a}, {n_d})))"
    )
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, XLA_FLAGS=flags.strip(), PYTHONPATH=str(root))
    pin = (lambda: os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})) if one_core else None
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=env,
        cwd=root,
        check=True,
        preexec_fn=pin,
    )
    line = [ln for ln in done.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT ") :])


def _reference_per_point(sample: int) -> float:
    slow = load_test_reference("slow_labels")
    rng = np.random.default_rng(0)
    pts = zip(
        np.exp(rng.uniform(np.log(0.05), np.log(5), sample)),
        rng.uniform(0.02, 0.9, sample),
        strict=True,
    )

    def area(right):
        x, y = np.vstack([right, -right, right[:1]]).T
        return abs(0.5 * np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))

    start = time.perf_counter()
    for a, d in pts:
        a, d = float(a), float(d)
        slow.label(a, d), slow.eps_max(a, d)
        area(slow.reachable_right(a, d)), area(slow.brakable_right(a, d))
    return (time.perf_counter() - start) / sample


def run(n_a: int = 1000, n_d: int = 1000, sample: int = 10) -> list[Row]:
    rows = []
    # XLA's CPU client already runs one device's loops on several threads, so the 1-core row
    # (sched_setaffinity) shows what one core does.
    for devices, one_core in ((2, False), (1, False), (1, True)):
        r = _in_subprocess(devices, n_a, n_d, one_core)
        where = "pinned to 1 core" if one_core else f"{len(os.sched_getaffinity(0))} cores"
        rows.append(
            Row(
                "1-DOF sweep (labels, eps_max, areas)",
                f"reachset sweep, {r['devices']} host device(s), {where}",
                r["n"],
                r["compile_s"],
                r["run_s"],
                "chunk writes and merge included",
            )
        )
    try:
        per = _reference_per_point(sample)
        rows.append(
            Row(
                "1-DOF sweep (labels, eps_max, areas)",
                "scipy per-point reference (extrapolated)",
                n_a * n_d,
                None,
                per * n_a * n_d,
                f"{sample} points timed",
            )
        )
    except (ImportError, FileNotFoundError) as err:
        rows.append(
            Row(
                "1-DOF sweep (labels, eps_max, areas)",
                f"reference unavailable ({err})",
                n_a * n_d,
                None,
                float("nan"),
            )
        )
    return rows
