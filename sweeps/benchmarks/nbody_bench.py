"""n-DOF braking (issue 6): closed-loop batched MJX (7 DOF, batch 256, 1 kHz) against native
MuJoCo (closed loop, and open-loop `mujoco.rollout` on all cores) of the same model.

``bench_braking`` is the measurement (it was ``nbody.simulate.bench_braking``); ``run`` turns it
into the bench's rows. ``controller`` is any registered controller (``nbody.controller``).
"""

import json
import os
import statistics
import subprocess
import sys
import time

from sweeps.benchmarks.timing import Row


def _timed(fn, *args):
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0


def bench_braking(
    feedback,
    *,
    batch=256,
    n_steps=1000,
    controller="decoupled",
    seed=0,
    native_threads=0,
    gravity=True,
    breakdown=True,
    reference=True,
    float32=True,
    repeats=3,
) -> dict:
    """Closed-loop batched MJX braking (7 DOF, 1 kHz) vs native MuJoCo, in one process.

    Measures env-steps/s (batch * n_steps / wall time of a warm run; compile time apart) of:
    MJX closed loop (jit(vmap(scan)) with the controller inside); the native closed loop
    (``nbody.native``: mujoco.batch.Batch on native_threads threads, 0 = all cores, with the
    same jitted controller between steps; its largest deviation from MJX is reported); native
    open-loop ``mujoco.rollout`` of the same model and configurations on all cores (zero torque:
    the cost does not depend on the values); and with ``breakdown`` MJX with controller "off"
    (the simulator alone); with ``reference`` the closed loop with the reference control step
    (``fast=False``: general decoupling and eigh every step, LAPACK deadbeat solve), the step
    before the cheaper one; with ``float32`` the closed loop in float32 (model, state and
    controller; what a GPU user runs), in a subprocess with ``REACHSET_X64=0``
    (``float32_closed_loop``). ``feedback`` is the injected 1-DOF law.

    The MJX closed loop and, with ``breakdown``, the controller-off run are each timed as the
    median of ``repeats`` warm runs, interleaved (closed, off, closed, off, ...) with the same
    compiled programs, so that a load change on the machine hits both alike;
    ``closed_loop_to_off`` is the ratio of the two medians (the per-run times are in
    ``mjx_run_s_all`` and ``mjx_off_run_s_all``). The other rows are one warm run each.
    """
    if not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be an integer >= 1, got {repeats!r}")
    import jax.numpy as jnp
    import mujoco
    import numpy as np
    from mujoco import rollout as native_rollout

    from nbody.native import rollout_native

    m, mx, q0, scs = _scenarios(batch, seed, gravity)
    steps = batch * n_steps
    result = {
        "batch": batch,
        "n_steps": n_steps,
        "controller": controller,
        "dtype": str(jnp.asarray(1.0).dtype),
        "cpu_count": os.cpu_count(),
    }

    def mjx_run(name, fast=True, model=mx, args=scs):
        return _compiled_and_timed(model, args, name, feedback, n_steps, fast)

    closed = _compiled(mx, scs, controller, feedback, n_steps)
    variants = {"closed": closed}
    if breakdown:
        variants["off"] = _compiled(mx, scs, "off", feedback, n_steps)
    runs, outs = _interleaved({k: v[0] for k, v in variants.items()}, scs, repeats)
    traj = outs["closed"]
    run_s = statistics.median(runs["closed"])
    result |= {
        "mjx_compile_s": closed[1],
        "mjx_run_s": run_s,
        "mjx_env_steps_per_s": steps / run_s,
        "repeats": repeats,
        "mjx_run_s_all": runs["closed"],
    }
    if breakdown:
        r_off = statistics.median(runs["off"])
        result |= {
            "mjx_off_compile_s": variants["off"][1],
            "mjx_off_env_steps_per_s": steps / r_off,
            "mjx_off_run_s_all": runs["off"],
        }
        result["closed_loop_to_off"] = r_off / run_s
    if reference:
        _, c_ref, r_ref = mjx_run(controller, fast=False)
        result |= {"mjx_reference_compile_s": c_ref, "mjx_reference_run_s": r_ref}
    if float32:
        r32 = float32_closed_loop(batch, n_steps, controller, seed, gravity)
        result |= {
            "mjx_float32_compile_s": r32["compile_s"],
            "mjx_float32_run_s": r32["run_s"],
            "mjx_float32_dtype": r32["dtype"],
            "mjx_float32_vs_float64_max_abs_q": float(
                np.abs(np.asarray(r32["q"]) - np.asarray(traj.q)[:, -1]).max()
            ),
        }

    threads = native_threads or os.cpu_count()
    t0 = time.perf_counter()
    nat = rollout_native(
        m,
        scs,
        controller=controller,
        feedback=feedback,
        n_steps=n_steps,
        record_every=n_steps // 10,
        nthread=threads,
    )
    nat_s = time.perf_counter() - t0
    result |= {
        "native_closed_loop_threads": threads,
        "native_closed_loop_run_s": nat_s,
        "native_closed_loop_env_steps_per_s": steps / nat_s,
        "native_vs_mjx_max_abs_q": float(np.abs(nat.q - np.asarray(traj.q)).max()),
    }

    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.zeros((batch, mujoco.mj_stateSize(m, spec)))
    d = mujoco.MjData(m)
    for i in range(batch):
        d.qpos[:] = q0[i]
        mujoco.mj_getState(m, d, state0[i], spec)
    ctrl = np.zeros((batch, n_steps, m.nu))
    data = [mujoco.MjData(m) for _ in range(threads)]
    native_rollout.rollout(m, data, state0, ctrl)  # warm the thread pool
    t0 = time.perf_counter()
    native_rollout.rollout(m, data, state0, ctrl)
    open_s = time.perf_counter() - t0
    result |= {
        "native_open_loop_threads": threads,
        "native_open_loop_run_s": open_s,
        "native_open_loop_env_steps_per_s": steps / open_s,
    }
    result["ratio_mjx_to_native_open_loop"] = result["mjx_env_steps_per_s"] / (steps / open_s)
    return result


def _scenarios(batch, seed, gravity):
    """The LWR4-like model (MuJoCo and MJX), `batch` seeded configurations and their push
    scenarios: (model, mjx_model, q0, scenarios)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from nbody import lwr4
    from nbody.scenario import scenario
    from nbody.simulate import mjx

    m = lwr4.model(gravity)
    rng = np.random.default_rng(seed)
    q0 = lwr4.random_configurations(rng, batch)
    push = rng.normal(size=(batch, 3)) * 2.0
    scs = jax.vmap(lambda q, p: scenario(q, p))(jnp.asarray(q0), jnp.asarray(push))
    return m, mjx.put_model(m), q0, scs


def _compiled(model, scs, controller, feedback, n_steps, fast=True):
    """The MJX closed loop compiled ahead of time: (compiled program, compile_s)."""
    import jax

    from nbody.simulate import rollout_batch

    run = jax.jit(
        lambda s: rollout_batch(
            model,
            s,
            controller=controller,
            feedback=feedback,
            n_steps=n_steps,
            record_every=n_steps // 10,
            fast=fast,
        )
    )
    t0 = time.perf_counter()
    compiled = run.lower(scs).compile()
    return compiled, time.perf_counter() - t0


def _interleaved(programs, scs, repeats):
    """Every program once to warm up, then `repeats` rounds of one timed run of each, in turn:
    ({name: [run_s, ...]}, {name: its last output})."""
    outs = {name: _timed(compiled, scs)[0] for name, compiled in programs.items()}
    times = {name: [] for name in programs}
    for _ in range(repeats):
        for name, compiled in programs.items():
            outs[name], run_s = _timed(compiled, scs)
            times[name].append(run_s)
    return times, outs


def _compiled_and_timed(model, scs, controller, feedback, n_steps, fast=True):
    """The MJX closed loop compiled ahead of time (timed alone), one warm-up run, one timed run:
    (trajectory, compile_s, run_s)."""
    compiled, compile_s = _compiled(model, scs, controller, feedback, n_steps, fast)
    _timed(compiled, scs)
    traj, run_s = _timed(compiled, scs)
    return traj, compile_s, run_s


def float32_closed_loop(batch, n_steps, controller, seed=0, gravity=True) -> dict:
    """The MJX closed loop in float32, as a GPU user runs it: a fresh process with
    ``REACHSET_X64=0`` (reachset._precision: the packages then leave JAX in float32), the same
    scenarios, timed like the float64 row. Returns compile_s, run_s, dtype and the last
    recorded q of every run (to compare with float64)."""
    code = (
        "import json, sys; from sweeps.benchmarks.nbody_bench import _float32_child; "
        f"json.dump(_float32_child({batch}, {n_steps}, {controller!r}, {seed}, {gravity}), "
        "sys.stdout)"
    )
    env = dict(os.environ, REACHSET_X64="0", JAX_ENABLE_X64="0")
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def _float32_child(batch, n_steps, controller, seed, gravity) -> dict:
    import numpy as np

    from reachset.feedback import brake_feedback

    _, mx, _, scs = _scenarios(batch, seed, gravity)
    traj, compile_s, run_s = _compiled_and_timed(mx, scs, controller, brake_feedback, n_steps)
    return {
        "compile_s": compile_s,
        "run_s": run_s,
        "dtype": str(traj.q.dtype),
        "q": np.asarray(traj.q[:, -1], dtype=float).tolist(),
    }


def run(
    batch: int = 256, n_steps: int = 1000, controller: str = "decoupled", repeats: int = 3
) -> list[Row]:
    from reachset.feedback import brake_feedback

    r = bench_braking(
        brake_feedback, batch=batch, n_steps=n_steps, controller=controller, repeats=repeats
    )
    steps = batch * n_steps
    cap = "n-DOF braking (env-steps)"
    rows = [
        Row(
            cap,
            f"MJX closed loop jit(vmap(scan)), {controller} law",
            steps,
            r["mjx_compile_s"],
            r["mjx_run_s"],
            f"{r['ratio_mjx_to_native_open_loop']:.2f} of native open loop"
            + (
                f"; {r['closed_loop_to_off']:.2f} of controller off"
                f" (medians of {r['repeats']} interleaved runs)"
                if "closed_loop_to_off" in r
                else ""
            ),
        )
    ]
    if "mjx_reference_run_s" in r:
        rows.append(
            Row(
                cap,
                f"MJX closed loop, {controller} law, reference step (fast=False)",
                steps,
                r["mjx_reference_compile_s"],
                r["mjx_reference_run_s"],
                "general decoupling + eigh every step, LAPACK deadbeat",
            )
        )
    if "mjx_float32_run_s" in r:
        rows.append(
            Row(
                cap,
                f"MJX closed loop, {controller} law, float32",
                steps,
                r["mjx_float32_compile_s"],
                r["mjx_float32_run_s"],
                f"REACHSET_X64=0 in a subprocess ({r['mjx_float32_dtype']}); "
                f"max |q_f32 - q_f64| at the last record "
                f"{r['mjx_float32_vs_float64_max_abs_q']:.1e}",
            )
        )
    if "mjx_off_env_steps_per_s" in r:
        rows.append(
            Row(
                cap,
                f"MJX, controller off (simulator alone, median of {r['repeats']})",
                steps,
                r["mjx_off_compile_s"],
                steps / r["mjx_off_env_steps_per_s"],
            )
        )
    rows.append(
        Row(
            cap,
            f"native mujoco.batch closed loop ({r['native_closed_loop_threads']} threads)",
            steps,
            None,
            r["native_closed_loop_run_s"],
            f"max |q_native - q_mjx| = {r['native_vs_mjx_max_abs_q']:.1e}",
        )
    )
    rows.append(
        Row(
            cap,
            f"native mujoco.rollout open loop ({r['native_open_loop_threads']} threads)",
            steps,
            None,
            r["native_open_loop_run_s"],
        )
    )
    return rows
