"""Ctrl-C that lands in a garbage-collector callback still stops the command
(`sweeps.engine.interrupts`): Python ignores an exception raised in a `gc.callbacks` function,
so a KeyboardInterrupt raised there was lost and an interrupted sweep ran on to exit 0."""

import gc
import sys
import time

import pytest

from sweeps.engine import interrupts


def _raise_once_in_a_gc_callback():
    def callback(phase, info):
        if phase == "start":
            gc.callbacks.remove(callback)
            raise KeyboardInterrupt  # as the SIGINT handler does when it runs in a callback

    gc.callbacks.append(callback)


def test_an_interrupt_swallowed_by_a_gc_callback_arrives_again():
    interrupts.redeliver_swallowed_interrupts()  # importing sweeps has installed it already
    _raise_once_in_a_gc_callback()
    with pytest.raises(KeyboardInterrupt):
        gc.collect()  # the callback's KeyboardInterrupt is ignored here ...
        time.sleep(5.0)  # ... and delivered again 10 ms later, outside it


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
