from sweeps.cli import run

run()
