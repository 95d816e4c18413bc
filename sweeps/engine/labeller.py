"""Design-region labels (Fig. 10) and boundary curves over many (sqrt(e_SL), D) points, at scale.

The physics is `reachset.regions.label`, `reachset.closed_forms.eps_max` and the boundary curves
(eqs. 25, 27, 28 and `reachset.regions.rsubb`), all written for one joint. This module only
batches them (STYLE.md: batching belongs at the edge):

* `jax.vmap` over points and `jax.jit` compiled ahead of time for one block shape, with the points
  as array arguments (never static): a map of any size and any parameter values compiles once
  (once per device: see the next point);
* fixed-size blocks, the last one padded, so that device memory is bounded by one block and the
  only O(n) storage is the output (12 bytes a point: 120 MB for a 1e7-point map);
* each block spread over all local devices by a `NamedSharding` on a 1-D mesh; every device
  runs the same one-device executable on its fixed-size shard (see `_blocked` for why not one
  partitioned program), so the labels are bit-identical for any number of devices or processes;
* several processes (`jax.distributed`, see `init_distributed`): process i labels a contiguous
  share of the blocks, and an all-gather across processes (gloo on CPU) assembles the result.
"""

import math
import time
import warnings
from collections.abc import Callable
from functools import cache
from typing import NamedTuple

import jax
import jax.extend.backend
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec, SingleDeviceSharding
from tqdm import tqdm

from reachset import closed_forms, regions

LABELS = ("reach_case", "brake_case", "r_subset_b", "region")
POINT_FIELDS = LABELS + ("eps_max",)
CURVES = ("r12", "r23", "b12", "rsubb")

# Points per device and block (results do not depend on it): on a CPU ~1 MB of inputs and tens
# of ms of work; an accelerator needs larger launches to be busy.
CPU_BLOCK_PER_DEVICE = 1 << 16
ACCELERATOR_BLOCK_PER_DEVICE = 1 << 20
CURVE_BLOCK_PER_DEVICE = 1 << 8  # rsubb costs ~80 labels a point, and damping axes are short
PROGRESS_MIN_POINTS = 1 << 22  # show a progress bar from about 4e6 points on (if stderr is a tty)


class RegionZeroWarning(UserWarning):
    """Some points got a combination of cases outside the eight regions (NOTES.md)."""


def point_labels(sqrt_esl, damping) -> dict:
    """Labels and eps_max of one joint (normalized units)."""
    reach, brake, subset, region = regions.label(sqrt_esl, damping)
    return {"reach_case": reach, "brake_case": brake, "r_subset_b": subset, "region": region,
            "eps_max": closed_forms.eps_max(sqrt_esl, damping)}


def damping_curves(damping) -> dict:
    """The four boundaries in sqrt(e_SL) at damping D: eqs. (25), (27), (28) and rsubb."""
    return {"r12": closed_forms.sqrt_esl_r12(damping), "r23": closed_forms.sqrt_esl_r23(damping),
            "b12": closed_forms.sqrt_esl_b12(damping), "rsubb": regions.rsubb(damping)}


class Blocked(NamedTuple):
    """A per-point function compiled for blocks of `block` points over the local devices."""

    executables: tuple  # one per device of the mesh, all compiled from the same program
    sharding: NamedSharding
    block: int
    compile_s: float
    dtypes: dict  # output field -> numpy dtype

    def __call__(self, *args: np.ndarray) -> dict:
        """Scatter the block over the mesh, run every shard on its device (asynchronously),
        and return the outputs as arrays with the same sharding."""
        devices = self.sharding.mesh.devices.ravel()
        shards = [{sh.device: sh.data for sh in jax.device_put(x, self.sharding).addressable_shards}
                  for x in args]
        outs = [run(*(by_device[dev] for by_device in shards))
                for dev, run in zip(devices, self.executables)]
        return {name: jax.make_array_from_single_device_arrays(
            (self.block,), self.sharding, [out[name] for out in outs]) for name in self.dtypes}


@cache
def _blocked(fn: Callable, n_args: int, block_per_device: int, devices: tuple,
             compiler_options: tuple = ()) -> Blocked:
    # Each device runs its own copy of the one-device executable. Letting XLA partition a
    # single program instead (jit with shardings, shard_map or pmap) compiles it with
    # num_partitions > 1, which fuses differently: eps_max moved by 1 ulp at 29 of 391 points
    # on 2 CPU devices. Labels must not depend on how many devices computed them.
    sharding = NamedSharding(Mesh(np.array(devices), ("points",)), PartitionSpec("points"))
    jitted = jax.jit(jax.vmap(fn), compiler_options=dict(compiler_options) or None)
    start = time.perf_counter()
    executables = tuple(
        jitted.lower(*[jax.ShapeDtypeStruct((block_per_device,), jnp.float64,
                                            sharding=SingleDeviceSharding(device))] * n_args
                     ).compile()
        for device in devices)
    compile_s = time.perf_counter() - start
    arg = jax.ShapeDtypeStruct((block_per_device,), jnp.float64)
    shapes = jax.eval_shape(jax.vmap(fn), *[arg] * n_args)
    return Blocked(executables, sharding, block_per_device * len(devices), compile_s,
                   {name: np.dtype(s.dtype) for name, s in shapes.items()})


def default_block_per_device() -> int:
    cpu = jax.default_backend() == "cpu"
    return CPU_BLOCK_PER_DEVICE if cpu else ACCELERATOR_BLOCK_PER_DEVICE


def blocked(fn: Callable, n_args: int, block_per_device: int | None = None,
            compiler_options: dict | None = None) -> Blocked:
    """`fn` vmapped and compiled for blocks spread over this process's devices (cached);
    `compiler_options` go to `jax.jit` (e.g. `reachset.time_optimal.FAST_COMPILE`)."""
    block_per_device = block_per_device or default_block_per_device()
    if block_per_device < 1:
        raise ValueError(f"block_per_device must be >= 1, got {block_per_device}")
    return _blocked(fn, n_args, block_per_device, tuple(jax.local_devices()),
                    tuple(sorted((compiler_options or {}).items())))


def _share(n_blocks: int) -> range:
    """This process's contiguous share of the blocks; every share has the same padded length."""
    per = math.ceil(n_blocks / jax.process_count())
    start = per * jax.process_index()
    return range(min(start, n_blocks), min(start + per, n_blocks))


def run_blocked(engine: Blocked, inputs: Callable, n: int, progress: bool | None = None) -> dict:
    """Apply `engine` to points 0..n-1 and return {field: (n,) numpy array} on every process.

    `inputs(lo, hi)` gives the float64 argument arrays of points lo..hi-1. Blocks are dispatched
    one ahead of the copy back, so the device works while the host stores the previous block.
    """
    if n == 0:
        return {name: np.zeros(0, dtype) for name, dtype in engine.dtypes.items()}
    n_blocks = math.ceil(n / engine.block)
    mine = _share(n_blocks)
    per = math.ceil(n_blocks / jax.process_count())
    # Same padded length on every process, even one left without blocks: the all-gather needs it.
    local = {name: np.zeros(per * engine.block, dtype) for name, dtype in engine.dtypes.items()}
    if progress is None:
        disable = None if n >= PROGRESS_MIN_POINTS else True  # None: only if stderr is a tty
    else:
        disable = not progress
    bar = tqdm(total=len(mine) * engine.block, unit="pt", unit_scale=True, desc="labelling",
               disable=True if jax.process_index() != 0 else disable, leave=False)

    def store(k: int, out: dict):
        at = (k - mine.start) * engine.block
        for name, value in out.items():
            local[name][at:at + engine.block] = np.asarray(value)
        bar.update(engine.block)

    pending = None
    for k in mine:
        lo, hi = k * engine.block, min((k + 1) * engine.block, n)
        padded = [np.pad(np.asarray(x, np.float64), (0, engine.block - (hi - lo)), mode="edge")
                  for x in inputs(lo, hi)]
        out = engine(*padded)
        if pending is not None:
            store(*pending)
        pending = (k, out)
    if pending is not None:
        store(*pending)
    bar.close()
    return _gather(local, n)


def _gather(local: dict, n: int) -> dict:
    if jax.process_count() == 1:
        return {name: value[:n] for name, value in local.items()}
    return {name: np.asarray(multihost_utils.process_allgather(value)).reshape(-1)[:n]
            for name, value in local.items()}


def _warn_region_zero(region: np.ndarray) -> None:
    count = int(np.count_nonzero(region == 0))
    if count and jax.process_index() == 0:
        warnings.warn(f"{count} of {region.size} points have a combination of reach case, brake "
                      "case and R subset of B outside the eight regions (region 0, NOTES.md)",
                      RegionZeroWarning, stacklevel=3)


def label_points(sqrt_esl, damping, block_per_device: int | None = None,
                 progress: bool | None = None) -> dict:
    """Labels and eps_max at arbitrary points: 1-D arrays of equal length (normalized units)."""
    a, d = np.asarray(sqrt_esl, np.float64).ravel(), np.asarray(damping, np.float64).ravel()
    if a.shape != d.shape:
        raise ValueError(f"sqrt_esl and damping need equal lengths, got {a.size} and {d.size}")
    out = run_blocked(blocked(point_labels, 2, block_per_device),
                      lambda lo, hi: (a[lo:hi], d[lo:hi]), a.size, progress)
    _warn_region_zero(out["region"])
    return out


def label_grid(sqrt_esl, damping, block_per_device: int | None = None,
               progress: bool | None = None) -> dict:
    """Labels and eps_max over the product grid, each of shape (len(sqrt_esl), len(damping))."""
    a, d = np.asarray(sqrt_esl, np.float64), np.asarray(damping, np.float64)

    def inputs(lo, hi):
        k = np.arange(lo, hi)
        return a[k // d.size], d[k % d.size]

    out = run_blocked(blocked(point_labels, 2, block_per_device), inputs, a.size * d.size,
                      progress)
    _warn_region_zero(out["region"])
    return {name: value.reshape(a.size, d.size) for name, value in out.items()}


def boundary_curves(damping, block_per_device: int = CURVE_BLOCK_PER_DEVICE) -> dict:
    """r12, r23, b12 and rsubb at each damping (inf: no boundary; rsubb 0: R subset of B
    for every sqrt(e_SL))."""
    d = np.asarray(damping, np.float64).ravel()
    return run_blocked(blocked(damping_curves, 1, block_per_device),
                       lambda lo, hi: (d[lo:hi],), d.size, progress=False)


def init_distributed(coordinator: str, num_processes: int, process_id: int) -> None:
    """Join a run of `num_processes` processes (`jax.distributed`; CPU collectives use gloo).

    `reachset.regions` builds a jnp lookup table at import, which starts the XLA backend before a
    command can call `jax.distributed.initialize`. That table is only read as a jit constant, so
    the backends are dropped and restarted under the distributed client.
    """
    if num_processes == 1:
        return
    try:
        jax.distributed.initialize(coordinator, num_processes, process_id)
    except RuntimeError as err:
        if "must be called before" not in str(err):
            raise
        jax.extend.backend.clear_backends()
        _blocked.cache_clear()
        jax.distributed.initialize(coordinator, num_processes, process_id)


def bench_map(n_side: int) -> dict:
    """Time an n_side x n_side map (all labels and eps_max): compile apart from the run."""
    a = np.geomspace(0.01, 100.0, n_side)
    d = np.linspace(0.0, 0.99, n_side)
    engine = blocked(point_labels, 2)
    compile_s = engine.compile_s
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RegionZeroWarning)
        label_grid(a, d, progress=False)
    run_s = time.perf_counter() - start
    return {"compile_s": compile_s, "run_s": run_s, "points_per_s": n_side * n_side / run_s,
            "n_points": n_side * n_side, "devices": len(jax.local_devices())}
