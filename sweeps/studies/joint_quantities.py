"""The joint-quantity registry: every per-joint quantity of `reachset sweep` and `reachset map`.

A quantity is ONE `register(Quantity(...))`: its per-joint jax function, its output variables
(name, dtype, units, long_name, flag_values/flag_meanings for labels) and its cost hints. The
sweep's `quantities.compute` (`sweeps.studies.joint`), the map (`sweeps.studies.region_map`:
the quantities with ``in_map=True``), the figures and the benchmarks all read this registry, so
nothing else needs an edit to add one.

The physics comes from `reachset` (labels: `regions.label`; eps_max: eqs. 19 and 22; areas:
`reachset.areas`; minimum times: `reachset.time_optimal`; boundaries: eqs. 25, 27, 28 and
`regions.rsubb`). This module only chooses and converts units (docs/theory.md, normalization:
qdot = u_max v, phi = u_max p / omega, t = tau / omega).

A quantity whose `inputs` is ``("damping",)`` depends on the damping ratio only: the map stores
it over the damping axis (a boundary curve), a sweep at every point.

A quantity may add a host step, `finish`, run on each block's outputs after the traced pass
(`finish_outputs`): the minimum times solve the first half-period window of every state in the
traced pass and the later windows only for the states that need them, on the host
(`reachset.time_optimal.widen_batch`, the driver of `reachset solve`), so that a block does not
pay for its deepest state in every lane (docs/performance.md, "Minimum times in sweeps").
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from reachset import areas, closed_forms, regions, time_optimal
from reachset.regions import REGION_NAMES
from reachset.time_optimal import windows
from sweeps.engine import batching

PROBLEMS = ("reach", "brake")
DEFAULT_BLOCK_PER_DEVICE = 1 << 14  # points per device and launch of a sweep
DEFAULT_CHUNK_SIZE = 1 << 17


class Joint(NamedTuple):
    """One joint as the per-joint functions see it (traced scalars): normalized sqrt(e_SL) and
    D, and the scales omega [rad/s] and u_max [rad/s] (both 1 in normalized mode)."""

    sqrt_esl: jax.Array
    damping: jax.Array
    omega: jax.Array
    u_max: jax.Array


class Options(NamedTuple):
    """What a sweep's config adds to the joint (hashable: part of the compile cache key)."""

    physical: bool = False
    states: tuple = ()  # ((qdot, phi), ...) for min_time, physical units in physical mode
    problems: tuple = ()  # subset of PROBLEMS


@dataclass(frozen=True)
class Variable:
    """One output variable of a quantity (a per-point value, or `extra_dims` per point)."""

    name: str
    dtype: str  # a NetCDF-3 dtype: int8, int16, int32, float32, float64
    long_name: str
    units: str | None = None
    flag_values: tuple | None = None
    flag_meanings: str | None = None
    extra_dims: tuple = ()
    physical_only: bool = False  # only in physical mode (e.g. areas in rad^2/s)

    def attrs(self) -> dict:
        out = {"long_name": self.long_name}
        if self.units is not None:
            out["units"] = self.units
        if self.flag_values is not None:
            out["flag_values"] = np.asarray(self.flag_values, self.dtype)
            out["flag_meanings"] = self.flag_meanings
        return out


@dataclass(frozen=True)
class Quantity:
    """A registered quantity: `point(joint, options) -> {variable name: value}` for one joint."""

    name: str
    point: Callable  # (Joint, Options) -> dict[str, jax array]
    variables: tuple  # Variable, ...; or a callable Options -> tuple of Variable
    doc: str = ""
    inputs: tuple = ("sqrt_esl", "damping", "omega", "u_max")  # the Joint fields it reads
    in_map: bool = False  # part of `reachset map`'s output
    block_per_device: int = DEFAULT_BLOCK_PER_DEVICE  # smaller for expensive points
    chunk_size: int = DEFAULT_CHUNK_SIZE
    compiler_options: tuple = ()  # sorted items for `jax.jit`
    check: Callable | None = field(default=None, compare=False)  # (outputs dict) -> None
    # host step after the traced pass: (outputs, Joint of numpy columns, Options) -> outputs
    finish: Callable | None = field(default=None, compare=False)

    def variables_for(self, options: Options) -> tuple:
        out = self.variables(options) if callable(self.variables) else self.variables
        return tuple(v for v in out if options.physical or not v.physical_only)

    @property
    def damping_only(self) -> bool:
        return tuple(self.inputs) == ("damping",)


REGISTRY: dict[str, Quantity] = {}


def register(quantity: Quantity) -> Quantity:
    """Add `quantity` (its name and variable names must be new); returns it."""
    if quantity.name in REGISTRY:
        raise ValueError(f"quantity {quantity.name!r} is already registered")
    every = Options(True, (), PROBLEMS)  # every variable a quantity can give
    taken = {v.name for q in REGISTRY.values() for v in q.variables_for(every)}
    mine = {v.name for v in quantity.variables_for(every)}
    if taken & mine:
        raise ValueError(
            f"quantity {quantity.name!r}: variable(s) {sorted(taken & mine)} are already registered"
        )
    REGISTRY[quantity.name] = quantity
    return quantity


def unregister(name: str) -> None:
    """Remove a quantity (tests that register a temporary one)."""
    REGISTRY.pop(name)


def names() -> tuple:
    return tuple(REGISTRY)


def variables(quantities, options: Options | None = None) -> dict:
    """name -> Variable of the chosen quantities, in registry order."""
    options = Options() if options is None else options
    chosen = set(quantities)
    return {
        v.name: v for q in REGISTRY.values() if q.name in chosen for v in q.variables_for(options)
    }


def block_per_device(quantities) -> int:
    return min(REGISTRY[q].block_per_device for q in quantities)


def chunk_size(quantities) -> int:
    return min(REGISTRY[q].chunk_size for q in quantities)


def compiler_options(quantities) -> dict | None:
    merged = {k: v for q in quantities for k, v in REGISTRY[q].compiler_options}
    return merged or None


def point_function(quantities, physical: bool = False, states: tuple = (), problems: tuple = ()):
    """The per-joint function `fn(sqrt_esl, damping, omega, u_max) -> dict` of the chosen
    quantities, each output cast to its registered dtype (cached: one compile per sweep shape).
    `states` are (qdot, phi) pairs in physical units (normalized in normalized mode)."""
    qs = tuple(REGISTRY[q] for q in REGISTRY if q in set(quantities))
    return _point_function(qs, Options(bool(physical), tuple(states), tuple(problems)))


@cache
def _point_function(qs: tuple, options: Options):
    def point(a, d, omega, u):
        joint, out = Joint(a, d, omega, u), {}
        for q in qs:
            values = q.point(joint, options)
            for v in q.variables_for(options):
                out[v.name] = jnp.asarray(values[v.name]).astype(v.dtype)
        return out

    return point


def finish_outputs(
    quantities, outputs: dict, columns, physical: bool = False, states=(), problems=()
):
    """Each chosen quantity's host step (`Quantity.finish`) on the outputs of one traced block
    of `point_function`: `columns` are the block's (sqrt_esl, damping, omega, u_max) numpy
    columns. Returns the final outputs (same names, dtypes and shapes)."""
    options = Options(bool(physical), tuple(states), tuple(problems))
    joint = Joint(*(np.asarray(c, np.float64) for c in columns))
    for q in REGISTRY.values():
        if q.name in set(quantities) and q.finish is not None:
            outputs = q.finish(outputs, joint, options)
    return outputs


def table() -> str:
    """A Markdown table of every registered variable (for docs/data.md)."""
    rows = [
        "| quantity | variable | dtype | units | in map | meaning |",
        "|---|---|---|---|---|---|",
    ]
    for q in REGISTRY.values():
        for v in q.variables_for(Options(True, (), PROBLEMS)):
            where = ("over damping" if q.damping_only else "yes") if q.in_map else "no"
            flags = f" ({v.flag_meanings})" if v.flag_meanings else ""
            rows.append(
                f"| {q.name} | {v.name} | {v.dtype} | {v.units or ''} | {where} | "
                f"{v.long_name}{flags} |"
            )
    return "\n".join(rows)


def map_quantities() -> tuple:
    """The registered quantities of `reachset map`, in registry order."""
    return tuple(q for q in REGISTRY if REGISTRY[q].in_map)


def grid_function(quantities):
    """`fn(sqrt_esl, damping) -> dict` of the chosen (normalized) quantities: omega = u_max = 1."""
    return _grid_function(tuple(REGISTRY[q] for q in quantities))


@cache
def _grid_function(qs: tuple):
    inner = _point_function(qs, Options())
    return lambda a, d: inner(a, d, jnp.float64(1.0), jnp.float64(1.0))


def damping_function(quantities):
    """`fn(damping) -> dict` of the chosen damping-only quantities (boundary curves)."""
    return _damping_function(tuple(REGISTRY[q] for q in quantities))


@cache
def _damping_function(qs: tuple):
    inner = _point_function(qs, Options())
    return lambda d: inner(jnp.float64(jnp.nan), d, jnp.float64(1.0), jnp.float64(1.0))


# --- the quantities ------------------------------------------------------------------------


class RegionZeroWarning(UserWarning):
    """Some points got a combination of cases outside the eight regions (docs/theory.md)."""


def warn_region_zero(outputs: dict) -> None:
    region = np.asarray(outputs["region"])
    count = int(np.count_nonzero(region == 0))
    if count and jax.process_index() == 0:
        warnings.warn(
            f"{count} of {region.size} points have a combination of reach case, brake "
            "case and R subset of B outside the eight regions (region 0, "
            "docs/theory.md)",
            RegionZeroWarning,
            stacklevel=3,
        )


def _labels(j: Joint, _: Options) -> dict:
    r, b, s, reg = regions.label(j.sqrt_esl, j.damping)
    return {"reach_case": r, "brake_case": b, "r_subset_b": s, "region": reg}


register(
    Quantity(
        "labels",
        _labels,
        doc="reaching and braking cases, R subset of B, design region",
        inputs=("sqrt_esl", "damping"),
        in_map=True,
        check=warn_region_zero,
        variables=(
            Variable(
                "reach_case",
                "int8",
                "reaching case (Sec. III-A)",
                flag_values=(1, 2, 3),
                flag_meanings="r1 r2 r3",
            ),
            Variable(
                "brake_case",
                "int8",
                "braking case (Sec. III-B)",
                flag_values=(1, 2),
                flag_meanings="b1 b2",
            ),
            Variable(
                "r_subset_b",
                "int8",
                "reachable set is a subset of the brakable set (direct containment)",
                flag_values=(0, 1),
                flag_meanings="no yes",
            ),
            Variable(
                "region",
                "int8",
                "design region of Fig. 10 (numbering of docs/theory.md), 0: none of the eight",
                flag_values=tuple(range(9)),
                flag_meanings=" ".join(REGION_NAMES),
            ),
        ),
    )
)

register(
    Quantity(
        "eps_max",
        lambda j, _: {"eps_max": closed_forms.eps_max(j.sqrt_esl, j.damping)},
        doc="maximum velocity increase",
        inputs=("sqrt_esl", "damping"),
        in_map=True,
        variables=(
            Variable(
                "eps_max",
                "float64",
                "maximum velocity increase qdot_max / u_max (eqs. 19 and 22)",
                units="1",
            ),
        ),
    )
)

register(
    Quantity(
        "qdot_max",
        lambda j, _: {"qdot_max": closed_forms.eps_max(j.sqrt_esl, j.damping) * j.u_max},
        doc="maximum link velocity",
        variables=lambda options: (
            Variable(
                "qdot_max",
                "float64",
                "maximum link velocity eps_max * u_max"
                + ("" if options.physical else " (normalized: in units of u_max, = eps_max)"),
                units="rad/s" if options.physical else "1",
            ),
        ),
    )
)


def _areas(j: Joint, options: Options) -> dict:
    out = {
        "reach_area": areas.reachable_area(j.sqrt_esl, j.damping),
        "brake_area": areas.brakable_area(j.sqrt_esl, j.damping),
    }
    if options.physical:
        factor = areas.physical_area_factor(j.omega, j.u_max)
        out["reach_area_phys"] = out["reach_area"] * factor
        out["brake_area_phys"] = out["brake_area"] * factor
    return out


register(
    Quantity(
        "areas",
        _areas,
        doc="areas of R and B",
        variables=(
            Variable("reach_area", "float64", "area of R in normalized (v, p)", units="1"),
            Variable("brake_area", "float64", "area of B in normalized (v, p)", units="1"),
            Variable(
                "reach_area_phys",
                "float64",
                "area of R in (qdot, phi)",
                units="rad^2/s",
                physical_only=True,
            ),
            Variable(
                "brake_area_phys",
                "float64",
                "area of B in (qdot, phi)",
                units="rad^2/s",
                physical_only=True,
            ),
        ),
    )
)


def _normalized_states(j: Joint, options: Options):
    """The states of [quantities.min_time] in normalized (v, p) at each joint (trailing axis:
    the states): v = qdot / u_max, p = omega phi / u_max (docs/theory.md). The same bits in
    the traced pass (jax) and on the host (numpy): one multiplication and one division each."""
    xp = np if isinstance(j.u_max, np.ndarray) else jnp
    qdot = xp.asarray([s[0] for s in options.states])
    phi = xp.asarray([s[1] for s in options.states])
    u, omega = j.u_max[..., None], j.omega[..., None]
    return qdot / u, omega * phi / u


def _signed(problem: str, p, damping):
    """Reaching x_d is braking (v, -p) with damping -D (`reachset.time_optimal`): the state's p
    and the signed damping delta of the braking problem."""
    return (-p, -damping) if problem == "reach" else (p, damping)


def _min_time(j: Joint, options: Options) -> dict:
    # The traced pass: the first half-period window of every state (normalized t_f, inf where
    # no path was found in it); `_min_time_finish` adds the later windows on the host.
    v, p = _normalized_states(j, options)
    out = {}
    for problem in options.problems:
        ps, delta = _signed(problem, p, j.damping)
        sol = jax.vmap(windows.first_window_time, in_axes=(0, 0, None, None))(
            v, ps, j.sqrt_esl, delta
        )
        out[f"min_time_{problem}"] = jnp.where(sol.feasible, sol.t_f, jnp.inf)
    return out


def _joint_slots(sqrt_esl, delta, per_slot: int):
    """The states grouped by joint (sqrt_esl, delta by their bits: reaching at D = 0 has
    delta = -0.0), per_slot states a slot: (lanes, valid), (slots, per_slot) arrays of state
    indices (a slot's unused places repeat its first state) and whether each place is used."""
    a = np.ascontiguousarray(sqrt_esl, np.float64)
    d = np.ascontiguousarray(delta, np.float64)
    keys = np.stack([a.view(np.int64), d.view(np.int64)], axis=1)
    _, group = np.unique(keys, axis=0, return_inverse=True)
    group = np.ravel(group)
    order = np.argsort(group, kind="stable")
    counts = np.bincount(group)
    starts = np.cumsum(counts) - counts
    slots = -(-counts // per_slot)
    offset = np.cumsum(slots) - slots
    rank = np.arange(order.size) - starts[group[order]]
    slot = offset[group[order]] + rank // per_slot
    lanes = np.full((int(slots.sum()), per_slot), -1)
    lanes[slot, rank % per_slot] = order
    valid = lanes >= 0
    lanes = np.where(valid, lanes, lanes[:, :1])
    return lanes, valid


MIN_TIME_SLOT = 2  # states of one joint per slot of `_later_windows_grouped`
MIN_TIME_SLOTS_BLOCK = 16  # slots per device and launch


def _later_windows_grouped(v, p, sqrt_esl, delta, j0):
    """`later_window_time` of the given states, grouped by joint: MIN_TIME_SLOT states of one
    joint share its per-joint work (`windows.later_window_time_group`), where a batch with
    one joint per state would redo it for every state."""
    a = np.broadcast_to(sqrt_esl, v.shape)
    d = np.broadcast_to(delta, v.shape)
    lanes, valid = _joint_slots(a, d, MIN_TIME_SLOT)
    out = batching.evaluate(
        windows.later_window_time_group,
        a[lanes[:, 0]],
        d[lanes[:, 0]],
        *v[lanes].T,
        *p[lanes].T,
        shared=(j0,),
        block_per_device=MIN_TIME_SLOTS_BLOCK,
        compiler_options=time_optimal.FAST_COMPILE,
        progress=False,
    )

    def scatter(x):
        x = np.asarray(x)
        full = np.empty((v.size, *x.shape[2:]), x.dtype)
        full[lanes[valid]] = x[valid]
        return full

    return jax.tree_util.tree_map(scatter, out)


def _min_time_finish(outputs: dict, j: Joint, options: Options) -> dict:
    """The later windows of the states that need them (`widen_batch`, as `reachset solve`
    does; both problems in one batch, the states grouped by joint: `_later_windows_grouped`),
    then NaN where infeasible and t = tau / omega."""
    v, p = _normalized_states(j, options)
    shape = v.shape  # (joints, states)
    out = dict(outputs)
    if not options.problems:
        return out
    cols = {"v": [], "p": [], "a": [], "d": [], "t": []}
    for problem in options.problems:
        ps, delta = _signed(problem, p, np.broadcast_to(j.damping[:, None], shape))
        cols["v"].append(v.ravel())
        cols["p"].append(ps.ravel())
        cols["a"].append(np.broadcast_to(j.sqrt_esl[:, None], shape).ravel())
        cols["d"].append(delta.ravel())
        cols["t"].append(np.asarray(outputs[f"min_time_{problem}"], np.float64).ravel())
    v_all, p_all, a_all, d_all, t_f = (np.concatenate(cols[k]) for k in "vpadt")
    first = windows.times_only(
        time_optimal.Solution(
            np.isfinite(t_f), t_f, time_optimal.Arcs(t_f, t_f), np.zeros(t_f.size, np.int32)
        )
    )
    sol = windows.widen_batch(
        jax.tree_util.tree_map(np.asarray, first),
        v_all,
        p_all,
        a_all,
        d_all,
        _later_windows_grouped,
    )
    t_all = np.where(sol.feasible, sol.t_f, np.nan)
    for k, problem in enumerate(options.problems):
        t = t_all[k * v.size : (k + 1) * v.size].reshape(shape)
        out[f"min_time_{problem}"] = (t / j.omega[:, None]).astype(np.float64)
    return out


_MIN_TIME_TEXT = {
    "reach": "minimum time to reach the state from rest; NaN outside R",
    "brake": "minimum time to brake the state to rest; NaN outside B",
}


def _min_time_variables(options: Options) -> tuple:
    """min_time_reach / min_time_brake: in s (physical mode), or in tau = omega t (normalized,
    units 1)."""
    return tuple(
        Variable(
            f"min_time_{p}",
            "float64",
            _MIN_TIME_TEXT[p] + ("" if options.physical else " (normalized time tau = omega t)"),
            units="s" if options.physical else "1",
            extra_dims=("state",),
        )
        for p in options.problems
    )


register(
    Quantity(
        "min_time",
        _min_time,
        doc="minimum times to reach / brake given states",
        variables=_min_time_variables,
        # 16 joints (x states x problems) per device and launch: the solver's while loops
        # (root refinement, family-b rows) run as long as a launch's worst state needs, so
        # small launches waste less; and a small sweep fills every device (64 joints on 2
        # CPU devices: 2 launches of 16 a device; a block of 64 put all 64 on one device and
        # padding on the other). Measured: docs/performance.md, "Minimum times in sweeps"
        block_per_device=16,
        chunk_size=4096,
        compiler_options=tuple(sorted(time_optimal.FAST_COMPILE.items())),
        finish=_min_time_finish,
    )
)


def _boundaries(j: Joint, _: Options) -> dict:
    d = j.damping
    return {
        "r12": closed_forms.sqrt_esl_r12(d),
        "r23": closed_forms.sqrt_esl_r23(d),
        "b12": closed_forms.sqrt_esl_b12(d),
        "rsubb": regions.rsubb(d),
    }


register(
    Quantity(
        "boundaries",
        _boundaries,
        doc="the region boundaries in sqrt(e_SL) at the joint's D",
        inputs=("damping",),
        in_map=True,
        block_per_device=256,
        variables=(
            Variable(
                "r12", "float64", "sqrt(e_SL) of the r1/r2 boundary, eq. (25); inf: none", units="1"
            ),
            Variable("r23", "float64", "sqrt(e_SL) of the r2/r3 boundary, eq. (27)", units="1"),
            Variable(
                "b12", "float64", "sqrt(e_SL) of the b1/b2 boundary, eq. (28); inf: none", units="1"
            ),
            Variable(
                "rsubb",
                "float64",
                "smallest sqrt(e_SL) from which R is a subset of B; 0: for "
                "every sqrt(e_SL), inf: for none",
                units="1",
            ),
        ),
    )
)

QUANTITIES = REGISTRY  # `name in QUANTITIES`, `", ".join(QUANTITIES)`: the registered names
