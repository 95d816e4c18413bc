"""Every subcommand of the `reachset` script, in the order `--help` lists them."""

from sweeps.bench_cmd import bench
from sweeps.brake_cmd import brake
from sweeps.info import info
from sweeps.map_cmd import map_command
from sweeps.sets_cmd import sets
from sweeps.solve_cmd import solve
from sweeps.sweep_cmd import sweep

COMMANDS = [info, map_command, sets, solve, brake, sweep, bench]
