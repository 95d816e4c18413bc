"""The one batching layer: a per-point jax function over many points, on every local device.

Every batched computation of the sweeps (map, sweep, solve, the time-optimal windows, the
braking study) goes through `evaluate` (or `evaluate_range` for points generated on the fly):

* ``fn(*scalars, *shared) -> pytree of arrays`` is written for ONE point; it is `jax.vmap`-ed
  over the columns and compiled ahead of time for blocks of a fixed size, with the points (and
  the `shared` arguments, the same for every point: a joint's parameters, a window offset) as
  traced arguments, never static: any number of points and any values compile once per
  (fn, block);
* the block size is an argument (`block_per_device` points on each device), never module state;
  device memory is bounded by one block, and the last block is padded by repeating the last point;
* one device policy: a block is split into one share per local device, and each share runs
  the same one-device executable, compiled once, from a thread of its own (`Compiled.launch`).
  On a CPU backend the devices are one host's cores (``xla_force_host_platform_device_count``),
  so every share runs that one executable on the first device: nothing to load elsewhere
  (`shares_one_executable`). On accelerators each device loads the first one's executable in
  the background, the first device taking their shares meanwhile
  (`programs.compile_relocated`). A caller with few points may use fewer devices
  (`devices_for`: the solve compiles a one-state call for one device only). Letting XLA
  partition one program instead (`jit` with shardings, `shard_map`, `pmap`) compiles it with
  num_partitions > 1, which fuses differently (eps_max moved by 1 ulp at 29 of 391 points on
  2 CPU devices). So a point's result depends on the block size only, never on how many
  devices or processes computed it;
* a `Staged` fn is compiled as one program per stage, each stage's XLA compile in the
  background while the next is traced (the time-optimal solver's windows: two programs);
* a fn (or stage) may carry its own form for a block, ``fn.batch`` (its columns with a leading
  axis of points, its shared arguments whole), used in place of `jax.vmap(fn)`: the solver's
  stages evaluate the joint's tangent points in one batch with the states
  (`reachset.time_optimal.WithBatch`); it must give what the vmap gives;
* blocks are dispatched one ahead: the devices work on block k while the host copies block k-1;
* with ``processes=True`` (a `jax.distributed` run), process i computes a contiguous share of
  the blocks and an all-gather (gloo on CPU) gives every process the whole result.

`compiled` exposes the executables and their compile time (the benchmarks report it apart).
The only module state is the compile cache (`clear_cache`, needed when the backends restart).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from functools import cache
from typing import Any, NamedTuple

import jax
import numpy as np
from jax.sharding import SingleDeviceSharding
from tqdm import tqdm

from reachset import _cache
from sweeps.engine import programs

# Points per device and block on a CPU (~1 MB of inputs, tens of ms of work for the labels) and
# on an accelerator (needs larger launches to be busy). A caller that knows its cost passes its
# own: results depend on the block size, so a study fixes it per study, never per chunk.
CPU_BLOCK_PER_DEVICE = 1 << 16
ACCELERATOR_BLOCK_PER_DEVICE = 1 << 20
MIN_BLOCK_PER_DEVICE = 8
SMALL_CALL = 16  # calls of at most this many points run on one device
PROGRESS_MIN_POINTS = 1 << 22  # progress=None: a bar from about 4e6 points on (if a tty)


def default_block_per_device() -> int:
    """CPU_BLOCK_PER_DEVICE on a CPU backend, ACCELERATOR_BLOCK_PER_DEVICE otherwise."""
    cpu = jax.default_backend() == "cpu"
    return CPU_BLOCK_PER_DEVICE if cpu else ACCELERATOR_BLOCK_PER_DEVICE


def bucket(n_per_device: int, block_per_device: int) -> int:
    """Points per device of a launch for `n_per_device` points: the smallest power of 4 that
    holds them (1, 4, 16, ...), at most `block_per_device`. A few fixed shapes, so that calls of
    any size find their program in the compile caches (`evaluate(..., bucketed=True)`)."""
    b = 1
    while b < n_per_device:
        b *= 4
    return max(1, min(b, int(block_per_device)))


def fixed_block(n_points: int, block_per_device: int) -> int:
    """`block_per_device`, or the next power of two >= n_points if that is smaller (at least
    MIN_BLOCK_PER_DEVICE): a small study is not padded to a large block. Depends on the study's
    size only, never on its chunking, devices or processes."""
    return max(
        MIN_BLOCK_PER_DEVICE,
        min(int(block_per_device), 1 << max(0, int(n_points) - 1).bit_length()),
    )


class Staged:
    """A per-point function in stages, each compiled as a program of its own: each stage's XLA
    compile runs in the background while the next stage is traced (XLA compiles outside the
    GIL), so that one core compiles while the other traces. The time-optimal solver's first
    window as two programs (`reachset.time_optimal.FIRST_WINDOW_STAGES`): the first call of a
    1e4-state solve took 5.35-6.18 s against 6.49-7.87 s as one program, on the 2-core machine,
    the same bits and the same run time (docs/performance.md, "Two programs per window").

    ``Staged(f1, f2, ...)``: ``f1(*cols, *shared)`` returns a pytree of arrays per point; each
    later stage ``fk(*cols, *shared, *leaves)`` takes the previous stage's output leaves; the
    last one's output is the result. Called as a function, it is the composition."""

    def __init__(self, *stages: Callable):
        if not stages:
            raise ValueError("Staged needs at least one stage")
        self.stages = tuple(stages)

    def __call__(self, *args):
        out = self.stages[0](*args)
        for stage in self.stages[1:]:
            out = stage(*args, *jax.tree_util.tree_leaves(out))
        return out

    def __eq__(self, other):
        return isinstance(other, Staged) and other.stages == self.stages

    def __hash__(self):
        return hash(("Staged", self.stages))


def _then_columns(then: Callable, n_cols: int, n_first: int, *args):
    """A later stage of a `Staged` with the previous stage's leaves as columns: args = (*cols,
    *leaves, *shared), the order of the batching layer's programs (columns, then shared)."""
    cols, leaves, shared = args[:n_cols], args[n_cols : n_cols + n_first], args[n_cols + n_first :]
    return then(*cols, *shared, *leaves)


def _ready(run):
    """An executable, or None while its Future is not done."""
    if not isinstance(run, Future):
        return run
    return run.result() if run.done() else None


class Compiled(NamedTuple):
    """`fn` vmapped over its columns and compiled for blocks of `block_per_device` points, once
    per local device (all from the same program); for a `Staged` fn, its last stage, with the
    earlier ones in `first` (and theirs)."""

    loading: tuple  # per share: its executable, or a Future of it while it loads (`launch`)
    devices: tuple  # one share of a block per device
    block_per_device: int
    compile_s: float
    out_tree: Any  # pytree structure of fn's output
    out_leaves: tuple  # (trailing shape, numpy dtype) of each output leaf, per point
    program_cached: bool = False  # the traced program came from the disk cache
    first: Any = None  # a Staged fn's previous stage (a Compiled), whose outputs are columns here

    @property
    def executables(self) -> tuple:
        """One per device (waits for those still loading)."""
        return tuple(e.result() if isinstance(e, Future) else e for e in self.loading)

    @property
    def block(self) -> int:
        """Points per launch, over all devices of this process."""
        return self.block_per_device * len(self.devices)

    def _stages(self) -> list:
        return ([] if self.first is None else self.first._stages()) + [self]

    @property
    def placed(self) -> tuple:
        """Per share, the device it runs on: the first one for every share on a CPU backend
        (`shares_one_executable`), else its own."""
        if shares_one_executable(self.devices):
            return (self.devices[0],) * len(self.devices)
        return self.devices

    def launch(self, cols: Sequence[np.ndarray], shared_on: Sequence[tuple], pool) -> list:
        """Run one block (`cols` of length `block`) asynchronously: a `Future` per share of
        its output leaves, each share run (and waited for) in a thread of `pool` (a
        `ThreadPoolExecutor` with a worker per share). Executions that one thread dispatches
        to one CPU device run one after the other; from threads of their own they run side by
        side (two 0.35 s executions: 0.71 s from one thread, 0.36 s from two). A share whose
        executable of some stage is still loading (`programs.compile_relocated`) runs on the
        first device, the same code: the same bits."""
        b = self.block_per_device
        stages = self._stages()
        placed = self.placed

        def share(i: int):
            runs = [_ready(stage.loading[i]) for stage in stages]
            if any(run is None for run in runs):
                i_run, runs = 0, [stage.loading[0] for stage in stages]
            else:
                i_run = i
            dev, shared = placed[i_run], shared_on[i_run]
            part = [jax.device_put(c[i * b : (i + 1) * b], dev) for c in cols]
            out = runs[0](*part, *shared)
            for run in runs[1:]:  # a later stage: the earlier one's leaves, after the columns
                out = run(*part, *out, *shared)
            return jax.block_until_ready(out)

        return [pool.submit(share, i) for i in range(len(self.devices))]

    def put_shared(self, shared: Sequence) -> list[tuple]:
        """The shared arguments placed once for every share, on its device."""
        return [tuple(jax.device_put(s, dev) for s in shared) for dev in self.placed]


def shares_one_executable(devices: Sequence) -> bool:
    """Whether every share of a block runs one executable on the first device: on a CPU
    backend, whose local devices are one host's cores. A second device would only need its
    own copy of the executable, loaded while the cores compile: the first `solve` of 1e4
    braking states took a median 5.92 s against 6.49 s with a copy per device (6 alternating
    pairs, docs/performance.md, "One executable for the CPU's shares")."""
    return devices[0].platform == "cpu"


def _spec(x) -> tuple:
    x = np.asarray(x)
    return x.shape, x.dtype.str


def _column(x) -> np.ndarray:
    x = np.asarray(x)
    if x.dtype.kind not in "biu":
        x = x.astype(np.float64, copy=False)
    return x.ravel()


def _shared_value(x):
    x = np.asarray(x)
    return x if x.dtype.kind in "biu" else x.astype(np.float64, copy=False)


@cache
@programs.gc_paused()  # while the stages are traced and lowered (`programs.gc_paused`)
def _compile(
    fn: Callable,
    col_specs: tuple,
    shared_specs: tuple,
    block_per_device: int,
    devices: tuple,
    compiler_options: tuple,
) -> Compiled:
    if not isinstance(fn, Staged):
        args = (col_specs, shared_specs, block_per_device, devices, compiler_options)
        return _prepare(fn, _over_block(fn, len(col_specs), len(shared_specs)), *args)[1]()
    start = time.perf_counter()
    specs, n_leaves, stages = col_specs, 0, []
    for k, stage in enumerate(fn.stages):
        n_first = n_leaves if k > 0 else None
        batched = _over_block(stage, len(col_specs), len(shared_specs), n_first)
        if k > 0:  # the previous stage's leaves as columns, after the points' own
            stage = functools.partial(_then_columns, stage, len(col_specs), n_leaves)
        leaves, finish = _prepare(
            stage, batched, specs, shared_specs, block_per_device, devices, compiler_options
        )
        last = k == len(fn.stages) - 1
        stages.append(finish() if last else programs.in_background(finish))  # compiled meanwhile
        specs = col_specs + tuple((shape, np.dtype(dt).str) for shape, dt in leaves)
        n_leaves = len(leaves)
    chained = None
    for stage in stages:
        stage = stage.result() if isinstance(stage, Future) else stage
        chained = stage if chained is None else stage._replace(first=chained)
    cached = all(st.program_cached for st in chained._stages())
    return chained._replace(compile_s=time.perf_counter() - start, program_cached=cached)


def _over_block(fn: Callable, n_cols: int, n_shared: int, n_first: int | None = None):
    """fn over a block of points, with the layer's arguments (the columns, then the shared
    ones): ``fn.batch`` where fn has one (fn written for a batch: its columns with a leading
    axis of points, its shared arguments whole; the time-optimal solver's stages,
    `reachset.time_optimal.FIRST_WINDOW_STAGES`), else `jax.vmap` of fn over its columns.
    n_first: for a later stage of a `Staged`, the previous stage's leaves, columns after the
    n_cols of the points (`_then_columns`)."""
    batch = getattr(fn, "batch", None)
    if n_first is not None:
        fn = functools.partial(_then_columns, fn, n_cols, n_first)
        batch = batch and functools.partial(_then_columns, batch, n_cols, n_first)
        n_cols += n_first
    return batch or jax.vmap(fn, in_axes=(0,) * n_cols + (None,) * n_shared)


def _prepare(
    fn: Callable,
    batched: Callable,
    col_specs: tuple,
    shared_specs: tuple,
    block_per_device: int,
    devices: tuple,
    compiler_options: tuple,
) -> tuple[tuple, Callable[[], Compiled]]:
    """(fn's output leaves: trailing shape and dtype per point, a function that compiles it):
    the executables loaded, or the program loaded or exported here, and its XLA compile left
    to the function returned (which a caller may run in another thread). batched: fn over a
    block (`_over_block`); fn keys the program."""

    def structs(device):
        put = {} if device is None else {"sharding": SingleDeviceSharding(device)}
        return [
            jax.ShapeDtypeStruct((block_per_device, *shape), np.dtype(dt), **put)
            for shape, dt in col_specs
        ] + [jax.ShapeDtypeStruct(shape, np.dtype(dt), **put) for shape, dt in shared_specs]

    start = time.perf_counter()
    folder = _cache.programs_folder()
    parts = (col_specs, shared_specs, block_per_device, compiler_options)
    name = programs.key(fn, *parts) if folder is not None else None
    one = shares_one_executable(devices)
    own = devices[:1] if one else devices  # the devices with an executable of their own
    names = [programs.executable_name(name, (d,), compiler_options) for d in own]
    # XLA deserializes outside the GIL: one thread per device, as for the compile below
    with ThreadPoolExecutor(len(own)) as pool:
        found = list(
            pool.map(lambda exe, d: programs.load_executable(folder, exe, (d,)), names, own)
        )
    if all(f is not None for f in found):  # the executables themselves: nothing to lower
        executables = tuple(compiled for compiled, _, _ in found)
        executables = executables * len(devices) if one else executables
        tree = found[0][1]
        out_leaves = tuple(
            (leaf.shape[1:], np.dtype(leaf.dtype))
            for leaf in jax.tree_util.tree_leaves(executables[0].out_info)
        )
        done = Compiled(
            executables, devices, block_per_device, time.perf_counter() - start, tree,
            out_leaves, True,
        )  # fmt: skip
        return out_leaves, lambda: done
    # the traced program: from the disk cache of a previous process (its export), else traced
    # here, and exported for later processes only once this one waits for its background work
    # (`programs.export_later`); its executable is kept beside it (`programs.compile_kept`)
    options = dict(compiler_options) or None
    program = programs.load(folder, name) if name is not None else None
    hit = program is not None
    if program is not None:
        call = program.exported.call
        jitted = jax.jit(lambda *args: call(*args), compiler_options=options)
        tree = program.out_tree
        out_leaves = tuple((a.shape[1:], np.dtype(a.dtype)) for a in program.exported.out_avals)
        lowered = jitted.lower(*structs(devices[0]))  # the others only if they must compile
    else:
        jitted, trace, tree = programs.traced(batched, structs(None), options)
        out_leaves = tuple((a.shape[1:], np.dtype(a.dtype)) for a in trace.out_info)
        if devices[0] == jax.devices()[0] and jax.config.jax_default_device is None:
            # the device an unplaced program runs on: lowered from the same trace
            lowered = trace.lower()
        else:
            lowered = jitted.lower(*structs(devices[0]))
        if name is not None:
            programs.export_later(folder, name, jitted, structs(None), tree)

    def compile_one(i):
        lowered_i = jitted.lower(*structs(devices[i]))
        return programs.compile_kept(lowered_i, folder, names[i], (devices[i],), tree)

    def finish() -> Compiled:
        # One compile, for the first device. On a CPU backend it runs every share; on
        # accelerators the other devices load its executable (the same code:
        # `programs.compile_relocated`), in the background while the first one starts (where
        # that is not possible, a compile per other device, in that background thread). On the
        # 2-core machine the time-optimal solver's two compiles, one per device in parallel,
        # took 9.8 and 12.8 s where one takes 9.5 s and a relocation 1.7 s.
        if one:
            first = programs.compile_kept(lowered, folder, names[0], devices[:1], tree)
            moved = [first] * (len(devices) - 1)
        else:
            first, moved = programs.compile_relocated(
                lowered, folder, names, devices, compile_one, tree
            )
        compile_s = time.perf_counter() - start
        return Compiled(
            (first, *moved), devices, block_per_device, compile_s, tree, out_leaves, hit
        )

    return out_leaves, finish


def compiled(
    fn: Callable,
    *cols,
    block_per_device: int,
    shared: Sequence = (),
    compiler_options: dict | None = None,
    max_devices: int | None = None,
) -> Compiled:
    """`fn` compiled for blocks of `block_per_device` points on each local device (cached per
    fn, block, argument dtypes and shapes, and options). `cols` are example columns (only their
    dtype matters: `np.float64(0)` will do); `compiler_options` go to `jax.jit` (e.g.
    `reachset.time_optimal.FAST_COMPILE`). `.compile_s` is the compile time of a fresh entry (until
    the first device can run: the others load meanwhile, `Compiled.launch`).
    `max_devices`: use only the first local devices (e.g. 1 for a pass over a few points whose
    compile would cost more than it saves; results do not depend on it)."""
    block_per_device = int(block_per_device)
    if block_per_device < 1:
        raise ValueError(f"block_per_device must be >= 1, got {block_per_device}")
    if max_devices is not None and max_devices < 1:
        raise ValueError(f"max_devices must be >= 1 or None, got {max_devices}")
    col_specs = tuple(((), _column(c).dtype.str) for c in cols)
    return _compile(
        fn,
        col_specs,
        tuple(_spec(_shared_value(s)) for s in shared),
        block_per_device,
        tuple(jax.local_devices()[:max_devices]),
        tuple(sorted((compiler_options or {}).items())),
    )


def devices_for(n_points: int, block_per_device: int, max_devices: int | None = None) -> int:
    """How many local devices a call over n_points needs: at most max_devices (default all),
    and no more than there are blocks of block_per_device points to fill, so that no device is
    compiled for to run padding only (a one-state solve on a 2-device CPU compiles once, not
    twice). Results do not depend on it (one executable per device, the same program). For
    callers that compile per call; a study that compiles ahead for all devices keeps them."""
    available = jax.local_device_count() if max_devices is None else max_devices
    return max(1, min(available, math.ceil(max(int(n_points), 1) / int(block_per_device))))


def clear_cache() -> None:
    """Forget every compiled executable (after `jax.extend.backend.clear_backends`)."""
    _compile.cache_clear()


def _share(n_blocks: int, processes: bool) -> tuple[range, int]:
    """This process's contiguous share of the blocks and the (equal) share length."""
    if not processes or jax.process_count() == 1:
        return range(n_blocks), n_blocks
    per = math.ceil(n_blocks / jax.process_count())
    start = per * jax.process_index()
    return range(min(start, n_blocks), min(start + per, n_blocks)), per


def _bar(total: int, n: int, progress: bool | None, desc: str | None):
    if jax.process_index() != 0:
        disable = True
    elif progress is None:
        disable = None if n >= PROGRESS_MIN_POINTS else True  # None: only if stderr is a tty
    else:
        disable = not progress
    return tqdm(
        total=total,
        unit="pt",
        unit_scale=True,
        desc=desc or "evaluating",
        disable=disable,
        leave=False,
    )


def evaluate_range(
    fn: Callable,
    n: int,
    inputs: Callable,
    *,
    block_per_device: int,
    shared: Sequence = (),
    progress: bool | None = None,
    desc: str | None = None,
    compiler_options: dict | None = None,
    processes: bool = False,
    max_devices: int | None = None,
    bucketed: bool = False,
):
    """`fn` at points 0..n-1 whose columns `inputs(lo, hi)` gives block by block (a tuple of
    1-D arrays of length hi - lo), e.g. a product grid that is never materialized.

    Returns fn's output structure with numpy arrays of leading length n. See `evaluate`."""
    first = [_column(c) for c in inputs(0, min(n, 1))]
    if max_devices is not None and max_devices < 1:
        raise ValueError(f"max_devices must be >= 1 or None, got {max_devices}")
    local = not (processes and jax.process_count() > 1)
    if local and n <= SMALL_CALL:  # not padded onto every device: one executable to load
        max_devices = 1  # (results do not depend on the device count)
    if bucketed and local:
        if int(block_per_device) < 1:
            raise ValueError(f"block_per_device must be >= 1, got {block_per_device}")
        devices = len(jax.local_devices()[:max_devices])
        block_per_device = bucket(math.ceil(n / devices), block_per_device)
    engine = compiled(
        fn,
        *first,
        block_per_device=block_per_device,
        shared=shared,
        compiler_options=compiler_options,
        max_devices=max_devices,
    )
    if n == 0:
        leaves = [np.zeros((0, *shape), dtype) for shape, dtype in engine.out_leaves]
        return jax.tree_util.tree_unflatten(engine.out_tree, leaves)
    block = engine.block
    n_blocks = math.ceil(n / block)
    mine, per = _share(n_blocks, processes)
    gather = processes and jax.process_count() > 1
    # Without processes, the output is exactly n long; with them, every process holds the same
    # padded length (the all-gather needs it), even one left without blocks.
    length = per * block if gather else n
    local = [np.empty((length, *shape), dtype) for shape, dtype in engine.out_leaves]
    offset = mine.start * block if gather else 0
    shared_on = engine.put_shared([_shared_value(s) for s in shared])
    bar = _bar(len(mine) * block, n, progress, desc)

    def store(lo: int, hi: int, outs: list):
        b = engine.block_per_device
        at = lo - offset
        for i, share in enumerate(outs):
            a, z = lo + i * b, min(lo + (i + 1) * b, hi)
            out = share.result()
            if z <= a:
                continue  # padding only (waited for: no share outlives the call)
            for dest, leaf in zip(local, jax.tree_util.tree_leaves(out), strict=True):
                dest[at + i * b : at + i * b + (z - a)] = np.asarray(leaf)[: z - a]
        bar.update(hi - lo)

    pending = None
    # a worker per share, for this call only (idle threads would outlive it)
    with ThreadPoolExecutor(len(engine.devices), thread_name_prefix="reachset-share") as pool:
        for k in mine:
            lo, hi = k * block, min((k + 1) * block, n)
            padded = (0, block - (hi - lo))
            cols = [np.pad(_column(c), padded, mode="edge") for c in inputs(lo, hi)]
            outs = engine.launch(cols, shared_on, pool)  # runs while the previous is stored
            if pending is not None:
                store(*pending)
            pending = (lo, hi, outs)
        if pending is not None:
            store(*pending)
    bar.close()
    if gather:
        from jax.experimental import multihost_utils

        local = [
            np.asarray(multihost_utils.process_allgather(x)).reshape(-1, *x.shape[1:])[:n]
            for x in local
        ]
    return jax.tree_util.tree_unflatten(engine.out_tree, local)


def evaluate(
    fn: Callable,
    *cols,
    block_per_device: int,
    shared: Sequence = (),
    progress: bool | None = None,
    desc: str | None = None,
    compiler_options: dict | None = None,
    processes: bool = False,
    max_devices: int | None = None,
    bucketed: bool = False,
):
    """`jax.vmap(fn)` over equal-length 1-D columns `cols` on this process's devices.

    `fn(*scalars, *shared)` gives one point's outputs (a dict, a NamedTuple: any pytree of
    arrays); the result has the same structure with numpy arrays of leading length len(col).
    `shared` arguments are the same for every point (traced: one compile for all their values).
    Compiled once per (fn, block_per_device, shapes); a point's result depends on that point and
    the block size only: bit-identical for any device or process count and any split of the
    points into calls. Float columns are float64; integer and bool columns keep their dtype.
    `progress`: None shows a bar for large inputs when stderr is a terminal. `processes=True`:
    split the blocks over the processes of a `jax.distributed` run and all-gather.
    `max_devices`: only the first local devices (see `compiled`). `bucketed=True`: fewer
    points than a block run in the smallest power-of-4 block that holds them (`bucket`), one
    of a few fixed shapes, so that a call with few points costs few points and finds its
    program in the compile caches; only for functions whose per-point results do not depend
    on the block, since the block then depends on `n` (not the time-optimal solver: a state
    alone and in a block of 4 differ in the last bit). Calls of at most SMALL_CALL points run
    on one device (one executable to load from the cache instead of one per device).
    """
    columns = [_column(c) for c in cols]
    if not columns:
        raise ValueError("evaluate needs at least one column")
    n = columns[0].size
    for i, c in enumerate(columns):
        if c.size != n:
            raise ValueError(f"columns need equal lengths, got {n} and {c.size} (column {i})")
    return evaluate_range(
        fn,
        n,
        lambda lo, hi: [c[lo:hi] for c in columns],
        block_per_device=block_per_device,
        shared=shared,
        progress=progress,
        desc=desc,
        compiler_options=compiler_options,
        processes=processes,
        max_devices=max_devices,
        bucketed=bucketed,
    )
