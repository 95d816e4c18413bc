"""The "joint" study of `reachset sweep`: 1-DOF joints over parameter axes (the study protocol
is described in `sweeps.engine.runner`; this module imports only `sweeps.engine.batching` and
`sweeps.engine.config` from the engine).

Config tables (every key checked; see docs/cli.md, "reachset sweep"):

* `[axes]`: swept parameters and `combine = "product" | "zip"`;
* `[joint]`: fixed values of the parameters that are not swept;
* `[quantities]`: `compute = [...]`, names registered in `sweeps.studies.joint_quantities`
  (one registration adds a quantity to the sweep and, with ``in_map``, to the map), and for
  "min_time" a
  table `[quantities.min_time]` with `states = [[qdot, phi], ...]` and
  `problem = "reach" | "brake" | ["reach", "brake"]` (braking times are problem "brake").

Parameters are given normalized (sqrt_esl, damping) or physical (stiffness K_J [Nm/rad], inertia
M [kg m^2], damping D or joint_damping D_J [Nms/rad], phi_max [rad], u_max [rad/s]), never mixed.
"""

from typing import NamedTuple

import numpy as np

from reachset.joint import DAMPING_RANGE, SQRT_ESL_RANGE
from sweeps.engine import batching
from sweeps.engine.config import (
    DEFAULT_SEED,
    NONNEGATIVE,
    POSITIVE,
    SUPPORTED_DAMPING,
    SUPPORTED_SQRT_ESL,
    Axes,
    ConfigError,
    axis,
    check_keys,
    get,
    parse_axes,
    table_of,
)
from sweeps.studies import joint_quantities as jq
from sweeps.studies.joint_quantities import PROBLEMS

NORMALIZED = {"sqrt_esl": SUPPORTED_SQRT_ESL, "damping": SUPPORTED_DAMPING}
PHYSICAL = {
    "stiffness": POSITIVE,
    "inertia": POSITIVE,
    "damping": SUPPORTED_DAMPING,
    "joint_damping": NONNEGATIVE,
    "phi_max": POSITIVE,
    "u_max": POSITIVE,
}
ALL_PARAMS = NORMALIZED | PHYSICAL
MAX_STATES = 64


DERIVED_ATTRS = {  # the normalized parameters a physical sweep adds
    "sqrt_esl": {"long_name": "sqrt(e_SL) = omega phi_max / u_max", "units": "1"},
    "damping": {"long_name": "damping ratio D", "units": "1"},
    "omega": {"long_name": "eigenfrequency sqrt(K_J / M)", "units": "rad/s"},
}
PARAM_ATTRS = {  # every joint parameter, as an axis or a fixed coordinate (CF attributes)
    **DERIVED_ATTRS,
    "stiffness": {"long_name": "joint stiffness K_J", "units": "N m/rad"},
    "inertia": {"long_name": "link inertia M", "units": "kg m^2"},
    "joint_damping": {"long_name": "joint damping D_J", "units": "N m s/rad"},
    "phi_max": {"long_name": "maximum elastic deflection phi_max", "units": "rad"},
    "u_max": {"long_name": "maximum motor velocity u_max", "units": "rad/s"},
}


def state_attrs(physical: bool) -> dict:
    """CF attributes of the state coordinates of min_time (physical or normalized units)."""
    if physical:
        return {
            "state": {"long_name": "index of the state in [quantities.min_time]", "units": "1"},
            "state_qdot": {"long_name": "link velocity qdot of the state", "units": "rad/s"},
            "state_phi": {"long_name": "elastic deflection phi of the state", "units": "rad"},
        }
    return {
        "state": {"long_name": "index of the state in [quantities.min_time]", "units": "1"},
        "state_qdot": {"long_name": "normalized link velocity v = qdot / u_max", "units": "1"},
        "state_phi": {
            "long_name": "normalized deflection p = omega phi / u_max",
            "units": "1",
        },
    }


class JointSpec(NamedTuple):
    axes: Axes
    fixed: dict  # name -> float
    physical: bool
    quantities: tuple
    states: tuple  # ((qdot, phi), ...)
    problems: tuple


def _mode(names: set) -> bool:
    """True for physical parameters; errors name the offending key."""
    physical = names & (set(PHYSICAL) - {"damping"})
    if physical and "sqrt_esl" in names:
        raise ConfigError(
            "joint.sqrt_esl",
            "normalized sqrt_esl cannot be mixed with physical "
            f"parameters ({', '.join(sorted(physical))})",
        )
    need = {"stiffness", "inertia", "phi_max", "u_max"} if physical else {"sqrt_esl", "damping"}
    for name in sorted(need - names):
        raise ConfigError(f"joint.{name}", "missing: give it in [joint] or on an axis in [axes]")
    if physical and ("damping" in names) == ("joint_damping" in names):
        raise ConfigError(
            "joint.damping", "give exactly one of damping (ratio D) or joint_damping (D_J, Nms/rad)"
        )
    return bool(physical)


def _fixed(table: dict, swept: tuple) -> dict:
    check_keys(table, ALL_PARAMS, "joint")
    for name in table:
        if name in swept:
            raise ConfigError(f"joint.{name}", "is also an axis in [axes]; give it once")
    return {
        n: float(axis(v, ALL_PARAMS[n], f"joint.{n}")[0])
        if not isinstance(v, (list, dict))
        else _scalar_only(n)
        for n, v in table.items()
    }


def _scalar_only(name):
    raise ConfigError(f"joint.{name}", "must be a single number (sweep it in [axes])")


def _quantities(doc: dict, physical: bool):
    table = table_of(doc, "quantities")
    check_keys(table, ("compute", "min_time"), "quantities")
    chosen = get(table, "compute", list, "quantities", check=bool, why="must not be empty")
    for i, q in enumerate(chosen):
        if not isinstance(q, str) or q not in jq.REGISTRY:
            raise ConfigError(
                f"quantities.compute[{i}]",
                f"unknown quantity {q!r}; choose from {', '.join(jq.names())}",
            )
    states, problems = (), ()
    if "min_time" in chosen:
        mt = get(table, "min_time", dict, "quantities")
        check_keys(mt, ("states", "problem"), "quantities.min_time")
        states = _states(get(mt, "states", list, "quantities.min_time"))
        problem = get(mt, "problem", (str, list), "quantities.min_time")
        problems = tuple([problem] if isinstance(problem, str) else problem)
        unknown = [p for p in problems if p not in PROBLEMS]
        if unknown or not problems:  # an empty list too: a sweep of no minimum time
            raise ConfigError(
                "quantities.min_time.problem",
                'must be "reach", "brake" or a non-empty list of them, got '
                f"{unknown[0] if unknown else problem!r}",
            )
    elif "min_time" in table:
        raise ConfigError(
            "quantities.min_time", 'given but "min_time" is not in quantities.compute'
        )
    return tuple(dict.fromkeys(chosen)), states, tuple(dict.fromkeys(problems))


def _states(value: list) -> tuple:
    where = "quantities.min_time.states"
    if not 1 <= len(value) <= MAX_STATES:
        raise ConfigError(where, f"must hold 1 to {MAX_STATES} states [qdot, phi]")
    out = []
    for i, s in enumerate(value):
        ok = (
            isinstance(s, list)
            and len(s) == 2
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in s)
        )
        if not ok or not all(np.isfinite(s)):
            raise ConfigError(
                f"{where}[{i}]", f"must be [qdot, phi], two finite numbers, got {s!r}"
            )
        out.append((float(s[0]), float(s[1])))
    return tuple(out)


def _options(spec: JointSpec) -> jq.Options:
    return jq.Options(spec.physical, spec.states, spec.problems)


def _check_supported(spec: JointSpec) -> None:
    """Every point's derived sqrt_esl and D lie in the theory's supported ranges
    (reachset.joint.SQRT_ESL_RANGE, DAMPING_RANGE). Both are monotone in each physical parameter,
    so a product sweep attains its extremes at the corners of the axis box; a zip sweep's points
    are all checked."""
    if not spec.physical:
        return  # normalized axes and values are checked against the ranges when parsed
    if spec.axes.combine == "zip":
        a, d, omega = _derived(spec, spec.axes.points(0, spec.axes.size()), spec.axes.size())
    else:
        names = list(spec.axes.names)
        ext = [(spec.axes.values[n].min(), spec.axes.values[n].max()) for n in names]
        corners = np.array(np.meshgrid(*ext, indexing="ij")).reshape(len(names), -1)
        pts = dict(zip(names, corners, strict=True))
        a, d, omega = _derived(spec, pts, corners.shape[1])
    with np.errstate(all="ignore"):
        if not np.all(np.isfinite(omega)) or not np.all(omega > 0):
            raise ConfigError(
                _key(spec, "stiffness"),
                "stiffness / inertia give a non-finite "
                "eigenfrequency omega = sqrt(K_J / M) at some point",
            )
    a_lo, a_hi = SQRT_ESL_RANGE
    if not (np.all(np.isfinite(a)) and a.min() >= a_lo and a.max() <= a_hi):
        raise ConfigError(
            _key(spec, "phi_max"),
            f"gives sqrt(e_SL) = omega phi_max / u_max from {np.nanmin(a):.6g} "
            f"to {np.nanmax(a):.6g}; the supported range is "
            f"[{a_lo:g}, {a_hi:g}]",
        )
    d_lo, d_hi = DAMPING_RANGE
    if not (np.all(np.isfinite(d)) and d.min() >= d_lo and d.max() <= d_hi):
        name = (
            "damping"
            if "damping" in spec.axes.names or "damping" in spec.fixed
            else "joint_damping"
        )
        raise ConfigError(
            _key(spec, name),
            f"gives a damping ratio D = D_J / (2 sqrt(K_J M)) up to "
            f"{np.nanmax(d):.6g}; the supported range is [{d_lo:g}, {d_hi:g}]",
        )


def _key(spec: JointSpec, name: str) -> str:
    return f"axes.{name}" if name in spec.axes.names else f"joint.{name}"


def _derived(spec: JointSpec, pts: dict, n: int):
    """(sqrt_esl, D, omega) of physical points given as columns `pts` (fixed values filled in)."""

    def val(name):
        return pts[name] if name in pts else np.full(n, spec.fixed[name])

    k, m, phi, u = val("stiffness"), val("inertia"), val("phi_max"), val("u_max")
    with np.errstate(all="ignore"):
        omega = np.sqrt(k / m)
        has_ratio = "damping" in pts or "damping" in spec.fixed
        d = val("damping") if has_ratio else val("joint_damping") / (2.0 * np.sqrt(k * m))
        return omega * phi / u, d, omega


def _normalize(spec: JointSpec, lo: int, hi: int):
    """(sqrt_esl, damping, omega, u_max) at points lo..hi-1 (docs/theory.md, normalization)."""
    pts = spec.axes.points(lo, hi)

    def val(n):
        return pts[n] if n in pts else np.full(hi - lo, spec.fixed[n])

    if not spec.physical:
        one = np.ones(hi - lo)
        return val("sqrt_esl"), val("damping"), one, one
    a, d, omega = _derived(spec, pts, hi - lo)
    return a, d, omega, val("u_max")


class JointStudy:
    """1-DOF joints over parameter axes (see the module docstring)."""

    def parse(self, doc: dict) -> JointSpec:
        check_keys(doc, ("sweep", "axes", "joint", "quantities"))
        axes_table = table_of(doc, "axes")
        seed = doc["sweep"].get("seed", DEFAULT_SEED)
        axes = parse_axes(axes_table, ALL_PARAMS, seed=seed)
        if not axes.names:
            raise ConfigError("axes", "needs at least one swept parameter")
        fixed = _fixed(table_of(doc, "joint", required=False), axes.names)
        physical = _mode(set(axes.names) | set(fixed))
        quantities, states, problems = _quantities(doc, physical)
        spec = JointSpec(axes, fixed, physical, quantities, states, problems)
        _check_supported(spec)
        return spec

    def size(self, spec: JointSpec) -> int:
        return spec.axes.size()

    def dims(self, spec: JointSpec) -> tuple:
        return spec.axes.dims()

    def coords(self, spec: JointSpec) -> dict:
        coords = spec.axes.coords(PARAM_ATTRS) | {
            n: ((), v, PARAM_ATTRS[n]) for n, v in spec.fixed.items()
        }
        if spec.states:
            st, at = np.asarray(spec.states), state_attrs(spec.physical)
            coords |= {
                "state": ("state", np.arange(len(st), dtype=np.int32), at["state"]),
                "state_qdot": ("state", st[:, 0], at["state_qdot"]),
                "state_phi": ("state", st[:, 1], at["state_phi"]),
            }
        return coords

    def chunk_size(self, spec: JointSpec) -> int:
        return jq.chunk_size(spec.quantities)

    def block_size(self, spec: JointSpec) -> int:
        """Points per device and launch: the chosen quantities' smallest hint."""
        return jq.block_per_device(spec.quantities)

    def block_per_device(self, spec: JointSpec) -> int:
        """The fixed block of this sweep: from the quantities and the sweep's size only, never
        from the chunking, the devices or the processes (a point's result may depend on it)."""
        return batching.fixed_block(self.size(spec), self.block_size(spec))

    def variables(self, spec: JointSpec) -> dict:
        chosen = jq.variables(spec.quantities, _options(spec))
        out = {n: (v.extra_dims, v.attrs()) for n, v in chosen.items()}
        return out | {n: ((), attrs) for n, attrs in DERIVED_ATTRS.items()}

    def attrs(self, spec: JointSpec) -> dict:
        return {"units_mode": "physical" if spec.physical else "normalized"}

    def compute(
        self, spec: JointSpec, lo: int, hi: int, block_per_device: int | None = None
    ) -> dict:
        """Results at flat points lo..hi-1 (`block_per_device`: default the sweep's fixed
        block, `block_per_device(spec)`)."""
        a, d, omega, u = _normalize(spec, lo, hi)
        fn = jq.point_function(spec.quantities, spec.physical, spec.states, spec.problems)
        out = batching.evaluate(
            fn,
            a,
            d,
            omega,
            u,
            block_per_device=block_per_device or self.block_per_device(spec),
            compiler_options=jq.compiler_options(spec.quantities),
            progress=False,
        )
        # host steps (the minimum times' later half-period windows, for the states needing them)
        out = jq.finish_outputs(
            spec.quantities, out, (a, d, omega, u), spec.physical, spec.states, spec.problems
        )
        if spec.physical:  # the normalized parameters of each physical joint, for maps
            derived = {"sqrt_esl": a, "damping": d, "omega": omega}
            out |= {
                n: v for n, v in derived.items() if n not in spec.axes.names and n not in spec.fixed
            }
        return out
