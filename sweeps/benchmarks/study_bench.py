"""The full braking study (issue 7): controllers x scenarios of sweeps/examples/braking_study.toml,
compile apart, against the native MuJoCo closed loop per run (extrapolated from a sample).

Rows:
* ours: ``BrakingStudy.compute`` over the whole study in the config's chunks, exactly what
  ``reachset sweep`` does minus the file writes: batched MJX for every controller, plus the LP
  bounds in a thread pool. Compile time (all controllers, compiled concurrently ahead of time)
  is taken apart.
* baseline: the native twin ``nbody.native.rollout_native`` (mujoco.batch on all cores, the same
  jitted controller between steps), on ``sample`` scenarios per controller, extrapolated to the
  study; plus the LP bounds of the same sample run one after another (they are part of the study
  in both rows, so the baseline adds their sequential time, also extrapolated).
* the LP bounds alone (sequential, extrapolated), to show their share.
"""

import math
import time
import tomllib
from pathlib import Path

import numpy as np

from sweeps.benchmarks.timing import Row

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "braking_study.toml"
TARGET_S = 600.0  # issue 7: the full study in at most 10 minutes on 2 cores


def _spec(config):
    from sweeps.studies.braking import BrakingStudy

    study = BrakingStudy()
    return study, study.parse(tomllib.loads(Path(config).read_text()))


def _compile_seconds(spec) -> float:
    """Wall time of compiling every controller's executable (concurrently, as the study does)."""
    from sweeps.studies import braking as bs

    return bs.compile_runners(spec)


def _native_sample(spec, sample: int):
    """(native seconds for `sample` scenarios x every controller, sequential LP seconds)."""
    import jax

    from nbody import lwr4
    from nbody.braking_metrics import BRAKED_FRACTION
    from nbody.native import rollout_native
    from reachset.feedback import brake_feedback
    from sweeps.studies import braking as bs

    index = np.linspace(0, spec.axes.size() * spec.per_cell - 1, sample).astype(int)
    arrays = bs.scenario_arrays(spec, index)
    scs = bs.scenarios_of(spec, arrays)
    m = lwr4.model(spec.gravity)
    record = math.gcd(spec.k_activation, spec.n_steps)
    native_s, ref = 0.0, None
    for c in spec.controllers:
        t0 = time.perf_counter()
        traj = rollout_native(
            m, scs, controller=c, feedback=brake_feedback, n_steps=spec.n_steps, record_every=record
        )
        native_s += time.perf_counter() - t0
        if ref is None:
            ref = jax.vmap(lambda tr: bs.run_summary(tr, spec.k_activation, record, lwr4.DT))(
                jax.tree.map(np.asarray, traj)
            )
            ref = jax.tree.map(np.asarray, ref)
    t0 = time.perf_counter()
    for i in range(sample):
        bs.lp_point(
            ref["q_activation"][i],
            ref["qdot_activation"][i],
            ref["phi_activation"][i],
            float(arrays["stiffness"][i]),
            float(arrays["joint_damping"][i]),
            arrays["u_max"][i],
            BRAKED_FRACTION * float(ref["qdot_peak"][i]),
            BRAKED_FRACTION * float(ref["phi_peak"][i]),
            None,
            spec.horizon,
            spec.gravity,
            False,
        )
    return native_s, time.perf_counter() - t0


def run(config=EXAMPLE, sample: int = 16) -> list[Row]:
    study, spec = _spec(config)
    n = study.size(spec)
    runs = n * len(spec.controllers)
    compile_s = _compile_seconds(spec)
    chunk = study.chunk_size(spec)
    t0 = time.perf_counter()
    out = {}
    for lo in range(0, n, chunk):
        part = study.compute(spec, lo, min(lo + chunk, n))
        for name, value in part.items():
            out.setdefault(name, []).append(value)
    study_s = time.perf_counter() - t0
    gap = np.concatenate(out["gap"])
    finite = np.isfinite(gap)
    native_s, lp_s = _native_sample(spec, sample)
    scale = n / sample
    cap = f"braking study ({len(spec.controllers)} controllers x {n} scenarios + LP bound)"
    within = "within" if study_s + compile_s <= TARGET_S else "OVER"
    rows = [
        Row(
            cap,
            "reachset BrakingStudy (batched MJX, LPs in threads)",
            runs,
            compile_s,
            study_s,
            f"{within} the {TARGET_S:.0f} s target incl. compile; "
            f"{finite.mean():.0%} of gaps finite, min gap {np.nanmin(gap):.3f}",
        ),
        Row(
            cap,
            f"native mujoco.batch closed loop + sequential LPs (extrapolated from {sample})",
            runs,
            None,
            scale * (native_s + lp_s),
            f"of which LPs {scale * lp_s:.0f} s",
        ),
        Row(
            cap, f"LP bounds alone, sequential (extrapolated from {sample})", n, None, scale * lp_s
        ),
    ]
    return rows
