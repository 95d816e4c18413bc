"""n-DOF braking (issue 6): closed-loop batched MJX (7 DOF, batch 256, 1 kHz) against native
MuJoCo (closed loop, and open-loop `mujoco.rollout` on all cores) of the same model."""

from reachset.feedback import brake_feedback
from sweeps.benchmarks.timing import Row


def run(batch: int = 256, n_steps: int = 1000) -> list[Row]:
    from nbody.simulate import bench_braking

    r = bench_braking(brake_feedback, batch=batch, n_steps=n_steps)
    steps = batch * n_steps
    cap = "n-DOF braking (env-steps)"
    rows = [Row(cap, "MJX closed loop jit(vmap(scan)), decoupled law", steps, r["mjx_compile_s"],
                r["mjx_run_s"], f"{r['ratio_mjx_to_native_open_loop']:.2f} of native open loop")]
    if "mjx_off_env_steps_per_s" in r:
        rows.append(Row(cap, "MJX, controller off (simulator alone)", steps, r["mjx_off_compile_s"],
                        steps / r["mjx_off_env_steps_per_s"]))
    rows.append(Row(cap, f"native mujoco.batch closed loop ({r['native_closed_loop_threads']} threads)",
                    steps, None, r["native_closed_loop_run_s"],
                    f"max |q_native - q_mjx| = {r['native_vs_mjx_max_abs_q']:.1e}"))
    rows.append(Row(cap, f"native mujoco.rollout open loop ({r['native_open_loop_threads']} threads)",
                    steps, None, r["native_open_loop_run_s"]))
    return rows
