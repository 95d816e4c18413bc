"""The nbody bench's interleaved medians (``sweeps.benchmarks.nbody_bench``): the closed loop
and the controller-off run are each run `repeats` times, in turn, after one warm-up run each,
with the same compiled programs (here stand-ins that record the order of the calls)."""

import jax.numpy as jnp
import pytest

from sweeps.benchmarks import nbody_bench


def test_programs_run_in_turn_after_one_warm_up_each():
    calls = []

    def program(name):
        def run(x):
            calls.append(name)
            return x + len(calls)

        return run

    times, outs = nbody_bench._interleaved(
        {"closed": program("closed"), "off": program("off")}, jnp.zeros(2), 3
    )
    assert calls == ["closed", "off"] * 4  # the warm-ups, then 3 rounds
    assert [len(times[k]) for k in ("closed", "off")] == [3, 3]
    assert all(t >= 0.0 for k in times for t in times[k])
    assert float(outs["off"][0]) == 8.0  # each program's last output is kept


@pytest.mark.parametrize("repeats", [0, -1, 2.5])
def test_bad_repeats_rejected_before_any_compute(repeats):
    with pytest.raises(ValueError, match="repeats must be an integer >= 1"):
        nbody_bench.bench_braking(None, repeats=repeats)
