"""`reachset explore`: the server's work per slider move (`sweeps.explore.compute.view` and
`isochrone_view`, the two requests of a move, each a jitted call at fixed sizes plus the
host-side JSON values; their per-joint cache bypassed) against computing the same panels with
the library's eager entry points, as the CLI commands do for one joint
(`reachset.phase_sets.phase_sets` for R, B, S_r and S_b, `sweeps.studies` labels and
`reachset info`'s values without jit). The browser's drawing is measured by the browser test
(tests/test_explore_browser.py), not here."""

import statistics
import time

import jax

from reachset import Joint
from reachset.phase_sets import phase_sets
from reachset.regions import region_summary
from sweeps.benchmarks.timing import Row
from sweeps.explore import compute


def _median(fn, repeats: int) -> float:
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - t0)
    return statistics.median(runs)


def run(repeats: int = 7) -> list[Row]:
    joint = Joint.normalized(1.5, 0.1)
    t0 = time.perf_counter()
    jax.block_until_ready(compute.view_arrays(1.5, 0.1))
    compile_view = time.perf_counter() - t0
    t0 = time.perf_counter()
    compute.normalized_raster(1.5, 0.1)  # its parts, one per device
    compile_iso = time.perf_counter() - t0
    jax.block_until_ready(compute.isochrone_raster(1.5, 0.1))  # the whole raster on one device
    compute.view(joint, cache=False)
    compute.isochrone_view(joint, cache=False)
    view = _median(lambda: compute.view(joint, cache=False), repeats)
    iso = _median(lambda: compute.isochrone_view(joint, cache=False), repeats)
    arrays = _median(lambda: jax.block_until_ready(compute.view_arrays(1.6, 0.1)), repeats)
    raster = _median(lambda: compute.normalized_raster(1.6, 0.1), repeats)
    one_device = _median(lambda: jax.block_until_ready(compute.isochrone_raster(1.6, 0.1)), repeats)

    def eager():
        phase_sets(joint)
        region_summary(1.5, 0.1)

    eager()
    baseline = _median(eager, max(1, repeats // 3))
    cap = "explorer update (one slider move, server side)"
    return [
        Row(cap, "sweeps.explore view: one jit, fixed sizes, + JSON values", 1, compile_view, view),
        Row(cap, "  of which the jitted call", 1, None, arrays),
        Row(
            cap,
            "sweeps.explore isochrone_view: rollout raster + contour lines",
            1,
            compile_iso,
            iso,
        ),
        Row(
            cap,
            f"  of which the raster, {compute.RASTER_PARTS} parts on "
            f"{min(compute.RASTER_PARTS, jax.local_device_count())} device(s) at once",
            1,
            None,
            raster,
        ),
        Row(cap, "  the same raster in one call on one device", 1, None, one_device),
        Row(
            cap,
            "eager library calls (phase_sets + region_summary, no isochrones)",
            1,
            None,
            baseline,
        ),
    ]
