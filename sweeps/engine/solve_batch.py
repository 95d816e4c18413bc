"""Time-optimal solves for many states of one joint, spread over all local devices.

`reachset.time_optimal` is written for one state; `batched_brake` vmaps it on one device. Here
the batch axis is sharded over a 1-D mesh of the local devices (one SPMD compile; the program
has no cross-state communication), in fixed-size blocks so that memory stays bounded and every
block reuses one executable. On a CPU the `reachset` script exposes one XLA device per core
(`sweeps.engine.xla_env.use_all_cores`), so this is how a solve uses every core.
"""

import math
from functools import cache

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from tqdm import tqdm

from reachset.time_optimal import FAST_COMPILE, Solution, brake_time_optimal, reversed_arcs, widen

BLOCK_PER_DEVICE = 8192  # at most this many states per device and call (bounds memory)
BLOCK_QUANTUM = 512  # block sizes are multiples of this: few distinct shapes, little padding
PROGRESS_MIN_STATES = 1 << 16


@cache
def sharded_brake(devices: tuple, block_per_device: int):
    """brake_time_optimal over a block of states sharded over `devices` (joint replicated)."""
    mesh = Mesh(np.array(devices), ("states",))
    rows = NamedSharding(mesh, PartitionSpec("states"))
    whole = NamedSharding(mesh, PartitionSpec())
    return jax.jit(jax.vmap(brake_time_optimal, in_axes=(0, 0, None, None)),
                   in_shardings=(rows, rows, whole, whole), out_shardings=rows,
                   compiler_options=FAST_COMPILE)


def _block_shape(n: int, block_per_device: int | None) -> tuple[tuple, int]:
    """(devices, states per call): the fewest calls of at most BLOCK_PER_DEVICE states per
    device, split evenly, rounded up to BLOCK_QUANTUM (1e4 states on 2 devices: one call of
    2 x 5120, not two of 2 x 4096)."""
    devices = tuple(jax.local_devices())
    if block_per_device:
        return devices, block_per_device * len(devices)
    calls = math.ceil(n / (BLOCK_PER_DEVICE * len(devices)))
    per = math.ceil(n / (calls * len(devices)) / BLOCK_QUANTUM) * BLOCK_QUANTUM
    return devices, min(per, BLOCK_PER_DEVICE) * len(devices)


def solve(problem: str, v, p, sqrt_esl: float, damping: float,
          block_per_device: int | None = None, progress: bool | None = None) -> Solution:
    """Solve `problem` ("reach" or "brake") for normalized states (v, p) of one joint.

    Returns a Solution of numpy arrays with a leading axis over the states, equal to
    `reachset.time_optimal.batched_brake` / `batched_reach` on one device (the first pass is
    sharded; `widen`'s later windows, for the few states that need them, run on one)."""
    if problem not in ("reach", "brake"):
        raise ValueError(f"problem must be 'reach' or 'brake', got {problem!r}")
    v = np.asarray(v, np.float64).ravel()
    p = np.asarray(p, np.float64).ravel()
    n = v.size
    sign = -1.0 if problem == "reach" else 1.0  # reach x_d = brake (v, -p) with damping -D
    devices, block = _block_shape(max(n, 1), block_per_device)
    fn = sharded_brake(devices, block // len(devices))
    n_blocks = max(1, math.ceil(n / block))
    out = []
    disable = (n < PROGRESS_MIN_STATES) if progress is None else not progress
    for k in tqdm(range(n_blocks), desc=f"solving ({problem})", unit="block", disable=disable,
                  leave=False):
        lo, hi = k * block, min((k + 1) * block, n)
        pad = block - (hi - lo)
        vb = np.pad(v[lo:hi], (0, pad))  # padding: the origin, solved trivially
        pb = np.pad(sign * p[lo:hi], (0, pad))
        sol = fn(jnp.asarray(vb), jnp.asarray(pb), jnp.float64(sqrt_esl),
                 jnp.float64(sign * damping))
        out.append(jax.tree_util.tree_map(lambda a, m=hi - lo: np.asarray(a)[:m], sol))
    sol = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *out)
    sol = widen(sol, v, sign * p, sqrt_esl, sign * damping)  # states needing > J half periods
    if problem == "reach":
        sol = reversed_arcs(sol)
    return sol
