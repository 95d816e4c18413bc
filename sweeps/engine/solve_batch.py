"""Time-optimal solves for many states of one joint, over all local devices.

`reachset.time_optimal` is written for one state. Here its window kernels run through
`sweeps.engine.batching` (fixed blocks, one executable per local device, the joint's parameters
shared and traced: one compile for every joint): `first_window` for every state, then the
host-side window driver `widen_batch` re-solves, window by window, only the states that
`needs_window`, with `later_window` on the same layer. On a CPU the `reachset` script exposes
one XLA device per core (`sweeps.engine.xla_env.use_all_cores`), so this is how a solve uses
every core.
"""

import math

import jax
import numpy as np

from reachset import time_optimal
from reachset.time_optimal import FAST_COMPILE, Solution, reversed_arcs
from sweeps.engine import batching

# At most this many states per device and call. One block size for every solve, so that every
# solve of a problem runs one program: a one-state solve and a 1e5-state one share their trace
# and compile (each block size was a trace and a compile of its own, ~8 s). Small blocks cost
# nothing on this project's 2-core machine: on 2026-12-24 (docs/performance.md) 1e4
# braking states took 0.110 / 0.105 / 0.112-0.119 s in blocks of 512 / 1024 / 2560 per device,
# 1e5 states 1.048 / 1.043 / 1.040 s (medians; the same solutions bit for bit: a state's
# solution does not depend on the block).
BLOCK_PER_DEVICE = 512
BLOCK_QUANTUM = 512  # block sizes are multiples of this: few distinct shapes, little padding
# Later windows: few states (those that need them), so one device and blocks of 256: one compile
# instead of one per device. (The first window, too, compiles only for the devices its blocks
# fill: `batching.devices_for`; a one-state solve compiles one executable per window kernel.)
WINDOW_BLOCK_PER_DEVICE = 256
WINDOW_DEVICES = 1
PROGRESS_MIN_STATES = 1 << 16


def states_per_device(n: int, devices: int | None = None) -> int:
    """States per device and call: the fewest calls of at most BLOCK_PER_DEVICE states per
    device, split evenly, rounded up to BLOCK_QUANTUM (with BLOCK_PER_DEVICE = BLOCK_QUANTUM,
    as now, always that one size). A state's solution does not depend on it (tested)."""
    devices = devices or jax.local_device_count()
    calls = math.ceil(max(n, 1) / (BLOCK_PER_DEVICE * devices))
    per = math.ceil(max(n, 1) / (calls * devices) / BLOCK_QUANTUM) * BLOCK_QUANTUM
    return min(per, BLOCK_PER_DEVICE)


def later_windows(v, p, sqrt_esl, delta, j0) -> Solution:
    """Window j0 of the states (v, p) of one joint (the solve of the window driver)."""
    return batching.evaluate(
        batching.Staged(*time_optimal.LATER_WINDOW_STAGES[time_optimal.damping_sign(delta)]),
        v,
        p,
        shared=(sqrt_esl, delta, j0),
        block_per_device=WINDOW_BLOCK_PER_DEVICE,
        max_devices=WINDOW_DEVICES,
        compiler_options=FAST_COMPILE,
        progress=False,
    )


def solve(
    problem: str,
    v,
    p,
    sqrt_esl: float,
    damping: float,
    block_per_device: int | None = None,
    progress: bool | None = None,
) -> Solution:
    """Solve `problem` ("reach" or "brake") for normalized states (v, p) of one joint.

    Returns a Solution of numpy arrays with a leading axis over the states, equal to
    `reachset.time_optimal.batched_brake` / `batched_reach` (every half-period window)."""
    if problem not in ("reach", "brake"):
        raise ValueError(f"problem must be 'reach' or 'brake', got {problem!r}")
    v = np.asarray(v, np.float64).ravel()
    p = np.asarray(p, np.float64).ravel()
    sign = -1.0 if problem == "reach" else 1.0  # reach x_d = brake (v, -p) with damping -D
    a, delta = float(sqrt_esl), float(sign * damping)
    if progress is None:
        progress = v.size >= PROGRESS_MIN_STATES
    per_device = block_per_device or states_per_device(v.size)
    sol = batching.evaluate(
        # one problem's kernel, as two programs compiled side by side (`batching.Staged`)
        batching.Staged(*time_optimal.FIRST_WINDOW_STAGES[time_optimal.damping_sign(delta)]),
        v,
        sign * p,
        shared=(a, delta),
        block_per_device=per_device,
        max_devices=batching.devices_for(v.size, per_device),  # no device for padding only
        compiler_options=FAST_COMPILE,
        progress=progress,
        desc=f"solving ({problem})",
    )
    # states needing > J half periods: the host-side window driver on the same layer
    sol = time_optimal.widen_batch(sol, v, sign * p, a, delta, later_windows)
    if problem == "reach":
        sol = reversed_arcs(sol)
    return sol
