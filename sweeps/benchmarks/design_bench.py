"""Inverse design (issue 15): time to the optimum of the user's question (K in 100..2000 Nm/rad
maximizing qdot_max with R subset of B, M = 0.8 kg m^2, D_J = 5 Nms/rad, phi_max = 0.15 rad,
u_max = 2.5 rad/s) by `reachset.design.solve`, against the dense sweep of the same problem
that reaches the same accuracy.

Accuracy is |K - K*| / K* against K*, the root of sqrt_esl(K) = rsubb(D(K)) found by scipy's
brentq on `reachset.regions.rsubb` (the optimum sits on that boundary: qdot_max grows with K).
A log-spaced sweep of N points has a relative spacing log(20) / N, so it needs
N = log(20) / error points for the same accuracy; its time is its measured per-point rate
(labels and qdot_max of 2e5 joints, vmapped, after compile) times N.
"""

import math
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize

import reachset as rs
from reachset import regions
from reachset.design import Problem, solve
from reachset.design import optimize as _optimize
from sweeps.benchmarks.timing import Row, block

FIXED = {"inertia": 0.8, "joint-damping": 5.0, "phi-max": 0.15, "u-max": 2.5}
BOUNDS = (100.0, 2000.0)
SWEEP_POINTS = 200_000


def _normalized(k):
    omega = math.sqrt(k / FIXED["inertia"])
    return omega * FIXED["phi-max"] / FIXED["u-max"], FIXED["joint-damping"] / (
        2 * math.sqrt(k * FIXED["inertia"])
    )


def _reference_k() -> float:
    def gap(log_k):
        a, d = _normalized(math.exp(log_k))
        return a - float(regions.rsubb(d))

    return math.exp(scipy.optimize.brentq(gap, *np.log(BOUNDS), xtol=1e-15, rtol=1e-15))


def _sweep(ks):
    omega = jnp.sqrt(ks / FIXED["inertia"])
    a = omega * FIXED["phi-max"] / FIXED["u-max"]
    d = FIXED["joint-damping"] / (2 * jnp.sqrt(ks * FIXED["inertia"]))
    _, _, subset, _ = jax.vmap(regions.label)(a, d)
    q = FIXED["u-max"] * rs.eps_max(a, d)
    return jnp.argmax(jnp.where(subset == 1, q, -jnp.inf))


def run() -> list[Row]:
    problem = Problem.make(FIXED, {"stiffness": BOUNDS}, "qdot_max", "maximize", ["r_subset_b"])
    _optimize._COMPILED.clear()
    t0 = time.perf_counter()
    first = solve(problem)
    cold = time.perf_counter() - t0
    runs, design = [], first
    for _ in range(3):
        t0 = time.perf_counter()
        design = solve(problem)
        runs.append(time.perf_counter() - t0)
    run_s = statistics.median(runs)
    k_ref = _reference_k()
    err = abs(design.optimum["stiffness"] - k_ref) / k_ref
    err = max(err, 1e-16)
    ks = jnp.asarray(np.geomspace(*BOUNDS, SWEEP_POINTS))
    sweep = jax.jit(_sweep)
    t0 = time.perf_counter()
    compiled = sweep.lower(ks).compile()
    sweep_compile = time.perf_counter() - t0
    block(compiled(ks))
    sweeps = []
    for _ in range(3):
        t0 = time.perf_counter()
        block(compiled(ks))
        sweeps.append(time.perf_counter() - t0)
    per_point = statistics.median(sweeps) / SWEEP_POINTS
    n_needed = math.log(BOUNDS[1] / BOUNDS[0]) / err
    sweep_s = per_point * n_needed
    return [
        Row(
            "design: K maximizing qdot_max, R subset of B",
            f"reachset design (SLSQP + JAX Jacobians, {design.evaluations} evaluations)",
            1,
            cold - run_s,
            run_s,
            f"K = {design.optimum['stiffness']:.10g}, relative error {err:.1e} "
            f"against brentq on rsubb; {sweep_s / run_s:.3g}x faster than the sweep",
        ),
        Row(
            "design: K maximizing qdot_max, R subset of B",
            f"dense log sweep to the same accuracy ({n_needed:.3g} points, extrapolated "
            f"from {SWEEP_POINTS})",
            1,
            sweep_compile,
            sweep_s,
            f"{per_point * 1e9:.3g} ns per point",
        ),
    ]
