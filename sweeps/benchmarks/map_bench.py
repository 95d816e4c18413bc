"""Design-region map (issue 4): a 1000 x 1000 labelled map against the slow independent per-point
implementation (scipy integration + polygon containment), extrapolated from a sample."""

import time

import numpy as np

from sweeps.benchmarks.timing import Row, load_test_reference
from sweeps.studies.region_map import bench_map


def run(n_side: int = 1000, sample: int = 20) -> list[Row]:
    stats = bench_map(n_side)
    n = n_side * n_side
    rows = [
        Row(
            "design-region map",
            f"reachset labeller {n_side}x{n_side}",
            n,
            stats["compile_s"],
            stats["run_s"],
        )
    ]
    try:
        slow = load_test_reference("slow_labels")
        rng = np.random.default_rng(0)
        pts = zip(
            np.exp(rng.uniform(np.log(0.05), np.log(5), sample)),
            rng.uniform(0.02, 0.9, sample),
            strict=True,
        )
        t0 = time.perf_counter()
        for a, d in pts:  # the four labels of one point, the slow way
            slow.sqrt_esl_r12(float(d)), slow.sqrt_esl_r23(float(d)), slow.sqrt_esl_b12(float(d))
            slow.r_subset_b(float(a), float(d))
        per = (time.perf_counter() - t0) / sample
        rows.append(
            Row("design-region map", "slow scipy per-point labels (extrapolated)", n, None, per * n)
        )
    except (ImportError, AttributeError, FileNotFoundError) as err:
        rows.append(
            Row("design-region map", f"slow reference unavailable ({err})", n, None, float("nan"))
        )
    return rows
