"""Exact-flow throughput (issue 2): jit(vmap(flow)) on 1e6 (state, input, t) triples against
scipy solve_ivp per state and a numpy/scipy expm loop, both extrapolated from a sample."""

import jax
import numpy as np
import scipy.linalg
from scipy.integrate import solve_ivp

from reachset.flow import flow
from sweeps.benchmarks.timing import Row, compile_and_time, median_per_item


def _triples(n, seed=0):
    rng = np.random.default_rng(seed)
    return (
        rng.uniform(-2, 2, n),
        rng.uniform(-1, 1, n),
        rng.choice([-1.0, 1.0], n),
        rng.uniform(0, 10, n),
        rng.uniform(0, 0.95, n),
    )


def _solve_ivp_one(args):
    v, p, s, t, d = args
    solve_ivp(
        lambda _, x: [2 * d * (s - x[0]) + x[1], s - x[0]],
        (0, t),
        [v, p],
        method="DOP853",
        rtol=1e-10,
        atol=1e-12,
    )


def _expm_one(args):
    v, p, s, t, d = args
    m = np.array([[-2 * d, 1.0, 2 * d], [-1.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    scipy.linalg.expm(m * t) @ np.array([v, p, s])


def run(n: int = 1_000_000, sample: int = 200) -> list[Row]:
    args = tuple(map(jax.numpy.asarray, _triples(n)))
    compile_s, run_s, _ = compile_and_time(jax.vmap(flow), *args)
    few = list(zip(*_triples(sample, seed=1), strict=False))
    ivp = median_per_item(_solve_ivp_one, few[: max(sample // 10, 10)], repeats=1) * n
    expm = median_per_item(_expm_one, few) * n
    cap = "exact flow of eq. (8)"
    return [
        Row(cap, "reachset jit(vmap(flow))", n, compile_s, run_s),
        Row(cap, "scipy solve_ivp DOP853 per state (extrapolated)", n, None, ivp),
        Row(cap, "scipy.linalg.expm loop (extrapolated)", n, None, expm),
    ]
