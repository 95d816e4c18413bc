"""Time-optimal braking (issue 5): batched exact solutions for 1e4 states and the braking
feedback at 1e7 evaluations, against the LP minimum-time bisection per state (extrapolated)."""

import time

import jax
import jax.numpy as jnp
import numpy as np

from reachset.braking import brake_unconstrained
from reachset.feedback import brake_feedback
from sweeps.benchmarks.timing import Row, compile_and_time, load_test_reference

DAMPING = 0.21


def _lp_per_state(states, damping):
    lp = load_test_reference("lp")
    t0 = time.perf_counter()
    for x in states:
        lp.min_time_brake(x, 1e3, damping, 0.01, 40.0)
    return (time.perf_counter() - t0) / len(states)


def _constrained_rows(rng, n: int = 500, sqrt_esl: float = 0.43):
    """The full solver (deflection limit active: case r3/b2) on states inside B."""
    from matplotlib.path import Path

    from reachset.sets import brakable_boundary
    from reachset.time_optimal import batched_brake

    poly = np.asarray(brakable_boundary(sqrt_esl, DAMPING))
    pts = rng.uniform(poly.min(0), poly.max(0), size=(4 * n, 2))
    pts = pts[Path(poly).contains_points(pts)][:n]
    v, p = jnp.asarray(pts[:, 0]), jnp.asarray(pts[:, 1])
    t0 = time.perf_counter()
    compiled = batched_brake.lower(v, p, sqrt_esl, DAMPING).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(v, p, sqrt_esl, DAMPING))
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(v, p, sqrt_esl, DAMPING))
    run_s = time.perf_counter() - t0
    return [Row("time-optimal braking", f"reachset batched solver with boundary arcs (r3/b2)",
                len(pts), compile_s, run_s, "single run (slow); compiled without expensive passes")]


def run(n_solve: int = 10_000, n_feedback: int = 10_000_000, lp_sample: int = 4) -> list[Row]:
    rng = np.random.default_rng(0)
    states = rng.uniform(-3, 3, size=(n_solve, 2))
    d = jnp.full(n_solve, DAMPING)
    solve = jax.vmap(brake_unconstrained)
    c_s, r_s, _ = compile_and_time(solve, jnp.asarray(states[:, 0]), jnp.asarray(states[:, 1]), d)
    cap = "time-optimal braking"
    rows = [Row(cap, "reachset batched exact solution (unconstrained)", n_solve, c_s, r_s)]
    try:
        per = _lp_per_state(states[:lp_sample], DAMPING)
        rows.append(Row(cap, "LP min-time bisection per state, HiGHS (extrapolated)", n_solve,
                        None, per * n_solve))
    except ImportError:
        rows.append(Row(cap, "LP baseline needs the repository's tests/ folder", n_solve, None,
                        float("nan")))
    rows += _constrained_rows(rng)
    big = rng.uniform(-3, 3, size=(n_feedback, 2))
    feedback = jax.vmap(lambda v, p: brake_feedback(v, p, jnp.inf, DAMPING))
    c_f, r_f, _ = compile_and_time(feedback, jnp.asarray(big[:, 0]), jnp.asarray(big[:, 1]))
    rows.append(Row("braking feedback kappa(x)", "reachset jit(vmap(brake_feedback))", n_feedback,
                    c_f, r_f))
    return rows
