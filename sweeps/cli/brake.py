"""`reachset brake`: batched braking runs of the elastic LWR4-like arm (Sec. IV-C, issue 6).

Each run: the arm rests at a configuration, is pushed at the end effector (a force impulse),
oscillates undamped, and the braking controller takes over at the activation time. The runs of
a batch differ in configuration and push direction (from --seed). Output: a NetCDF file with
subsampled time series, per-run metrics and a per-run status, and a summary (text or --json).
docs/cli.md documents the command, docs/data.md the file's variables.

Every run gets a status (``nbody.braking_metrics``): braked, never_braked, diverged (the state
left the valid range of ``nbody.lwr4.valid_state``) or at_rest. Statistics are over braked runs
only (null when there is none). A batch with a diverged run still prints its summary and
writes its file, then exits with EXIT_DIVERGED (3) and one line on stderr.

Inputs are checked before any compute (exit 2, one line naming the option and its range):
every number by its range (``sweeps.cli.validate``); the stiffness and joint damping against the
step-stability limit ``lwr4.MAX_OMEGA_DT`` at the batch's configurations; the push against the
push certain to leave the valid range (``lwr4.max_push``); the memory the batch would hold
against ``validate.memory_limit``. The runs are simulated in fixed blocks through the batching
layer (``sweeps.engine.batching``), so device memory is one block whatever --batch is.

NetCDF goes through the project's atomic writer ``sweeps.engine.output.write_netcdf`` (xarray,
scipy NetCDF-3 engine), with the provenance attributes command_line, reachset_version and
parameters.
"""

import math
import shlex

import click
import numpy as np

from nbody import lwr4, mjcf
from nbody.braking_metrics import (
    BRAKED,
    DIVERGED,
    STATUS_NAMES,
    limit_counts,
    status_attrs,
    status_counts,
)
from nbody.controller import CONTROLLERS
from sweeps.cli.validate import (
    BoundedFloat,
    BoundedInt,
    InputPath,
    check_memory,
    netcdf_path,
    number,
    plot_path,
    strict_json,
)
from sweeps.engine.numbers import user_float
from sweeps.engine.output import write_netcdf

ENGINES = ("mjx", "native")
EXIT_DIVERGED = 3  # some run diverged (the summary and file are still written)
MAX_BATCH = 10**6
MAX_DURATION = lwr4.MAX_STEPS * lwr4.DT  # s
MAX_PUSH = 1e4  # N s, the parse-time range; the binding bound is lwr4.max_push per run
BLOCK_PER_DEVICE = 64  # runs per device and launch (MJX); the native engine steps such blocks too
_MJX_BYTES_PER_RUN = 64 << 10  # MJX data, scenario and controller state of one run (generous)


class ControllerChoice(click.Choice):
    """--controller: the registered controllers (``nbody.controller.register_controller``),
    read when the option is parsed or --help is shown, so a registration made after this module
    was imported is a choice too."""

    def __init__(self):
        super().__init__((), case_sensitive=True)

    @property
    def choices(self):
        return tuple(CONTROLLERS)

    @choices.setter
    def choices(self, value):  # click.Choice.__init__ assigns it
        pass


class JointLimits(click.ParamType):
    """--phi-max PHI[,PHI...]: one deflection limit for every joint or one per joint [rad],
    each in (0, lwr4.PHI_MAX] (beyond it the model leaves its valid range anyway). The count
    is checked against the arm's joints once the model is known (`resolve_phi_max`)."""

    name = "PHI[,PHI...]"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        try:
            limits = tuple(user_float(x) for x in str(value).split(","))
        except ValueError:
            limits = ()
        if not limits or not all(math.isfinite(x) and 0.0 < x <= lwr4.PHI_MAX for x in limits):
            self.fail(
                "must be comma-separated deflection limits in (0, pi/2] rad (pi/2 = 1.5707963...), "
                f"one for every joint or one per joint, got {value!r}",
                param,
                ctx,
            )
        return limits


def resolve_phi_max(p) -> tuple | None:
    """The per-joint deflection limits [rad] of the run: --phi-max (one value for every joint,
    or one per joint of the arm), else the model file's reachset_deflection_limit (a joint
    without one: pi/2, the valid range), else None (no limits). A wrong count, or a file limit
    beyond pi/2, is one line naming the option (exit 2)."""
    arm = resolve_arm(p)
    given = p.get("phi_max")
    if given is not None:
        if len(given) not in (1, arm.n):
            raise click.BadParameter(
                f"{len(given)} deflection limits for the {arm.n} joints of {arm.name}; give one "
                f"for every joint or {arm.n}",
                param_hint="--phi-max",
            )
        return tuple(given) * (arm.n // len(given))
    limits = np.asarray(arm.deflection_limit, float)
    if not np.isfinite(limits).any():
        return None
    if np.any(np.isfinite(limits) & (limits > lwr4.PHI_MAX)):
        raise click.BadParameter(
            f"{arm.source}: reachset_deflection_limit must lie in (0, pi/2] rad "
            f"(pi/2 = 1.5707963...), got {_values(limits[np.isfinite(limits)])}",
            param_hint="--model",
        )
    return tuple(float(x) for x in np.minimum(limits, lwr4.PHI_MAX))


class Direction(click.ParamType):
    """x,y,z: three finite numbers, not all 0."""

    name = "x,y,z"

    def convert(self, value, param, ctx):
        if isinstance(value, np.ndarray):
            return value
        try:
            direction = np.array([user_float(x) for x in str(value).split(",")])
        except ValueError:
            direction = np.zeros(0)
        if (
            direction.shape != (3,)
            or not np.all(np.isfinite(direction))
            or not np.linalg.norm(direction) > 0
        ):
            self.fail(f"must be three finite numbers x,y,z, not all 0, got {value!r}", param, ctx)
        return direction


class JointValues(BoundedFloat):
    """One number for all joints, or one per joint x1,x2,...: each finite, in the range."""

    name = "x[,x...]"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        parts = str(value).split(",")
        try:
            values = tuple(user_float(x) for x in parts)
        except ValueError:
            self.fail(
                f"must be one number or one per joint (x1,x2,...), each in {self._range()}, got "
                f"{value!r}",
                param,
                ctx,
            )
        return tuple(super(JointValues, self).convert(x, param, ctx) for x in values)


_ARMS: dict = {}


def resolve_arm(p) -> mjcf.Arm:
    """The arm of --model (default: the built-in LWR4-like arm from nbody/models/lwr4.xml),
    with --stiffness, --joint-damping and --u-max replacing the file's per-joint values. A bad
    model, or a per-joint option with the wrong count, is one line naming the option (exit 2)."""
    overrides = {
        "stiffness": p.get("stiffness"),
        "joint_damping": p.get("joint_damping"),
        "velocity_limit": p.get("u_max"),
    }
    options = {"stiffness": "--stiffness", "joint_damping": "--joint-damping"}
    options["velocity_limit"] = "--u-max"
    key = (None if p.get("model") is None else str(p["model"]), tuple(overrides.items()))
    if key in _ARMS:
        return _ARMS[key]
    try:
        if p.get("model") is None:
            arm = mjcf.builtin(**overrides)
        else:
            arm = mjcf.load(p["model"], **overrides)
        _ARMS[key] = arm
        return arm
    except mjcf.ModelError as err:
        message = str(err)
        for key, option in options.items():
            if overrides[key] is not None and f"{mjcf.PREFIX}{key} " in message:
                raise click.BadParameter(message, param_hint=option) from None
        raise click.BadParameter(message, param_hint="--model") from None


def resolve_feedback():
    """The product 1-DOF braking law, reachset.feedback.brake_feedback."""
    try:
        from reachset.feedback import brake_feedback
    except ImportError:
        raise click.ClickException(
            "the 1-DOF braking law reachset.feedback.brake_feedback is not available yet"
        ) from None
    return brake_feedback


def _check(ok, message):
    if not ok:
        raise click.UsageError(message)


def n_steps_of(p) -> int:
    return math.ceil(round(p["duration"] / lwr4.DT, 9) / p["record_every"]) * p["record_every"]


def _validate(p):
    """The checks that involve several options (each single option is checked by its type)."""
    _check(
        p["activation_time"] < p["duration"],
        f"--activation-time ({number(p['activation_time'])} s) must be before --duration "
        f"({number(p['duration'])} s)",
    )
    push_end = lwr4.whole_steps(p["push_start"]) + lwr4.whole_steps(p["push_duration"])
    _check(  # the braked threshold is 1 % of the peaks before activation: the push's own
        lwr4.whole_steps(p["activation_time"]) >= push_end,
        f"--activation-time must be at least the push's end (--push-start + --push-duration = "
        f"{number(push_end * lwr4.DT)} s), got {number(p['activation_time'])} s",
    )
    steps = round(p["duration"] / lwr4.DT)
    _check(
        p["record_every"] <= max(1, steps),
        f"--record-every must lie in [1, {max(1, steps)}] (the run has {steps} steps of "
        f"{number(lwr4.DT)} s), got {p['record_every']}",
    )


def draw(p):
    """(q0 (batch, n), push (batch, 3), direction (batch, 3)) of the options p."""
    arm = resolve_arm(p)
    rng = np.random.default_rng(p["seed"])
    n = p["batch"]
    q0 = np.tile(arm.home, (n, 1)) if p["configs"] == "home" else arm.random_configurations(rng, n)
    if p["push_direction"] is not None:
        direction = np.tile(p["push_direction"], (n, 1))
    else:
        direction = rng.normal(size=(n, 3))
    push = p["push"] * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    return q0, push, direction


def make_scenarios(p):
    """Scenario leaves (batch axis first, numpy) and the step count for the options p."""
    from nbody.scenario import Scenario

    arm = resolve_arm(p)
    q0, push, _ = draw(p)
    n = p["batch"]
    u_max = np.asarray(arm.velocity_limit) * p["velocity_limit_scale"]
    tile = lambda x: np.tile(np.asarray(x, dtype=float), (n, 1))  # noqa: E731
    scs = Scenario(
        q0,
        push,
        tile(arm.stiffness),
        tile(arm.joint_damping),
        tile(u_max),
        np.full(n, p["activation_time"]),
        np.full(n, p["push_start"]),
        np.full(n, p["push_duration"]),
    )
    return scs, n_steps_of(p)


def _values(x) -> str:
    """Per-joint values as the options take them: one number if all are equal, else x1,x2,..."""
    x = np.asarray(x, dtype=float)
    return number(x[0]) if np.all(x == x[0]) else ",".join(number(v) for v in x)


def check_valid_range(p):
    """Refuse (exit 2) inputs certain to leave the valid range, naming the allowed range:
    the stiffness and damping against the step-stability limit at every configuration, and the
    push against ``lwr4.max_push`` of every run. Runs on the host before any compile."""
    arm = resolve_arm(p)
    m = arm.model(False)
    q0, _, direction = draw(p)
    q0 = np.unique(q0, axis=0)  # --configs home: one configuration
    k, c = np.asarray(arm.stiffness), np.asarray(arm.joint_damping)
    h = lwr4.step_number(q0, k, c, m)
    if np.max(h) > lwr4.MAX_OMEGA_DT:
        uniform = np.all(k == k[0]) and np.all(c / k == c[0] / k[0])
        ratio = float(np.max(c / k))
        if uniform:
            k_max = float(np.min(lwr4.max_stable_stiffness(q0, ratio, m)))
            allowed = f"allowed: (0, {number(k_max)}] Nm/rad for these configurations"
        else:
            f_max = float(np.min(lwr4.max_stable_stiffness(q0, ratio, m, shape=k)))
            allowed = f"allowed: at most {number(f_max)} times these stiffnesses"
        if np.any(c > 0) and lwr4.fastest_mode(q0, k, m).max() * lwr4.DT <= lwr4.MAX_OMEGA_DT:
            d_max = float(np.min(lwr4.max_stable_damping(q0, float(k[0]), m))) if uniform else None
            bound = (
                f"allowed: [0, {number(d_max)}] Nms/rad at this stiffness"
                if d_max is not None
                else "allowed: less damping"
            )
            raise click.BadParameter(
                f"the arm's fastest mode with {_values(c)} Nms/rad at {_values(k)} Nm/rad has a "
                f"step number {number(np.max(h))} > {lwr4.MAX_OMEGA_DT} (the {number(lwr4.DT)} s "
                f"step diverges); {bound}",
                param_hint="--joint-damping",
            )
        raise click.BadParameter(
            f"the arm's fastest mode at {_values(k)} Nm/rad has omega dt = {number(np.max(h))} > "
            f"{lwr4.MAX_OMEGA_DT} (the {number(lwr4.DT)} s step diverges); {allowed}",
            param_hint="--stiffness",
        )
    if p["push"] > 0:
        q0, direction = draw(p)[::2]
        pairs = np.unique(np.concatenate([q0, direction], axis=1), axis=0)
        n = arm.n
        bound = float(
            np.min(lwr4.max_push(pairs[:, :n], pairs[:, n:], k, p["push_duration"], m, arm.ee_id))
        )
        if p["push"] > bound:
            raise click.BadParameter(
                f"{number(p['push'])} N s is certain to leave the model's valid range "
                f"(|phi| <= {number(lwr4.PHI_MAX)} rad, |qdot| <= {number(lwr4.QDOT_MAX)} rad/s); "
                f"allowed: [0, {number(bound)}] N s for these runs at {_values(k)} Nm/rad and "
                f"--push-duration {number(p['push_duration'])} s",
                param_hint="--push",
            )


def memory_estimate(p) -> float:
    """Bytes the command would hold: per run the metrics (and, with --out, the recorded series
    and the dataset built from them), plus one block in flight per device."""
    import jax

    steps = n_steps_of(p)
    n_rec = steps // p["record_every"]
    series = n_rec * resolve_arm(p).n * 8 * 5  # q, qdot, theta_d, u, phi
    kept = 256 + (3 * series if p["out"] is not None else 0)  # result, dataset, writer copy
    devices = len(jax.local_devices())
    block = BLOCK_PER_DEVICE * devices
    full_rate = steps * resolve_arm(p).n * 8 * 4 if p.get("phi_max") else 0  # limits: every step
    in_flight = 2 * block * (steps * 5 * 8 + series + full_rate + _MJX_BYTES_PER_RUN)
    return float(p["batch"]) * kept + in_flight


def _per_run(controller, feedback, n_steps, record_every, gravity, series, arm, phi_max=None):
    """One run as a function of its Scenario's scalars (for ``batching.evaluate``). With
    phi_max (a tuple, --phi-max) the run is recorded at every step for its deflection ratio
    and the series are subsampled afterwards (the same steps as record_every)."""
    import jax.numpy as jnp

    from nbody.braking_metrics import metrics, settle_step
    from nbody.scenario import scenario_from_scalars
    from nbody.simulate import rollout

    mx = _mjx_model(arm, gravity)
    ee = arm.ee_id

    def one(*scalars):
        sc = scenario_from_scalars(*scalars, n=arm.n)
        traj = rollout(
            mx,
            sc,
            controller=controller,
            feedback=feedback,
            n_steps=n_steps,
            record_every=record_every if phi_max is None else 1,
            phi_max=None if phi_max is None else jnp.asarray(phi_max),
            ee_body=ee,
        )
        limits = {}
        if phi_max is not None:
            limits = _limit_metrics(traj, sc.activation_time, phi_max)
            traj = traj._replace(**{f: getattr(traj, f)[::record_every] for f in _SERIES})
        out = limits | {
            "metrics": metrics(traj, sc.activation_time, lwr4.DT),
            "settle": settle_step(traj.qdot_peak, traj.phi_peak, sc.activation_time, lwr4.DT),
        }
        if series:
            out["series"] = (traj.q, traj.qdot, traj.theta_d, traj.u)
        return out

    return one


_SERIES = ("q", "qdot", "theta_d", "u")


def _limit_metrics(traj, activation_time, phi_max):
    """max_deflection_ratio over the run, from activation on and at activation, of a full-rate
    Trajectory."""
    import jax.numpy as jnp

    from nbody.braking_metrics import deflection_ratio

    limits = jnp.asarray(phi_max, dtype=float)
    k_act = jnp.round(activation_time / lwr4.DT).astype(int)
    at = (traj.q[k_act][None], traj.theta_d[k_act][None])  # the activation step alone
    return {
        "max_deflection_ratio": deflection_ratio(traj.q, traj.theta_d, limits),
        "braking_deflection_ratio": deflection_ratio(traj.q, traj.theta_d, limits, k_act),
        "activation_deflection_ratio": deflection_ratio(*at, limits),
    }


_MODELS: dict = {}
_RUNNERS: dict = {}


def _mjx_model(arm, gravity):
    key = (arm.xml, arm.file, gravity)
    if key not in _MODELS:
        from nbody.simulate import mjx

        _MODELS[key] = mjx.put_model(arm.model(gravity))
    return _MODELS[key]


def run_batch(p, feedback):
    """Simulate the batch in blocks; returns (scenarios, series or None, metrics) as numpy.
    series: (q, qdot, theta_d, u), each (batch, n_rec, 7), kept only with --out."""
    import jax

    from nbody.braking_metrics import Metrics, metrics
    from nbody.scenario import Scenario, scenario_columns
    from sweeps.engine import batching

    arm = resolve_arm(p)
    scs, n_steps = make_scenarios(p)
    series = p["out"] is not None or p.get("plot") is not None
    key = (
        p["controller"],
        feedback,
        n_steps,
        p["record_every"],
        p["gravity"],
        series,
        arm,
        p.get("phi_max"),
    )
    if p["engine"] == "mjx":
        if key not in _RUNNERS:  # one function object per shape: batching caches its compile
            _RUNNERS[key] = _per_run(*key)
        from sweeps.studies.braking import evaluate, lapack_safe_devices

        devices = len(jax.local_devices()) if lapack_safe_devices() else 1
        block = batching.fixed_block(-(-p["batch"] // devices), BLOCK_PER_DEVICE)
        out = evaluate(_RUNNERS[key], scenario_columns(scs), block)
        met = Metrics(*out["metrics"])
        # a braked run's time as the host computes it (settle step * DT - activation, float64),
        # not as XLA fused it inside the program: the same bits as the engine-agnostic metrics
        braked = met.status == BRAKED
        host = out["settle"] * lwr4.DT - scs.activation_time
        met = met._replace(braking_time=np.where(braked, host, met.braking_time))
        _keep_limits(p, out)
        return scs, out.get("series"), met
    from nbody.native import rollout_native

    one = jax.vmap(lambda tr, a: metrics(tr, a, lwr4.DT))  # eager, op by op, as always
    parts, recorded, limits = [], [], []
    phi_max = p.get("phi_max")
    for lo in range(0, p["batch"], BLOCK_PER_DEVICE):
        part = Scenario(*(x[lo : lo + BLOCK_PER_DEVICE] for x in scs))
        traj = rollout_native(
            arm.model(p["gravity"]),
            part,
            controller=p["controller"],
            feedback=feedback,
            n_steps=n_steps,
            record_every=p["record_every"] if phi_max is None else 1,
            phi_max=phi_max,
            ee_body=arm.ee_id,
        )
        if phi_max is not None:
            limits.append(
                jax.tree.map(
                    np.asarray,
                    jax.vmap(lambda tr, a: _limit_metrics(tr, a, phi_max))(
                        traj, part.activation_time
                    ),
                )
            )
            traj = traj._replace(**{f: getattr(traj, f)[:, :: p["record_every"]] for f in _SERIES})
        parts.append(jax.tree.map(np.asarray, one(traj, part.activation_time)))
        if series:
            recorded.append((traj.q, traj.qdot, traj.theta_d, traj.u))
    met = Metrics(*(np.concatenate(x) for x in zip(*parts, strict=True)))
    rec = tuple(np.concatenate(x, axis=0) for x in zip(*recorded, strict=True)) if series else None
    _keep_limits(p, {k: np.concatenate([x[k] for x in limits]) for k in _RATIOS} if limits else {})
    return scs, rec, met


_LIMITS: dict = {}  # the last run_batch's deflection ratios (--phi-max), for summary and dataset
_RATIOS = ("max_deflection_ratio", "braking_deflection_ratio", "activation_deflection_ratio")


def _keep_limits(p, out):
    _LIMITS.clear()
    if p.get("phi_max") is not None:
        _LIMITS.update({k: np.asarray(out[k], float) for k in _RATIOS} | {"phi_max": p["phi_max"]})


def summary(met, limits=None) -> dict:
    """The --json record: runs, counts per status (they sum to runs), never_braked, braking
    time {median, p90, max} and the largest motor-velocity ratio over braked runs only (null
    when no run braked), and every run's status and braking time (0 at rest; null when never
    braked or diverged)."""
    status = np.asarray(met.status)
    counts = status_counts(status)
    braked = status == 0
    bt = np.asarray(met.braking_time)[braked]
    times = (
        None
        if bt.size == 0
        else {
            "median": float(np.median(bt)),
            "p90": float(np.percentile(bt, 90)),
            "max": float(bt.max()),
        }
    )
    ratio = np.asarray(met.max_motor_velocity_ratio)[braked]
    limits = _limits_of(limits)
    return {
        "runs": int(status.size),
        "status": counts,
        "never_braked": counts["never_braked"],
        "diverged": counts["diverged"],
        "at_rest": counts["at_rest"],
        "braking_time": times,
        "max_motor_velocity_ratio": float(ratio.max()) if ratio.size else None,
        **deflection_summary(status, limits),
        "run_status": [STATUS_NAMES[int(s)] for s in status],
        "run_braking_time": np.asarray(met.braking_time, dtype=float),
    }  # inf, NaN: null


def deflection_summary(status, limits) -> dict:
    """The --phi-max fields of the --json record (absent without --phi-max): the largest
    max_i,t |phi_i| / phi_max,i over the valid (not diverged) runs, over the whole run and
    from activation on, the runs past a limit (ratio > 1) in each, and every run's ratio; with
    the ratios at activation (`limits["activation"]`), the runs already past a limit there and
    those within it there that went past it while braking (the law's excess from an admissible
    start: within the limits is necessary for the modal B's of docs/nbody.md, not sufficient)."""
    if not limits:
        return {}
    valid = np.asarray(status) != DIVERGED
    whole, braking = (np.asarray(limits[k], float) for k in ("run", "braking"))
    at = limits.get("activation")
    start = {}
    if at is not None:
        at = np.asarray(at, float)
        start = {
            "runs_over_limit_at_activation": limit_counts(at[valid])["exceeded"],
            "runs_exceeding_from_within_at_activation": int(
                np.sum(valid & (at <= 1.0) & (braking > 1.0))
            ),
            "run_deflection_ratio_activation": at,
        }
    return {
        "max_deflection_ratio": float(whole[valid].max()) if valid.any() else None,
        "deflection_limit": {
            "phi_max": [float(x) for x in limits["phi_max"]],
            "runs_exceeding": limit_counts(whole[valid])["exceeded"],
            "runs_exceeding_while_braking": limit_counts(braking[valid])["exceeded"],
            "max_deflection_ratio_while_braking": float(braking[valid].max())
            if valid.any()
            else None,
            "run_max_deflection_ratio": whole,
            **start,
        },
    }


def _limits_of(limits):
    """{"run", "braking", "phi_max"} of an explicit dict, or of the last run_batch (--phi-max)."""
    if limits is not None:
        return limits
    if not _LIMITS:
        return None
    return {
        "run": _LIMITS["max_deflection_ratio"],
        "braking": _LIMITS["braking_deflection_ratio"],
        "activation": _LIMITS["activation_deflection_ratio"],
        "phi_max": _LIMITS["phi_max"],
    }


def command_line(p) -> str:
    """A command line that reproduces the run (every option spelled out)."""
    args = ["reachset", "brake"]
    for key, value in p.items():
        flag = "--" + key.replace("_", "-")
        if key == "as_json":
            args += ["--json"] if value else []
        elif key == "gravity":
            args.append("--gravity" if value else "--no-gravity")
        elif key in ("push_direction", "phi_max") and value is not None:
            args += [flag, ",".join(repr(float(x)) for x in value)]
        elif isinstance(value, tuple):
            args += [flag, ",".join(repr(float(x)) for x in value)]
        elif value is not None:
            args += [flag, str(value)]
    return shlex.join(args)


UNITS = {
    "braking_time": "s",
    "run_braking_time": "s",
    "max_motor_velocity_ratio": "1 (max_i |u_i| / u_max,i over the run)",
    "stiffness": "Nm/rad",
    "joint_damping": "Nms/rad",
    "u_max": "rad/s",
    "push": "N s",
    "push_start": "s",
    "push_duration": "s",
    "activation_time": "s",
    "duration": "s",
    "dt": "s",
    "record_every": "steps of dt",
}


def scenario_record(p, arm, feedback) -> dict:
    """What the batch ran, in the user's units (UNITS): the controller, the 1-DOF law, the
    model and its joints, per-joint stiffness, damping and motor velocity limits as used (after
    --velocity-limit-scale), the push and the times."""
    return {
        "controller": p["controller"],
        "feedback": f"{feedback.__module__}.{feedback.__qualname__}",
        "engine": p["engine"],
        "model": arm.name,
        "model_file": None if p.get("model") is None else str(p["model"]),
        "joints": list(arm.joints),
        "stiffness": list(arm.stiffness),
        "joint_damping": list(arm.joint_damping),
        "u_max": [float(x) * p["velocity_limit_scale"] for x in arm.velocity_limit],
        "push": p["push"],
        "push_direction": None
        if p["push_direction"] is None
        else [float(x) for x in p["push_direction"]],
        "push_start": p["push_start"],
        "push_duration": p["push_duration"],
        "activation_time": p["activation_time"],
        "duration": p["duration"],
        "dt": lwr4.DT,
        "record_every": p["record_every"],
        "gravity": p["gravity"],
        "configs": p["configs"],
        "seed": p["seed"],
        "batch": p["batch"],
    }


def dataset(p, feedback, scs, series, met):
    import xarray as xr

    arm = resolve_arm(p)
    q, qdot, theta_d, u = series
    n_rec = q.shape[1]
    time = np.arange(n_rec) * p["record_every"] * lwr4.DT
    dims, jdims = ("run", "time", "joint"), ("run", "joint")
    bt = np.where(np.isfinite(met.braking_time), met.braking_time, np.nan)

    def var(dim, values, units, long_name):
        return (dim, values, {"units": units, "long_name": long_name})

    data = {
        "q": var(dims, q, "rad", "link position"),
        "qdot": var(dims, qdot, "rad/s", "link velocity"),
        "theta_d": var(dims, theta_d, "rad", "desired motor position"),
        "phi": var(dims, theta_d - q, "rad", "deflection theta_d - q"),
        "u": var(dims, u, "rad/s", "motor velocity command"),
        "status": ("run", np.asarray(met.status, np.int8), status_attrs()),
        "braking_time": var(
            "run",
            bt,
            "s",
            "time after activation until all |qdot|, |phi| stay below "
            "1% of their peaks before activation; 0: at rest; NaN: never braked or "
            "diverged (see status)",
        ),
        "max_deflection": var("run", met.max_deflection, "rad", "max_i,t |phi_i| over the run"),
        "max_motor_velocity_ratio": var(
            "run", met.max_motor_velocity_ratio, "1", "max_i,t |u_i| / u_max,i"
        ),
        "energy_at_activation": var(
            "run", met.energy_at_activation, "J", "kinetic + elastic energy at activation"
        ),
        "energy_final": var("run", met.energy_final, "J", "kinetic + elastic energy at the end"),
        "max_command_excess": var(
            "run",
            met.max_command_excess,
            "1",
            "max |u_i|/u_max,i - 1 before the safety clip (<= 0: bounds held)",
        ),
        "q0": var(jdims, scs.q0, "rad", "initial configuration"),
        "push": var(("run", "axis"), scs.push, "N s", "end-effector impulse"),
        "stiffness": var(jdims, scs.stiffness, "Nm/rad", "joint stiffness K_J"),
        "joint_damping": var(jdims, scs.joint_damping, "Nms/rad", "joint damping D_J"),
        "u_max": var(jdims, scs.u_max, "rad/s", "motor velocity limit theta_dot_max"),
        "joint_name": ("joint", np.array(arm.joints, dtype=object), {"long_name": "joint name"}),
    }
    coords = {
        "run": ("run", np.arange(q.shape[0], dtype=np.int32), {"units": "1", "long_name": "run"}),
        "time": ("time", time, {"units": "s", "long_name": "time"}),
        "joint": (
            "joint",
            np.arange(1, q.shape[2] + 1, dtype=np.int32),
            {"units": "1", "long_name": "joint number (model order)"},
        ),
        "axis": ("axis", ["x", "y", "z"], {"long_name": "world axis"}),
    }
    if _LIMITS:
        ratio = {"units": "1", "long_name": "max_i,t |phi_i| / phi_max,i over the run (> 1: past "
                 "a limit; NaN: diverged)"}  # fmt: skip
        data["max_deflection_ratio"] = ("run", _LIMITS["max_deflection_ratio"], ratio)
        at = {"units": "1", "long_name": "max_i |phi_i| / phi_max,i at activation (> 1: past a "
              "limit before the braking law starts; NaN: diverged)"}  # fmt: skip
        data["deflection_ratio_activation"] = ("run", _LIMITS["activation_deflection_ratio"], at)
        limit = {"units": "rad", "long_name": "joint deflection limit (--phi-max)"}
        data["phi_max"] = ("joint", np.asarray(_LIMITS["phi_max"], float), limit)
    counts = status_counts(met.status)
    model = (
        "LWR4-like 7-DOF arm, approximate link inertias (nbody/lwr4.py, nbody/models/lwr4.xml)"
        if p.get("model") is None
        else arm.describe()
    )
    attrs = {
        "Conventions": "CF-1.10",
        "engine": p["engine"],
        "controller": p["controller"],
        "feedback": f"{feedback.__module__}.{feedback.__qualname__}",
        "model": model,
        "dt": lwr4.DT,
        "activation_time": p["activation_time"],
        **{f"runs_{name}": n for name, n in counts.items()},
    }
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _seconds(lo, hi, lo_open=False):
    return BoundedFloat(lo, hi, lo_open=lo_open)


class StepSeconds(BoundedFloat):
    """A time [s] in [lo, hi] that is a whole number of the simulation's steps (the push and the
    activation are counted in steps: a fraction of one would be dropped or added silently)."""

    def convert(self, value, param, ctx):
        x = super().convert(value, param, ctx)
        if lwr4.whole_steps(x) is None:
            self.fail(
                f"must be a whole number of {number(lwr4.DT * 1e3)} ms steps in {self._range()} "
                f"s, got {value!r}",
                param,
                ctx,
            )
        return x


@click.command(
    "brake",
    short_help="Push the elastic LWR4-like arm and brake it (Sec. IV-C).",
    epilog=f"Exit status: 0 all runs valid; 2 bad input (nothing run or written); "
    f"{EXIT_DIVERGED} some run diverged (summary and file still written, one "
    f"line on stderr).",
)
@click.option(
    "--controller",
    type=ControllerChoice(),
    default="decoupled",
    show_default=True,
    help="Braking controller (nbody.controller registry).",
)
@click.option(
    "--model",
    type=InputPath((".xml",), "an MJCF model"),
    default=None,
    help="MJCF file of the arm (hinge joints; per-joint stiffness and velocity limits as "
    "<custom> numerics, docs/cli.md); default: the built-in LWR4-like arm (nbody/models/lwr4.xml).",
)
@click.option(
    "--stiffness",
    type=JointValues(0.0, 1e6, lo_open=True),
    default=None,
    help="Joint stiffness K_J [Nm/rad]: one value for all joints or one per joint; default: the "
    f"model's (built-in arm: {lwr4.STIFFNESS:g}). At most the step-stability limit omega_max dt "
    f"<= {lwr4.MAX_OMEGA_DT} (built-in arm: about 520 Nm/rad).",
)
@click.option(
    "--joint-damping",
    type=JointValues(0.0, 1e6),
    default=None,
    help="Joint damping D_J [Nms/rad]: one value or one per joint (lowers the step-stability "
    "limit); default: the model's (built-in arm: 0).",
)
@click.option(
    "--u-max",
    type=JointValues(0.0, 1e4, lo_open=True),
    default=None,
    help="Motor velocity limits theta_dot_max [rad/s]: one value or one per joint; default: the "
    "model's (built-in arm: the LWR4's 110-204 deg/s).",
)
@click.option(
    "--velocity-limit-scale",
    type=BoundedFloat(1e-3, 1e3),
    default=1.0,
    show_default=True,
    help="Scale of the motor velocity limits (the model's or --u-max).",
)
@click.option(
    "--push",
    type=BoundedFloat(0.0, MAX_PUSH),
    default=3.0,
    show_default=True,
    help="End-effector impulse [N s]; a push certain to leave the valid range "
    "(nbody.lwr4.max_push) is refused.",
)
@click.option(
    "--push-direction",
    type=Direction(),
    default=None,
    help="Impulse direction x,y,z (world); default: random per run.",
)
@click.option(
    "--push-start",
    type=StepSeconds(0.0, MAX_DURATION),
    default=0.05,
    show_default=True,
    help="[s], whole 1 ms steps",
)
@click.option(
    "--push-duration",
    type=StepSeconds(lwr4.DT, MAX_DURATION),
    default=0.02,
    show_default=True,
    help="[s], whole 1 ms steps, at least one",
)
@click.option(
    "--configs",
    type=click.Choice(["random", "home"]),
    default="random",
    show_default=True,
    help="Initial configurations: random around home, or home.",
)
@click.option("--seed", type=BoundedInt(0, 2**63 - 1), default=0, show_default=True)
@click.option(
    "--batch",
    type=BoundedInt(1, MAX_BATCH),
    default=16,
    show_default=True,
    help="Number of runs (simulated in blocks; memory checked up front).",
)
@click.option(
    "--activation-time",
    type=StepSeconds(0.0, MAX_DURATION),
    default=0.5,
    show_default=True,
    help="Braking controller on from this time [s], whole 1 ms steps, at least the push's end.",
)
@click.option(
    "--duration", type=_seconds(lwr4.DT, MAX_DURATION), default=1.5, show_default=True, help="[s]"
)
@click.option(
    "--record-every",
    type=BoundedInt(1, lwr4.MAX_STEPS),
    default=10,
    show_default=True,
    help="Subsampling of the stored time series [steps of 1 ms], at most the run's steps.",
)
@click.option(
    "--gravity/--no-gravity", default=True, show_default=True, help="Gravity (always compensated)."
)
@click.option(
    "--engine",
    type=click.Choice(ENGINES),
    default="mjx",
    show_default=True,
    help="mjx: batched MJX; native: the MuJoCo C engine (same results).",
)
@click.option(
    "--phi-max",
    type=JointLimits(),
    default=None,
    help="Joint deflection limits [rad]: one for all joints or one per joint, each in (0, pi/2]. "
    "The limits of the decoupled-limited controllers (default there: pi/2), and the summary "
    "reports max_deflection_ratio = max_i,t |phi_i|/phi_max,i and the runs past a limit.",
)
@click.option("--out", type=netcdf_path(), default=None, help="Write the results to this .nc file.")
@click.option(
    "--plot",
    type=plot_path(),
    default=None,
    help="Draw run 0 as Fig. 13-style traces (theta_d, q, phi, qdot over time) to this file.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def brake(**p):
    """Push the elastic LWR4-like arm and brake it (Sec. IV-C).

    Every run gets a status: braked, never_braked, diverged (left the valid range: non-finite,
    |qdot| > 500 rad/s or |phi| > pi/2) or at_rest. Statistics are over braked runs only.
    """
    _validate(p)
    p["phi_max"] = resolve_phi_max(p)
    check_memory(
        memory_estimate(p),
        f"--batch {p['batch']} of {n_steps_of(p)} steps"
        + (f" recorded every {p['record_every']} into --out" if p["out"] else ""),
        option="--batch",
    )
    check_valid_range(p)
    arm = resolve_arm(p)
    feedback = resolve_feedback()
    scs, series, met = run_batch(p, feedback)
    if p["out"] is not None or p["plot"] is not None:
        ds = dataset(p, feedback, scs, series, met)
    if p["out"] is not None:
        params = {
            k: (str(v) if k == "model" and v is not None else v)
            for k, v in p.items()
            if k not in ("out", "as_json", "plot")
        }
        params = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in params.items()}
        ds.attrs["command_line_expanded"] = command_line(p)  # every option spelled out
        write_netcdf(ds, str(p["out"]), params)  # command_line: exactly as typed
    if p["plot"] is not None:
        from sweeps.engine.output import save_figure
        from sweeps.plots_braking import braking_figure

        save_figure(braking_figure(ds), p["plot"], dpi=130)
    s = summary(met) | {"scenario": scenario_record(p, arm, feedback), "units": UNITS}
    if p["as_json"]:
        click.echo(strict_json(s, indent=2))
    else:
        counts = s["status"]
        click.echo(
            f"{s['runs']} runs of {arm.name}, controller {p['controller']}, engine {p['engine']}: "
            + ", ".join(f"{n} {name.replace('_', ' ')}" for name, n in counts.items())
        )
        bt = s["braking_time"]
        if bt is not None:
            click.echo(
                f"braking time [s] of the braked runs: median {bt['median']:.4g}, "
                f"p90 {bt['p90']:.4g}, max {bt['max']:.4g}"
            )
            click.echo(
                f"max motor velocity ratio of the braked runs {s['max_motor_velocity_ratio']:.6g}"
            )
        else:
            click.echo("no run braked: no braking-time statistics")
        if counts["at_rest"]:
            click.echo(f"{counts['at_rest']} runs at rest (nothing moved): braking time 0")
    diverged = int(np.sum(np.asarray(met.status) == DIVERGED))
    if diverged:
        click.echo(
            f"reachset: error: {diverged} of {s['runs']} runs diverged (left the valid "
            f"range: non-finite, |qdot| > {number(lwr4.QDOT_MAX)} rad/s or |phi| > "
            f"{number(lwr4.PHI_MAX)} rad); they are excluded from the statistics",
            err=True,
        )
        # SystemExit, not click.exceptions.Exit: sweeps.cli.main drops the code cli.main returns
        raise SystemExit(EXIT_DIVERGED)
