"""Traced programs kept on disk, so that a second process skips tracing (one place for all).

JAX's persistent cache (``reachset._cache``) saves the compile, but every process still traces
and lowers its functions before it can even look the executable up: tens of seconds for the
time-optimal solver and the extremal raster. So this module exports a traced function with
`jax.export` (StableHLO, JAX's own serialization) and keeps the serialized program in
``<cache folder>/programs``, keyed by `key`:

* the function, by value: module, name, code, defaults, closure cells, `functools.partial`
  arguments, the dataclasses and NamedTuples it holds, arrays by their bytes
  (`fingerprint`); only code of reachset, nbody and sweeps is accepted (a user's function can
  change without the key changing, so it is traced every time, as before);
* the source of those three packages (`source_digest`), the versions of jax, jaxlib and
  mujoco, the precision and the backend;
* the argument shapes and dtypes, the static arguments (or the block of the batching layer),
  and the registries that the traced code reads (the controllers of `nbody.controller`).

Beside each program, its compiled executable (``<name>.exe``,
`jax.experimental.serialize_executable`): a second process loads it and skips the lowering and
JAX's cache lookup too (a second `reachset sets` lowered its programs for about 0.9 s). An
executable is only kept when this process compiled it: one that JAX read from its own cache
cannot be serialized again (its object code is gone; it fails to run in the next process,
"Function ... not found"). So a program kept here is not also written to JAX's cache
(`compile_kept`), and one that JAX's cache had anyway is lowered as before. The executable's
name holds the program's, the devices, ``XLA_FLAGS`` and the backend's version. A one-device
program is compiled once, for the first device, and loaded on the others in the background
(`compile_relocated`; their entries hold the same executable, loaded with their own device
assignment).

Two users: `sweeps.engine.batching` (its vmapped blocks: `traced`, `export_later`, `load`)
and `jit`, a `jax.jit` for the package's own whole-array programs (the exact polygons, the
switching curves and the extremal raster of `reachset sets`, `program`). `jit` compiles every
program from the deserialized export. The batching layer compiles a program traced in this
process from its own lowering, and exports it only when the process waits for its background
work (`export_later`), off the first result's path; a later process compiles the export. Both
lowerings give the same optimized HLO, up to the order of the entry's constants. Either way a
result never depends on whether the cache was used (tested bit for bit). A function that
cannot be exported (a host callback) is traced and compiled as before. A program over several
devices (a `jax.shard_map` inside, as the extremal raster's) keeps its device count in the
export and is called on as many local devices, its arguments whole on each.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import enum
import functools
import gc
import hashlib
import inspect
import os
import pickle
import sys
import tempfile
import threading
import types
import zlib
from concurrent.futures import Future
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

FORMAT = 3  # bump when the entry layout changes
OURS = ("reachset", "nbody", "sweeps")
DATA_MODULES = ("mujoco",)  # dataclasses keyed by their fields (mjx.Model: arrays and enums)
# module, attribute: global registries the traced code reads (part of every key once loaded)
REGISTRIES = (("nbody.controller", "_REGISTRY"),)


class Program(NamedTuple):
    """A vmapped function exported for one block: call ``exported.call`` under `jax.jit`."""

    exported: Any  # jax.export.Exported
    out_tree: Any  # pytree structure of the function's output


class Unkeyable(Exception):
    """The function holds something whose value cannot be fingerprinted."""


def _ours(module: str | None) -> bool:
    return bool(module) and module.split(".")[0] in OURS


def _ours_or_data(module: str | None) -> bool:
    """Dataclasses whose fields are their whole value: ours, and MJX's Model and Data."""
    return _ours(module) or bool(module) and module.split(".")[0] in DATA_MODULES


def _code(h, code: types.CodeType) -> None:
    h.update(code.co_code)
    h.update(repr((code.co_name, code.co_firstlineno, code.co_names, code.co_varnames)).encode())
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            _code(h, c)
        elif c is Ellipsis:
            h.update(b"...")
        else:
            _feed(h, c)  # sets in any order (their repr follows the string hash seed)


def _feed(h, x, depth: int = 0) -> None:
    """Feed the value of `x` into the hash `h`; Unkeyable when it has no stable value."""
    if depth > 50:
        raise Unkeyable("too deep")
    d = depth + 1
    if x is None or isinstance(x, bool | int | float | complex | str | bytes):
        h.update(repr((type(x).__name__, x)).encode())
    elif isinstance(x, enum.Enum):
        h.update(repr((type(x).__qualname__, x.value)).encode())
    elif isinstance(x, np.ndarray | np.generic | jax.Array):
        a = np.asarray(x)
        if a.dtype == object:
            raise Unkeyable("object array")
        h.update(repr((a.dtype.str, a.shape)).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    elif isinstance(x, np.dtype):
        h.update(repr(("dtype", x.str)).encode())
    elif isinstance(x, tuple) and hasattr(x, "_fields"):  # NamedTuple
        _feed(h, type(x), d)
        for item in x:
            _feed(h, item, d)
    elif isinstance(x, tuple | list):
        h.update(repr((type(x).__name__, len(x))).encode())
        for item in x:
            _feed(h, item, d)
    elif isinstance(x, dict):
        h.update(repr(("dict", len(x))).encode())
        for k in sorted(x, key=repr):
            _feed(h, k, d)
            _feed(h, x[k], d)
    elif isinstance(x, frozenset | set):
        h.update(repr(("set", len(x))).encode())
        for item in sorted(x, key=repr):
            _feed(h, item, d)
    elif isinstance(x, functools.partial):
        h.update(b"partial")
        _feed(h, x.func, d)
        _feed(h, x.args, d)
        _feed(h, x.keywords, d)
    elif isinstance(x, types.FunctionType):
        if not _ours(x.__module__):
            raise Unkeyable(f"{x.__module__}.{x.__qualname__} is not in {OURS}")
        h.update(repr(("fn", x.__module__, x.__qualname__)).encode())
        _code(h, x.__code__)
        _feed(h, x.__defaults__, d)
        _feed(h, x.__kwdefaults__, d)
        for cell in x.__closure__ or ():
            try:
                _feed(h, cell.cell_contents, d)
            except ValueError:  # an empty cell
                h.update(b"empty-cell")
    elif isinstance(x, type | types.BuiltinFunctionType | types.ModuleType):
        name = getattr(x, "__module__", None) or getattr(x, "__name__", "")
        h.update(
            repr(("ref", name, getattr(x, "__qualname__", getattr(x, "__name__", "")))).encode()
        )
    elif dataclasses.is_dataclass(x) and _ours_or_data(type(x).__module__):
        _feed(h, type(x), d)
        for f in dataclasses.fields(x):
            _feed(h, f.name, d)
            _feed(h, getattr(x, f.name), d)
    elif hasattr(x, "__wrapped__") and _ours(getattr(x, "__module__", None)):  # jit, cache
        h.update(repr(("wrapped", type(x).__name__)).encode())
        _feed(h, x.__wrapped__, d)
    else:
        leaves, tree = jax.tree_util.tree_flatten(x)
        text = repr(tree)
        if len(leaves) == 1 and leaves[0] is x or " at 0x" in text:
            raise Unkeyable(f"no stable value for a {type(x).__qualname__}")
        h.update(text.encode())
        for leaf in leaves:
            _feed(h, leaf, d)


def fingerprint(x) -> str | None:
    """A digest of the value of `x` (see the module docstring), or None when it has none."""
    h = hashlib.sha256()
    try:
        _feed(h, x)
    except Unkeyable:
        return None
    return h.hexdigest()


@functools.cache
def source_digest() -> str:
    """A digest of every Python file of reachset, nbody and sweeps (their code is traced)."""
    h = hashlib.sha256()
    for name in OURS:
        root = Path(sys.modules[name].__file__).parent if name in sys.modules else None
        if root is None:
            spec = __import__("importlib.util").util.find_spec(name)
            root = Path(spec.origin).parent if spec and spec.origin else None
        if root is None:
            continue
        for path in sorted(root.rglob("*.py")):
            h.update(str(path.relative_to(root.parent)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def _environment() -> tuple:
    mujoco = sys.modules.get("mujoco")
    return (
        FORMAT,
        jax.__version__,
        jax.lib.__version__,
        getattr(mujoco, "__version__", None),
        np.__version__,
        jax.default_backend(),
        bool(jax.config.jax_enable_x64),
        str(jax.config.jax_default_matmul_precision),
        str(jax.config.jax_numpy_rank_promotion),
        str(jax.config.jax_numpy_dtype_promotion),
        source_digest(),
    )


def key(fn, *parts) -> str | None:
    """The cache key of `fn` traced for `parts` (shapes, block...), or None if unkeyable."""
    registries = tuple(
        getattr(sys.modules[m], attr, None) for m, attr in REGISTRIES if m in sys.modules
    )
    return fingerprint((fn, parts, registries, _environment()))


def export(flat, structs) -> Program:
    """Trace `flat` for the argument `structs` and return the program as deserialized from its
    serialized form (what the cache would hold)."""
    from jax import export as jax_export

    jitted, _, tree = traced(flat, structs)
    exported = jax_export.export(jitted)(*structs)  # the trace above, from JAX's trace cache
    return Program(jax_export.deserialize(exported.serialize()), tree)


def traced(flat, structs, compiler_options=None):
    """`flat` traced for the argument `structs`, as a `jax.jit` returning its output leaves:
    (the jit, its `jax.stages.Traced`, the output tree). The same jit exports the program
    later without tracing it again (`export_later`: JAX's trace cache)."""
    box = {}

    def leaves(*args):
        out = flat(*args)
        flat_out, box["tree"] = jax.tree_util.tree_flatten(out)
        return flat_out

    jitted = jax.jit(leaves, compiler_options=compiler_options)
    with gc_paused():
        trace = jitted.trace(*structs)
    return jitted, trace, box["tree"]


@contextlib.contextmanager
def gc_paused():
    """Python's cyclic garbage collector off for the block or the decorated function (a trace,
    a lowering: `sweeps.engine.batching` traces and lowers a program's stages under it), and
    back as it was after it. A trace allocates some 10^5 short-lived objects, so the
    collector ran hundreds of times in one, each older-generation run a walk over all of
    JAX's objects: 0.34 s of the time-optimal solver's first call on the main thread, where
    it delays the first XLA compile (docs/performance.md, "The garbage collector"). The
    cycles a trace leaves are collected at the collector's next run after the block."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


_deferred: list[tuple] = []  # programs of `export_later` not yet exported


def export_later(folder: Path, name: str, jitted, structs, tree) -> None:
    """Keep the program of `jitted` (from `traced`, for `structs`) as ``folder/name.pkl``, but
    export it only when this process next waits for its background work (`wait_for_loads`,
    which the CLI does before it exits, as at interpreter exit), not before its first result.
    The export is for later processes only: this one compiles from its own lowering, which
    gives the same optimized HLO as the export's (up to the order of the entry's constants;
    tests/test_cache_programs.py checks the bits). Exporting took 0.2-0.3 s more than a
    lowering of the time-optimal solver's first stage, on the first call's critical path."""
    _deferred.append((folder, name, jitted, structs, tree))


def _export_deferred() -> None:
    from jax import export as jax_export

    while _deferred:
        folder, name, jitted, structs, tree = _deferred.pop(0)
        try:
            exported = jax_export.export(jitted)(*structs)
        except Exception:  # e.g. a host callback: not serializable; later processes trace it
            continue
        save(folder, name, Program(exported, tree))


def load(folder: Path, name: str) -> Program | None:
    """The cached program `name`, or None (absent, unreadable or from another format)."""
    try:
        with open(folder / f"{name}.pkl", "rb") as f:
            entry = pickle.load(f)
        if entry.get("format") != FORMAT:
            return None
        from jax import export as jax_export

        return Program(jax_export.deserialize(bytearray(entry["exported"])), entry["out_tree"])
    except Exception:  # a missing, partial or stale entry is a miss, never an error
        return None


def _write(path: Path, data: bytes) -> None:
    """Write `data` atomically (a temporary file, then rename); an unwritable folder only
    means no cache."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError:
        pass


def save(folder: Path, name: str, program: Program) -> None:
    """Write the program to ``folder/name.pkl`` (atomically; never raises OSError)."""
    entry = {
        "format": FORMAT,
        "exported": bytes(program.exported.serialize()),
        "out_tree": program.out_tree,
    }
    _write(folder / f"{name}.pkl", pickle.dumps(entry, protocol=pickle.HIGHEST_PROTOCOL))


# --- compiled executables ---------------------------------------------------------------------

_HIT = "/jax/compilation_cache/cache_hits"
_jax_hits = threading.local()  # JAX's cache hits of this thread (its compiles run in it)
_no_write = {"depth": 0, "saved": None, "lock": threading.Lock()}


def _count_jax_hits(event: str, **_) -> None:
    if event == _HIT:
        _jax_hits.n = getattr(_jax_hits, "n", 0) + 1


jax.monitoring.register_event_listener(_count_jax_hits)


@contextlib.contextmanager
def _not_in_jax_cache():
    """JAX's cache writes no entry meanwhile (its minimum entry size is raised; nested and
    threaded uses restore it once, when the last one ends)."""
    option = "jax_persistent_cache_min_entry_size_bytes"
    with _no_write["lock"]:
        if _no_write["depth"] == 0:
            _no_write["saved"] = getattr(jax.config, option)
            jax.config.update(option, 1 << 62)
        _no_write["depth"] += 1
    try:
        yield
    finally:
        with _no_write["lock"]:
            _no_write["depth"] -= 1
            if _no_write["depth"] == 0:
                jax.config.update(option, _no_write["saved"])


def executable_name(name: str | None, devices, *parts) -> str | None:
    """The name of program `name`'s executable for `devices` (and `parts`, e.g. compiler
    options), or None when the program has none."""
    if name is None:
        return None
    backend = devices[0].client
    flags = os.environ.get("XLA_FLAGS", "")
    where = (backend.platform, backend.platform_version, tuple(d.id for d in devices))
    return fingerprint((name, "executable", where, flags, parts))


def _initialize_lapack() -> None:
    """Point jaxlib's LAPACK kernels at their functions (from scipy). Lowering a program does
    it (`jax.export` calls it before inlining an exported one, jax-ml/jax#33522); an executable
    loaded without lowering that calls LAPACK would otherwise jump to a null pointer (a
    segfault: the braking arm's Cholesky solves). Raises when this jax lacks it: a miss."""
    from jax._src.lax import linalg  # not public API; an AttributeError here is a miss

    linalg.initialize_lapack()


def _loaded(entry: dict, devices):
    """The `jax.stages.Compiled` of an executable entry, loaded on `devices`: the devices it
    was compiled for, or (`relocated`) one other device."""
    from jax.experimental import serialize_executable

    if entry["lapack"]:
        _initialize_lapack()
    if [d.id for d in devices] == entry["compiled_for"]:
        return serialize_executable.deserialize_and_load(
            entry["executable"], entry["in_tree"], entry["out_tree"], execution_devices=devices
        )
    return _relocated(entry, devices[0])


def _relocated(entry: dict, device):
    """A one-device executable compiled for another device, loaded to run on `device`: XLA
    compiles the same code for every device of a backend, and the device is only its
    assignment, which the loader takes from the compile options it is given. JAX's own
    compilation cache does this on GPUs (`jax._src.cache_key` strips the device assignment, and
    `compilation_cache` deserializes with the compile options of the devices it loads for).
    Uses JAX's unpickler of `serialize_executable` and `compiler.get_compile_options`, which
    are not public: any failure is a miss (the caller compiles for `device` instead)."""
    import io

    from jax._src import compiler
    from jax.experimental import serialize_executable

    options = compiler.get_compile_options(
        num_replicas=1, num_partitions=1, device_assignment=np.array([[device.id]])
    )

    class Unpickler(serialize_executable._JaxPjrtUnpickler):
        def persistent_load(self, pid):
            if pid[0] == "exec":
                return self.backend.deserialize_executable(
                    pid[1], executable_devices=self.execution_devices, compile_options=options
                )
            if pid[0] == "device":  # the device it was compiled for: `device` now
                return device
            return super().persistent_load(pid)

    unloaded, args_info, no_kwargs = Unpickler(
        io.BytesIO(entry["executable"]), device.client, [device]
    ).load()
    return jax.stages.Compiled(
        unloaded.load(), [], entry["in_tree"].unflatten(args_info), entry["out_tree"],
        no_kwargs=no_kwargs,
    )  # fmt: skip


def load_executable(folder: Path | None, name: str | None, devices):
    """(jax.stages.Compiled, result tree, the devices it runs on) of executable `name`, whose
    devices are among `devices`, or None (absent, unreadable, stale)."""
    if folder is None or name is None:
        return None
    try:
        with open(folder / f"{name}.exe", "rb") as f:
            entry = pickle.loads(zlib.decompress(f.read()))
        if entry.get("format") != FORMAT:
            return None
        by_id = {d.id: d for d in devices}
        used = tuple(by_id[i] for i in entry["devices"])
        return _loaded(entry, used), entry["result_tree"], used
    except Exception:  # a missing, partial or stale entry is a miss, never an error
        return None


def _entry(compiled, devices, result_tree) -> dict | None:
    """The executable entry of `compiled` (for `devices`), or None if it cannot be serialized
    (a host callback; one that JAX read from its own cache, see the module doc)."""
    from jax.experimental import serialize_executable

    try:
        executable, in_tree, out_tree = serialize_executable.serialize(compiled)
    except (ValueError, NotImplementedError):
        return None
    return {
        "format": FORMAT,
        "executable": executable,
        "in_tree": in_tree,
        "out_tree": out_tree,
        "result_tree": result_tree,
        "devices": [d.id for d in devices],
        "compiled_for": [d.id for d in devices],
        # its LAPACK custom calls (their targets are named in the executable's HLO)
        "lapack": b"lapack_" in executable,
    }


def _keep(folder: Path, name: str, entry: dict) -> None:
    data = zlib.compress(pickle.dumps(entry, protocol=pickle.HIGHEST_PROTOCOL), 1)
    _write(folder / f"{name}.exe", data)


def compile_kept(lowered, folder: Path | None, name: str | None, devices, result_tree=None):
    """``lowered.compile()``, its executable kept as ``folder/name.exe`` for `devices` (with
    `result_tree`, the caller's structure of the results) when this process compiled it: then
    JAX's cache is not written (see the module doc). The executable is serialized and written
    in the background (`in_background`: 0.2-0.5 s for the time-optimal solver), while it runs.
    Without a folder: a plain compile."""
    if folder is None or name is None:
        return lowered.compile()
    compiled, fresh = _compile_fresh(lowered, folder, name)
    in_background(_kept_entry, compiled, fresh, devices, result_tree, folder, name, yielding=True)
    return compiled


def _compile_fresh(lowered, folder: Path | None, name: str | None):
    """(``lowered.compile()``, whether this process compiled it: not read from JAX's cache,
    which is not written meanwhile when the executable is to be kept)."""
    before = getattr(_jax_hits, "n", 0)
    if folder is None or name is None:
        compiled = lowered.compile()
    else:
        with _not_in_jax_cache():
            compiled = lowered.compile()
    return compiled, getattr(_jax_hits, "n", 0) == before


def _kept_entry(compiled, fresh: bool, devices, result_tree, folder: Path | None, name):
    """The executable entry of `compiled`, kept as ``folder/name.exe`` where there is a folder;
    None where JAX's cache had it (not `fresh`) or it cannot be serialized."""
    if not fresh:  # read from JAX's cache: not serializable
        return None
    entry = _entry(compiled, devices, result_tree)
    if entry is not None and folder is not None and name is not None:
        _keep(folder, name, entry)
    return entry


def compile_relocated(lowered, folder: Path | None, names, devices, compile_for, result_tree=None):
    """The executables of one one-device program for each of `devices`: compiled for the
    first (`compile_kept`) and loaded on the others instead of compiled again (`_relocated`:
    the same code, so the same results bit for bit), each kept as ``folder/names[i].exe``.

    Returns (the first one, a `Future` of each other one). The first is serialized and the
    others load in the background, one thread each (XLA serializes and deserializes outside
    the GIL), so that the first device can start meanwhile: a relocation took 0.6 s of a 7 s
    first solve. Where an executable cannot be relocated (JAX's cache had it, a host callback,
    a jax whose private loader moved), `compile_for(i)` compiles the program for
    ``devices[i]`` in that thread instead."""
    if len(devices) == 1:
        return compile_kept(lowered, folder, names[0], devices, result_tree), []
    first, fresh = _compile_fresh(lowered, folder, names[0])
    entry = in_background(
        _kept_entry, first, fresh, devices[:1], result_tree, folder, names[0], yielding=True
    )

    def load(i: int):
        kept = entry.result()
        if kept is not None:
            try:
                moved = _relocated(kept, devices[i])
            except Exception:  # a jax whose private API moved: compile for the device instead
                moved = None
            if moved is not None:
                if folder is not None and names[i] is not None:
                    _keep(folder, names[i], {**kept, "devices": [devices[i].id]})
                return moved
        return compile_for(i)

    return first, [in_background(load, i, yielding=True) for i in range(1, len(devices))]


def in_background(fn, *args, yielding: bool = False) -> Future:
    """A `Future` of ``fn(*args)``, run in a thread of its own: not a pool's, whose idle
    threads would outlive the work and keep `sweeps.cli.run` from its quick exit.

    yielding: the thread runs at the lowest CPU priority (Linux: a thread's own nice value),
    for work that may wait while the cores compute (keeping an executable, loading it on
    another device, which meanwhile hands its share to the first device)."""
    future: Future = Future()

    def work():
        if yielding:
            _lowest_priority()
        if future.set_running_or_notify_cancel():
            try:
                future.set_result(fn(*args))
            except BaseException as error:  # handed to whoever waits for the result
                future.set_exception(error)

    thread = threading.Thread(target=work, name=f"reachset-{fn.__name__}")
    _loading.append(thread)
    thread.start()
    return future


def _lowest_priority() -> None:
    """This thread at nice 19, where the OS allows it (on Linux a thread id is a process id for
    `setpriority`); elsewhere, or if refused, as it was."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
    except (AttributeError, OSError):
        pass


_loading: list[threading.Thread] = []  # the threads of `in_background` not yet joined


def wait_for_loads() -> None:
    """Wait until every executable loading in the background (`in_background`) is ready and
    kept, and its thread is gone, and export the programs left for later (`export_later`):
    before timing the runs that follow a first call, and before a process exits. Errors
    surface where a result is used."""
    while _loading:
        _loading.pop().join()
    _export_deferred()


atexit.register(_export_deferred)  # a script that never waits still keeps its programs


def program(fn, flat, structs, parts, folder: Path | None) -> tuple[Program | None, bool]:
    """(program, cache hit) of `flat` (fn vmapped) for `structs`: from `folder` if it holds it,
    else exported (and saved there). (None, False) when fn cannot be exported."""
    name = key(fn, *parts) if folder is not None else None
    if name is not None:
        found = load(folder, name)
        if found is not None:
            return found, True
    try:
        made = export(flat, structs)
    except Exception:  # e.g. a host callback: not serializable; the caller traces it itself
        return None, False
    if name is not None:
        save(folder, name, made)
    return made, False


def _canonical(x):
    """An argument leaf as an array of JAX's dtype for it (a Python float: float64 under x64)."""
    if isinstance(x, jax.Array):
        return x
    a = np.asarray(x)
    return a.astype(jax.dtypes.canonicalize_dtype(a.dtype), copy=False)


@functools.cache
def _compiled(fun, tree, specs: tuple, static: tuple):
    """`fun` for dynamic arguments of structure `tree` (a dict by parameter name) and leaf
    (shape, dtype) `specs`, with the static arguments `static`: a function of the leaves
    returning fun's output."""
    from reachset import _cache

    keywords = dict(static)

    def flat(*leaves):
        return fun(**jax.tree_util.tree_unflatten(tree, leaves), **keywords)

    folder = _cache.programs_folder()
    parts = (str(tree), specs, static)
    devices = tuple(jax.local_devices())
    exe = executable_name(key(fun, *parts) if folder is not None else None, devices)
    found = load_executable(folder, exe, devices)
    if found is not None:  # the executable itself: no tracing, no lowering
        compiled, out_tree, used = found
        return _caller(compiled, out_tree, used)
    structs = [jax.ShapeDtypeStruct(shape, np.dtype(dt)) for shape, dt in specs]
    made, _ = program(fun, flat, structs, parts, folder)
    if made is None:  # not exportable: traced here, as jax.jit does
        return jax.jit(flat)
    call, out_tree = made.exported.call, made.out_tree
    used = devices[: made.exported.nr_devices]
    if len(used) == 1:
        run = jax.jit(lambda *leaves: call(*leaves))
    else:  # a shard_map inside: the arguments whole on each of its devices
        run = jax.jit(lambda *leaves: call(*leaves), in_shardings=_whole(used))
    compiled = compile_kept(run.lower(*structs), folder, exe, used, out_tree)
    return _caller(compiled, out_tree, used)


def _whole(devices) -> jax.sharding.NamedSharding:
    """Arrays replicated, whole, on each of `devices`."""
    mesh = jax.sharding.Mesh(np.array(devices), ("devices",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())


def _caller(compiled, out_tree, devices):
    """The function of the leaves that runs `compiled` (on its `devices`) and returns the
    results in `out_tree`'s structure."""
    if len(devices) == 1:
        return lambda *leaves: jax.tree_util.tree_unflatten(out_tree, compiled(*leaves))
    whole = _whole(devices)

    def placed(*leaves):
        return jax.tree_util.tree_unflatten(out_tree, compiled(*jax.device_put(leaves, whole)))

    return placed


def jit(fun=None, *, static_argnames: tuple[str, ...] = ()):
    """`jax.jit(fun, static_argnames=...)` whose traced program is kept on disk (module doc):
    a second process loads the exported program instead of tracing `fun`, and JAX's
    persistent cache then gives the executable. One program per static values (given by
    position or keyword, defaults included) and per shapes and dtypes of the other
    arguments (a default such as a tolerance is traced like any argument). Called inside
    another trace (an argument is a tracer), `fun` is traced inline there, as a nested
    `jax.jit` would be. Usable as ``@jit`` or ``jit(fn, static_argnames=(...))``."""
    if fun is None:
        return functools.partial(jit, static_argnames=static_argnames)
    names = tuple(static_argnames)
    signature = inspect.signature(fun)

    @functools.wraps(fun)
    def call(*args, **kwargs):
        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        arguments = dict(bound.arguments)
        static = tuple((name, arguments.pop(name)) for name in names)
        leaves, tree = jax.tree_util.tree_flatten(arguments)
        if any(isinstance(x, jax.core.Tracer) for x in leaves):
            return fun(*args, **kwargs)
        leaves = [_canonical(x) for x in leaves]
        specs = tuple((tuple(x.shape), np.dtype(x.dtype).str) for x in leaves)
        return _compiled(fun, tree, specs, static)(*leaves)

    return call
