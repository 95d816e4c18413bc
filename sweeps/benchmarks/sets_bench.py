"""Phase-plane sets (issues 3, 13): one exact (R, B) pair, the 512x512 extremal raster of both
sets with minimum-time fields (reachset.extremals), the random-sequence rollout raster, the
exact time-optimal solver evaluated on every covered cell of both sets, and hj-reachability
computing B on a grid (optional `bench` extra). Accuracy is the error of the maximum brakable
velocity against the exact value (rasters) and the IoU of B against the exact polygon."""

import functools
import statistics
import time

import jax.numpy as jnp
import numpy as np

from reachset import extremals
from reachset.rollouts import default_sizes, rollout_raster
from reachset.sets import brakable_boundary, reachable_boundary
from reachset.time_optimal import batched_brake, batched_reach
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


def _iou_b(raster, a, d):
    from matplotlib.path import Path

    v, p = np.asarray(raster.v_edges), np.asarray(raster.p_edges)
    centres = np.stack(
        np.meshgrid(0.5 * (v[1:] + v[:-1]), 0.5 * (p[1:] + p[:-1]), indexing="ij"), -1
    )
    poly = np.asarray(brakable_boundary(a, d, 2048))
    inside = Path(poly).contains_points(centres.reshape(-1, 2)).reshape(centres.shape[:2])
    mask = np.asarray(raster.mask_brake)
    return (mask & inside).sum() / (mask | inside).sum()


def _extremal_row(a, d, cells, repeats: int = 3):
    """`extremals.extremal_raster` as a user calls it: one program over two CPU devices
    where there are two (the `reachset` script exposes one per core; the levels of both sets
    shared between them), else one program on one device. Compile = first call minus the
    median of the next `repeats`."""
    import jax

    a_f, d_f = float(a), float(d)
    fn = functools.partial(extremals.extremal_raster, n_cells=(cells, cells))
    t0 = time.perf_counter()
    raster = jax.block_until_ready(fn(a_f, d_f))
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        raster = jax.block_until_ready(fn(a_f, d_f))
        runs.append(time.perf_counter() - t0)
    run_s = statistics.median(runs)
    exact = float(np.max(np.asarray(brakable_boundary(a, d))[:, 0]))
    cols = np.nonzero(np.asarray(raster.mask_brake).any(axis=1))[0]
    v_edges = np.asarray(raster.v_edges)
    v_max = v_edges[cols.max() + 1] if cols.size else np.nan
    n = extremals.n_extremals()
    devices = min(2, jax.local_device_count())
    return (
        Row(
            "sets: B and R",
            f"reachset extremal raster {cells}x{cells}, R and B + min-time, {2 * n} extremals "
            f"({devices} device{'s' if devices > 1 else ''})",
            1,
            max(first - run_s, 0.0),
            run_s,
            f"max brakable v error {abs(v_max - exact) / exact:.2%}, "
            f"IoU(B) {_iou_b(raster, a_f, d_f):.4f}",
        ),
        raster,
    )


def _solver_row(raster, a, d):
    """The exact solver on every covered cell centre of both sets (first call compiles)."""
    import time

    v = np.asarray(raster.v_centres)
    p = np.asarray(raster.p_centres)
    vv, pp = np.meshgrid(v, p, indexing="ij")
    cells = []
    for mask, solve in ((raster.mask_reach, batched_reach), (raster.mask_brake, batched_brake)):
        m = np.asarray(mask)
        cells.append((vv[m], pp[m], solve))
    n = sum(len(c[0]) for c in cells)
    solve_all = lambda: [s(x, y, float(a), float(d)) for x, y, s in cells]  # noqa: E731
    t0 = time.perf_counter()
    solve_all()
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    solve_all()
    run_s = time.perf_counter() - t0
    return Row(
        "sets: B and R",
        f"reachset.time_optimal on every covered cell ({n} states)",
        n,
        max(first - run_s, 0.0),
        run_s,
        "exact per state (compile = first call minus second)",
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
    ext_row, raster = _extremal_row(a, d, cells)
    rows.append(ext_row)
    rows.append(_raster_rows(a, d, cells, sequences))
    rows.append(_solver_row(raster, a, d))
    rows.append(_hj_row(float(a), float(d), hj_grid))
    return rows
