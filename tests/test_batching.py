"""`sweeps.engine.batching`: equal to a plain per-point loop, independent of the block size, of
the split into calls and of the device count (2 forced host devices in a subprocess), and the
solve batches on it equal the single-device reference driver."""

import gc
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import hypothesis
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import strategies as st

from reachset import time_optimal
from sweeps.engine import batching, solve_batch
from sweeps.studies import joint_quantities as jq
from tests.tiers import slow, tiered

ROOT = Path(__file__).resolve().parents[1]
QUANTITIES = ("labels", "eps_max", "qdot_max", "areas")


def _points(n=37, seed=3):
    rng = np.random.default_rng(seed)
    return (
        np.exp(rng.uniform(np.log(0.02), np.log(50.0), n)),
        rng.uniform(0.0, 0.98, n),
        rng.uniform(0.5, 20.0, n),
        rng.uniform(0.1, 3.0, n),
    )


def _toy(x, k, scale):
    """Several dtypes, a trailing axis and a shared argument."""
    return {
        "i": (x * 10).astype(jnp.int8),
        "f": jnp.sin(x) * scale + k,
        "v": jnp.stack([x, x * x, scale * jnp.cos(x)]),
    }


def _loop(fn, *cols, shared=()):
    single = jax.jit(fn)
    outs = [single(*(c[i] for c in cols), *shared) for i in range(cols[0].size)]
    return {name: np.stack([np.asarray(o[name]) for o in outs]) for name in outs[0]}


def _assert_equal(got: dict, want: dict):
    assert set(got) == set(want)
    for name in want:
        assert got[name].dtype == want[name].dtype, name
        assert got[name].shape == want[name].shape, name
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)


@slow  # another program (~10 s cold)
def test_equals_a_per_point_loop():
    cols = _points()
    fn = jq.point_function(QUANTITIES, physical=True)
    _assert_equal(batching.evaluate(fn, *cols, block_per_device=8), _loop(fn, *cols))


def test_shared_arguments_trailing_axes_and_dtypes_equal_the_loop():
    x = np.linspace(-3.0, 3.0, 23)
    k = np.arange(23.0)
    got = batching.evaluate(_toy, x, k, shared=(2.5,), block_per_device=5)
    _assert_equal(got, _loop(_toy, x, k, shared=(2.5,)))
    assert got["v"].shape == (23, 3) and got["i"].dtype == np.int8


@pytest.mark.parametrize("block", tiered([1, 3, 16, 64, 1 << 12], [3, 1 << 12]))
def test_block_size_and_padding_do_not_change_a_bit(block):
    cols = _points(50)
    fn = jq.point_function(QUANTITIES, physical=True)
    _assert_equal(
        batching.evaluate(fn, *cols, block_per_device=block),
        batching.evaluate(fn, *cols, block_per_device=7),
    )


def test_split_into_calls_and_generated_columns_do_not_change_a_bit():
    cols = _points(40)
    fn = jq.point_function(QUANTITIES, physical=True)
    whole = batching.evaluate(fn, *cols, block_per_device=16)
    parts = [
        batching.evaluate(fn, *(c[lo : lo + 13] for c in cols), block_per_device=16)
        for lo in range(0, 40, 13)
    ]
    _assert_equal({k: np.concatenate([p[k] for p in parts]) for k in whole}, whole)
    ranged = batching.evaluate_range(
        fn, 40, lambda lo, hi: [c[lo:hi] for c in cols], block_per_device=16
    )
    _assert_equal(ranged, whole)


def test_fewer_devices_change_no_bit():
    cols = _points(30)
    fn = jq.point_function(QUANTITIES, physical=True)
    one = batching.evaluate(fn, *cols, block_per_device=8, max_devices=1)
    _assert_equal(one, batching.evaluate(fn, *cols, block_per_device=8))
    zero = np.float64(0.0)
    assert (
        len(
            batching.compiled(fn, zero, zero, zero, zero, block_per_device=8, max_devices=1).devices
        )
        == 1
    )


def test_a_call_uses_no_more_devices_than_it_has_blocks():
    """The solve's device policy: devices that would run only padding are not compiled for
    (a one-state solve on a 2-device CPU compiles once); results do not depend on it (above)."""
    assert batching.devices_for(1, 512, max_devices=2) == 1
    assert batching.devices_for(512, 512, max_devices=2) == 1
    assert batching.devices_for(513, 512, max_devices=2) == 2
    assert batching.devices_for(10**6, 512, max_devices=2) == 2
    assert batching.devices_for(0, 8, max_devices=4) == 1
    assert batching.devices_for(10**6, 8) == jax.local_device_count()


def _toy_first(x, k, scale):
    """A first stage: a pytree of several dtypes and a trailing axis."""
    return {"i": (x * 10).astype(jnp.int8), "v": jnp.stack([x, jnp.sin(x) * scale + k])}


def _toy_then(x, k, scale, i, v):
    """A second stage: the columns, the shared argument and the first stage's leaves."""
    return {"f": v[1] * i + x, "g": jnp.cos(v[0]) * scale - k}


def test_staged_equals_its_composition_and_a_loop():
    """`Staged` compiles its stages as two programs (the first in the background): the same
    bits as the composition as one program, and as a per-point loop, for any block."""
    staged = batching.Staged(_toy_first, _toy_then)
    x = np.linspace(-3.0, 3.0, 37)
    k = np.arange(37) % 5
    for block in (4, 16):
        got = batching.evaluate(staged, x, k, shared=(1.5,), block_per_device=block)
        one = batching.evaluate(lambda *a: staged(*a), x, k, shared=(1.5,), block_per_device=block)
        _assert_equal(got, one)
    # a jitted loop, by hand: `then` gets the columns, the shared argument, then the leaves
    first = jax.jit(_toy_first)
    leaves = [jax.tree_util.tree_leaves(first(xi, ki, 1.5)) for xi, ki in zip(x, k, strict=True)]
    then = jax.jit(_toy_then)
    loop = [then(xi, ki, 1.5, *lv) for xi, ki, lv in zip(x, k, leaves, strict=True)]
    for name in ("f", "g"):
        np.testing.assert_array_equal(got[name], np.stack([np.asarray(o[name]) for o in loop]))
    engine = batching.compiled(staged, 0.0, 0, shared=(1.5,), block_per_device=16)
    assert engine.first is not None and engine.first.first is None  # two programs
    with pytest.raises(ValueError, match="at least one stage"):
        batching.Staged()
    assert engine.out_leaves == (((), np.dtype(np.float64)), ((), np.dtype(np.float64)))


@hypothesis.settings(max_examples=12)
@hypothesis.given(
    n=st.integers(0, 40), block=st.sampled_from([1, 3, 8]), scale=st.floats(-5.0, 5.0)
)
def test_staged_equals_its_composition_for_any_size_and_block(n, block, scale):
    """The same bits as the composition for any number of points (none included: the
    names, dtypes and trailing shapes of the last stage) and any block."""
    staged = batching.Staged(_toy_first, _toy_then)
    x = np.linspace(-2.0, 2.0, n)
    k = np.arange(n) % 3
    got = batching.evaluate(staged, x, k, shared=(scale,), block_per_device=block)
    want = batching.evaluate(_toy_composed, x, k, shared=(scale,), block_per_device=block)
    assert {name: (v.shape, v.dtype) for name, v in got.items()} == {
        name: (v.shape, v.dtype) for name, v in want.items()
    }
    _assert_equal(got, want)


def _toy_composed(x, k, scale):
    return _toy_then(x, k, scale, *jax.tree_util.tree_leaves(_toy_first(x, k, scale)))


def _toy_then_batch(x, k, scale, i, v):
    """`_toy_then` written for a batch, as a `WithBatch` form is: the columns and leaves with
    a leading axis, the shared argument whole; a per-joint term computed once, not per point
    (as the solver's tangent points), and a mark that it was this form that ran."""
    once = jnp.cos(scale) - jnp.cos(scale)  # 0, shared by the batch
    return {"f": v[:, 1] * i + x + once, "g": jnp.cos(v[:, 0]) * scale - k, "form": x * 0 + 1}


def _toy_then_point(x, k, scale, i, v):
    return {**_toy_then(x, k, scale, i, v), "form": x * 0}


def test_a_stage_with_a_batch_form_runs_that_form_with_the_same_bits():
    """A `WithBatch` stage: the layer calls its batch form (form = 1), with the columns, the
    shared arguments and the previous stage's leaves in the order of the per-point form, and
    gets what the vmap of the per-point form gives (f, g); called, it is the per-point form."""
    with_batch = time_optimal.WithBatch(_toy_then_point, _toy_then_batch)
    staged = batching.Staged(_toy_first, with_batch)
    plain = batching.Staged(_toy_first, _toy_then_point)
    x = np.linspace(-3.0, 3.0, 29)
    k = np.arange(29) % 4
    for block in (1, 8):
        got = batching.evaluate(staged, x, k, shared=(0.7,), block_per_device=block)
        want = batching.evaluate(plain, x, k, shared=(0.7,), block_per_device=block)
        np.testing.assert_array_equal(got.pop("form"), np.ones(29))
        np.testing.assert_array_equal(want.pop("form"), np.zeros(29))
        _assert_equal(got, want)
    one = with_batch(x[0], k[0], 0.7, *jax.tree_util.tree_leaves(_toy_first(x[0], k[0], 0.7)))
    assert float(one["form"]) == 0.0
    # a one-stage fn with a batch form: the same rule
    alone = time_optimal.WithBatch(_toy_composed_point, _toy_composed_batch)
    got = batching.evaluate(alone, x, k, shared=(0.7,), block_per_device=4)
    np.testing.assert_array_equal(got.pop("form"), np.ones(29))
    want = batching.evaluate(_toy_composed_point, x, k, shared=(0.7,), block_per_device=4)
    want.pop("form")
    _assert_equal(got, want)


def _toy_composed_point(x, k, scale):
    return _toy_then_point(x, k, scale, *jax.tree_util.tree_leaves(_toy_first(x, k, scale)))


def _toy_composed_batch(x, k, scale):
    leaves = jax.tree_util.tree_leaves(jax.vmap(_toy_first, (0, 0, None))(x, k, scale))
    return _toy_then_batch(x, k, scale, *leaves)


def test_empty_input_keeps_names_dtypes_and_trailing_shape():
    got = batching.evaluate(_toy, np.zeros(0), np.zeros(0), shared=(1.0,), block_per_device=4)
    assert {k: (v.shape, v.dtype) for k, v in got.items()} == {
        "i": ((0,), np.int8),
        "f": ((0,), np.float64),
        "v": ((0, 3), np.float64),
    }


def test_compiled_once_per_function_and_block():
    fn = jq.point_function(("eps_max",))
    zero = np.float64(0.0)
    first = batching.compiled(fn, zero, zero, zero, zero, block_per_device=32)
    assert batching.compiled(fn, zero, zero, zero, zero, block_per_device=32) is first
    assert batching.compiled(fn, zero, zero, zero, zero, block_per_device=16) is not first
    assert first.block == 32 * len(jax.local_devices()) and first.compile_s > 0


def test_stages_are_traced_with_the_collector_paused_and_it_resumes_after():
    seen = []

    def first(x, scale):
        seen.append(gc.isenabled())  # Python runs at trace time only
        return {"y": x * scale}

    def then(x, scale, y):
        seen.append(gc.isenabled())
        return {"z": y + x}

    assert gc.isenabled()
    x = np.linspace(0.0, 1.0, 5)
    got = batching.evaluate(batching.Staged(first, then), x, shared=(3.0,), block_per_device=4)
    np.testing.assert_array_equal(got["z"], x * 3.0 + x)
    assert seen == [False, False] and gc.isenabled()


def test_gc_paused_restores_the_collector_as_it_found_it():
    from sweeps.engine import programs

    assert gc.isenabled()
    with pytest.raises(RuntimeError), programs.gc_paused():
        with programs.gc_paused():  # nested: the outer one resumes it
            pass
        assert not gc.isenabled()
        raise RuntimeError
    assert gc.isenabled()
    gc.disable()
    try:
        with programs.gc_paused():
            pass
        assert not gc.isenabled()  # a collector the caller had off stays off
    finally:
        gc.enable()


def test_bad_arguments():
    with pytest.raises(ValueError, match="equal lengths"):
        batching.evaluate(_toy, np.zeros(3), np.zeros(4), shared=(1.0,), block_per_device=4)
    with pytest.raises(ValueError, match="block_per_device"):
        batching.evaluate(_toy, np.zeros(3), np.zeros(3), shared=(1.0,), block_per_device=0)
    with pytest.raises(ValueError, match="max_devices"):
        batching.evaluate(
            _toy, np.zeros(3), np.zeros(3), shared=(1.0,), block_per_device=2, max_devices=0
        )


def test_fixed_block_depends_on_the_size_only():
    assert batching.fixed_block(1, 1 << 14) == batching.MIN_BLOCK_PER_DEVICE
    assert batching.fixed_block(1000, 1 << 14) == 1024
    assert batching.fixed_block(10**7, 1 << 14) == 1 << 14


def _states(n=24, seed=5):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.5, 1.5, n), rng.uniform(-0.6, 0.6, n)


@pytest.mark.slow  # four compiles of the time-optimal solver: minutes on 2 cores
@pytest.mark.parametrize(
    "problem, sqrt_esl, damping",
    [
        ("brake", 0.43, 0.21),  # 6 of the 24 states need later windows
        ("reach", 2.5, 0.03),
    ],
)
def test_solve_batch_equals_the_single_device_driver(problem, sqrt_esl, damping):
    """The batching layer's solve (first window + later windows through `widen_batch`) against
    `batched_brake` / `batched_reach`, the plain jit(vmap) driver of `reachset`."""
    v, p = _states()
    got = solve_batch.solve(problem, v, p, sqrt_esl, damping)
    ref = (time_optimal.batched_brake if problem == "brake" else time_optimal.batched_reach)(
        v, p, sqrt_esl, damping
    )
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(ref), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


_TWO_DEVICES = textwrap.dedent("""
    import sys
    import numpy as np
    import jax
    from sweeps.engine import batching, solve_batch
    from sweeps.studies import joint_quantities as jq
    sys.path.insert(0, {tests!r})
    from test_batching import QUANTITIES, _points, _states
    assert len(jax.local_devices()) == {devices}, jax.local_devices()
    fn = jq.point_function(QUANTITIES, physical=True)
    out = batching.evaluate(fn, *_points(50), block_per_device=7)
    few = batching.devices_for(5, 7)  # one block: one device
    small = batching.evaluate(fn, *_points(5), block_per_device=7, max_devices=few)
    zero = np.float64(0.0)
    one = batching.compiled(fn, zero, zero, zero, zero, block_per_device=7, max_devices=1)
    assert batching._compile.cache_info().currsize == (1 if {devices} == 1 else 2)
    assert len(one.devices) == 1
    for name in small:
        out[f"small_{{name}}"] = small[name]
    v, p = _states()
    for problem, a, d in (("brake", 0.43, 0.21), ("reach", 2.5, 0.03))[:{problems}]:
        sol = solve_batch.solve(problem, v, p, a, d, block_per_device=8)
        for i, leaf in enumerate(jax.tree_util.tree_leaves(sol)):
            out[f"{{problem}}_{{i}}"] = np.asarray(leaf)
    np.savez(sys.argv[1], **out)
""")


def _by_device_count(tmp_path, problems: int) -> dict:
    results = {}
    for devices in (1, 2):
        flags = (
            f"--xla_cpu_use_fusion_emitters=false --xla_force_host_platform_device_count={devices}"
        )
        env = dict(os.environ, PYTHONPATH=str(ROOT), XLA_FLAGS=flags)
        env.pop("JAX_PLATFORMS", None)
        code = _TWO_DEVICES.format(tests=str(ROOT / "tests"), devices=devices, problems=problems)
        done = subprocess.run(
            [sys.executable, "-c", code, str(tmp_path / f"{devices}.npz")],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert done.returncode == 0, done.stderr[-2000:]
        results[devices] = dict(np.load(tmp_path / f"{devices}.npz"))
    _assert_equal(results[2], results[1])
    return results


@pytest.mark.slow
def test_solves_on_two_host_devices_equal_one_device(tmp_path):
    _by_device_count(tmp_path, problems=2)


@slow  # 2 host devices in a subprocess (~20 s); test_fewer_devices_change_no_bit stays
def test_two_host_devices_give_what_one_device_gives(tmp_path):
    results = _by_device_count(tmp_path, problems=0)
    # and the in-process default (however many devices this run has) agrees with both
    fn = jq.point_function(QUANTITIES, physical=True)
    here = batching.evaluate(fn, *_points(50), block_per_device=7)
    _assert_equal(here, {k: results[1][k] for k in here})


_RELOCATED = textwrap.dedent("""
    import concurrent.futures
    import sys
    import numpy as np
    import jax
    from reachset import _programs
    from sweeps.engine import batching
    from sweeps.studies import joint_quantities as jq
    sys.path.insert(0, {tests!r})
    from test_batching import QUANTITIES, _points
    d0, d1 = jax.local_devices()
    relocate = _programs._relocated
    zero = np.float64(0.0)
    cols = [np.asarray(c[:8], np.float64) for c in _points(8)]
    on0 = [jax.device_put(c, d0) for c in cols]
    on1 = [jax.device_put(c, d1) for c in cols]

    def leaves_equal(a, b):
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))

    # compile_relocated (the accelerators' path): device 1 loads device 0's executable
    for fail in (False, True):  # the loader as it is, and failing (a jax without it)
        moved, compiled_for = [], []

        def spy(entry, device, fail=fail):
            if fail:
                raise RuntimeError("a jax without the private loader")
            moved.append(device.id)
            return relocate(entry, device)

        _programs._relocated = spy
        fn = jq.point_function(QUANTITIES, physical=not fail)  # two programs: no JAX cache hit
        jitted = jax.jit(jax.vmap(fn))

        def compile_for(i):
            compiled_for.append(i)
            return jitted.lower(*on1).compile()

        first, others = _programs.compile_relocated(
            jitted.lower(*on0), None, [None, None], (d0, d1), compile_for
        )
        second = others[0].result()
        assert (moved, compiled_for) == (([], [1]) if fail else ([1], [])), (moved, compiled_for)
        # the executable of device 1 runs there, and gives what a compile for device 1 gives
        out, want = second(*on1), jax.jit(jax.vmap(fn)).lower(*on1).compile()(*on1)
        assert all(leaf.devices() == {{d1}} for leaf in jax.tree_util.tree_leaves(out))
        leaves_equal(out, want)
        leaves_equal(first(*on0), want)

    # batching on a CPU backend: one executable, every share on device 0, from threads
    batching.clear_cache()
    fn = jq.point_function(QUANTITIES, physical=True)
    got = batching.compiled(fn, zero, zero, zero, zero, block_per_device=8)
    assert got.placed == (d0, d0) and got.loading[0] is got.loading[1]
    block = [np.asarray(c[:16], np.float64) for c in _points(16)]
    shared_on = got.put_shared([])
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        shares = [f.result() for f in got.launch(block, shared_on, pool)]
        # a share whose executable still loads runs with the first one's: the same bits
        still = got._replace(loading=(got.loading[0], concurrent.futures.Future()))
        waiting = [f.result() for f in still.launch(block, shared_on, pool)]
    for i, share in enumerate(shares):
        assert all(leaf.devices() == {{d0}} for leaf in jax.tree_util.tree_leaves(share))
        part = [jax.device_put(c[8 * i : 8 * (i + 1)], d1) for c in block]
        leaves_equal(share, jax.jit(jax.vmap(fn)).lower(*part).compile()(*part))
        leaves_equal(waiting[i], share)
    print("ok")
""")


def test_shares_run_one_executable_and_relocation_gives_the_same_bits():
    """On a CPU backend `batching` compiles a program once and runs every share of a block
    with it on the first device, each from a thread; on accelerators the other devices load
    that executable in the background (`reachset._programs.compile_relocated`, run here on two
    CPU devices), with a compile per device where the loader fails. Each gives what a compile
    for the other device gives, bit for bit; and while an executable loads, its share runs
    with the first one's, with the same bits."""
    flags = "--xla_cpu_use_fusion_emitters=false --xla_force_host_platform_device_count=2"
    env = dict(os.environ, PYTHONPATH=str(ROOT), XLA_FLAGS=flags, REACHSET_CACHE="0")
    for name in ("JAX_PLATFORMS", "JAX_COMPILATION_CACHE_DIR"):  # compiled here, not read
        env.pop(name, None)
    code = _RELOCATED.format(tests=str(ROOT / "tests"))
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert done.returncode == 0 and "ok" in done.stdout, done.stderr[-3000:]
