"""`reachset sweep CONFIG.toml`: a resumable parameter study in a chunked store (docs/sweeps.md).

The engine is `sweeps.engine.runner` (study protocol, guarantees) and `sweeps.engine.store`
(the Zarr layout). This module only parses the command line and checks, before any compute and
before any process waits for its peers, the config, the output name and the distributed flags.
"""

import click

from sweeps.cli.options import distributed_options
from sweeps.cli.validate import check_output_path
from sweeps.engine import config as sweep_config
from sweeps.engine import distributed, runner
from sweeps.engine.runner import run_sweep  # noqa: F401  (the engine's entry point, re-exported)
from sweeps.engine.store import Store

EXIT_FAILURES = 3  # the study's `failures` found something (as `reachset brake` on divergence)


def check_sweep_output(plan: runner.Plan, option: str) -> None:
    """The output name fits its format and can be written (click.BadParameter otherwise)."""
    path = plan.out
    if plan.fmt == "netcdf":
        check_output_path(path, (".nc",), "a NetCDF sweep output", option)
        return
    if path.is_dir():
        if not Store(path).exists():
            raise click.BadParameter(
                f"{str(path)!r} is a folder that holds no Zarr store; give "
                "a new name or a sweep store",
                param_hint=option,
            )
        return
    if path.exists() or path.is_symlink():
        raise click.BadParameter(
            f"{str(path)!r} is a file; a Zarr store is a folder", param_hint=option
        )
    check_output_path(path, (".zarr",), "a Zarr sweep store", option)


def _plan(config, out, fmt) -> runner.Plan:
    try:
        plan = runner.prepare(config, out, fmt)
    except sweep_config.ConfigError as err:
        raise click.UsageError(str(err)) from None
    except runner.SweepError as err:
        raise click.UsageError(str(err)) from None
    check_sweep_output(plan, "--out" if out is not None else "sweep.out")
    return plan


@click.command("sweep")
@click.argument("config", type=click.Path(dir_okay=False), metavar="CONFIG.toml")
@click.option(
    "--out",
    metavar="F.zarr|F.nc",
    help="Output [default: sweep.out of the config]: a Zarr store F.zarr (written "
    "block by block in place) or a NetCDF file F.nc (small sweeps).",
)
@click.option(
    "--format",
    "fmt",
    type=click.Choice(list(runner.FORMATS)),
    default=None,
    help="Output format [default: sweep.format of the config, else from the suffix "
    "of the output name].",
)
@click.option(
    "--resume",
    is_flag=True,
    help="Continue an interrupted run of the same config "
    "(blocks that fail their checksum are redone).",
)
@click.option(
    "--progress/--no-progress",
    default=None,
    help="Progress on stderr [default: for sweeps longer than 2 s, a bar on a terminal and "
    "a log line every 10 s otherwise; --progress: the bar with rate and ETA on any stream; "
    "--no-progress: none].",
)
@distributed_options(writer="process 0 holds the output's lock and finishes the store")
def sweep(config, out, fmt, resume, progress, coordinator, num_processes, process_id, init_timeout):
    """Run the parameter study in CONFIG.toml (chunked, resumable, multi-device/-process)."""
    distributed.check(coordinator, num_processes, process_id)
    plan = _plan(config, out, fmt)  # every config and path error before any compute or wait
    distributed.initialize(coordinator, num_processes, process_id, init_timeout)
    try:
        from sweeps.cli.progress import sweep_reporter

        report = run_sweep(
            config, str(plan.out), resume, progress, plan.fmt, reporter=sweep_reporter
        )
        click.echo(report)
    except (runner.SweepError, sweep_config.ConfigError) as err:
        raise click.UsageError(str(err)) from None
    import jax

    problem = runner.failures(plan) if jax.process_index() == 0 else None
    if problem:  # the output is written; the exit status says that its results need a look
        click.echo(f"reachset: error: {problem}", err=True)
        raise SystemExit(EXIT_FAILURES)  # (sweeps.cli.main drops the code of click's Exit)
