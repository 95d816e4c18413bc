"""Every subcommand of the `reachset` script, in the order `--help` lists them."""

from sweeps.info import info

COMMANDS = [info]
