"""Timing helpers: compile once via lower().compile(), then the median of repeated runs."""

import statistics
import time
from collections.abc import Callable
from typing import NamedTuple

import jax


class Row(NamedTuple):
    """One line of the benchmark table."""

    capability: str
    method: str
    items: int
    compile_s: float | None
    run_s: float
    note: str = ""

    @property
    def rate(self) -> float:
        return self.items / self.run_s


def block(x):
    return jax.block_until_ready(x)


def compile_and_time(fn: Callable, *args, repeats: int = 5):
    """(compile_s, median run_s, output) of jax.jit(fn)(*args)."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    out = block(compiled(*args))
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = block(compiled(*args))
        runs.append(time.perf_counter() - t0)
    return compile_s, statistics.median(runs), out


def median_per_item(fn: Callable, items, repeats: int = 3) -> float:
    """Median over repeats of (time to run fn on every item) / len(items)."""
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for item in items:
            fn(item)
        runs.append((time.perf_counter() - t0) / len(items))
    return statistics.median(runs)


def load_test_reference(name: str):
    """A module of the test suite's independent references (tests/reference/NAME.py in a
    checkout), the baselines some benchmarks time. ImportError outside a checkout."""
    import importlib.util
    from pathlib import Path

    import reachset

    path = Path(reachset.__file__).resolve().parents[1] / "tests" / "reference" / f"{name}.py"
    if not path.exists():
        raise ImportError(path)
    spec = importlib.util.spec_from_file_location(f"reachset_reference_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
