"""The resumable sweep engine behind `reachset sweep`, and the study protocol (docs/sweeps.md).

A sweep is a flat index space of `size(spec)` points over the study's dims, cut into blocks
that are regions of the final arrays (`sweeps.engine.store.Grid`). Each block is computed by the
study and written in place into the store (Zarr, `sweeps.engine.store.Store`) with its SHA-256
digest. A killed run (even SIGKILL) loses at most the blocks in flight; `--resume` recomputes
the blocks whose digest is missing or does not match their data (a changed or damaged block is
named on stderr), and because every point's result depends on that point and the study's fixed
block size alone (`sweeps.engine.batching`), the result equals an uninterrupted run bit for bit,
for any chunk size, device count or process count.

Guards (`run_sweep`): the output's lock (`OUT.lock`, `sweeps.engine.output.output_lock`; held by
process 0, its peers are allowed); the config hash and the package version in the store's
attributes (a different config is refused, whatever else is left beside the output; a resume
across versions is refused); every block verified against its digest at the end.

Study protocol
--------------
`sweeps.studies.load(kind)` returns a study object (the engine does not know the registry):

* ``parse(doc: dict) -> spec``: the whole parsed TOML document. `[sweep]` has already been
  checked by the engine (``doc["sweep"]["seed"]``, default `config.DEFAULT_SEED`); every other
  top-level table is the study's, checked with the schema tools of `sweeps.engine.config`
  (`StrictModel`, `validate`) or its older helpers; errors are ``ConfigError(dotted_key, msg)``.
* ``size(spec) -> int``, ``dims(spec) -> tuple[str, ...]`` (C order; sizes multiply to size),
  ``coords(spec) -> dict`` (name -> (dims, values); every point dim but at most one has a 1-D
  coordinate giving its size).
* ``compute(spec, lo, hi) -> dict[str, np.ndarray]``: results at flat points lo..hi-1, each of
  shape (hi - lo, *extra), deterministic per point and independent of lo/hi. Same dtypes for
  every block; NetCDF outputs need NetCDF-3 dtypes (int8, int16, int32, float32, float64).
  Batched jax work goes through `sweeps.engine.batching.evaluate` with the study's own fixed
  block (`batching.fixed_block(size(spec), block_size(spec))`), so a block's points never depend
  on how the sweep was chunked.
* ``chunk_size(spec) -> int``: the default points per block (at most).
* optional ``block_size(spec) -> int``: points per device and launch (the study's own choice;
  the engine never sets it).
* optional ``variables(spec) -> dict``: name -> (extra_dims tuple, attrs dict).
* optional ``attrs(spec) -> dict``: extra dataset attributes.
* optional ``summary(spec, ds) -> str``: lines appended to the closing message of a run that
  finished the output (`ds`: the finished output, lazily opened), e.g. runs per status.
* optional ``failures(spec, ds) -> str | None``: one line when the finished results hold
  something the user must not miss (e.g. diverged runs); the CLI prints it and exits 3 (the
  output stays written).

Multi-process (`jax.distributed`): process i computes blocks i, i + P, i + 2P, ...; process 0
creates the store, holds the lock, and after a barrier verifies and finishes the store.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

import reachset
from sweeps.engine import config as sweep_config
from sweeps.engine import output
from sweeps.engine.store import Grid, Store, dim_sizes, netcdf_digests

FORMATS = {"zarr": ".zarr", "netcdf": ".nc"}


class SweepError(Exception):
    """A sweep that must not run (the CLI prints one line and exits 2)."""


# --- planning ---------------------------------------------------------------------------------


def output_format(out: str, fmt: str | None, key: str = "--out") -> str:
    """The format: `fmt` if given (the suffix must fit), else from the suffix of `out`."""
    suffix = Path(out).suffix.lower()
    if fmt is None:
        for name, ext in FORMATS.items():
            if suffix == ext:
                return name
        raise SweepError(f"{key} {out!r}: must end in .zarr (a Zarr store) or .nc (NetCDF)")
    if suffix != FORMATS[fmt]:
        raise SweepError(f"{key} {out!r}: format {fmt} needs a name ending in {FORMATS[fmt]}")
    return fmt


class Plan(NamedTuple):
    text: str
    doc: dict
    table: sweep_config.SweepTable
    study: object
    spec: object
    out: Path
    fmt: str
    grid: Grid
    config_hash: str

    @property
    def store(self) -> Store:
        """Where the blocks go: the output itself (zarr) or the working store (netcdf)."""
        return Store(self.out if self.fmt == "zarr" else working_store(self.out))


def working_store(out: Path) -> Path:
    return out.with_name(out.name + ".partial.zarr")


def prepare(config, out: str | None = None, fmt: str | None = None) -> Plan:
    """Read and check everything (config, output name and format) before any compute."""
    from sweeps import studies

    text, doc = sweep_config.read(config)
    table = sweep_config.sweep_table(doc, tuple(studies.STUDIES))
    study = studies.load(table.kind)
    spec = study.parse(doc)
    key = "sweep.out" if out is None else "--out"
    out = out or table.out
    if out is None:
        raise sweep_config.ConfigError("sweep.out", "missing: give it in the config or --out")
    fmt = output_format(out, fmt or table.format, key)
    n = study.size(spec)
    dims = tuple(study.dims(spec))
    grid = Grid(
        dims, dim_sizes(dims, study.coords(spec), n), table.chunk_size or study.chunk_size(spec)
    )
    return Plan(text, doc, table, study, spec, Path(out), fmt, grid, sweep_config.config_hash(doc))


# --- the guards -------------------------------------------------------------------------------


def _refuse_version(path: Path, attrs: dict) -> None:
    version = attrs.get("reachset_version")
    if version != reachset.__version__:
        raise SweepError(
            f"{path} was written by reachset {version}, this is "
            f"{reachset.__version__}: a resume would mix results of two versions; "
            "use another --out or delete it"
        )


def _refuse_other(path: Path, attrs: dict | None, plan: Plan, what: str) -> None:
    if attrs is None or "config_hash" not in attrs:
        raise SweepError(
            f"{path} exists and is not a {what} of reachset sweep; use another --out or delete it"
        )
    if attrs["config_hash"] != plan.config_hash:
        raise SweepError(
            f"{path} holds a sweep of a different config (hash "
            f"{attrs['config_hash']}, this config {plan.config_hash}); use another "
            "--out or delete it"
        )


def _netcdf_attrs(path: Path) -> dict | None:
    import xarray as xr

    try:
        with xr.open_dataset(path, engine=output.NETCDF_ENGINE) as ds:
            return dict(ds.attrs)
    except Exception:  # noqa: BLE001  (not a NetCDF file we can read)
        return None


def _netcdf_bad_blocks(plan: Plan, attrs: dict) -> list[int] | None:
    """Blocks of a finished NetCDF output whose data no longer hash to its digests."""
    try:
        recorded = json.loads(attrs["block_sha256"])
        names = json.loads(attrs["block_variables"])
    except (KeyError, TypeError, ValueError):
        return None
    got = netcdf_digests(plan.out, plan.grid, names)
    if got is None or len(recorded) != plan.grid.n_blocks:
        return None
    return [k for k in range(plan.grid.n_blocks) if got[k].hex() != recorded[k]]


def inspect(plan: Plan, resume: bool) -> str:
    """What is left at the output: "new", "resume", "import" (a finished NetCDF output with
    bad blocks) or "done". Raises SweepError where the run must not go on. Read-only."""
    work = plan.store
    if plan.fmt == "netcdf" and plan.out.exists():
        attrs = _netcdf_attrs(plan.out) if plan.out.is_file() else None
        _refuse_other(plan.out, attrs, plan, "NetCDF output")
        bad = _netcdf_bad_blocks(plan, attrs)
        if bad is None:
            raise SweepError(f"{plan.out} has no readable block checksums; delete it to rerun")
        if not bad:
            return "done"
        if not resume:
            raise SweepError(
                f"{len(bad)} block(s) of {plan.out} fail their checksum (first: "
                f"block {bad[0]}); pass --resume to recompute them"
            )
        _refuse_version(plan.out, attrs)
        return "import"
    path = work.path
    if path.exists() or path.is_symlink():
        attrs = work.attrs() if path.is_dir() else None
        _refuse_other(path, attrs, plan, "store")
        if not work.created():
            return "new"  # its creation was killed before the first block: start again
        if attrs.get("complete") and plan.fmt == "zarr":
            bad = [k for k, s in work.verify().items() if s != "ok"]
            if not bad:
                return "done"
            if not resume:
                raise SweepError(
                    f"{len(bad)} block(s) of {path} fail their checksum (first: "
                    f"block {bad[0]}); pass --resume to recompute them"
                )
        elif not resume:
            raise SweepError(
                f"{path} holds an unfinished run of this config; pass --resume to continue it"
            )
        _refuse_version(path, attrs)
        return "resume"
    return "new"


# --- the run ----------------------------------------------------------------------------------


def _process() -> tuple[int, int]:
    import jax

    return jax.process_index(), jax.process_count()


def _barrier(name: str) -> None:
    import jax

    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def _agree(ok: bool) -> bool:
    """Process 0's `ok`, on every process."""
    import jax

    if jax.process_count() == 1:
        return ok
    from jax.experimental import multihost_utils

    return bool(multihost_utils.broadcast_one_to_all(np.int32(ok)))


def _warn(message: str) -> None:
    print(f"reachset: warning: {message}", file=sys.stderr, flush=True)


def _attrs(plan: Plan) -> dict:
    study_attrs = getattr(plan.study, "attrs", lambda s: {})(plan.spec)
    return {
        "config": plan.text,
        "config_hash": plan.config_hash,
        "study": plan.table.kind,
        "seed": plan.table.seed,
        "n_points": plan.grid.n_points,
        **study_attrs,
        **output.provenance(plan.doc),
    }


def _import_netcdf(plan: Plan, store: Store) -> None:
    """Seed the working store from a finished NetCDF output: blocks that still match their
    digests are copied, the others are left to compute."""
    import xarray as xr

    attrs = _netcdf_attrs(plan.out)
    recorded = json.loads(attrs["block_sha256"])
    names = json.loads(attrs["block_variables"])
    variables = getattr(plan.study, "variables", lambda s: {})(plan.spec)
    with xr.open_dataset(plan.out, engine=output.NETCDF_ENGINE, mask_and_scale=False) as ds:
        flat = {
            n: ds[n].values.reshape(plan.grid.n_points, *ds[n].shape[len(plan.grid.dims) :])
            for n in names
        }
    store.create(plan.grid, flat, plan.study.coords(plan.spec), variables, _attrs(plan))
    got = netcdf_digests(plan.out, plan.grid, names)
    for k in range(plan.grid.n_blocks):
        lo, hi, _ = plan.grid.block(k)
        if got[k].hex() == recorded[k]:
            store.write_block(k, {n: v[lo:hi] for n, v in flat.items()})
        else:
            _warn(
                f"block {k} (points {lo}..{hi - 1}) of {plan.out} fails its checksum; "
                "recomputing it"
            )


def run_sweep(
    config,
    out: str | None = None,
    resume: bool = False,
    progress: bool | None = None,
    fmt: str | None = None,
    after_block: Callable[[int], None] | None = None,
    reporter: Callable | None = None,
) -> str:
    """Run (or continue) the sweep of `config`; returns a one-line summary.

    `after_block(k)` is called after each block is stored (tests use it to stop a run at a
    chosen point). `reporter(total, initial, disable)` makes the progress display (a context
    manager with `update(n)`; the CLI's is `sweeps.cli.progress.Progress`: a bar on a
    terminal, log lines otherwise); default a tqdm bar. It is entered before the first block
    is computed. Raises SweepError, ConfigError or output.OutputBusy where it must not run.
    """
    plan = prepare(config, out, fmt)
    rank, n_proc = _process()
    with contextlib.ExitStack() as held:
        busy = None
        if rank == 0:
            try:
                held.enter_context(output.output_lock(plan.out))
            except output.OutputBusy as err:
                busy = err
        if not _agree(busy is None):
            raise busy or output.OutputBusy(f"process 0 could not lock {plan.out}")
        state = inspect(plan, resume)  # on every process: all stop alike
        store = plan.store
        if state == "done":
            if rank == 0 and plan.fmt == "netcdf" and store.path.exists():
                shutil.rmtree(store.path)  # left by a run killed after its final write
            if rank == 0 and plan.fmt == "zarr" and not store.consolidated():
                store.finish({})  # killed while finishing: its metadata are consolidated now
            return (
                f"{plan.out} is complete for this config ({plan.grid.n_points} points): "
                "nothing to do"
            )
        _barrier("sweep-inspected")
        if rank == 0:
            output.remove_stale_temporaries(plan.out)
            store.remove_partials()
            if state == "resume" and (store.attrs() or {}).get("complete"):
                store.reopen()  # a finished store with changed blocks: unfinished until redone
            if state == "import":
                _import_netcdf(plan, store)
        _barrier("sweep-prepared")
        return _run(plan, store, state == "new", rank, n_proc, progress, after_block, reporter)


def tqdm_bar(total: int, initial: int, disable: bool | None):
    """The default progress display of `run_sweep`: a tqdm bar (disable=None: on a terminal)."""
    from tqdm import tqdm

    return tqdm(
        total=total,
        initial=initial,
        unit="pt",
        unit_scale=True,
        desc="sweep",
        disable=disable,
        dynamic_ncols=True,
    )


def _run(plan, store, fresh, rank, n_proc, progress, after_block, reporter=None) -> str:
    grid, study, spec = plan.grid, plan.study, plan.spec
    variables = getattr(study, "variables", lambda s: {})(spec)
    mine = list(range(rank, grid.n_blocks, n_proc))
    if fresh:
        todo = mine
    else:
        status = store.verify(mine)
        for k, s in status.items():
            if s == "bad":
                lo, hi, _ = grid.block(k)
                _warn(
                    f"block {k} (points {lo}..{hi - 1}) of {store.path} fails its checksum; "
                    "recomputing it"
                )
        todo = [k for k in mine if status[k] != "ok"]
    size = lambda k: grid.block(k)[1] - grid.block(k)[0]  # noqa: E731
    total, left = sum(map(size, mine)), sum(map(size, todo))

    def compute(k):
        lo, hi, _ = grid.block(k)
        return study.compute(spec, lo, hi)

    disable = (None if progress is None else not progress) if rank == 0 else True
    with (reporter or tqdm_bar)(total, total - left, disable) as bar:  # before the first compile
        first = (todo[0], compute(todo[0])) if fresh and todo else None
        if fresh and rank == 0:
            store.create(grid, first[1], study.coords(spec), variables, _attrs(plan))
        _barrier("sweep-created")
        for k in todo:
            results = first[1] if first and first[0] == k else compute(k)
            store.write_block(k, results)
            bar.update(size(k))
            if after_block is not None:
                after_block(k)
    _barrier("sweep-blocks")
    if rank != 0:
        return f"process {rank}: computed {len(todo)} blocks"
    redone = 0
    for _ in range(2):  # every block verified at the end; one that fails is computed again
        bad = [k for k, s in store.verify().items() if s != "ok"]
        for k in bad:
            lo, hi, _ = grid.block(k)
            _warn(
                f"block {k} (points {lo}..{hi - 1}) of {store.path} fails its checksum at "
                "the end; recomputing it"
            )
            store.write_block(k, compute(k))
        redone += len(bad)
        if not bad:
            break
    else:
        raise RuntimeError(f"blocks of {store.path} fail their checksum right after writing")
    final = {**_attrs(plan), "format": plan.fmt}
    if plan.fmt == "zarr":
        store.finish(final)
    else:
        ds = store.to_dataset()
        digests = store.digests()
        ds.attrs = {
            k: (json.dumps(v) if isinstance(v, list) else v)
            for k, v in {**ds.attrs, **final}.items()
        }
        ds.attrs["block_sha256"] = json.dumps([bytes(d).hex() for d in digests])
        ds.attrs.pop("complete", None)
        output.write_netcdf(ds, plan.out, plan.doc, lock=False)
        shutil.rmtree(store.path)
    import jax

    message = (
        f"wrote {plan.out} ({grid.n_points} points in {grid.n_blocks} blocks, "
        f"{len(todo) + redone} computed now, {n_proc} process(es) x "
        f"{jax.local_device_count()} device(s))"
    )
    summary = getattr(study, "summary", None)
    if summary is not None:
        with open_output(plan) as ds:
            message += "\n" + summary(spec, ds)
    return message


@contextlib.contextmanager
def open_output(plan: Plan):
    """The finished output of `plan` as an xarray Dataset (Zarr: lazily, with dask)."""
    import xarray as xr

    if plan.fmt == "zarr":
        ds = Store(plan.out).open()
    else:
        ds = xr.open_dataset(plan.out, engine=output.NETCDF_ENGINE)
    try:
        yield ds
    finally:
        ds.close()


def failures(plan: Plan) -> str | None:
    """The study's `failures` line for the finished output of `plan` (None: nothing to say)."""
    check = getattr(plan.study, "failures", None)
    if check is None:
        return None
    with open_output(plan) as ds:
        return check(plan.spec, ds)
