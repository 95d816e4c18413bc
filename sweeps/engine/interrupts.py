"""Ctrl-C that stops a command even when it lands in a garbage-collector callback.

Python runs the SIGINT handler at the next bytecode. If that is inside a `gc.callbacks`
function (jax registers one, `_xla_gc_callback`, which runs at every collection: while jax is
imported, while programs are traced), the KeyboardInterrupt it raises is "ignored" (passed to
`sys.unraisablehook`) and the command runs on to its end with exit 0: a sweep interrupted while
it compiled wrote every block. `redeliver_swallowed_interrupts` makes such an interrupt pending
again, so that it reaches the command as any other Ctrl-C: exit 130, and what was written
stays resumable. It sends SIGINT to the main thread again from a timer thread, 10 ms later:
sent from the hook itself, the handler would run at once, inside the hook, and be ignored again
(and `_thread.interrupt_main` would not wake a main thread that sleeps or waits). An interrupt
that lands in a callback once more is delivered again the same way.
"""

import signal
import sys
import threading

_AGAIN_AFTER_S = 0.01  # the hook and the collection are long done by then


def _interrupt_main_thread() -> None:
    signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)


def _hook(previous):
    def hook(unraisable):
        if isinstance(unraisable.exc_value, KeyboardInterrupt):
            threading.Timer(_AGAIN_AFTER_S, _interrupt_main_thread).start()
        else:
            previous(unraisable)

    hook.redelivers_interrupts = True
    return hook


def redeliver_swallowed_interrupts() -> None:
    """Install the hook (see the module docstring) in front of the current one; idempotent.
    Every other unraisable exception goes to the hook that was there before."""
    if not getattr(sys.unraisablehook, "redelivers_interrupts", False):
        sys.unraisablehook = _hook(sys.unraisablehook)
