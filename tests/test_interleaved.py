"""The interleaved A/B driver (`python -m sweeps.benchmarks.interleaved`): it times two trees in
turns and reports a ratio per round; a missing tree is refused before any process starts. No
timing is checked (standards: a timing never goes in a pass/fail test)."""

import os
import re
import subprocess
import sys
from pathlib import Path

from tests.tiers import slow

ROOT = Path(__file__).resolve().parents[1]


def _run(*args, timeout=600):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-m", "sweeps.benchmarks.interleaved", *args],
        env=env, capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip


def test_a_missing_tree_is_refused(tmp_path):
    done = _run(str(ROOT), str(tmp_path / "absent"), timeout=60)
    assert done.returncode == 2 and "NEW" in done.stderr and "does not exist" in done.stderr


@slow  # two processes, each compiling the solver
def test_two_trees_give_a_ratio_per_round():
    done = _run(str(ROOT), str(ROOT), "--rounds", "2")
    assert done.returncode == 0, done.stderr[-3000:]
    line = re.search(r"new / old per round: median ([\d.]+), range ([\d.]+)-([\d.]+)", done.stdout)
    assert line, done.stdout
    median, lo, hi = map(float, line.groups())
    assert 0.0 < lo <= median <= hi
    assert done.stdout.count("median") == 3 and "(2 rounds)" in done.stdout
