"""`reachset sweep CONFIG.toml`: a resumable, chunked parameter study (issue 7).

See `sweeps.engine.runner` for the study protocol and the guarantees, `sweeps.engine.store` for
the files, and the README section "Parameter studies" for the config reference.
"""

from pathlib import Path

import click
import jax
from jax.experimental import multihost_utils
from tqdm import tqdm

from sweeps.engine import labeller
from sweeps.engine import output
from sweeps.engine import config as sweep_config
from sweeps.engine import runner as sweep_engine
from sweeps.engine import store as sweep_store
from sweeps.cli.map import _check_distributed


def _barrier(name: str) -> None:
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


def _prepare(config: str, out: str | None):
    text, doc = sweep_config.read(config)
    table = sweep_config.sweep_table(doc, tuple(sweep_engine.STUDIES))
    study = sweep_engine.load_study(table.kind)
    spec = study.parse(doc)
    out = out or table.out
    if out is None:
        raise sweep_config.ConfigError("sweep.out", "missing: give it in the config or --out")
    out_path = Path(out)
    if not out_path.resolve().parent.is_dir():
        raise click.UsageError(f"--out {out!r}: its directory does not exist")
    chunk = table.chunk_size or study.chunk_size(spec)
    layout = sweep_store.Layout(out_path, study.size(spec), chunk, sweep_config.config_hash(doc))
    return text, doc, table, study, spec, layout


def _check_manifest(layout: sweep_store.Layout, resume: bool) -> None:
    manifest = sweep_store.read_manifest(layout)
    if manifest is None:
        return
    if manifest.get("config_hash") != layout.config_hash:
        raise click.UsageError(f"{layout.folder} holds chunks of a different config (hash "
                               f"{manifest.get('config_hash')}, this config {layout.config_hash}); "
                               "use another --out or delete that folder")
    if not resume:
        raise click.UsageError(f"{layout.folder} holds an unfinished run of this config; pass "
                               "--resume to continue it")


def _compute_chunks(study, spec, layout, variables, progress) -> int:
    """This process's missing chunks (k = process index mod process count); returns how many."""
    mine = range(jax.process_index(), layout.n_chunks, jax.process_count())
    todo = [k for k in mine if not sweep_store.is_done(layout, k)]
    sizes = [layout.bounds(k)[1] - layout.bounds(k)[0] for k in mine]
    total, left = sum(sizes), sum(layout.bounds(k)[1] - layout.bounds(k)[0] for k in todo)
    disable = (None if progress is None else not progress) if jax.process_index() == 0 else True
    extra = {name: dims for name, (dims, _) in variables.items()}
    with tqdm(total=total, initial=total - left, unit="pt", unit_scale=True, desc="sweep",
              disable=disable, dynamic_ncols=True) as bar:
        for k in todo:
            lo, hi = layout.bounds(k)
            sweep_store.write_chunk(layout, k, study.compute(spec, lo, hi), extra)
            bar.update(hi - lo)
    return len(todo)


def run_sweep(config: str, out: str | None = None, resume: bool = False,
              progress: bool | None = None) -> str:
    """Run (or continue) the sweep of `config`; returns a one-line summary (process 0 merges)."""
    text, doc, table, study, spec, layout = _prepare(config, out)
    if sweep_store.finished(layout):
        return f"{layout.out} is complete for this config ({layout.n_points} points): nothing to do"
    _check_manifest(layout, resume)  # on every process, so that all of them stop alike
    _barrier("sweep-checked")
    if jax.process_index() == 0:
        sweep_store.remove_stale_temporaries(layout)
        sweep_store.write_manifest(layout, table.kind, text)
    _barrier("sweep-manifest")
    variables = getattr(study, "variables", lambda s: {})(spec)
    study_block = getattr(study, "block_size", lambda s: sweep_engine.DEFAULT_BLOCK_PER_DEVICE)
    sweep_engine.set_block_per_device(
        sweep_engine.block_per_device_for(layout.n_points, study_block(spec)))
    try:
        computed = _compute_chunks(study, spec, layout, variables, progress)
    finally:
        sweep_engine.set_block_per_device(None)
    _barrier("sweep-chunks")
    if jax.process_index() != 0:
        return f"process {jax.process_index()}: computed {computed} chunks"
    ds = sweep_store.merge(layout, tuple(study.dims(spec)), study.coords(spec), variables)
    ds.attrs = {"config": text, "config_hash": layout.config_hash, "study": table.kind,
                "seed": table.seed, "n_points": layout.n_points, "chunk_size": layout.chunk_size,
                **getattr(study, "attrs", lambda s: {})(spec)}
    output.write_netcdf(ds, layout.out, doc)
    return (f"wrote {layout.out} ({layout.n_points} points in {layout.n_chunks} chunks, "
            f"{computed} computed now, {jax.process_count()} process(es) x "
            f"{jax.local_device_count()} device(s))")


@click.command("sweep")
@click.argument("config", type=click.Path(dir_okay=False), metavar="CONFIG.toml")
@click.option("--out", type=click.Path(dir_okay=False), metavar="FILE.nc",
              help="Merged NetCDF output [default: sweep.out of the config]; chunks go to "
                   "FILE.nc.chunks/.")
@click.option("--resume", is_flag=True, help="Continue an interrupted run of the same config.")
@click.option("--progress/--no-progress", default=None,
              help="Progress bar with rate and ETA [default: when stderr is a terminal].")
@click.option("--coordinator", envvar="REACHSET_COORDINATOR", metavar="HOST:PORT",
              help="Multi-process run: address of process 0 (env REACHSET_COORDINATOR).")
@click.option("--num-processes", envvar="REACHSET_NUM_PROCESSES", type=click.IntRange(min=1),
              default=1, show_default=True, help="Processes in the run.")
@click.option("--process-id", envvar="REACHSET_PROCESS_ID", type=click.IntRange(min=0),
              default=0, show_default=True, help="This process, 0 to N-1; process 0 merges.")
def sweep(config, out, resume, progress, coordinator, num_processes, process_id):
    """Run the parameter study in CONFIG.toml (chunked, resumable, multi-device/-process)."""
    _check_distributed(coordinator, num_processes, process_id)
    try:
        _prepare(config, out)  # every config error before any process waits for its peers
    except sweep_config.ConfigError as err:
        raise click.UsageError(str(err)) from None
    try:
        labeller.init_distributed(coordinator, num_processes, process_id)
    except (RuntimeError, ValueError) as err:
        raise click.ClickException(f"--coordinator {coordinator}: could not start process "
                                   f"{process_id} of {num_processes}: {err}") from None
    click.echo(run_sweep(config, out, resume, progress))

