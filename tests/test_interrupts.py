"""Ctrl-C that lands in a garbage-collector callback still stops the command
(`sweeps.engine.interrupts`): Python ignores an exception raised in a `gc.callbacks` function,
so a KeyboardInterrupt raised there was lost and an interrupted sweep ran on to exit 0."""

import gc
import os
import subprocess
import sys
from pathlib import Path

from sweeps.engine import interrupts

# In a process of its own, with Python's own SIGINT handler: a process started from a
# background job (`.ci/run &`) inherits SIGINT ignored, and Python then installs no handler,
# so the interrupt sent again was dropped (two clean-clone CI runs of 2026-12-25 failed so).
SWALLOWED = """
import gc, signal, sys, time
signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal
import jax  # its gc callback, `_xla_gc_callback`, as in every command
import sweeps.cli  # installs the hook (`interrupts.redeliver_swallowed_interrupts`)
def callback(phase, info):
    if phase == "start":
        gc.callbacks.remove(callback)
        raise KeyboardInterrupt  # as the SIGINT handler does when it runs in a callback
gc.callbacks.append(callback)
t0 = time.perf_counter()
try:
    gc.collect()  # the callback's KeyboardInterrupt is ignored here ...
    time.sleep(20.0)  # ... and delivered again 10 ms later, outside it
except KeyboardInterrupt:
    print(f"interrupted after {time.perf_counter() - t0:.3f} s")
    sys.exit(0)
sys.exit("not interrupted")
"""


def test_an_interrupt_swallowed_by_a_gc_callback_arrives_again():
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    done = subprocess.run(
        [sys.executable, "-c", SWALLOWED], env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.startswith("interrupted after"), done.stdout


def test_other_unraisable_exceptions_reach_the_previous_hook(monkeypatch):
    seen = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: seen.append(type(u.exc_value)))
    interrupts.redeliver_swallowed_interrupts()
    assert sys.unraisablehook.redelivers_interrupts
    interrupts.redeliver_swallowed_interrupts()  # idempotent: one hook in front, not two

    def callback(phase, info):
        gc.callbacks.remove(callback)
        raise ValueError("not an interrupt")

    gc.callbacks.append(callback)
    gc.collect()
    assert seen == [ValueError]
