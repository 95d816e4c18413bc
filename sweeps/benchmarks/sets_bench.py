"""Phase-plane sets (issue 3): one exact (R, B) pair and one 512x512 rollout raster, against
hj-reachability computing B on a grid (optional `bench` extra). Accuracy is the error of the
maximum brakable velocity against the exact value."""

import functools
import time

import jax.numpy as jnp
import numpy as np

from reachset.rollouts import default_sizes, rollout_raster
from reachset.sets import brakable_boundary, reachable_boundary
from sweeps.benchmarks.timing import Row, compile_and_time

JOINT = (0.93, 0.16)  # case r2/b2: sqrt(e_SL), D


def _exact_pair(a, d):
    return reachable_boundary(a, d), brakable_boundary(a, d)


def _raster_rows(a, d, cells, sequences):
    fn = functools.partial(rollout_raster, n_cells=(cells, cells), n_sequences=sequences)
    compile_s, run_s, raster = compile_and_time(fn, a, d, repeats=3)
    sequences = sequences or default_sizes((cells, cells))[0]
    exact = float(np.max(np.asarray(brakable_boundary(a, d))[:, 0]))
    v_edges = np.asarray(raster.v_edges)
    cols = np.nonzero(np.asarray(raster.mask_brake).any(axis=1))[0]
    v_max = v_edges[cols.max() + 1] if cols.size else np.nan
    err = abs(v_max - exact) / exact
    return Row(
        "sets: B and R",
        f"reachset rollout raster {cells}x{cells}, {sequences} rollouts",
        1,
        compile_s,
        run_s,
        f"max brakable v error {err:.2%} (cell {v_edges[1] - v_edges[0]:.3g})",
    )


def _hj_row(a, d, n_grid=201, horizon=8.0):
    try:
        import hj_reachability as hj
    except ImportError:
        return Row(
            "sets: B and R",
            "hj-reachability (not installed: pip install '.[bench]')",
            1,
            None,
            float("nan"),
        )
    from sweeps.benchmarks.hj_baseline import brakable_max_velocity

    t0 = time.perf_counter()
    v_max = brakable_max_velocity(hj, a, d, n_grid, horizon)
    run_s = time.perf_counter() - t0
    exact = float(np.max(np.asarray(brakable_boundary(a, d))[:, 0]))
    return Row(
        "sets: B and R",
        f"hj-reachability B on {n_grid}x{n_grid} grid",
        1,
        None,
        run_s,
        f"max brakable v error {abs(v_max - exact) / exact:.2%} (incl. compile)",
    )


def run(cells: int = 512, sequences: int | None = None, hj_grid: int = 201) -> list[Row]:
    a, d = map(jnp.asarray, JOINT)
    compile_s, run_s, _ = compile_and_time(_exact_pair, a, d)
    rows = [
        Row(
            "sets: B and R",
            "reachset exact pair (2 x 8193 vertices)",
            1,
            compile_s,
            run_s,
            "exact (polygon within 3e-7 of the set)",
        )
    ]
    rows.append(_raster_rows(a, d, cells, sequences))
    rows.append(_hj_row(float(a), float(d), hj_grid))
    return rows
