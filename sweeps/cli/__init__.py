"""The `reachset` console script (docs/cli.md). User errors exit 2 with one line on stderr and
no traceback; nothing is written then.

Each subcommand lives in its own module and is imported only when it runs (or when `--help`
lists them), so `reachset info` does not load MJX and a subcommand's imports cannot break
another one.
"""

import errno
import sys

from sweeps.engine import xla_env  # (before jax)

xla_env.use_all_cores()

import click  # noqa: E402

# name -> (module, attribute), in the order `--help` lists them
COMMANDS = {
    "info": ("sweeps.cli.info", "info"),
    "map": ("sweeps.cli.map", "map_command"),
    "sets": ("sweeps.cli.sets", "sets"),
    "solve": ("sweeps.cli.solve", "solve"),
    "brake": ("sweeps.cli.brake", "brake"),
    "sweep": ("sweeps.cli.sweep", "sweep"),
    "design": ("sweeps.cli.design", "design"),
    "bench": ("sweeps.cli.bench", "bench"),
    "plot": ("sweeps.cli.plot", "plot"),
    "table": ("sweeps.cli.table", "table"),
    "explore": ("sweeps.cli.explore", "explore"),
}

# OSErrors a user causes on output or input (full disk, permissions, a path that vanished):
# one line and exit 2. Any other OSError is a bug and keeps its traceback.
USER_OS_ERRORS = {
    errno.ENOSPC,
    errno.EDQUOT,
    errno.EACCES,
    errno.EPERM,
    errno.EROFS,
    errno.ENOENT,
    errno.ENOTDIR,
    errno.EISDIR,
    errno.EEXIST,
    errno.ENAMETOOLONG,
    errno.EFBIG,
    errno.EMFILE,
    errno.ENFILE,
    errno.ELOOP,
    errno.EIO,
}


class LazyGroup(click.Group):
    """A group whose subcommands are imported on first use (commands added with
    `add_command` take precedence)."""

    def list_commands(self, ctx):
        return list(COMMANDS) + [c for c in self.commands if c not in COMMANDS]

    def get_command(self, ctx, name):
        if name in self.commands:
            return self.commands[name]
        if name not in COMMANDS:
            return None
        from importlib import import_module

        module, attr = COMMANDS[name]
        return getattr(import_module(module), attr)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="reachset")
@click.option(
    "--no-cache",
    is_flag=True,
    help="Do not read or write the compilation cache (REACHSET_CACHE_DIR, default the user "
    "cache folder; REACHSET_CACHE=0 does the same). Results do not depend on it.",
)
def cli(no_cache):
    """Reachable and brakable sets, design regions and time-optimal control of visco-elastic
    joints (Mansfeld & Haddadin, IROS 2014)."""
    from reachset import _cache

    try:
        _cache.wanted()
    except ValueError as err:
        raise click.UsageError(str(err)) from None
    if no_cache:
        _cache.disable()


def _error(message: str) -> int:
    from sweeps.cli.validate import one_line

    click.echo(f"reachset: error: {one_line(message)}", err=True)
    return 2


def main(argv=None) -> int:
    """Run the console script on `argv` (default sys.argv[1:]); returns the exit status."""
    import shlex

    from sweeps.engine import output

    args = sys.argv[1:] if argv is None else list(argv)
    output.COMMAND_LINE = shlex.join(["reachset", *args])
    try:
        cli.main(args=args, prog_name="reachset", standalone_mode=False)
    except click.exceptions.Exit as done:
        return done.exit_code
    except SystemExit as done:  # click exits 1 itself when stdout is a closed pipe
        return done.code if isinstance(done.code, int) else 1
    except click.Abort:
        click.echo("reachset: interrupted", err=True)
        return 130
    except click.ClickException as err:  # bad user input: one line, exit 2
        return _error(err.format_message())
    except BrokenPipeError:  # `reachset solve ... | head`: the reader left; not an error
        _silence_stdout()
        return 141
    except OSError as err:
        if err.errno not in USER_OS_ERRORS:
            raise
        where = f"{err.filename}: " if err.filename else ""
        return _error(f"{where}{err.strerror or err}")
    except MemoryError:
        return _error(
            "out of memory; make the problem smaller or set REACHSET_MEMORY_LIMIT (see docs/cli.md)"
        )
    return 0


def _silence_stdout() -> None:
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def run() -> None:
    """The process entry point (the `reachset` script, ``python -m sweeps``): `main`, then exit
    without tearing the interpreter down.

    After a command, Python's finalization frees every module and object one by one: 0.4-0.5 s
    of a second `reachset sets` on this machine (xarray, pandas, dask, matplotlib and the loaded
    XLA executables), a tenth of the call. So, as Instagram's servers do (`atexit` then
    `os._exit`), this runs the atexit handlers (logging's flush, jax.distributed's shutdown),
    flushes stdout and stderr and ends the process. Every file the commands write is closed
    (and renamed into place) before they return. Where a non-daemon thread still runs, or this
    Python lacks `atexit._run_exitfuncs`, it exits the normal way. `main` itself (used by the
    tests, in process) never exits."""
    import atexit
    import os
    import threading

    code = main()
    loading = sys.modules.get("reachset._programs")
    if loading is not None:  # executables still loading in the background: kept for the next run
        loading.wait_for_loads()
    run_exitfuncs = getattr(atexit, "_run_exitfuncs", None)  # CPython's own exit sequence
    others = [t for t in threading.enumerate() if t is not threading.main_thread()]
    if run_exitfuncs is None or any(not t.daemon for t in others):
        sys.exit(code)
    run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing left to say
            pass
    os._exit(code)


if __name__ == "__main__":
    run()
