"""`reachset brake`: batched braking runs of the elastic LWR4-like arm (Sec. IV-C, issue 6).

Each run: the arm rests at a configuration, is pushed at the end effector (a force impulse),
oscillates undamped, and the braking controller takes over at the activation time. The runs of
a batch differ in configuration and push direction (from --seed). Output: a NetCDF file with
subsampled time series and per-run metrics, and a summary (text or --json).

NetCDF goes through the project's atomic writer ``sweeps.engine.output.write_netcdf`` (xarray, scipy
NetCDF-3 engine: h5netcdf would need h5py, which a clean install does not have), with the
provenance attributes command_line, reachset_version and parameters.
"""

import json
import math
import os
import shlex

import click
import numpy as np

from nbody import lwr4
from nbody.controller import CONTROLLERS
from sweeps.engine.output import write_netcdf

ENGINES = ("mjx", "native")


def resolve_feedback():
    """The product 1-DOF braking law, reachset.feedback.brake_feedback."""
    try:
        from reachset.feedback import brake_feedback
    except ImportError:
        raise click.ClickException(
            "the 1-DOF braking law reachset.feedback.brake_feedback is not available yet") from None
    return brake_feedback


def _check(ok, message):
    if not ok:
        raise click.UsageError(message)


def _validate(p):
    _check(p["batch"] >= 1, f"--batch must be >= 1, got {p['batch']}")
    for name in ("stiffness", "velocity_limit_scale", "duration", "push_duration"):
        value = p[name]
        _check(math.isfinite(value) and value > 0,
               f"--{name.replace('_', '-')} must be positive and finite, got {value}")
    for name in ("joint_damping", "push", "push_start", "activation_time"):
        value = p[name]
        _check(math.isfinite(value) and value >= 0,
               f"--{name.replace('_', '-')} must be >= 0 and finite, got {value}")
    _check(p["activation_time"] < p["duration"],
           f"--activation-time ({p['activation_time']}) must be before --duration ({p['duration']})")
    _check(p["record_every"] >= 1, f"--record-every must be >= 1, got {p['record_every']}")
    if p["push_direction"] is not None:
        try:
            direction = np.array([float(x) for x in p["push_direction"].split(",")])
        except ValueError:
            direction = np.zeros(0)
        _check(direction.shape == (3,) and np.all(np.isfinite(direction))
               and np.linalg.norm(direction) > 0,
               f"--push-direction must be three numbers x,y,z, not all 0, got {p['push_direction']!r}")
    if p["out"] is not None:
        _check(p["out"].endswith(".nc"), f"--out must name a .nc file, got {p['out']!r}")
        folder = os.path.dirname(os.path.abspath(p["out"]))
        _check(os.path.isdir(folder), f"--out: folder {folder!r} does not exist")


def make_scenarios(p):
    """Scenario leaves (batch axis first) and the step counts for the options p."""
    import jax
    import jax.numpy as jnp

    from nbody.simulate import scenario

    rng = np.random.default_rng(p["seed"])
    n = p["batch"]
    q0 = (np.tile(lwr4.HOME, (n, 1)) if p["configs"] == "home"
          else lwr4.random_configurations(rng, n))
    if p["push_direction"] is not None:
        direction = np.tile([float(x) for x in p["push_direction"].split(",")], (n, 1))
    else:
        direction = rng.normal(size=(n, 3))
    push = p["push"] * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    u_max = lwr4.velocity_limits() * p["velocity_limit_scale"]
    scs = jax.vmap(lambda q, f: scenario(
        q, f, stiffness=p["stiffness"], joint_damping=p["joint_damping"], u_max=u_max,
        activation_time=p["activation_time"], push_start=p["push_start"],
        push_duration=p["push_duration"]))(jnp.asarray(q0), jnp.asarray(push))
    n_steps = math.ceil(p["duration"] / lwr4.DT / p["record_every"]) * p["record_every"]
    return scs, n_steps


def _check_step_stability(m, scs):
    """The 1 ms semi-implicit Euler step of an undamped mode is stable only for omega dt < 2;
    refuse stiffnesses that put the arm's fastest mode (the flange) near that."""
    import mujoco
    import scipy.linalg

    d = mujoco.MjData(m)
    M = np.zeros((m.nv, m.nv))
    worst = 0.0
    for q0, k in zip(np.asarray(scs.q0), np.asarray(scs.stiffness)):
        d.qpos[:] = q0
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, M)
        worst = max(worst, float(np.sqrt(scipy.linalg.eigh(np.diag(k), M, eigvals_only=True).max())))
    _check(worst * m.opt.timestep < 1.5,
           f"--stiffness: the fastest mode (omega = {worst:.0f} rad/s) needs omega dt < 1.5 at "
           f"dt = {m.opt.timestep} s; lower the stiffness")


def run_batch(p, feedback):
    """Simulate the batch; returns (scenarios, trajectory, metrics) as numpy."""
    import jax

    from nbody.braking_metrics import metrics

    scs, n_steps = make_scenarios(p)
    m = lwr4.model(p["gravity"])
    _check_step_stability(m, scs)
    kw = {"controller": p["controller"], "feedback": feedback, "n_steps": n_steps,
          "record_every": p["record_every"]}
    if p["engine"] == "mjx":
        from nbody.simulate import mjx, rollout_batch

        mx = mjx.put_model(m)
        traj = jax.jit(lambda s: rollout_batch(mx, s, **kw))(scs)
    else:
        from nbody.native import rollout_native

        traj = rollout_native(m, scs, **kw)
    met = jax.vmap(lambda tr, a: metrics(tr, a, lwr4.DT))(traj, scs.activation_time)
    as_np = lambda tree: jax.tree.map(np.asarray, tree)
    return as_np(scs), as_np(traj), as_np(met)


def summary(met) -> dict:
    """The --json record: runs, never_braked, braking_time {median, p90, max}, max ratio."""
    bt = met.braking_time
    braked = bt[np.isfinite(bt)]
    times = None if braked.size == 0 else {
        "median": float(np.median(braked)), "p90": float(np.percentile(braked, 90)),
        "max": float(braked.max())}
    return {"runs": int(bt.size), "never_braked": int(bt.size - braked.size),
            "braking_time": times,
            "max_motor_velocity_ratio": float(met.max_motor_velocity_ratio.max())}


def command_line(p) -> str:
    """A command line that reproduces the run (every option spelled out)."""
    args = ["reachset", "brake"]
    for key, value in p.items():
        flag = "--" + key.replace("_", "-")
        if key == "as_json":
            args += ["--json"] if value else []
        elif key == "gravity":
            args.append("--gravity" if value else "--no-gravity")
        elif value is not None:
            args += [flag, str(value)]
    return shlex.join(args)


def dataset(p, feedback, scs, traj, met):
    import xarray as xr

    n_rec = traj.q.shape[1]
    time = np.arange(n_rec) * p["record_every"] * lwr4.DT
    dims, jdims = ("run", "time", "joint"), ("run", "joint")
    bt = np.where(np.isfinite(met.braking_time), met.braking_time, np.nan)
    data = {
        "q": (dims, traj.q, {"units": "rad"}),
        "qdot": (dims, traj.qdot, {"units": "rad/s"}),
        "theta_d": (dims, traj.theta_d, {"units": "rad", "long_name": "desired motor position"}),
        "phi": (dims, traj.theta_d - traj.q, {"units": "rad", "long_name": "deflection theta_d - q"}),
        "u": (dims, traj.u, {"units": "rad/s", "long_name": "motor velocity command"}),
        "braking_time": ("run", bt, {"units": "s", "long_name":
                                     "time after activation until all |qdot|, |phi| stay below "
                                     "1% of their peaks; NaN: never braked"}),
        "max_deflection": ("run", met.max_deflection, {"units": "rad"}),
        "max_motor_velocity_ratio": ("run", met.max_motor_velocity_ratio, {"units": "1"}),
        "energy_at_activation": ("run", met.energy_at_activation, {"units": "J"}),
        "energy_final": ("run", met.energy_final, {"units": "J"}),
        "max_command_excess": ("run", met.max_command_excess, {"units": "1", "long_name":
                               "max |u_i|/u_max,i - 1 before the safety clip (<= 0: bounds held)"}),
        "q0": (jdims, scs.q0, {"units": "rad"}),
        "push": (("run", "axis"), scs.push, {"units": "N s", "long_name": "end-effector impulse"}),
        "stiffness": (jdims, scs.stiffness, {"units": "Nm/rad"}),
        "u_max": (jdims, scs.u_max, {"units": "rad/s"}),
    }
    coords = {"run": np.arange(traj.q.shape[0], dtype=np.int32),
              "time": ("time", time, {"units": "s"}),
              "joint": np.arange(1, traj.q.shape[2] + 1, dtype=np.int32), "axis": ["x", "y", "z"]}
    attrs = {"engine": p["engine"],
             "feedback": f"{feedback.__module__}.{feedback.__qualname__}",
             "model": "LWR4-like 7-DOF arm, approximate link inertias (nbody/lwr4.py)",
             "dt": lwr4.DT}
    return xr.Dataset(data, coords=coords, attrs=attrs)


@click.command("brake", short_help="Push the elastic LWR4-like arm and brake it (Sec. IV-C).")
@click.option("--controller", type=click.Choice(CONTROLLERS), default="decoupled",
              show_default=True, help="Braking controller.")
@click.option("--stiffness", type=float, default=lwr4.STIFFNESS, show_default=True,
              help="Joint stiffness K_J [Nm/rad], all joints.")
@click.option("--joint-damping", type=float, default=0.0, show_default=True,
              help="Joint damping D_J [Nms/rad], all joints.")
@click.option("--velocity-limit-scale", type=float, default=1.0, show_default=True,
              help="Scale of the LWR4 joint velocity limits (110-204 deg/s).")
@click.option("--push", type=float, default=3.0, show_default=True,
              help="End-effector impulse [N s].")
@click.option("--push-direction", type=str, default=None,
              help="Impulse direction x,y,z (world); default: random per run.")
@click.option("--push-start", type=float, default=0.05, show_default=True, help="[s]")
@click.option("--push-duration", type=float, default=0.02, show_default=True, help="[s]")
@click.option("--configs", type=click.Choice(["random", "home"]), default="random",
              show_default=True, help="Initial configurations: random around home, or home.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--batch", type=int, default=16, show_default=True, help="Number of runs.")
@click.option("--activation-time", type=float, default=0.5, show_default=True,
              help="Braking controller on from this time [s].")
@click.option("--duration", type=float, default=1.5, show_default=True, help="[s]")
@click.option("--record-every", type=int, default=10, show_default=True,
              help="Subsampling of the stored time series [steps of 1 ms].")
@click.option("--gravity/--no-gravity", default=True, show_default=True,
              help="Gravity (always compensated).")
@click.option("--engine", type=click.Choice(ENGINES), default="mjx", show_default=True,
              help="mjx: batched MJX; native: the MuJoCo C engine (same results).")
@click.option("--out", type=str, default=None, help="Write the results to this .nc file.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def brake(**p):
    """Push the elastic LWR4-like arm and brake it (Sec. IV-C)."""
    _validate(p)
    feedback = resolve_feedback()
    scs, traj, met = run_batch(p, feedback)
    if p["out"] is not None:
        params = {k: v for k, v in p.items() if k not in ("out", "as_json")}
        write_netcdf(dataset(p, feedback, scs, traj, met), p["out"], params, command_line(p))
    s = summary(met)
    if p["as_json"]:
        click.echo(json.dumps(s, indent=2))
        return
    bt = s["braking_time"]
    click.echo(f"{s['runs']} runs, controller {p['controller']}, engine {p['engine']}: "
               f"{s['never_braked']} never braked")
    if bt is not None:
        click.echo(f"braking time [s]: median {bt['median']:.4g}, p90 {bt['p90']:.4g}, "
                   f"max {bt['max']:.4g}")
    click.echo(f"max motor velocity ratio {s['max_motor_velocity_ratio']:.6g}")
