"""The resumable sweep engine behind `reachset sweep` (issue 7), and the study protocol.

A sweep is a flat index space of `size(spec)` points, cut into chunks of `chunk_size` points.
Each chunk is computed by the study, written atomically as its own NetCDF file
(`OUT.chunks/chunk_000123.nc`, see `sweeps.engine.store`), and at the end all chunks are merged
into one self-describing dataset at OUT. A killed run (even SIGKILL) loses at most the chunks in
flight; `--resume` recomputes only the missing ones, and because every point's result depends on
that point alone (fixed-size blocks, one executable per device: `evaluate`), the merged result
equals an uninterrupted run bit for bit, for any chunk size, device count or process count.

Study protocol
--------------
`STUDIES[kind]` is a zero-argument callable returning a study object (so a study module is only
imported when used). A study object has:

* ``parse(doc: dict) -> spec``: the whole parsed TOML document. `[sweep]` has already been checked
  by the engine (read the seed with ``doc["sweep"].get("seed", sweep_config.DEFAULT_SEED)``);
  every other top-level table is the study's and it must reject unknown keys
  (`sweep_config.check_keys`). Errors are ``sweep_config.ConfigError(dotted_key, message)``.
* ``size(spec) -> int``: the number of points.
* ``dims(spec) -> tuple[str, ...]``: dims of the point space in C order (their sizes multiply to
  `size`), e.g. ("sqrt_esl", "damping") or ("point",).
* ``coords(spec) -> dict``: xarray coordinates of the final dataset, name -> (dims, values)
  (values: float64/int/str arrays).
* ``compute(spec, lo, hi) -> dict[str, np.ndarray]``: results at flat points lo..hi-1, each of
  shape (hi - lo, *extra). Deterministic per point, independent of lo/hi. Use dtypes NetCDF-3
  stores: int8, int16, int32, float32, float64. Use `evaluate` for jax work, and build the
  per-point function once per spec (cache it), or every chunk recompiles.
* ``chunk_size(spec) -> int``: the default points per chunk.
* optional ``block_size(spec) -> int``: points per device and launch (default 2^14); smaller for
  expensive points so that a chunk still spans several launches.
* optional ``variables(spec) -> dict``: name -> (extra_dims tuple, attrs dict) for results with
  trailing dims (e.g. ("state",)) or attributes; default: no extra dims, no attrs.
* optional ``attrs(spec) -> dict``: extra dataset attributes.

Multi-process (`jax.distributed`): process i computes chunks i, i + P, i + 2P, ...; after a
barrier process 0 merges. Chunks from any mix of earlier runs are valid if their config hash
matches.
"""

from collections.abc import Callable
from importlib import import_module

import jax
import numpy as np

from sweeps.engine import labeller
def _joint():
    return import_module("sweeps.studies.joint").JointStudy()


def _braking():
    return import_module("sweeps.studies.braking").BrakingStudy()


STUDIES: dict[str, Callable] = {"joint": _joint, "braking": _braking}

# Points per device and launch. A point's result can differ in the last bit with the block size
# (vectorized reductions), so the engine fixes it per sweep: from the study's `block_size(spec)`
# (optional; default DEFAULT_BLOCK_PER_DEVICE) and the sweep's size, never from the chunk size,
# the device count or the process count.
DEFAULT_BLOCK_PER_DEVICE = 1 << 14
_block_per_device: int | None = None


def block_per_device_for(n_points: int, study_block: int = DEFAULT_BLOCK_PER_DEVICE) -> int:
    """Fixed-size launches: the study's block, or the next power of two >= n_points if smaller."""
    return max(8, min(study_block, 1 << max(0, n_points - 1).bit_length()))


def set_block_per_device(value: int | None) -> None:
    global _block_per_device
    _block_per_device = value


def evaluate(fn: Callable, *args: np.ndarray, compiler_options: dict | None = None) -> dict:
    """`jax.vmap(fn)` over equal-length 1-D float64 `args`, on this process's devices.

    `fn(*scalars) -> dict[str, array]`. Every device runs the same one-device executable on a
    fixed-size block (the last one padded by repeating the last point), the approach of
    `sweeps.engine.labeller.blocked`: a point's result depends on nothing else.
    """
    n = int(np.asarray(args[0]).size)
    b = _block_per_device or block_per_device_for(n)
    engine = labeller.blocked(fn, len(args), b, compiler_options)
    devices = engine.sharding.mesh.devices.ravel()
    cols = [np.asarray(x, np.float64).ravel() for x in args]
    results: dict[str, list] = {name: [] for name in engine.dtypes}

    def launch(lo):
        hi = min(lo + engine.block, n)
        padded = [np.pad(c[lo:hi], (0, engine.block - (hi - lo)), mode="edge") for c in cols]
        outs = [run(*(jax.device_put(p[i * b:(i + 1) * b], dev) for p in padded))
                for i, (dev, run) in enumerate(zip(devices, engine.executables))]
        return hi - lo, outs

    def store(pending):
        count, outs = pending
        for name, parts in results.items():
            parts.append(np.concatenate([np.asarray(o[name]) for o in outs])[:count])

    pending = None
    for lo in range(0, n, engine.block):
        current = launch(lo)  # dispatched asynchronously before the previous one is copied back
        if pending is not None:
            store(pending)
        pending = current
    if pending is not None:
        store(pending)
    return {name: (np.concatenate(parts) if parts else np.zeros((0,), engine.dtypes[name]))
            for name, parts in results.items()}


def load_study(kind: str):
    return STUDIES[kind]()
