"""The "braking" study of `reachset sweep` (issue 7, item 4): how suboptimal is the n-DOF law?

Each point is one scenario of the LWR4-like arm (``nbody.lwr4``): a random configuration around
HOME, an end-effector push (random direction, magnitude uniform in [push.min, push.max] N s, over
push_duration from push_start), free undamped oscillation, and braking from activation_time on.
Every point is braked by each controller in ``controllers`` (any registered controller,
``nbody.controller.register_controller``; default: all of them), by batched MJX
(``nbody.simulate``) through the one batching layer ``sweeps.engine.batching.evaluate`` (on one
device where several CPU devices would hang in jaxlib's LAPACK kernels: ``evaluate``),
and the coupled linearized optimum (``nbody.lp_bound``) is computed from the state at
activation. Axes: stiffness K_J [Nm/rad, all joints], velocity_limit_scale (x the LWR4 limits)
and joint_damping D_J [Nms/rad], each a number, list or range (``sweeps.engine.config.axis``),
combined by product or zip; every cell holds ``scenarios.per_cell`` replicates, so the dims are
(*axes, "replicate"). A fourth axis, phi_max [rad, all joints, in (0, lwr4.PHI_MAX]] (issue 16,
docs/nbody.md), sets the joint deflection limits: the "decoupled-limited" controllers use them,
every run then records every step and reports max_deflection_ratio (from activation on), and
the LP is also solved within the limits (lp_bound_limited, gap_limited).

Any arm (issue 16, item 5): ``[scenarios] model = "FILE.xml"`` takes a user's MJCF arm of hinge
joints (``nbody.mjcf``, as ``reachset brake --model``): configurations around its home, the push
on its end-effector body, per-joint stiffness, damping and motor limits from the file where no
axis sets them (an axis sets every joint), and its deflection limits where there is no phi_max
axis (then n limit columns, one per joint). Without ``model`` the built-in arm of ``nbody.lwr4``.

Braking time (``nbody.braking_metrics.braking_time``): the first time after activation from
which max_i |qdot_i| and max_i |phi_i| stay below 1 % of their peaks. Here the peaks are those
before activation, i.e. of the push's free oscillation: the same thresholds for every controller
of a scenario and for the LP's target box (a controller that raises the deflection after
activation does not get a laxer threshold). inf: not braked within ``horizon``; NaN: the run
diverged (``status``); 0: at rest (nothing to brake). gap = braking time / lp_bound, the
measured "slightly suboptimal" of Sec. IV.

Status per point and controller (``status``, int8 with flag_values/flag_meanings,
``nbody.braking_metrics``): braked, never_braked, diverged (left ``nbody.lwr4.valid_state``),
at_rest; ``status_report`` counts them. A diverged run is never counted as braked, and the
figure's statistics skip it. Configs certain to diverge are refused: a stiffness (with the
joint damping) beyond the step-stability limit ``lwr4.MAX_OMEGA_DT``, a push.min beyond
``lwr4.max_push`` of every sampled scenario.

Reproducibility. A point's randomness comes from ``numpy.random.default_rng([seed, index])``
(flat point index), so it does not depend on chunking. The simulation runs in fixed-size
batches of ``scenarios.block`` points per device aligned to multiples of the block in the flat
index: a point is always computed in the same batch at the same lane, whatever chunk asked for
it (a chunk that does not align computes the whole blocks it touches), on any device count. The
LP is plain numpy/scipy per point. Hence equal configs give bit-identical datasets for any
chunking, resume or device count.

Cost. One compile per controller (10-20 s each), then about 1.3e5 (off, damping injection) and
3.5e4 (the three laws) env-steps/s on one CPU core; MJX on CPU keeps about one core busy. The
LPs (about 5 dense HiGHS solves a point) run in a thread pool (``lp_threads``; HiGHS releases the
GIL) while the next block is simulated, so on 2 cores they cost little extra wall time. The
example (5 controllers x 1200 scenarios) took 4.7 min wall, 429 s CPU, on 2 cores (9.6 min
while other jobs loaded them; docs/data.md describes the variables).
"""

import math
from concurrent.futures import ThreadPoolExecutor
from functools import cache
from typing import NamedTuple

import numpy as np

from nbody import lwr4
from nbody.braking_metrics import BRAKED_FRACTION, DIVERGED, status_attrs, status_counts
from nbody.controller import CONTROLLERS
from sweeps.engine.config import (
    NONNEGATIVE,
    POSITIVE,
    Axes,
    ConfigError,
    check_keys,
    get,
    parse_axes,
    table_of,
)

AXES = {
    "stiffness": POSITIVE,
    "velocity_limit_scale": POSITIVE,
    "joint_damping": NONNEGATIVE,
    "phi_max": POSITIVE,
}
DEFAULTS = {
    "stiffness": lwr4.STIFFNESS,
    "velocity_limit_scale": 1.0,
    "joint_damping": 0.0,
    "phi_max": lwr4.PHI_MAX,
}
AXIS_ATTRS = {  # CF attributes of the swept parameters
    "stiffness": {"long_name": "stiffness K_J of every joint", "units": "N m/rad"},
    "velocity_limit_scale": {"long_name": "scale of the motor velocity limits", "units": "1"},
    "joint_damping": {"long_name": "joint damping D_J of every joint", "units": "N m s/rad"},
    "phi_max": {"long_name": "deflection limit phi_max of every joint", "units": "rad"},
}
ALL_CONTROLLERS = CONTROLLERS  # the registry, live: a registered controller is a study choice
SCENARIO_KEYS = (
    "per_cell",
    "push",
    "push_start",
    "push_duration",
    "activation_time",
    "horizon",
    "block",
    "gravity",
    "model",
)
STUDY_KEYS = ("controllers", "lp_bound", "lp_rest_every", "lp_threads")
PUSH_SAMPLE = 32  # scenarios drawn at parse time to check push.min against lwr4.max_push


class BrakingSpec(NamedTuple):
    axes: Axes
    seed: int
    per_cell: int
    push_min: float
    push_max: float
    push_start: float
    push_duration: float
    activation_time: float
    horizon: float
    block: int
    gravity: bool
    controllers: tuple
    lp_bound: bool
    lp_rest_every: int
    lp_threads: int
    model: str | None = None  # [scenarios] model: an MJCF file (nbody.mjcf); None: nbody.lwr4

    @property
    def arm(self):
        """The ``nbody.mjcf.Arm`` of ``model`` (None: the built-in arm of ``nbody.lwr4``)."""
        return None if self.model is None else _arm(self.model)

    @property
    def n_joints(self) -> int:
        return lwr4.N_JOINTS if self.model is None else self.arm.n

    @property
    def k_activation(self) -> int:
        return round(self.activation_time / lwr4.DT)

    @property
    def n_steps(self) -> int:
        return self.k_activation + round(self.horizon / lwr4.DT)

    @property
    def limits(self) -> bool:
        """Whether the study has deflection limits (issue 16): a phi_max axis, or a model whose
        file gives reachset_deflection_limit."""
        if "phi_max" in self.axes.names:
            return True
        return self.model is not None and bool(np.isfinite(self.arm.deflection_limit).any())


# --- config ------------------------------------------------------------------------------------


def _scenarios(table: dict) -> dict:
    p = "scenarios"
    check_keys(table, SCENARIO_KEYS, p)
    pos = {"check": lambda x: 0 < x < math.inf, "why": "must be > 0 and finite"}
    nonneg = {"check": lambda x: 0 <= x < math.inf, "why": "must be >= 0 and finite"}
    out = {
        "per_cell": get(
            table,
            "per_cell",
            int,
            p,
            default=100,
            check=lambda n: 1 <= n <= 10**6,
            why="must be from 1 to 10^6",
        ),
        "push_start": get(table, "push_start", "number", p, default=0.05, **nonneg),
        "push_duration": get(table, "push_duration", "number", p, default=0.02, **pos),
        "activation_time": get(table, "activation_time", "number", p, default=0.3, **pos),
        "horizon": get(table, "horizon", "number", p, default=1.5, **pos),
        "block": get(
            table,
            "block",
            int,
            p,
            default=128,
            check=lambda b: 1 <= b <= 4096,
            why="must be from 1 to 4096",
        ),
        "gravity": get(table, "gravity", bool, p, default=True),
        "model": _model_key(table),
    }
    push = get(table, "push", (dict, float, int), p, default={"min": 1.0, "max": 5.0})
    if isinstance(push, dict):
        check_keys(push, ("min", "max"), f"{p}.push")
        lo = get(push, "min", "number", f"{p}.push", **nonneg)
        hi = get(push, "max", "number", f"{p}.push", **nonneg)
        if hi < lo:
            raise ConfigError(f"{p}.push.max", f"must be >= push.min = {lo}, got {hi}")
    else:
        lo = hi = get(table, "push", "number", p, **nonneg)
    if hi <= 0:
        raise ConfigError(f"{p}.push", "the push must not be 0 (nothing to brake)")
    out |= {"push_min": lo, "push_max": hi}
    if out["push_duration"] < lwr4.DT:
        raise ConfigError(
            f"{p}.push_duration",
            f"must be at least one step ({lwr4.DT:g} s), got {out['push_duration']!r}",
        )
    steps = {}
    for key in ("push_start", "push_duration", "activation_time", "horizon"):
        steps[key] = lwr4.whole_steps(out[key])  # the push, too, is counted in steps
        if steps[key] is None:
            raise ConfigError(
                f"{p}.{key}",
                f"must be a whole number of {lwr4.DT * 1e3:g} ms steps, got {out[key]!r}",
            )
    if steps["push_start"] + steps["push_duration"] > steps["activation_time"]:
        raise ConfigError(  # in steps: 0.05 + 0.01 > 0.06 in floating point
            f"{p}.activation_time",
            "must be at least the push's end (push_start + "
            f"push_duration = {out['push_start'] + out['push_duration']:g} s), "
            f"got {out['activation_time']:g}",
        )
    if round((out["activation_time"] + out["horizon"]) / lwr4.DT) > lwr4.MAX_STEPS:
        raise ConfigError(
            f"{p}.horizon",
            f"activation_time + horizon must be at most {lwr4.MAX_STEPS * lwr4.DT:g} s",
        )
    return out


@cache
def _arm(path: str):
    from nbody import mjcf

    return mjcf.load(path)


def _model_key(table: dict) -> str | None:
    """[scenarios] model: an MJCF file of hinge joints with the elastic joints' data as custom
    numerics (``nbody.mjcf``, docs/cli.md "Your own arm"); relative paths from the working
    folder. A file that cannot be used is one ConfigError naming the key."""
    from nbody import mjcf

    path = get(table, "model", str, "scenarios", default=None)
    if path is None:
        return None
    try:
        _arm(path)
    except mjcf.ModelError as err:
        raise ConfigError("scenarios.model", str(err)) from None
    return path


def _study(table: dict) -> dict:
    p = "study"
    check_keys(table, STUDY_KEYS, p)
    controllers = get(
        table,
        "controllers",
        list,
        p,
        default=list(CONTROLLERS),
        check=bool,
        why="must not be empty",
    )
    for i, c in enumerate(controllers):
        if not isinstance(c, str) or c not in CONTROLLERS:
            raise ConfigError(
                f"{p}.controllers[{i}]",
                f"unknown controller {c!r}; choose from {', '.join(CONTROLLERS)}",
            )
    if len(set(controllers)) != len(controllers):
        raise ConfigError(f"{p}.controllers", "lists a controller twice")
    return {
        "controllers": tuple(controllers),
        "lp_bound": get(table, "lp_bound", bool, p, default=True),
        "lp_rest_every": get(
            table,
            "lp_rest_every",
            int,
            p,
            default=0,
            check=lambda n: 0 <= n <= 10**9,
            why="must be >= 0",
        ),
        "lp_threads": get(
            table,
            "lp_threads",
            int,
            p,
            default=2,
            check=lambda n: 1 <= n <= 64,
            why="must be from 1 to 64",
        ),
    }


def _check_stiffness(axes: Axes, arm=None) -> None:
    """Refuse stiffness/damping beyond the step-stability limit (``lwr4.step_number`` at HOME;
    it varies by < 3 % over the configurations the study draws). With an MJCF arm: at its home
    configuration, with its per-joint values where an axis does not set them."""
    if arm is not None:
        return _check_arm_stiffness(axes, arm)

    def values(name):
        return (
            np.asarray(axes.values[name], dtype=float)
            if name in axes.names
            else np.array([DEFAULTS[name]])
        )

    k, c = values("stiffness"), values("joint_damping")
    worst_k, worst_c = float(k.max()), float(c.max())
    h = float(lwr4.step_number(lwr4.HOME, worst_k, worst_c))
    if h <= lwr4.MAX_OMEGA_DT:
        return
    if worst_c > 0 and float(lwr4.step_number(lwr4.HOME, worst_k)) <= lwr4.MAX_OMEGA_DT:
        d_max = float(lwr4.max_stable_damping(lwr4.HOME, worst_k))
        raise ConfigError(
            "axes.joint_damping",
            f"{worst_c:g} Nms/rad at stiffness {worst_k:g} "
            f"gives the arm's fastest mode a step number {h:.2f} > "
            f"{lwr4.MAX_OMEGA_DT} (the {lwr4.DT:g} s step diverges); use "
            f"joint_damping <= {d_max:.3g}",
        )
    k_max = float(lwr4.max_stable_stiffness(lwr4.HOME, worst_c / worst_k))
    raise ConfigError(
        "axes.stiffness",
        f"the arm's fastest mode at {worst_k:g} Nm/rad has omega "
        f"dt = {h:.2f} with dt = {lwr4.DT} s (at most {lwr4.MAX_OMEGA_DT} for the "
        f"1 ms step); use stiffness <= {k_max:.0f}",
    )


def _check_arm_stiffness(axes: Axes, arm) -> None:
    """``_check_stiffness`` for an MJCF arm: ``lwr4.step_number`` of the arm at its home for
    every stiffness x damping of the axes (the file's per-joint values where no axis sets them);
    the error names the axis, or scenarios.model where the file's own values are too stiff."""
    m = arm.model(False)
    k_set = np.asarray(axes.values["stiffness"], float) if "stiffness" in axes.names else None
    c_set = (
        np.asarray(axes.values["joint_damping"], float) if "joint_damping" in axes.names else None
    )
    ks = [np.full(arm.n, x) for x in k_set] if k_set is not None else [np.asarray(arm.stiffness)]
    cs = (
        [np.full(arm.n, x) for x in c_set] if c_set is not None else [np.asarray(arm.joint_damping)]
    )
    for k in ks:
        for c in cs:
            h = float(lwr4.step_number(np.asarray(arm.home), k, c, m))
            if h <= lwr4.MAX_OMEGA_DT:
                continue
            key = "axes.stiffness" if k_set is not None else "scenarios.model"
            ratio = float(np.max(c / k))
            k_max = float(
                lwr4.max_stable_stiffness(np.asarray(arm.home), ratio, m, shape=k / k.max())
            )
            raise ConfigError(
                key,
                f"the fastest mode of {arm.name} at its home configuration has a step number "
                f"{h:.2f} > {lwr4.MAX_OMEGA_DT} with stiffness up to {k.max():g} Nm/rad (the "
                f"{lwr4.DT:g} s step diverges); use stiffness <= {k_max:.4g} Nm/rad",
            )


def _check_limits(axes: Axes, arm=None) -> None:
    """phi_max [rad, all joints] must lie in (0, lwr4.PHI_MAX]: beyond it the model is invalid.
    The same for a model file's finite deflection limits (used where there is no phi_max axis;
    an infinite one, no limit given, becomes lwr4.PHI_MAX there)."""
    if arm is not None and "phi_max" not in axes.names:
        worst = max((x for x in arm.deflection_limit if math.isfinite(x)), default=0.0)
        if worst > lwr4.PHI_MAX:
            raise ConfigError(
                "scenarios.model",
                f"{arm.source}: reachset_deflection_limit must be in (0, {lwr4.PHI_MAX:.4g}] rad "
                f"(the model's valid range), got {worst:g}",
            )
    if "phi_max" in axes.names:
        worst = float(np.max(np.asarray(axes.values["phi_max"], dtype=float)))
        if worst > lwr4.PHI_MAX:
            raise ConfigError(
                "axes.phi_max",
                f"must be in (0, {lwr4.PHI_MAX:.4g}] rad (the model's valid range), got {worst:g}",
            )


def _check_push(spec: "BrakingSpec") -> None:
    """Refuse a push.min certain to leave the valid range at every scenario: above
    ``lwr4.max_push`` of each of PUSH_SAMPLE drawn scenarios at every stiffness of the axis."""
    if spec.push_min <= 0:
        return
    index = np.arange(min(PUSH_SAMPLE, spec.axes.size() * spec.per_cell))
    drawn = [draw(spec.seed, int(i), 1.0, 1.0, spec.arm) for i in index]
    q0 = np.array([d[0] for d in drawn])
    direction = np.array([d[1] for d in drawn])
    ks = (
        np.asarray(spec.axes.values["stiffness"], dtype=float)
        if "stiffness" in spec.axes.names
        else np.array([DEFAULTS["stiffness"]])
    )
    arm = spec.arm
    if arm is None:
        bound = max(float(np.max(lwr4.max_push(q0, direction, k, spec.push_duration))) for k in ks)
    else:
        m = arm.model(False)
        if "stiffness" not in spec.axes.names:
            ks = [np.asarray(arm.stiffness)]
        bound = max(
            float(np.max(lwr4.max_push(q0, direction, k, spec.push_duration, m, arm.ee_id)))
            for k in ks
        )
    if spec.push_min > bound:
        raise ConfigError(
            "scenarios.push",
            f"min = {spec.push_min:g} N s is certain to leave the "
            f"model's valid range (|phi| <= {lwr4.PHI_MAX:.4g} rad, |qdot| <= "
            f"{lwr4.QDOT_MAX:g} rad/s) at every scenario; allowed: push.min <= "
            f"{bound:.4g} N s at push_duration {spec.push_duration:g} s",
        )


# --- scenarios ---------------------------------------------------------------------------------


def _axis_values(spec: BrakingSpec, index: np.ndarray) -> dict:
    """stiffness, velocity_limit_scale, joint_damping at flat points `index` (any order)."""
    cell = index // spec.per_cell
    n_cells = spec.axes.size()
    pts = {n: np.empty(index.size) for n in spec.axes.names}
    for c in np.unique(cell):  # Axes.points takes a range; cells repeat per_cell times
        at = cell == c
        for n, v in spec.axes.points(int(c) % n_cells, int(c) % n_cells + 1).items():
            pts[n][at] = v[0]
    return {n: pts[n] if n in pts else np.full(index.size, DEFAULTS[n]) for n in AXES}


def draw(seed: int, index: int, push_min: float, push_max: float, arm=None):
    """(q0 (n,) [rad], push (3,) [N s]) of flat point `index`, from default_rng([seed, index]);
    q0 around the arm's home (``Arm.random_configurations``; None: the built-in arm)."""
    rng = np.random.default_rng([seed, index])
    configs = lwr4.random_configurations if arm is None else arm.random_configurations
    q0 = configs(rng, 1)[0]
    direction = rng.normal(size=3)
    magnitude = rng.uniform(push_min, push_max)
    return q0, magnitude * direction / np.linalg.norm(direction)


def scenario_arrays(spec: BrakingSpec, index: np.ndarray) -> dict:
    """numpy inputs of the points `index`: q0, push, stiffness, velocity_limit_scale, u_max,
    joint_damping."""
    drawn = [draw(spec.seed, int(i), spec.push_min, spec.push_max, spec.arm) for i in index]
    ax = _axis_values(spec, index)
    arm = spec.arm
    limits = lwr4.velocity_limits() if arm is None else np.asarray(arm.velocity_limit)
    out = {
        "q0": np.array([d[0] for d in drawn]),
        "push": np.array([d[1] for d in drawn]),
        **ax,
        "u_max": ax["velocity_limit_scale"][:, None] * limits[None, :],
    }
    if arm is not None:  # per joint: the arm's values where no axis sets them (all joints)
        for key in ("stiffness", "joint_damping"):
            if key not in spec.axes.names:
                out[key] = np.tile(np.asarray(getattr(arm, key)), (index.size, 1))
        if "phi_max" not in spec.axes.names and spec.limits:
            limit = np.minimum(np.asarray(arm.deflection_limit), lwr4.PHI_MAX)  # inf: none
            out["phi_max"] = np.tile(limit, (index.size, 1))
    return out


def columns(spec: BrakingSpec, arrays: dict) -> list:
    """The point function's input columns: the Scenario's, then phi_max with a phi_max axis."""
    from nbody.scenario import scenario_columns

    cols = scenario_columns(scenarios_of(spec, arrays))
    if not spec.limits:
        return cols
    phi_max = np.asarray(arrays["phi_max"], dtype=float)
    if spec.model is None:  # one column: the axis value, all joints
        return cols + [phi_max]
    full = np.broadcast_to(phi_max.reshape(len(phi_max), -1), (len(phi_max), spec.n_joints))
    return cols + [full[:, i] for i in range(spec.n_joints)]


def scenarios_of(spec_like, arrays: dict):
    """The batched ``nbody.scenario.Scenario`` (numpy leaves) of `arrays` (see scenario_arrays)."""
    from nbody.scenario import Scenario

    n, joints = arrays["q0"].shape
    full = lambda x: np.broadcast_to(  # noqa: E731
        np.asarray(x, dtype=float).reshape(n, -1),
        (n, joints),
    )
    return Scenario(
        np.asarray(arrays["q0"], dtype=float),
        np.asarray(arrays["push"], dtype=float),
        full(arrays["stiffness"]),
        full(arrays["joint_damping"]),
        np.asarray(arrays["u_max"], dtype=float),
        np.full(n, float(spec_like.activation_time)),
        np.full(n, float(spec_like.push_start)),
        np.full(n, float(spec_like.push_duration)),
    )


# --- simulation --------------------------------------------------------------------------------


@cache
def _mjx_model(gravity: bool, model: str | None = None):
    from nbody.simulate import mjx

    return mjx.put_model(_native_model(gravity, model))


def run_summary(traj, k_activation: int, record_every: int, dt: float, phi_max=None) -> dict:
    """Per-run results from one Trajectory: braking time against the pre-activation peaks and
    the run's status (NaN time if it diverged, 0 at rest), the peaks, the largest
    motor-velocity ratio and command excess, and the state at activation. With phi_max (a
    full-rate Trajectory, record_every = 1): max_i |phi_i| / phi_max,i from activation on and at
    activation."""
    import jax.numpy as jnp

    from nbody.braking_metrics import braking_time, deflection_ratio, reference_peaks, run_status

    peaks = reference_peaks(traj.qdot_peak, traj.phi_peak, k_activation * dt, dt)
    at = k_activation // record_every
    settle = braking_time(traj.qdot_peak, traj.phi_peak, k_activation * dt, dt, peaks=peaks)
    status, time = run_status(settle, traj.qdot_peak, traj.phi_peak, peaks)
    return {
        "braking_time": time,
        "status": status,
        "qdot_peak": peaks[0],
        "phi_peak": peaks[1],
        "max_motor_velocity_ratio": jnp.max(traj.ratio),
        "max_command_excess": jnp.max(traj.excess),
        "q_activation": traj.q[at],
        "qdot_activation": traj.qdot[at],
        "phi_activation": traj.theta_d[at] - traj.q[at],
    } | _limit_summary(traj, k_activation, record_every, phi_max, deflection_ratio)


def _limit_summary(traj, k_activation, record_every, phi_max, deflection_ratio) -> dict:
    if phi_max is None:
        return {}
    import jax.numpy as jnp

    if record_every != 1:
        raise ValueError("deflection ratios need the full-rate states (record_every = 1)")
    at = jnp.max(jnp.abs(traj.theta_d[k_activation] - traj.q[k_activation]) / phi_max)
    return {
        "max_deflection_ratio": deflection_ratio(traj.q, traj.theta_d, phi_max, k_activation),
        "deflection_ratio_activation": at,
    }


@cache
def point_function(
    controller: str,
    n_steps: int,
    k_activation: int,
    gravity: bool,
    traced_gain: bool = False,
    traced_limits: bool = False,
    model: str | None = None,
):
    """One scenario's run as a function of its Scenario's scalars (``nbody.scenario``), for
    ``sweeps.engine.batching``; cached, so each (controller, shape) compiles once. With
    ``traced_gain`` it takes the damping-injection zeta as a last (shared) argument; with
    ``traced_limits`` the deflection limit phi_max [rad, all joints] as the last one, records
    every step and returns the deflection ratios (``run_summary``). With ``model`` (an MJCF
    file, ``nbody.mjcf``) the arm of that file, n joints: its Scenario's columns are those of n
    joints and the limits come as n columns (one per joint)."""
    import jax.numpy as jnp

    from nbody.scenario import n_columns, scenario_from_scalars
    from nbody.simulate import rollout
    from reachset.feedback import brake_feedback

    mx = _mjx_model(gravity, model)
    n = lwr4.N_JOINTS if model is None else _arm(model).n
    ee_body = None if model is None else _arm(model).ee_id
    n_cols = n_columns(n)
    record = 1 if traced_limits else math.gcd(k_activation, n_steps)

    def one(*args):
        sc = scenario_from_scalars(*args[:n_cols], n=n)
        gain = args[n_cols] if traced_gain else None
        phi_max = None
        if traced_limits and model is None:
            phi_max = jnp.broadcast_to(args[-1], sc.q0.shape)
        elif traced_limits:
            phi_max = jnp.stack(args[-n:])
        traj = rollout(
            mx,
            sc,
            controller=controller,
            feedback=brake_feedback,
            n_steps=n_steps,
            record_every=record,
            damping_gain=gain,
            phi_max=phi_max,
            ee_body=ee_body,
        )
        return run_summary(traj, k_activation, record, lwr4.DT, phi_max)

    return one


def _fn(spec, controller):
    return point_function(
        controller,
        spec.n_steps,
        spec.k_activation,
        spec.gravity,
        traced_limits=spec.limits,
        model=spec.model,
    )


def lapack_safe_devices() -> bool:
    """Whether ``batching.evaluate`` may run the braking programs on every local device.

    Not on several CPU devices with jaxlib < 0.11: the controllers' batched eigh/cholesky
    (jaxlib's LAPACK kernels) split their batch over XLA's intra-op thread pool and wait for the
    pieces on a pool thread (``ParallelBatchMap``). That pool has one thread per core, and
    ``xla_env.use_all_cores`` makes one device per core, so with every device inside such a
    kernel no thread is left to run the pieces: the process hangs at 0 % CPU (seen on the
    2-core machine: both ``tf_XLAEigen`` threads in ``lapack_dsyevd_ffi`` -> ``ParallelBatchMap``
    -> ``BlockingCounter::Wait``). jaxlib 0.11 runs the pieces inline."""
    import jax

    if len(jax.local_devices()) == 1 or jax.default_backend() != "cpu":
        return True
    try:
        major, minor = (int(x) for x in jax.lib.__version__.split(".")[:2])
    except (AttributeError, ValueError):
        return False
    return (major, minor) >= (0, 11)


def _max_devices():
    return None if lapack_safe_devices() else 1


def evaluate(fn, cols, block: int) -> dict:
    """``batching.evaluate`` of fn over the columns, `block` points per device, on every local
    device, or on one where several CPU devices would hang in LAPACK (``lapack_safe_devices``).
    A point's result depends on the block size only, so both give the same bits."""
    from sweeps.engine import batching

    return batching.evaluate(
        fn, *cols, block_per_device=block, progress=False, max_devices=_max_devices()
    )


def compile_runners(spec: "BrakingSpec") -> float:
    """Compile every controller's executable for the spec's block (concurrently: XLA compiles
    release the GIL, so on 2 cores the five compiles take about half their sequential time);
    returns the wall time. ``compute`` then finds them in the batching layer's cache."""
    import time

    from nbody.scenario import n_columns
    from sweeps.engine import batching

    t0 = time.perf_counter()
    n = spec.n_joints
    limit_cols = (1 if spec.model is None else n) if spec.limits else 0
    cols = [np.float64(0.0)] * (n_columns(n) + limit_cols)

    def one(c):
        batching.compiled(
            _fn(spec, c), *cols, block_per_device=spec.block, max_devices=_max_devices()
        )

    with ThreadPoolExecutor(len(spec.controllers)) as pool:
        list(pool.map(one, spec.controllers))
    return time.perf_counter() - t0


# --- LP bound ----------------------------------------------------------------------------------


@cache
def _decoupled_time():
    import jax

    from nbody.decoupled_time import decoupled_braking_time

    return jax.jit(decoupled_braking_time)


def lp_point(
    q_a,
    qdot_a,
    phi_a,
    stiffness,
    joint_damping,
    u_max,
    tol_qdot,
    tol_phi,
    hint,
    t_max,
    gravity,
    rest,
    phi_max=None,
    model=None,
):
    """(bound [s], LPs, rest time [s] or nan, decoupled optimum [s], limited bound [s] or nan)
    of one scenario, with M from MuJoCo at q_a: the LP to the 1 % box, with `rest` also to exact
    rest, the decoupled problem's optimum (``nbody.decoupled_time``; nan with joint damping)
    and, with phi_max, the LP to the 1 % box within the deflection limits
    (``lp_bound.braking_bound_limited``)."""
    from nbody import lp_bound

    if not (
        np.all(np.isfinite(q_a)) and np.all(np.isfinite(qdot_a)) and np.all(np.isfinite(phi_a))
    ):
        return _no_state()  # the run diverged before activation: no state to bound
    M = lwr4.mass_matrix(q_a, _native_model(gravity, model))
    n = len(q_a)
    stiffness = np.broadcast_to(np.asarray(stiffness, dtype=float), (n,))
    joint_damping = np.broadcast_to(np.asarray(joint_damping, dtype=float), (n,))
    args = (M, stiffness, joint_damping, u_max, qdot_a, phi_a, lwr4.DT)
    stats: dict = {}
    bound = lp_bound.braking_bound(
        *args, tol_qdot=tol_qdot, tol_phi=tol_phi, t_max=t_max, t_hint=hint, stats=stats
    )
    t_rest = math.nan
    if rest:
        t_rest = lp_bound.braking_bound(
            *args, t_max=t_max, t_hint=bound if math.isfinite(bound) else None
        )
    t_dec = math.nan
    if not np.any(joint_damping):
        t_dec = float(_decoupled_time()(M, stiffness, np.asarray(u_max), qdot_a, phi_a))
    t_lim = math.nan
    if phi_max is not None:
        t_lim = lp_bound.braking_bound_limited(
            *args,
            np.broadcast_to(np.asarray(phi_max, dtype=float), (n,)),
            tol_qdot=tol_qdot,
            tol_phi=tol_phi,
            t_max=t_max,
            t_hint=bound,
        )
    return bound, stats.get("lps", 0), t_rest, t_dec, t_lim


@cache
def _native_model(gravity: bool, model: str | None = None):
    return lwr4.model(gravity) if model is None else _arm(model).model(gravity)


# --- the study ---------------------------------------------------------------------------------


class BrakingStudy:
    """n-DOF braking scenarios x controllers, with the LP bound (see the module docstring)."""

    def parse(self, doc: dict) -> BrakingSpec:
        check_keys(doc, ("sweep", "axes", "scenarios", "study"))
        seed = doc["sweep"].get("seed", 0)
        axes = parse_axes(table_of(doc, "axes", required=False), AXES, seed=seed)
        sc = _scenarios(table_of(doc, "scenarios", required=False))
        arm = None if sc["model"] is None else _arm(sc["model"])
        _check_stiffness(axes, arm)
        _check_limits(axes, arm)
        st = _study(table_of(doc, "study", required=False))
        spec = BrakingSpec(axes=axes, seed=seed, **sc, **st)
        _check_push(spec)
        return spec

    def size(self, spec: BrakingSpec) -> int:
        return spec.axes.size() * spec.per_cell

    def dims(self, spec: BrakingSpec) -> tuple:
        return (*spec.axes.dims(), "replicate")

    def coords(self, spec: BrakingSpec) -> dict:
        """Every coordinate with its CF units and long_name (strings: long_name only)."""
        return spec.axes.coords(AXIS_ATTRS) | {
            "replicate": (
                "replicate",
                np.arange(spec.per_cell, dtype=np.int32),
                {"long_name": "index of the random run within its cell", "units": "1"},
            ),
            "controller": ("controller", np.array(spec.controllers), {"long_name": "controller"}),
            "joint": (
                "joint",
                np.arange(1, spec.n_joints + 1, dtype=np.int32),
                {"long_name": "joint number, base to tip", "units": "1"},
            ),
            "axis": ("axis", np.array(["x", "y", "z"]), {"long_name": "Cartesian axis"}),
        }

    def chunk_size(self, spec: BrakingSpec) -> int:
        return 2 * spec.block

    def block_size(self, spec: BrakingSpec) -> int:
        return spec.block

    def variables(self, spec: BrakingSpec) -> dict:
        c, j = ("controller",), ("joint",)
        return {
            "braking_time": (
                c,
                {
                    "units": "s",
                    "long_name": "time after activation until all "
                    "|qdot|, |phi| stay below 1% of their pre-activation peaks; "
                    "inf: not within the horizon; NaN: diverged; 0: at rest "
                    "(see status)",
                },
            ),
            "status": (c, status_attrs()),
            "gap": (
                c,
                {
                    "units": "1",
                    "long_name": "braking_time / lp_bound; NaN: no bound (lp_bound inf or "
                    "NaN); inf: never braked",
                },
            ),
            "max_motor_velocity_ratio": (
                c,
                {"units": "1", "long_name": "max_i,t |theta_dot_d,i| / theta_dot_max,i"},
            ),
            "max_command_excess": (
                c,
                {"units": "1", "long_name": "max |u_i|/u_max,i - 1 before the safety clip"},
            ),
            "lp_bound": (
                (),
                {
                    "units": "s",
                    "long_name": "coupled linearized optimum: least time "
                    "into the 1% box, exact-ZOH LP at activation (nbody.lp_bound)",
                },
            ),
            "lp_rest": (
                (),
                {
                    "units": "s",
                    "long_name": "the same LP to exact rest (NaN: not "
                    "computed; see study.lp_rest_every)",
                },
            ),
            "decoupled_optimum": (
                (),
                {
                    "units": "s",
                    "long_name": "exact-rest optimum of the "
                    "paper's decoupled problem at activation (modal box of "
                    "Algorithm 1, per-mode time-optimal; "
                    "nbody.decoupled_time)",
                },
            ),
            "lp_solves": ((), {"units": "1", "long_name": "LPs solved for lp_bound"}),
            "q0": (j, {"units": "rad", "long_name": "initial configuration"}),
            "push": (("axis",), {"units": "N s", "long_name": "end-effector impulse"}),
            "q_activation": (j, {"units": "rad", "long_name": "link position at activation"}),
            "qdot_activation": (
                j,
                {"units": "rad/s", "long_name": "link velocity at activation"},
            ),
            "phi_activation": (j, {"units": "rad", "long_name": "deflection at activation"}),
            "qdot_peak": (
                (),
                {"units": "rad/s", "long_name": "max_i,t |qdot_i| before activation"},
            ),
            "phi_peak": ((), {"units": "rad", "long_name": "max_i,t |phi_i| before activation"}),
        } | (self._limit_variables() if spec.limits else {})

    @staticmethod
    def _limit_variables() -> dict:
        c = ("controller",)
        return {
            "max_deflection_ratio": (
                c,
                {
                    "units": "1",
                    "long_name": "max_i,t |phi_i| / phi_max over the braking (from activation "
                    "on); > 1: a joint past its limit; NaN: diverged",
                },
            ),
            "deflection_ratio_activation": (
                (),
                {"units": "1", "long_name": "max_i |phi_i| / phi_max at activation"},
            ),
            "lp_bound_limited": (
                (),
                {
                    "units": "s",
                    "long_name": "coupled linearized optimum within |phi_i| <= phi_max at every "
                    "step: least time into the 1% box (nbody.lp_bound.braking_bound_limited); "
                    "inf: none within the horizon",
                },
            ),
            "gap_limited": (
                c,
                {
                    "units": "1",
                    "long_name": "braking_time / lp_bound_limited; NaN where "
                    "lp_bound_limited is inf (no admissible braking within the limits) or NaN",
                },
            ),
        }

    def attrs(self, spec: BrakingSpec) -> dict:
        from nbody import damping

        model = (
            "LWR4-like 7-DOF arm, approximate link inertias (nbody/lwr4.py)"
            if spec.model is None
            else spec.arm.describe()
        )
        return {
            "model": model,
            "dt": lwr4.DT,
            "damping_injection_zeta": str(damping.TUNED_ZETA),
            "feedback": "reachset.feedback.brake_feedback",
            "braked_fraction": BRAKED_FRACTION,
        } | ({} if spec.model is None else _model_attrs(spec.arm))

    def summary(self, spec: BrakingSpec, ds) -> str:
        """Runs per status and controller of a finished study (``status_report``), for the
        sweep's closing message."""
        return status_report(ds)

    def failures(self, spec: BrakingSpec, ds) -> str | None:
        """One line when runs diverged (the CLI then exits 3, as `reachset brake` does)."""
        diverged = {
            str(c): int(np.sum(ds.status.sel(controller=c).values == DIVERGED))
            for c in ds.controller.values
        }
        if not any(diverged.values()):
            return None
        runs = int(ds.status.sel(controller=ds.controller.values[0]).size)
        return "runs diverged (left the valid range; status 2, NaN braking time): " + ", ".join(
            f"{c} {n} of {runs}" for c, n in diverged.items() if n
        )

    def compute(self, spec: BrakingSpec, lo: int, hi: int) -> dict:
        """Results at flat points lo..hi-1. The aligned blocks the range touches are simulated
        a group at a time (one block per local device, through ``batching.evaluate``); the LPs
        of a group run in a thread pool while the next group simulates."""
        import jax

        b = spec.block
        first, last = lo // b, -(-hi // b)
        group = b * (len(jax.local_devices()) if lapack_safe_devices() else 1)
        parts = []
        with ThreadPoolExecutor(spec.lp_threads) as pool:
            for start in range(first * b, last * b, group):
                parts.append(
                    self._block(spec, np.arange(start, min(start + group, last * b)), pool)
                )
            for p in parts:
                lp = p.pop("lp")
                n = p["q0"].shape[0]
                nan = np.full(n, np.nan)
                bound, solves, rest, dec, lim = (
                    lp.result() if lp else (nan, np.zeros(n, np.int32), nan, nan, nan)
                )
                p |= {
                    "lp_bound": bound,
                    "lp_solves": solves,
                    "lp_rest": rest,
                    "decoupled_optimum": dec,
                }
                if spec.limits:
                    p["lp_bound_limited"] = lim
        out = {
            n: np.concatenate([p[n] for p in parts])[lo - first * b : hi - first * b]
            for n in parts[0]
        }
        out["gap"] = gap(out["braking_time"], out["lp_bound"])
        if spec.limits:
            out["gap_limited"] = gap(out["braking_time"], out["lp_bound_limited"])
        return out

    def _block(self, spec: BrakingSpec, index: np.ndarray, pool) -> dict:
        """Simulate aligned blocks with every controller and queue their LPs on `pool`."""
        arrays = scenario_arrays(spec, index)
        cols = columns(spec, arrays)
        runs = {c: evaluate(_fn(spec, c), cols, spec.block) for c in spec.controllers}
        ref = runs[spec.controllers[0]]

        def stack(name):
            return np.stack([runs[c][name] for c in spec.controllers], axis=1)

        times = stack("braking_time")
        out = {
            "braking_time": times,
            "status": stack("status").astype(np.int8),
            "max_motor_velocity_ratio": stack("max_motor_velocity_ratio"),
            "max_command_excess": stack("max_command_excess"),
            "q0": arrays["q0"],
            "push": arrays["push"],
            **{
                n: ref[n]
                for n in (
                    "q_activation",
                    "qdot_activation",
                    "phi_activation",
                    "qdot_peak",
                    "phi_peak",
                )
            },
        }
        if spec.limits:
            out["max_deflection_ratio"] = stack("max_deflection_ratio")
            out["deflection_ratio_activation"] = ref["deflection_ratio_activation"]
        out["lp"] = _LpBlock(spec, index, arrays, ref, times, pool) if spec.lp_bound else None
        return out


def gap(braking_time, bound):
    """braking_time / bound per controller (points x controllers), NaN where there is no bound
    (inf: none within the horizon; NaN: not computed or the run diverged before activation),
    not 0 (t / inf read as infinitely better than the optimum); inf: never braked."""
    bound = np.asarray(bound, float)[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.isfinite(bound), braking_time / bound, np.nan)


def status_report(ds) -> str:
    """One line per controller of a braking-study dataset: runs per status (they sum to the
    scenarios), e.g. ``decoupled: 1190 braked, 10 never braked, 0 diverged, 0 at rest``."""
    lines = []
    for c in ds.controller.values:
        counts = status_counts(ds.status.sel(controller=c).values)
        lines.append(
            f"{c}: " + ", ".join(f"{n} {name.replace('_', ' ')}" for name, n in counts.items())
        )
    return "\n".join(lines)


def _model_attrs(arm) -> dict:
    """Provenance of a study's model file: its SHA-256 (of the text as read) and its joints'
    data as used."""
    import hashlib

    return {
        "model_sha256": hashlib.sha256(arm.xml.encode()).hexdigest(),
        "model_joints": ", ".join(arm.joints),
        "model_stiffness": str(list(arm.stiffness)),
        "model_joint_damping": str(list(arm.joint_damping)),
        "model_velocity_limit": str(list(arm.velocity_limit)),
        "model_deflection_limit": str(list(arm.deflection_limit)),
    }


def _no_state():
    """`lp_point`'s result without a state to bound."""
    return math.nan, 0, math.nan, math.nan, math.nan


def _point(values, i):
    """Point i of a per-point (scalar: all joints) or per-point-and-joint array."""
    v = np.asarray(values, dtype=float)[i]
    return float(v) if v.ndim == 0 else v


class _LpBlock:
    """The LPs of one block, queued on a thread pool; ``result()`` -> (bound, solves, rest,
    decoupled optimum). The exact-rest LP runs at points whose flat index is a multiple of
    ``lp_rest_every`` (0: none)."""

    def __init__(self, spec, index, arrays, ref, times, pool):
        # the fastest controller: the LP search starts there (a diverged run's NaN is no hint)
        hints = np.where(np.isnan(times), np.inf, times).min(axis=1)
        # a run that left the valid range before activation (a deflection past pi/2, say, with
        # a finite state) has no state to bound: no LP, NaN bounds (as for a non-finite state)
        valid = lwr4.valid_state(ref["qdot_peak"], ref["phi_peak"])
        self.futures = [
            pool.submit(_no_state)
            if not valid[i]
            else pool.submit(
                lp_point,
                ref["q_activation"][i],
                ref["qdot_activation"][i],
                ref["phi_activation"][i],
                _point(arrays["stiffness"], i),
                _point(arrays["joint_damping"], i),
                arrays["u_max"][i],
                BRAKED_FRACTION * float(ref["qdot_peak"][i]),
                BRAKED_FRACTION * float(ref["phi_peak"][i]),
                float(hints[i]),
                spec.horizon,
                spec.gravity,
                spec.lp_rest_every > 0 and index[i] % spec.lp_rest_every == 0,
                _point(arrays["phi_max"], i) if spec.limits else None,
                spec.model,
            )
            for i in range(len(hints))
        ]

    def result(self):
        res = [f.result() for f in self.futures]
        return (
            np.array([r[0] for r in res]),
            np.array([r[1] for r in res], np.int32),
            np.array([r[2] for r in res]),
            np.array([r[3] for r in res]),
            np.array([r[4] for r in res]),
        )
