"""The `reachset` console script. User errors exit 2 with one line on stderr, no traceback."""

import sys

from sweeps.engine import xla_env  # (before jax)

xla_env.use_all_cores()

import click

from sweeps.cli.bench import bench
from sweeps.cli.brake import brake
from sweeps.cli.info import info
from sweeps.cli.map import map_command
from sweeps.cli.sets import sets
from sweeps.cli.solve import solve
from sweeps.cli.sweep import sweep


# in the order `--help` lists them
COMMANDS = [info, map_command, sets, solve, brake, sweep, bench]


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="reachset")
def cli():
    """Reachable and brakable sets, design regions and time-optimal control of visco-elastic
    joints (Mansfeld & Haddadin, IROS 2014)."""


for command in COMMANDS:
    cli.add_command(command)


def main(argv=None) -> int:
    import shlex

    from sweeps.engine import output
    args = sys.argv[1:] if argv is None else list(argv)
    output.COMMAND_LINE = shlex.join(["reachset", *args])
    try:
        cli.main(args=args, prog_name="reachset", standalone_mode=False)
    except click.exceptions.Exit as done:
        return done.exit_code
    except click.Abort:
        click.echo("reachset: interrupted", err=True)
        return 130
    except click.ClickException as err:  # bad user input: one line, exit 2
        msg = " ".join(err.format_message().split())
        click.echo(f"reachset: error: {msg}", err=True)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
