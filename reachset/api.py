"""The physical Python API: result objects of ``reachset.Joint`` (python-control style).

``joint.info()`` -> :class:`Info`, ``joint.region`` -> :class:`Region`, ``joint.sets()`` ->
:class:`Sets`, ``joint.brake(state)`` / ``joint.reach(state)`` -> :class:`Solution`. Inputs and
outputs are physical: qdot [rad/s], phi [rad], t [s], K_J [Nm/rad], M [kg m^2], D_J [Nms/rad]
(the normalization is docs/theory.md, "Normalization"; a normalized joint has omega = u_max = 1).
Every result has ``.plot()`` (a matplotlib Figure, no pyplot state; matplotlib is imported
there) and ``.to_xarray()`` (CF-1.10 metadata: ``units`` and ``long_name`` on every variable
and coordinate, ``flag_values`` / ``flag_meanings`` on labels; ``reachset.api_cf``).

Boundary crossings (`crossings`). Each case boundary is a curve sqrt(e_SL) = B(D) (r12 (25),
r23 (27), b12 (28); rsubb, `reachset.regions.rsubb`), and a property holds on its upper side:
r1 for sqrt(e_SL) >= r12, "reaching bang-bang" (r1 or r2) for sqrt(e_SL) >= r23, b1 for
sqrt(e_SL) >= b12, R subset of B for sqrt(e_SL) >= rsubb. With sqrt(e_SL) = sqrt(K_J / M)
phi_max / u_max and D = D_J / (2 sqrt(K_J M)), varying one physical parameter (the others
fixed) moves the joint along a curve of the (sqrt(e_SL), D) plane: phi_max and u_max move
sqrt(e_SL) only (closed form), D_J moves D only, K_J keeps sqrt(e_SL) D fixed and M keeps
sqrt(e_SL) / D fixed. Along each curve the property's set is found on a grid in D and its ends
are refined by bisection (to ~1e-12 in D), within the supported range of (sqrt(e_SL), D).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from reachset import api_cf, closed_forms, regions
from reachset.joint import (
    DAMPING_RANGE,
    SQRT_ESL_RANGE,
    JointParams,
    check_state,
)
from reachset.joint import _fmt as _fmt_array


# --- the joint ------------------------------------------------------------------------------
@jax.tree_util.register_pytree_node_class
class Joint:
    """A visco-elastic joint in physical units (``reachset.Joint``), python-control style.

    ``Joint(stiffness=K_J, inertia=M, joint_damping=D_J, phi_max=phi_max, u_max=u_max)`` with
    K_J [Nm/rad], M [kg m^2], D_J [Nms/rad], phi_max [rad], u_max [rad/s]; ``damping=D`` (the
    ratio) may replace ``joint_damping``. ``Joint.normalized(sqrt_esl, damping)`` is the
    normalized joint (omega = u_max = 1, so K_J = M = 1, phi_max = sqrt_esl, D_J = 2 D).

    Every field and conversion of :class:`JointParams` is available (``sqrt_esl``, ``damping``,
    ``omega``, ``u_max``, ``phi_max``, ``to_normalized_state``, ...), so a Joint goes wherever
    a JointParams does; it is a pytree too. The results (``reachset.api``):

    * ``.info()``: cases, region, qdot_max and each boundary as the physical value of every
      parameter at which this joint would cross it (an :class:`reachset.api.Info`);
    * ``.region``: the design region I-VIII with its meaning in words;
    * ``.sets()``: R, B, the switching manifolds and (optionally) minimum-time rasters;
    * ``.brake(state)``, ``.reach(state)``: the time-optimal solution for ``state = (qdot,
      phi)`` [rad/s, rad], with ``.t_f`` [s] and the arcs.

    Each result has ``.plot()`` and ``.to_xarray()`` (CF metadata). Batches (array-valued
    parameters) are allowed for the fields and conversions; the result methods need one joint.
    """

    __slots__ = ("params", "stiffness", "inertia", "joint_damping", "_phi_max", "is_normalized")

    def __init__(
        self,
        *,
        stiffness,
        inertia,
        phi_max,
        u_max,
        joint_damping=None,
        damping=None,
    ):
        params = JointParams.physical(
            stiffness, inertia, phi_max, u_max, damping=damping, joint_damping=joint_damping
        )
        k, m = np.asarray(stiffness, np.float64), np.asarray(inertia, np.float64)
        if joint_damping is None:
            joint_damping = np.asarray(params.damping) * 2.0 * np.sqrt(k) * np.sqrt(m)
        phi = np.broadcast_to(np.asarray(phi_max, np.float64), np.shape(params.sqrt_esl))
        self._set(params, k, m, np.asarray(joint_damping, np.float64), phi, False)

    def _set(self, params, k, m, dj, phi, is_normalized):
        object.__setattr__(self, "params", params)
        object.__setattr__(self, "_phi_max", phi)
        object.__setattr__(self, "stiffness", k)
        object.__setattr__(self, "inertia", m)
        object.__setattr__(self, "joint_damping", dj)
        object.__setattr__(self, "is_normalized", bool(is_normalized))

    def __setattr__(self, name, value):
        raise AttributeError("a Joint is immutable; build a new one")

    @classmethod
    def _from(cls, params: JointParams, k, m, dj, phi, is_normalized: bool) -> Joint:
        self = object.__new__(cls)
        self._set(params, k, m, dj, phi, is_normalized)
        return self

    @classmethod
    def normalized(cls, sqrt_esl, damping) -> Joint:
        """The normalized joint: omega = u_max = 1 (K_J = M = 1), phi_max = sqrt_esl."""
        params = JointParams.normalized(sqrt_esl, damping)
        one = np.ones(np.shape(params.sqrt_esl))
        dj = 2.0 * np.asarray(params.damping)
        return cls._from(params, one, one, dj, np.asarray(params.sqrt_esl), True)

    @classmethod
    def physical(
        cls, stiffness, inertia, phi_max, u_max, damping=None, joint_damping=None
    ) -> Joint:
        """The physical constructor with positional arguments (as ``JointParams.physical``)."""
        return cls(
            stiffness=stiffness,
            inertia=inertia,
            phi_max=phi_max,
            u_max=u_max,
            damping=damping,
            joint_damping=joint_damping,
        )

    # --- the JointParams interface ----------------------------------------------------------
    sqrt_esl = property(lambda self: self.params.sqrt_esl, doc="sqrt(e_SL) (dimensionless).")
    damping = property(lambda self: self.params.damping, doc="damping ratio D.")
    omega = property(lambda self: self.params.omega, doc="sqrt(K_J / M) [rad/s].")
    u_max = property(lambda self: self.params.u_max, doc="maximum motor velocity [rad/s].")
    phi_max = property(
        lambda self: self._phi_max,
        doc="maximum deflection [rad] as given (sqrt_esl u_max / omega up to rounding).",
    )

    def _asdict(self) -> dict:
        return self.params._asdict()

    def to_normalized_state(self, qdot, phi):
        """(qdot [rad/s], phi [rad]) -> (v, p)."""
        return self.params.to_normalized_state(qdot, phi)

    def to_physical_state(self, v, p):
        """(v, p) -> (qdot [rad/s], phi [rad])."""
        return self.params.to_physical_state(v, p)

    def to_normalized_time(self, t):
        """t [s] -> tau = omega t."""
        return self.params.to_normalized_time(t)

    def to_physical_time(self, tau):
        """tau -> t [s]."""
        return self.params.to_physical_time(tau)

    def physical_parameters(self) -> dict:
        """The five physical parameters of one joint as floats (K_J, M, D_J, phi_max, u_max)."""
        return {
            "stiffness": float(self.stiffness),
            "inertia": float(self.inertia),
            "joint_damping": float(self.joint_damping),
            "phi_max": float(self.phi_max),
            "u_max": float(self.u_max),
        }

    def tree_flatten(self):
        leaves = (self.params, self.stiffness, self.inertia, self.joint_damping, self._phi_max)
        return leaves, self.is_normalized

    @classmethod
    def tree_unflatten(cls, is_normalized, children):
        return cls._from(*children, is_normalized)

    def __repr__(self) -> str:
        try:
            if self.is_normalized:
                return (
                    f"Joint.normalized(sqrt_esl={_fmt_array(self.sqrt_esl)}, "
                    f"damping={_fmt_array(self.damping)})"
                )
            return (
                "Joint("
                + ", ".join(f"{k}={_fmt_array(v)}" for k, v in self.physical_parameters().items())
                + ")"
            )
        except TypeError:  # a batch, or traced leaves
            return f"Joint(batch of shape {np.shape(self.params.sqrt_esl)})"

    def __eq__(self, other) -> bool:
        if not isinstance(other, Joint):
            return NotImplemented
        mine, theirs = self.tree_flatten()[0], other.tree_flatten()[0]
        leaves = zip((*mine[0], *mine[1:]), (*theirs[0], *theirs[1:]), strict=True)
        return all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in leaves)

    __hash__ = None

    # --- results (reachset.api) -------------------------------------------------------------
    def info(self):
        """Cases, region, qdot_max and the boundaries in every physical parameter."""
        return info(self)

    @property
    def region(self):
        """The design region (I-VIII, 0: none) with its cases and meaning in words."""
        return region_of(self)

    def sets(
        self,
        raster: bool = False,
        cells: int = 256,
        method: str = "extremal",
        sequences: int = 200_000,
        seed=0,
        extent="both",
    ):
        """R, B and the switching manifolds; with ``raster`` also rollout rasters with
        minimum-time fields (isochrones) on ``cells`` x ``cells`` cells over ``extent``:
        "both" (the box of R and B), "reachable", "brakable" (that set's box) or half-widths
        (qdot [rad/s], phi [rad]) (`raster_half_width`)."""
        return sets(self, raster, cells, method, sequences, seed, extent)

    def brake(self, state):
        """Time-optimal braking of ``state = (qdot [rad/s], phi [rad])`` to rest."""
        return solve(self, "brake", state)

    def reach(self, state):
        """Time-optimal reaching of ``state = (qdot [rad/s], phi [rad])`` from rest."""
        return solve(self, "reach", state)


BOUNDARY_NAMES = ("r12", "r23", "b12", "rsubb")
PARAMETERS = ("phi_max", "u_max", "stiffness", "inertia", "joint_damping")
PARAMETER_UNITS = {
    "phi_max": "rad",
    "u_max": "rad/s",
    "stiffness": "N m rad-1",
    "inertia": "kg m2",
    "joint_damping": "N m s rad-1",
}
PARAMETER_TEXT_UNITS = {
    "phi_max": "rad",
    "u_max": "rad/s",
    "stiffness": "Nm/rad",
    "inertia": "kg m^2",
    "joint_damping": "Nms/rad",
}
PARAMETER_LONG_NAMES = {
    "phi_max": "maximum elastic deflection phi_max",
    "u_max": "maximum motor velocity u_max",
    "stiffness": "joint stiffness K_J",
    "inertia": "link inertia M",
    "joint_damping": "joint damping D_J",
}
# What holds on the upper side (sqrt(e_SL) >= boundary) of each boundary.
PROPERTY = {
    "r12": "reach case r1 (R bounded by the limit cycle)",
    "r23": "bang-bang reaching (reach case r1 or r2, not r3)",
    "b12": "brake case b1 (braking bang-bang but near B's far corners)",
    "rsubb": "R subset of B (every reachable state can be braked)",
}
REACH_WORDS = {
    1: "reach case r1: R is bounded by the limit cycle that bang-bang control runs into; the "
    "deflection limit is never reached, and qdot_max = u_max (1 + 2 F1 / (1 - F2)) depends on "
    "D only",
    2: "reach case r2: R is bounded by the deflection limit and every state of R is reached by "
    "bang-bang control",
    3: "reach case r3: R is bounded by the deflection limit and reaching its fastest states "
    "needs a boundary arc along |phi| = phi_max (u = qdot): sub-cases r3,1 bang-bang, r3,2 "
    "bang-singular-bang, r3,3 bang-singular-bang-bang",
}
BRAKE_WORDS = {
    1: "brake case b1: braking is bang-bang except near B's far corners, where the optimum "
    "touches or rides the deflection limit (4-6 % of B at sqrt(e_SL) = 2.5, D = 0.3)",
    2: "brake case b2: time-optimal braking rides the deflection limit (boundary arcs) for "
    "part of B: sub-cases b2,1 bang-bang, b2,2 bang-singular-bang, b2,3 "
    "bang-bang-singular-bang",
}
SUBSET_WORDS = {
    True: "R is a subset of B: every state the joint can reach from rest can also be braked "
    "to rest",
    False: "R is not a subset of B: some reachable states cannot be braked to rest within the "
    "limits (see the sets)",
}
_TOKEN = {1: "+max", -1: "-max", 0: "boundary"}
_CURVE_GRID = 192  # grid points in D along each parameter's curve
_REFINE_STEPS = 12  # k-ary search steps refining each end of a property's interval
_PAD = 256  # boundary evaluations are padded to multiples of this (one compile)


def _scalar(joint: Joint) -> Joint:
    if np.shape(joint.params.sqrt_esl) != ():
        raise ValueError("this method needs a single joint, not a batch")
    return joint


def _fmt(x, digits: int = 4) -> str:
    """A number for text at `digits` significant digits (never a numpy repr)."""
    x = float(x)
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:.{digits}g}"


# --- regions ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Region:
    """A joint's design region of Fig. 10 (docs/theory.md, "Regions") and its two cases."""

    number: int
    name: str
    reach_case: int
    brake_case: int
    r_subset_b: bool

    def describe(self) -> str:
        """The region in words: its cases, what can be braked, whether braking is bang-bang."""
        head = (
            f"design region {self.name}: reach case r{self.reach_case}, brake case "
            f"b{self.brake_case}, R {'subset' if self.r_subset_b else 'not a subset'} of B"
        )
        if self.number == 0:
            head += " (a combination that is none of the paper's eight regions)"
        return "\n".join(
            [
                head,
                "- " + REACH_WORDS[self.reach_case],
                "- " + BRAKE_WORDS[self.brake_case],
                "- " + SUBSET_WORDS[self.r_subset_b],
            ]
        )

    def __str__(self) -> str:
        return self.name


@jax.jit
def _labels(sqrt_esl, damping):
    """(reach case, brake case, R subset of B, region, eps_max) of one joint, one executable
    (eagerly, these are hundreds of small dispatches)."""
    return (*regions.label(sqrt_esl, damping), closed_forms.eps_max(sqrt_esl, damping))


def region_of(joint: Joint) -> Region:
    """The design region of one joint (`reachset.regions.label`)."""
    a, d = float(_scalar(joint).sqrt_esl), float(joint.damping)
    r, b, s, reg = (int(x) for x in _labels(a, d)[:4])
    return Region(reg, regions.REGION_NAMES[reg], r, b, bool(s))


# --- boundary crossings in physical parameters -------------------------------------------------
def _boundaries_at(d):
    return jnp.stack(
        [
            closed_forms.sqrt_esl_r12(d),
            closed_forms.sqrt_esl_r23(d),
            closed_forms.sqrt_esl_b12(d),
            regions.rsubb(d),
        ]
    )


_boundaries_padded = jax.jit(jax.vmap(_boundaries_at, out_axes=1))


def boundary_values(damping) -> np.ndarray:
    """(4, n) array of r12, r23, b12, rsubb at the dampings (inf: no boundary)."""
    d = np.atleast_1d(np.asarray(damping, np.float64)).ravel()
    n = d.size
    padded = np.pad(d, (0, -n % _PAD), mode="edge") if n else np.zeros(_PAD)
    out = [
        np.asarray(_boundaries_padded(padded[k : k + _PAD])) for k in range(0, padded.size, _PAD)
    ]
    return np.concatenate(out, axis=1)[:, :n]


@dataclass(frozen=True)
class Crossing:
    """Where, varying one physical parameter, a boundary's property holds.

    intervals: closed intervals of the parameter (its units) on which the property holds,
    within `supported` (the parameter's range that keeps sqrt(e_SL) and D supported, the other
    parameters fixed)."""

    boundary: str
    parameter: str
    intervals: tuple
    supported: tuple
    holds_now: bool
    value: float

    def ends(self) -> list[float]:
        """Every value inside the supported range at which the property changes."""
        lo, hi = self.supported
        return [x for iv in self.intervals for x in iv if not (_same(x, lo) or _same(x, hi))]

    @property
    def nearest(self) -> float:
        """The crossing nearest the joint's own value (NaN: none in the supported range)."""
        ends = self.ends()
        return min(ends, key=lambda x: abs(x - self.value)) if ends else float("nan")

    def text(self) -> str:
        """'phi_max >= 1.55 rad', 'joint_damping <= 0.2 Nms/rad', 'never', ..."""
        name, unit = self.parameter, PARAMETER_TEXT_UNITS[self.parameter]
        lo, hi = self.supported
        if not self.intervals:
            return f"never for {name} in [{_fmt(lo)}, {_fmt(hi)}] {unit}"
        parts = []
        for a, b in self.intervals:
            if _same(a, lo) and _same(b, hi):
                return f"for every {name} in [{_fmt(lo)}, {_fmt(hi)}] {unit}"
            if _same(b, hi):
                parts.append(f"{name} >= {_fmt(a)} {unit}")
            elif _same(a, lo):
                parts.append(f"{name} <= {_fmt(b)} {unit}")
            else:
                parts.append(f"{name} in [{_fmt(a)}, {_fmt(b)}] {unit}")
        return " or ".join(parts)


def _same(x: float, y: float) -> bool:
    return x == y or abs(x - y) <= 1e-9 * max(abs(x), abs(y))


def _holds(a, bound) -> np.ndarray:
    return np.asarray(a) >= np.asarray(bound)


@dataclass(frozen=True)
class _Curve:
    """sqrt(e_SL) = alpha + beta D + gamma / D for D in [lo, hi] (one parameter varied)."""

    lo: float
    hi: float
    alpha: float = 0.0
    beta: float = 0.0
    gamma: float = 0.0

    def a(self, d):
        d = np.asarray(d, np.float64)
        with np.errstate(divide="ignore"):
            inv = np.where(d > 0, 1.0 / np.where(d > 0, d, 1.0), np.inf)
        return self.alpha + self.beta * d + (self.gamma * inv if self.gamma else 0.0)

    def grid(self) -> np.ndarray:
        tiny = np.finfo(np.float64).tiny  # geometric spacing needs normal, nonzero ends
        if self.lo > tiny:
            g = np.geomspace(self.lo, self.hi, _CURVE_GRID)
        elif self.hi * 1e-6 > tiny:
            g = np.concatenate([[0.0], np.geomspace(self.hi * 1e-6, self.hi, _CURVE_GRID - 1)])
        else:  # a range at the bottom of float64 (e.g. damping 1e-308)
            g = np.linspace(self.lo, self.hi, _CURVE_GRID)
        g[0], g[-1] = self.lo, self.hi
        return g


def _curves_intervals(curves: list) -> list[list[list[tuple[float, float]]]]:
    """For each curve and boundary, the intervals of D where sqrt(e_SL) >= B(D).

    One grid per curve, all evaluated together; each change of the property is then refined
    by k-ary search (every bracket split into many points per call, all brackets at once)."""
    grids = [c.grid() for c in curves]
    values = boundary_values(np.concatenate(grids))
    holds, start = [], 0
    for c, g in zip(curves, grids, strict=True):
        holds.append(_holds(c.a(g)[None, :], values[:, start : start + g.size]))
        start += g.size
    brackets = []  # (curve, boundary, lo, hi, value at lo)
    for ic, (g, h) in enumerate(zip(grids, holds, strict=True)):
        for w in range(len(BOUNDARY_NAMES)):
            for i in np.nonzero(h[w, 1:] != h[w, :-1])[0]:
                brackets.append([ic, w, g[i], g[i + 1], bool(h[w, i])])
    for _ in range(_REFINE_STEPS if brackets else 0):
        m = max(_PAD // len(brackets), 2)
        pts = np.concatenate([np.linspace(b[2], b[3], m + 2)[1:-1] for b in brackets])
        vals = boundary_values(pts)
        for k, b in enumerate(brackets):
            seg = pts[k * m : (k + 1) * m]
            h = _holds(curves[b[0]].a(seg), vals[b[1], k * m : (k + 1) * m])
            flip = np.nonzero(h != b[4])[0]
            i = flip[0] if flip.size else m
            b[2] = seg[i - 1] if i > 0 else b[2]
            b[3] = seg[i] if i < m else b[3]
    out = []
    for ic, (c, h) in enumerate(zip(curves, holds, strict=True)):
        per = []
        for w in range(len(BOUNDARY_NAMES)):
            edges = [(0.5 * (b[2] + b[3]), b[4]) for b in brackets if b[0] == ic and b[1] == w]
            ivs, lo = [], c.lo if h[w, 0] else None
            for e, was in sorted(edges):
                if was:
                    ivs.append((lo, float(e)))
                    lo = None
                else:
                    lo = float(e)
            if lo is not None:
                ivs.append((lo, c.hi))
            per.append(ivs)
        out.append(per)
    return out


def _to_parameter(intervals_d, x_of) -> tuple:
    """Intervals in D mapped to the parameter (x_of monotone), sorted."""
    out = []
    for a, b in intervals_d:
        xa, xb = float(x_of(a)), float(x_of(b))
        out.append((min(xa, xb), max(xa, xb)))
    return tuple(sorted(out))


def _threshold(name, param, b, supported, x_at_b, above, now, value) -> Crossing:
    """A parameter that moves sqrt(e_SL) only: the property holds on one side of x_at_b
    (above it if sqrt(e_SL) grows with the parameter), within the supported range."""
    lo, hi = supported
    if not math.isfinite(b) or b > SQRT_ESL_RANGE[1]:
        iv = ()
    elif b <= SQRT_ESL_RANGE[0]:
        iv = ((lo, hi),)
    else:
        x = min(max(x_at_b, lo), hi)
        iv = ((x, hi),) if above else ((lo, x),)
    return Crossing(name, param, iv, supported, now, value)


def crossings(joint: Joint) -> dict:
    """{boundary: {parameter: Crossing}} for one joint (see the module docstring)."""
    j = _scalar(joint)
    a0, d0 = float(j.sqrt_esl), float(j.damping)
    p = j.physical_parameters()
    k0, m0, dj0, phi0, u0 = (
        p[k] for k in ("stiffness", "inertia", "joint_damping", "phi_max", "u_max")
    )
    a_lo, a_hi = SQRT_ESL_RANGE
    d_top = DAMPING_RANGE[1]
    here = boundary_values([d0])[:, 0]
    scale = 2.0 * math.sqrt(k0) * math.sqrt(m0)
    curves = {"joint_damping": _Curve(0.0, d_top, alpha=a0)}  # D_J moves D only
    if d0 > 0:
        c, r = a0 * d0, a0 / d0  # K_J keeps sqrt(e_SL) D fixed, M keeps sqrt(e_SL) / D
        curves["stiffness"] = _Curve(max(c / a_hi, 1e-300), min(c / a_lo, d_top), gamma=c)
        curves["inertia"] = _Curve(a_lo / r, min(a_hi / r, d_top), beta=r)
    along = dict(zip(curves, _curves_intervals(list(curves.values())), strict=True))

    def per_damping_squared(c):  # c (d0 / d)^2, inf at d = 0 and on overflow, never raises
        def f(d):
            with np.errstate(all="ignore"):
                return float(np.float64(c) * np.square(np.float64(d0) / np.float64(d)))

        return f

    x_of = {
        "joint_damping": lambda d: d * scale,
        "stiffness": per_damping_squared(k0),
        "inertia": per_damping_squared(m0),
    }
    out = {}
    for which, name in enumerate(BOUNDARY_NAMES):
        b = float(here[which])
        now = bool(a0 >= b)
        row = {}

        def threshold(param, lo, hi, x_at_b, above, b=b, name=name, now=now, row=row):
            row[param] = _threshold(name, param, b, (lo, hi), x_at_b, above, now, p[param])

        threshold("phi_max", phi0 * a_lo / a0, phi0 * a_hi / a0, phi0 * b / a0, True)
        threshold("u_max", u0 * a0 / a_hi, u0 * a0 / a_lo, u0 * a0 / b if b else math.inf, False)
        for param, curve in curves.items():
            f = x_of[param]
            supported = tuple(sorted((f(curve.lo), f(curve.hi))))
            ivs = _to_parameter(along[param][which], f)
            row[param] = Crossing(name, param, ivs, supported, now, p[param])
        if d0 == 0:  # D = 0 stays 0: K and M move sqrt(e_SL) only (a ~ sqrt(K / M))
            kb, mb = k0 * (b / a0) ** 2, m0 * (a0 / b) ** 2 if b else math.inf
            threshold("stiffness", k0 * (a_lo / a0) ** 2, k0 * (a_hi / a0) ** 2, kb, True)
            threshold("inertia", m0 * (a0 / a_hi) ** 2, m0 * (a0 / a_lo) ** 2, mb, False)
        out[name] = {param: row[param] for param in PARAMETERS}
    return out


# --- info ------------------------------------------------------------------------------------
def _none_if_inf(x: float):
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class Info:
    """Summary of one joint: parameters, cases, region, qdot_max, boundaries (`joint.info()`).

    boundaries: sqrt(e_SL) of r12, r23, b12 and rsubb at this D (inf: no boundary; rsubb 0:
    R subset of B for every sqrt(e_SL)); crossings: {boundary: {parameter: Crossing}},
    computed when first asked for (about 0.4 s: `crossings`, four boundaries x five
    parameters), so that a loop over joints that needs only the cases pays nothing for it."""

    joint: Joint
    region: Region
    eps_max: float
    boundaries: dict

    @functools.cached_property
    def crossings(self) -> dict:
        """{boundary: {parameter: Crossing}} (`crossings`), computed once per Info."""
        return crossings(self.joint)

    @property
    def qdot_max(self) -> float:
        """Largest reachable link velocity [rad/s]."""
        return self.eps_max * float(self.joint.u_max)

    def to_dict(self) -> dict:
        """The `reachset info --json` record (None where a value does not exist)."""
        j = self.joint
        out = {
            "omega": float(j.omega),
            "damping": float(j.damping),
            "sqrt_esl": float(j.sqrt_esl),
            "u_max": float(j.u_max),
            "phi_max": float(j.phi_max),
            "stiffness": float(j.stiffness),
            "inertia": float(j.inertia),
            "joint_damping": float(j.joint_damping),
            "normalized": j.is_normalized,
            "reach_case": f"r{self.region.reach_case}",
            "brake_case": f"b{self.region.brake_case}",
            "qdot_max": self.qdot_max,
            "eps_max": self.eps_max,
            "boundaries": {k: _none_if_inf(v) for k, v in self.boundaries.items()},
            "r_subset_b": self.region.r_subset_b,
            "region": self.region.number,
            "region_name": self.region.name,
            "region_description": self.region.describe(),
            "crossings": {
                b: {
                    "property": PROPERTY[b],
                    "holds": next(iter(row.values())).holds_now,
                    "parameters": {
                        p: {
                            "units": PARAMETER_UNITS[p],
                            "holds_for": [list(iv) for iv in c.intervals],
                            "supported": list(c.supported),
                            "nearest_crossing": _none_if_nan(c.nearest),
                            "text": c.text(),
                        }
                        for p, c in row.items()
                    },
                }
                for b, row in self.crossings.items()
            },
        }
        return out

    def text(self) -> str:
        """The human-readable summary (`summary_text` of `to_dict`)."""
        return summary_text(self.to_dict())

    __str__ = text

    def to_xarray(self):
        """One joint's summary as a Dataset of scalars, with each parameter's nearest crossing
        of each boundary over the `boundary` dimension (NaN: none in the supported range)."""
        import xarray as xr

        j, r = self.joint, self.region
        scalars = {
            "sqrt_esl": (float(j.sqrt_esl), "sqrt(e_SL) = omega phi_max / u_max", "1"),
            "damping": (float(j.damping), "damping ratio D = D_J / (2 sqrt(K_J M))", "1"),
            "omega": (float(j.omega), "undamped eigenfrequency sqrt(K_J / M)", "rad/s"),
            "eps_max": (self.eps_max, "maximum velocity increase qdot_max / u_max", "1"),
            "qdot_max": (self.qdot_max, "maximum link velocity from rest", "rad/s"),
        } | {
            p: (v, PARAMETER_LONG_NAMES[p], PARAMETER_UNITS[p])
            for p, v in j.physical_parameters().items()
        }
        data = {k: ((), v, api_cf.attrs(ln, u)) for k, (v, ln, u) in scalars.items()}
        data |= {
            "reach_case": (
                (),
                np.int8(r.reach_case),
                api_cf.flag_attrs("reaching case (Sec. III-A)", (1, 2, 3), "r1 r2 r3"),
            ),
            "brake_case": (
                (),
                np.int8(r.brake_case),
                api_cf.flag_attrs("braking case (Sec. III-B)", (1, 2), "b1 b2"),
            ),
            "r_subset_b": (
                (),
                np.int8(r.r_subset_b),
                api_cf.flag_attrs(
                    "reachable set is a subset of the brakable set", (0, 1), "no yes"
                ),
            ),
            "region": (
                (),
                np.int8(r.number),
                api_cf.flag_attrs(
                    "design region of Fig. 10 (docs/theory.md)",
                    range(9),
                    " ".join(regions.REGION_NAMES),
                ),
            ),
            "boundary_sqrt_esl": (
                ("boundary",),
                np.array([self.boundaries[b] for b in BOUNDARY_NAMES]),
                api_cf.attrs("sqrt(e_SL) of the boundary at this D (inf: none)", "1"),
            ),
            "holds": (
                ("boundary",),
                np.array(
                    [next(iter(self.crossings[b].values())).holds_now for b in BOUNDARY_NAMES],
                    np.int8,
                ),
                api_cf.flag_attrs(
                    "whether the boundary's property holds for this joint", (0, 1), "no yes"
                ),
            ),
        }
        for p in PARAMETERS:
            data[f"{p}_crossing"] = (
                ("boundary",),
                np.array([self.crossings[b][p].nearest for b in BOUNDARY_NAMES]),
                api_cf.attrs(
                    f"{PARAMETER_LONG_NAMES[p]} at which the joint crosses the boundary "
                    "(nearest crossing, the other parameters fixed; NaN: none in the "
                    "supported range)",
                    PARAMETER_UNITS[p],
                ),
            )
        coords = {
            "boundary": (
                "boundary",
                list(BOUNDARY_NAMES),
                {"long_name": "case boundary (r12, r23, b12, rsubb)", "units": "1"},
            ),
            "property": (
                "boundary",
                [PROPERTY[b] for b in BOUNDARY_NAMES],
                {"long_name": "what holds for sqrt(e_SL) >= the boundary", "units": "1"},
            ),
        }
        return xr.Dataset(data, coords=coords, attrs={"Conventions": api_cf.CONVENTIONS})

    def plot(self, ax=None):
        """The joint on the (sqrt(e_SL), D) plane with the four boundary curves (Fig. 10)."""
        fig, ax = _figure_and_axes(ax, (6.0, 4.2))
        d = np.linspace(0.0, 0.95, 256)
        curves = boundary_values(d)
        styles = {"r12": "-", "r23": "--", "b12": "-.", "rsubb": ":"}
        for name, c in zip(BOUNDARY_NAMES, curves, strict=True):
            ok = np.isfinite(c) & (c > 0)
            ax.plot(np.where(ok, c, np.nan), d, "k" + styles[name], lw=1.3, label=name)
        a0, d0 = float(self.joint.sqrt_esl), float(self.joint.damping)
        ax.plot(
            [a0], [d0], "o", color="#c0392b", ms=8, label=f"this joint (region {self.region.name})"
        )
        ax.set_xscale("log")
        lo, hi = min(0.05, a0 / 2), max(20.0, a0 * 2)
        ax.set_xlim(lo, hi)
        ax.set_ylim(0.0, 0.95)
        ax.set_xlabel(r"$\sqrt{e_{SL}} = \omega\,\varphi_{max}/u_{max}$")
        ax.set_ylabel("damping ratio D")
        ax.legend(fontsize=8, loc="upper right")
        ax.set_title(f"design region {self.region.name}", fontsize=10)
        return fig


def summary_text(record: dict) -> str:
    """The text of an `Info.to_dict` record (what `reachset info` prints): short numbers,
    the region in words, and where each boundary lies in the physical parameters."""
    n = lambda x: "inf" if x is None else _fmt(x, 6)  # noqa: E731
    physical = (
        ""
        if record.get("normalized", True)
        else (
            f"   K_J = {n(record['stiffness'])} Nm/rad   M = {n(record['inertia'])} kg m^2   "
            f"D_J = {n(record['joint_damping'])} Nms/rad"
        )
    )
    lines = [
        f"sqrt(e_SL) = {n(record['sqrt_esl'])}   D = {n(record['damping'])}   "
        f"omega = {n(record['omega'])} rad/s",
        f"phi_max = {n(record['phi_max'])} rad   u_max = {n(record['u_max'])} rad/s" + physical,
        f"reach case {record['reach_case']}, brake case {record['brake_case']}",
        f"design region {record['region_name']} (R subset of B: "
        f"{'yes' if record['r_subset_b'] else 'no'})",
        f"qdot_max = {n(record['qdot_max'])} rad/s (eps_max = {n(record['eps_max'])})",
        "boundaries at this D: "
        + ", ".join(f"{k} = {n(v)}" for k, v in record["boundaries"].items()),
    ]
    if "region_description" in record:
        lines += ["", record["region_description"]]
    if record.get("crossings"):
        lines += [
            "",
            "where each boundary lies in the physical parameters (one varied, the others at "
            "this joint's values):",
        ]
        for b, c in record["crossings"].items():
            lines.append(
                f"- {b}, {c['property']}; {'holds' if c['holds'] else 'does not hold'} here: "
                + "; ".join(x["text"] for x in c["parameters"].values())
            )
    return "\n".join(lines)


def _none_if_nan(x: float):
    return None if math.isnan(x) else x


def info(joint: Joint) -> Info:
    """`joint.info()`: see :class:`Info`."""
    j = _scalar(joint)
    a, d = float(j.sqrt_esl), float(j.damping)
    values = boundary_values([d])[:, 0]
    return Info(
        joint=j,
        region=region_of(j),
        eps_max=float(_labels(a, d)[4]),
        boundaries={k: float(v) for k, v in zip(BOUNDARY_NAMES, values, strict=True)},
    )


def _figure_and_axes(ax, size, ncols: int = 1):
    """A new Figure (no pyplot) with `ncols` axes, or the given axes' figure."""
    if ax is not None:
        return ax.figure, ax
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size[0] * ncols, size[1]), layout="constrained")
    axes = fig.subplots(1, ncols, squeeze=True)
    return fig, axes


# --- sets ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Sets:
    """R, B, the switching manifolds (physical units; `reachset.phase_sets.PhaseSets`) and,
    if computed, the rollout raster (`reachset.rollouts.RolloutRaster`, normalized units)."""

    joint: Joint
    phase: object
    raster: object = None
    settings: dict = field(default_factory=dict)

    @property
    def reachable(self) -> np.ndarray:
        """R as a closed CCW polygon (vertex, [qdot rad/s, phi rad])."""
        return self.phase.reachable

    @property
    def brakable(self) -> np.ndarray:
        """B as a closed CCW polygon (vertex, [qdot rad/s, phi rad])."""
        return self.phase.brakable

    def raster_fields(self) -> dict:
        """The raster in physical units: qdot, phi cell centres, masks, minimum times [s]."""
        j, r = self.joint, self.raster
        qdot = np.asarray(j.to_physical_state(np.asarray(r.v_centres), 0.0)[0])
        phi = np.asarray(j.to_physical_state(0.0, np.asarray(r.p_centres))[1])
        to_s = lambda t: np.asarray(j.to_physical_time(np.asarray(t, np.float64)))  # noqa: E731
        return {
            "qdot": qdot,
            "phi": phi,
            "reachable_mask": np.asarray(r.mask_reach, np.int8),
            "brakable_mask": np.asarray(r.mask_brake, np.int8),
            "min_time_reach": to_s(r.min_time_reach),
            "min_time_brake": to_s(r.min_time_brake),
        }

    def to_xarray(self):
        """The `reachset sets` layout (docs/data.md): each polygon as `<set>_boundary` (vertex,
        xy) and as separate qdot and phi variables (so `.plot()` works on every one), each
        manifold as the latter, rasters on (qdot, phi)."""
        import xarray as xr

        q = api_cf.attrs
        data, p = {}, self.phase
        for name, poly, what in (("reachable", p.reachable, "R"), ("brakable", p.brakable, "B")):
            # the interface's form (vertex, xy), kept beside the plottable pair below
            data[f"{name}_boundary"] = (
                ("vertex", "xy"),
                poly,
                q(
                    f"closed CCW boundary polygon of {what}",
                    "rad/s, rad",  # one per column: mixed, so not one UDUNITS unit
                    comment="columns (xy): qdot [rad/s], phi [rad]",
                ),
            )
            data[f"{name}_qdot"] = (
                ("vertex",),
                poly[:, 0],
                q(f"link velocity qdot of the closed CCW boundary polygon of {what}", "rad/s"),
            )
            data[f"{name}_phi"] = (
                ("vertex",),
                poly[:, 1],
                q(f"deflection phi of the closed CCW boundary polygon of {what}", "rad"),
            )
        for name, curves, dim, what in (
            ("switching_reach", p.s_r, "curve_r", "S_r (reaching)"),
            ("switching_brake", p.s_b, "curve_b", "S_b (braking)"),
        ):
            for k, (var, unit) in enumerate((("qdot", "rad/s"), ("phi", "rad"))):
                data[f"{name}_{var}"] = (
                    ("sign", dim, "point"),
                    curves[..., k],
                    q(
                        f"{var} along the switching manifold {what}",
                        unit,
                        comment="polylines, NaN where clipped to the set",
                    ),
                )
        coords = {
            "sign": (
                "sign",
                np.array([1, -1], np.int8),
                q("input sign of the manifold's branch", "1"),
            ),
            "xy": ("xy", np.array(["qdot", "phi"]), q("polygon column", "1")),
        }
        ds = xr.Dataset(data, coords=coords)
        if self.raster is not None:
            f = self.raster_fields()
            cell = {"comment": "rollout raster cell centre"}
            masks = {
                "reachable_mask": "cell reached from rest by an extremal or rollout (in R)",
                "brakable_mask": "cell braked to rest by an extremal or rollout (in B)",
            }
            times = {
                "min_time_reach": "minimum time to reach the cell from rest (raster estimate)",
                "min_time_brake": "minimum time to brake the cell to rest (raster estimate)",
            }
            raster = xr.Dataset(
                {
                    k: (("qdot", "phi"), f[k], api_cf.flag_attrs(v, (0, 1), "no yes"))
                    for k, v in masks.items()
                }
                | {
                    k: (
                        ("qdot", "phi"),
                        f[k],
                        q(
                            v,
                            "s",
                            comment="from the raster (attribute method); NaN outside the set",
                        ),
                    )
                    for k, v in times.items()
                },
                coords={
                    "qdot": ("qdot", f["qdot"], q("link velocity qdot", "rad/s", **cell)),
                    "phi": ("phi", f["phi"], q("elastic deflection phi", "rad", **cell)),
                },
            )
            ds = ds.merge(raster)
        ds.attrs = {"Conventions": api_cf.CONVENTIONS, "omega": float(self.joint.omega)}
        return ds

    def plot(self, axes=None, manifolds: bool = True):
        """Fig. 9 (R and B overlaid) and, with a raster, the two minimum-time fields in physical
        axes with colour bars and labelled isochrones; returns the Figure."""
        ncol = 1 if self.raster is None else 3
        if axes is None:
            from matplotlib.figure import Figure

            fig = Figure(figsize=(5.2 * ncol, 4.3), layout="constrained")
            axes = np.atleast_1d(fig.subplots(1, ncol))
        else:
            axes = np.atleast_1d(axes)
            fig = axes[0].figure
        self.phase.plot(axes[0], manifolds=manifolds)
        if self.raster is not None:
            f = self.raster_fields()
            if self.settings.get("extent", "both") != "both":  # where the isochrone panels look
                from matplotlib.patches import Rectangle

                (q0, q1), (p0, p1) = _cell_span(f["qdot"]), _cell_span(f["phi"])
                axes[0].add_patch(
                    Rectangle((q0, p0), q1 - q0, p1 - p0, fill=False, ls="--", lw=0.9, zorder=5)
                )
            for ax, which, poly in zip(
                axes[1:], ("reach", "brake"), (self.reachable, self.brakable), strict=True
            ):
                plot_isochrones(ax, f["qdot"], f["phi"], f[f"min_time_{which}"], poly, which)
        return fig


def _cell_span(centres) -> tuple[float, float]:
    """The interval that evenly spaced cell centres cover (half a cell beyond each end)."""
    half = 0.5 * (centres[-1] - centres[0]) / max(len(centres) - 1, 1)
    return float(centres[0] - half), float(centres[-1] + half)


def plot_isochrones(ax, qdot, phi, t, poly, which: str, n_levels: int = 8):
    """A minimum-time field [s] over (qdot, phi) with a colour bar and labelled contours."""
    mesh = ax.pcolormesh(qdot, phi, t.T, cmap="viridis", shading="nearest", rasterized=True)
    window = ax.get_xlim(), ax.get_ylim()  # the raster's grid: the polygon is clipped to it
    ax.figure.colorbar(mesh, ax=ax, label=f"minimum time to {which} [s]")
    if np.isfinite(t).sum() > 4:
        top = float(np.nanmax(t))
        levels = np.linspace(0.0, top, n_levels + 2)[1:-1]
        cs = ax.contour(qdot, phi, t.T, levels=levels, colors="white", linewidths=0.7)
        ax.clabel(cs, fmt=lambda x: f"{x:.3g} s", fontsize=7)
    ax.plot(*poly.T, color="black", lw=0.9)
    ax.set(xlim=window[0], ylim=window[1])
    ax.set_xlabel(r"link velocity $\dot q$ [rad/s]")
    ax.set_ylabel(r"deflection $\varphi$ [rad]")
    ax.set_title(
        f"isochrones: time to {which} ({'from rest' if which == 'reach' else 'rest'})", fontsize=9
    )


RASTER_METHODS = ("extremal", "random")
RASTER_EXTENTS = ("both", "reachable", "brakable")


def raster_half_width(joint: Joint, extent="both"):
    """The raster grid's normalized (v, p) half-widths for `extent`, or None for the default.

    "both": the bounding box of R and B (the default; `rollouts.default_extent`);
    "reachable" / "brakable": that set's own box, so that a set much smaller than the other
    (R at large sqrt(e_SL): a few cells of the shared grid) gets every cell; or
    (qdot [rad/s], phi [rad]): the half-widths in physical units. Each box is enlarged by
    `rollouts.EXTENT_MARGIN`, except the physical one, which is taken as given."""
    if isinstance(extent, str):
        if extent not in RASTER_EXTENTS:
            raise ValueError(
                f"extent must be one of {RASTER_EXTENTS} or (qdot, phi), got {extent!r}"
            )
        if extent == "both":
            return None
        from reachset.rollouts import polygon_extent
        from reachset.sets import brakable_boundary, reachable_boundary

        boundary = reachable_boundary if extent == "reachable" else brakable_boundary
        a, d = float(joint.sqrt_esl), float(joint.damping)
        return np.asarray(polygon_extent(boundary(a, d, 256)))
    try:
        qdot, phi = (float(x) for x in extent)
    except (TypeError, ValueError):
        raise ValueError(
            f"extent: expected {RASTER_EXTENTS} or (qdot, phi), got {extent!r}"
        ) from None
    if not all(math.isfinite(x) and x > 0 for x in (qdot, phi)):
        raise ValueError(
            f"extent: (qdot, phi) half-widths must be finite and > 0, got ({qdot}, {phi})"
        )
    v, p = joint.to_normalized_state(qdot, phi)
    return np.array([float(v), float(p)])


def sets(
    joint: Joint,
    raster: bool = False,
    cells: int = 256,
    method: str = "extremal",
    sequences: int = 200_000,
    seed=0,
    extent="both",
):
    """`joint.sets()`: see :class:`Sets`. method "extremal" (default) builds the rasters from
    dense Pontryagin extremal families (`reachset.extremals`, every isochrone visited by
    construction); "random" from `sequences` random bang-bang rollouts (`reachset.rollouts`,
    the independent check). `extent` picks the raster's grid (`raster_half_width`)."""
    if method not in RASTER_METHODS:
        raise ValueError(f"method must be one of {RASTER_METHODS}, got {method!r}")
    j = _scalar(joint)
    half_width = raster_half_width(j, extent)
    r = None
    if raster and method == "extremal":
        from reachset.extremals import extremal_raster

        r = extremal_raster(
            float(j.sqrt_esl), float(j.damping), n_cells=(cells, cells), extent=half_width
        )
    elif raster:
        from reachset.rollouts import rollout_raster_jit

        r = rollout_raster_jit(
            j.sqrt_esl,
            j.damping,
            n_cells=(cells, cells),
            n_sequences=sequences,
            seed=seed,
            extent=half_width,
        )
    settings = {"raster": bool(raster), "cells": cells, "method": method}
    settings["extent"] = extent if isinstance(extent, str) else [float(x) for x in extent]
    if method == "random":
        settings |= {"sequences": sequences, "seed": seed}
    # imported after the raster is dispatched: matplotlib (its polygon tests) loads while the
    # raster runs, outside the GIL (0.2 s of a second `reachset sets`)
    from reachset.phase_sets import phase_sets

    return Sets(joint=j, phase=phase_sets(j), raster=r, settings=settings)


# --- time-optimal solutions --------------------------------------------------------------------
@dataclass(frozen=True)
class Arc:
    """One arc of a time-optimal solution, physical units.

    u: "+max" (u = u_max), "-max" (u = -u_max) or "boundary" (u = qdot, holding |phi| =
    phi_max); start, duration [s]; u_start, u_end: the motor velocity [rad/s] at its ends
    (equal on bang arcs); qdot_start, phi_start: the state where it starts."""

    u: str
    start: float
    duration: float
    u_start: float
    u_end: float
    qdot_start: float
    phi_start: float

    @property
    def kind(self) -> int:
        return {"+max": 1, "-max": -1, "boundary": 0}[self.u]


@dataclass(frozen=True)
class Solution:
    """A time-optimal reach (from rest to `state`) or brake (from `state` to rest) of one joint.

    feasible: whether `state` lies in R (reach) or B (brake) and was solved; t_f [s] (inf
    when infeasible); arcs: tuple of :class:`Arc`; structure ("bang-bang", ...), sub_case
    (r3,k / b2,k or None), reason (why infeasible, else None)."""

    joint: Joint
    problem: str
    state: tuple
    feasible: bool
    t_f: float
    arcs: tuple
    structure: str | None
    sub_case: str | None
    reason: str | None

    @property
    def switches(self) -> int:
        return max(len(self.arcs) - 1, 0)

    def to_record(self) -> dict:
        """The `reachset solve` JSON record, with the inputs in rad/s as well."""
        rec = {"qdot": self.state[0], "phi": self.state[1], "feasible": self.feasible}
        if not self.feasible:
            return rec | {"t_f": None, "reason": self.reason}
        return rec | {
            "t_f": self.t_f,
            "structure": self.structure,
            "switches": self.switches,
            "sub_case": self.sub_case,
            "arcs": [
                {"u": a.u, "duration": a.duration, "u_start": a.u_start, "u_end": a.u_end}
                for a in self.arcs
            ],
        }

    def trajectory(self, n_per_arc: int = 100):
        """(t [s], x = (qdot [rad/s], phi [rad]) per sample, u [rad/s]) along the arcs."""
        from reachset.trajectory import sample_arcs

        j = self.joint
        arcs = [(a.kind, float(j.to_normalized_time(a.duration))) for a in self.arcs]
        x0 = self._start_normalized()
        return sample_arcs(j, x0, arcs, n_per_arc)

    def _start_normalized(self):
        if self.problem == "reach":
            return (0.0, 0.0)
        v, p = self.joint.to_normalized_state(*self.state)
        return (float(v), float(p))

    def to_xarray(self, n_per_arc: int = 100):
        """The trajectory over `time` [s] and the arcs over `arc`, CF metadata."""
        import xarray as xr

        q = api_cf.attrs
        if self.feasible:
            t, x, u = self.trajectory(n_per_arc)
        else:
            t, x, u = np.zeros(0), np.zeros((0, 2)), np.zeros(0)
        kinds = np.array([a.kind for a in self.arcs], np.int8)
        ds = xr.Dataset(
            {
                "qdot": (("time",), x[:, 0], q("link velocity qdot", "rad/s")),
                "phi": (("time",), x[:, 1], q("elastic deflection phi", "rad")),
                "u": (("time",), u, q("motor velocity u (the input)", "rad/s")),
                "arc_kind": (
                    ("arc",),
                    kinds,
                    api_cf.flag_attrs(
                        "input of the arc", (-1, 0, 1), "minus_max boundary plus_max"
                    ),
                ),
                "arc_start": (
                    ("arc",),
                    np.array([a.start for a in self.arcs]),
                    q("start time of the arc", "s"),
                ),
                "arc_duration": (
                    ("arc",),
                    np.array([a.duration for a in self.arcs]),
                    q("duration of the arc", "s"),
                ),
                "arc_u_start": (
                    ("arc",),
                    np.array([a.u_start for a in self.arcs]),
                    q("motor velocity at the arc's start", "rad/s"),
                ),
                "arc_u_end": (
                    ("arc",),
                    np.array([a.u_end for a in self.arcs]),
                    q("motor velocity at the arc's end", "rad/s"),
                ),
                "t_f": ((), self.t_f, q(f"minimum time to {self.problem} (inf: infeasible)", "s")),
                "feasible": (
                    (),
                    np.int8(self.feasible),
                    api_cf.flag_attrs("state is in the set and was solved", (0, 1), "no yes"),
                ),
            },
            coords={
                "time": ("time", t, q("time since the start of the manoeuvre", "s")),
                "arc": ("arc", np.arange(len(self.arcs), dtype=np.int32), q("arc index", "1")),
            },
        )
        ds.attrs = {
            "Conventions": api_cf.CONVENTIONS,
            "problem": self.problem,
            "state_qdot_rad_s": float(self.state[0]),
            "state_phi_rad": float(self.state[1]),
            "structure": self.structure or "",
            "sub_case": self.sub_case or "",
            "reason": self.reason or "",
        }
        return ds

    def plot(self, axes=None):
        """Phase plane (with R or B and the deflection limits) and time traces; a Figure."""
        if axes is None:
            from matplotlib.figure import Figure

            fig = Figure(figsize=(10.0, 4.0), layout="constrained")
            axes = fig.subplots(1, 2)
        fig = axes[0].figure
        ax, axt = axes
        from reachset.phase_sets import phase_sets

        ps = phase_sets(self.joint)
        poly = ps.reachable if self.problem == "reach" else ps.brakable
        ax.plot(*poly.T, color="0.5", lw=1, label="R" if self.problem == "reach" else "B")
        phi_max = float(self.joint.phi_max)
        for s in (1, -1):
            ax.axhline(s * phi_max, color="k", lw=0.6, ls="--")
        if self.feasible:
            t, x, u = self.trajectory()
            ax.plot(x[:, 0], x[:, 1], color="#c0392b", lw=1.5, label=self.structure)
            axt.plot(t, x[:, 0], label=r"$\dot q$ [rad/s]")
            axt.plot(t, x[:, 1], label=r"$\varphi$ [rad]")
            axt.step(t, u, where="post", lw=0.9, alpha=0.7, label="u [rad/s]")
            for a in self.arcs[1:]:
                axt.axvline(a.start, color="0.7", lw=0.5)
            axt.legend(fontsize=8)
        ax.plot(*self.state, "o", color="#c0392b")
        ax.set_xlabel(r"link velocity $\dot q$ [rad/s]")
        ax.set_ylabel(r"deflection $\varphi$ [rad]")
        ax.legend(fontsize=8)
        axt.set_xlabel("t [s]")
        head = f"time-optimal {self.problem}: "
        ax.set_title(
            head + (f"t_f = {_fmt(self.t_f)} s" if self.feasible else "infeasible"), fontsize=9
        )
        return fig


def _where(problem: str) -> str:
    return "reachable set R" if problem == "reach" else "brakable set B"


def _inside_exact(joint: Joint, problem: str, v: float, p: float) -> bool:
    from matplotlib.path import Path

    from reachset.sets import brakable_boundary, reachable_boundary

    build = reachable_boundary if problem == "reach" else brakable_boundary
    poly = np.asarray(build(float(joint.sqrt_esl), float(joint.damping)))
    return bool(Path(poly).contains_point((v, p), radius=-1e-9))


def _physical_arcs(joint: Joint, x0, arcs) -> tuple:
    """Arcs [(kind, normalized duration)] from normalized x0 as physical :class:`Arc`s."""
    from reachset.arc_structure import boundary_input
    from reachset.flow import flow

    d, u_max = float(joint.damping), float(joint.u_max)
    out, t, (v, p) = [], 0.0, (float(x0[0]), float(x0[1]))
    for kind, tau in arcs:
        if kind == 0:  # boundary arc: u = qdot, p held, v moves at rate p
            v1, p1 = v + p * tau, p
            u0, u1 = (float(boundary_input(z)) * u_max for z in (v, v1))
        else:
            v1, p1 = (float(z) for z in flow(v, p, float(kind), tau, d))
            u0 = u1 = kind * u_max
        q0, phi0 = (float(z) for z in joint.to_physical_state(v, p))
        dur = float(joint.to_physical_time(tau))
        out.append(Arc(_TOKEN[kind], t, dur, u0, u1, q0, phi0))
        t, v, p = t + dur, v1, p1
    return tuple(out)


def solve(joint: Joint, problem: str, state) -> Solution:
    """`joint.brake(state)` / `joint.reach(state)`: see :class:`Solution`."""
    from reachset import time_optimal

    if problem not in ("reach", "brake"):
        raise ValueError(f"problem must be 'reach' or 'brake', got {problem!r}")
    j = _scalar(joint)
    try:
        qdot, phi = state
    except (TypeError, ValueError):
        raise ValueError("state must be a pair (qdot [rad/s], phi [rad])") from None
    qdot, phi = (float(x) for x in check_state(qdot, phi))
    a, d = float(j.sqrt_esl), float(j.damping)
    with np.errstate(over="ignore", invalid="ignore"):
        v, p = (float(x) for x in j.to_normalized_state(qdot, phi))
    infeasible = dict(
        joint=j,
        problem=problem,
        state=(qdot, phi),
        feasible=False,
        t_f=math.inf,
        arcs=(),
        structure=None,
        sub_case=None,
    )
    if not (math.isfinite(v) and math.isfinite(p)):
        return Solution(
            **infeasible, reason=f"state is outside the {_where(problem)} of this joint"
        )
    batched = time_optimal.batched_brake if problem == "brake" else time_optimal.batched_reach
    sol = batched(np.array([v]), np.array([p]), a, d)
    row = jax.tree_util.tree_map(lambda x: np.asarray(x)[0], sol)
    inside = not bool(row.feasible) and _inside_exact(j, problem, v, p)
    return solution_from(j, problem, (qdot, phi), row, inside)


def solution_from(joint: Joint, problem: str, state, row, inside: bool = False) -> Solution:
    """The Solution of one state from the solver's output for it (`row`, a
    `reachset.time_optimal.Solution` of scalars and arc arrays, normalized units); `inside`:
    an infeasible state lies inside the exact set (so the structure bound stopped it)."""
    from reachset.arc_structure import compress, structure_name, sub_case
    from reachset.time_optimal import MAX_HALF

    qdot, phi = float(state[0]), float(state[1])
    if not bool(row.feasible):
        if inside:
            reason = (
                f"state is inside the {_where(problem)} but needs more than {MAX_HALF} half "
                "periods (the solver's structure bound)"
            )
        else:
            reason = f"state is outside the {_where(problem)} of this joint"
        return Solution(joint, problem, (qdot, phi), False, math.inf, (), None, None, reason)
    a, d = float(joint.sqrt_esl), float(joint.damping)
    arcs = compress(np.asarray(row.arcs.kind), np.asarray(row.arcs.duration))
    v, p = (float(x) for x in joint.to_normalized_state(qdot, phi))
    x0 = (0.0, 0.0) if problem == "reach" else (v, p)
    return Solution(
        joint=joint,
        problem=problem,
        state=(qdot, phi),
        feasible=True,
        t_f=float(joint.to_physical_time(float(row.t_f))),
        arcs=_physical_arcs(joint, x0, arcs),
        structure=structure_name(arcs),
        sub_case=sub_case(problem, a, d, arcs),
        reason=None,
    )
