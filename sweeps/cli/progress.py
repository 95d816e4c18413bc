"""Progress of a long CLI job on stderr: a tqdm bar on a terminal, periodic log lines otherwise
(a batch job's log), and nothing at all for a job shorter than `delay` seconds."""

import sys
import threading
import time

import click

from sweeps.cli.validate import number


class Progress:
    """`with Progress(total, "solving", "states") as bar: bar.update(k)`.

    On a terminal (stderr is a tty) this is a tqdm bar that appears after `delay` seconds. In
    a log it writes `reachset: solving: 65536/1000000 states (7%), 12 s, about 160 s left` at
    most every `interval` seconds, the first after `delay` seconds, and a last line when done
    (only if it wrote one before). A heartbeat thread keeps the bar's clock or the log going
    while a single step (a compile, one long chunk) runs."""

    def __init__(
        self,
        total: int,
        desc: str,
        unit: str = "items",
        delay: float = 2.0,
        interval: float = 10.0,
        stream=None,
        tty: bool | None = None,
        disable: bool = False,
        heartbeat: bool = True,
        initial: int = 0,
    ):
        self.total, self.desc, self.unit = int(total), desc, unit
        self.initial = int(initial)  # done before this run (a resumed sweep): not in the rate
        self.delay, self.interval = delay, interval
        self.stream = sys.stderr if stream is None else stream
        self.tty = _isatty(self.stream) if tty is None else tty
        self.disable = disable
        self.done = self.initial
        self.t0 = time.monotonic()
        self._last_log = None
        self._bar = None
        if self.tty and not disable:
            from tqdm import tqdm

            self._bar = tqdm(
                total=self.total,
                initial=self.initial,
                desc=desc,
                unit=unit,
                delay=delay,
                leave=False,
                file=self.stream,
                dynamic_ncols=True,
            )
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None
        if heartbeat and not disable:  # a line (or a redrawn bar) while one step runs long
            self._thread = threading.Thread(
                target=self._beat, daemon=True, name="reachset-progress"
            )
            self._thread.start()

    def _beat(self) -> None:
        tick = 1.0 if self._bar is not None else max(self.interval, 0.05)
        while not self._stop.wait(tick):
            with self._lock:
                if self._bar is not None:
                    self._bar.refresh()
                    continue
                now = time.monotonic()
                if now - self.t0 >= self.delay and (
                    self._last_log is None or now - self._last_log >= self.interval
                ):
                    self._last_log = now
                    self._log(self.line(now - self.t0))

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close(ok=exc_type is None)
        return False

    def update(self, n: int) -> None:
        with self._lock:
            self.done += int(n)
            if self.disable:
                return
            if self._bar is not None:
                self._bar.update(n)
                return
            now = time.monotonic()
            elapsed = now - self.t0
            if elapsed < self.delay or self.done >= self.total:
                return
            if self._last_log is None or now - self._last_log >= self.interval:
                self._last_log = now
                self._log(self.line(elapsed))

    def line(self, elapsed: float) -> str:
        frac = self.done / self.total if self.total else 1.0
        text = (
            f"reachset: {self.desc}: {self.done}/{self.total} {self.unit} "
            f"({100 * frac:.0f}%), {elapsed:.0f} s"
        )
        now_done, now_total = self.done - self.initial, self.total - self.initial
        if 0 < now_done < now_total:
            left = elapsed * (now_total - now_done) / now_done
            text += f", about {number(round(left))} s left"
        return text

    def close(self, ok: bool = True) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elif ok and not self.disable and self._last_log is not None:
            self._log(
                f"reachset: {self.desc}: {self.done}/{self.total} {self.unit} done in "
                f"{time.monotonic() - self.t0:.0f} s"
            )
            self._last_log = None

    def _log(self, text: str) -> None:
        click.echo(text, file=self.stream)


SWEEP_DELAY = 2.0  # s before the first line or the bar appears
SWEEP_INTERVAL = 10.0  # s between log lines


def sweep_reporter(total: int, initial: int, disable: bool | None) -> Progress:
    """The progress of `reachset sweep` (`runner.run_sweep(reporter=...)`): a bar on a
    terminal, a log line every SWEEP_INTERVAL s otherwise, nothing for a sweep shorter than
    SWEEP_DELAY. `disable`: True (--no-progress): nothing; False (--progress): the tqdm bar
    with rate and ETA on any stream, from the start; None (the default): as above."""
    if disable is False:
        from sweeps.engine.runner import tqdm_bar

        return tqdm_bar(total, initial, False)
    return Progress(
        total,
        "sweep",
        "points",
        delay=SWEEP_DELAY,
        interval=SWEEP_INTERVAL,
        disable=bool(disable),
        initial=initial,
    )


def _isatty(stream) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False
