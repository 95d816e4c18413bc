"""A design problem: fixed and free physical parameters, an objective and constraints
(docs/design.md). `Problem.make` checks everything on concrete values, before any compute:
each error is a ValueError of one line that starts with the name at fault."""

import math
import re
from dataclasses import dataclass, field

from reachset.design.quantities import NAMES, OBJECTIVES, STATE_OBJECTIVES
from reachset.regions import REGION_NAMES, REGION_TABLE

CASES = {"brake_case": ("b1", "b2"), "reach_case": ("r1", "r2", "r3")}
_INEQUALITY = re.compile(r"^\s*([A-Za-z_][\w-]*)\s*(<=|>=)\s*(\S+)\s*$")
MAX_STARTS = 256


@dataclass(frozen=True)
class Constraint:
    """kind: "subset" (R subset of B), "brake_case", "reach_case", "region" or "inequality"."""

    kind: str
    text: str
    values: tuple = ()  # cases or region numbers
    quantity: str = ""
    sense: str = ""  # ">=" or "<="
    bound: float = 0.0


def quantity_names() -> tuple:
    return OBJECTIVES + NAMES


def parse_constraint(text: str) -> Constraint:
    """One constraint: r_subset_b, brake_case=b1|b2, reach_case=r1|r2|r3, region=I,II,...,
    or QUANTITY>=NUMBER / QUANTITY<=NUMBER."""
    s = text.strip()
    if s == "r_subset_b":
        return Constraint("subset", s)
    m = _INEQUALITY.match(s)
    if m:
        name, sense, number = m.groups()
        if name not in quantity_names():
            raise ValueError(
                f"require: unknown quantity {name!r} in {text!r}; one of "
                + ", ".join(quantity_names())
            )
        try:
            bound = float(number)
        except ValueError:
            bound = math.nan
        if not math.isfinite(bound):
            raise ValueError(f"require: {text!r}: the bound must be a finite number")
        return Constraint("inequality", s, quantity=name, sense=sense, bound=bound)
    if "=" in s:
        key, _, value = (x.strip() for x in s.partition("="))
        if key in CASES:
            if value not in CASES[key]:
                raise ValueError(
                    f"require: {key} must be one of {'|'.join(CASES[key])}, got {value!r}"
                )
            return Constraint(key, s, values=(int(value[1]),))
        if key == "region":
            names = [v.strip() for v in value.split(",")]
            bad = [v for v in names if v not in REGION_NAMES[1:]]
            if bad or not names:
                raise ValueError(
                    f"require: region must be a list of {','.join(REGION_NAMES[1:])}, got {value!r}"
                )
            return Constraint(
                "region", s, values=tuple(sorted({REGION_NAMES.index(v) for v in names}))
            )
    raise ValueError(
        f"require: cannot parse {text!r}; use r_subset_b, brake_case=b1|b2, "
        "reach_case=r1|r2|r3, region=I,II,..., or QUANTITY>=NUMBER / QUANTITY<=NUMBER"
    )


def region_cases(region: int) -> tuple:
    """(reach case, brake case, R subset of B) of a region number (docs/theory.md)."""
    return next(k for k, v in REGION_TABLE.items() if v == region)


@dataclass(frozen=True)
class Problem:
    """fixed: {name: value}; free: {name: (lo, hi)}; objective: an OBJECTIVES or free NAMES
    entry; sense: "maximize" or "minimize"; constraints: parsed `Constraint`s; state:
    (qdot [rad/s], phi [rad]) for brake_time / reach_time; starts: SLSQP starts."""

    fixed: dict
    free: dict
    objective: str
    sense: str
    constraints: tuple = ()
    state: tuple | None = None
    starts: int = 8
    screen: int = 64
    extra: dict = field(default_factory=dict)

    @classmethod
    def make(
        cls, fixed, free, objective, sense="maximize", require=(), state=None, starts=8, screen=64
    ) -> "Problem":
        fixed = {k.replace("_", "-"): v for k, v in dict(fixed).items() if v is not None}
        free = {k.replace("_", "-"): v for k, v in dict(free).items()}
        for name in list(fixed) + list(free):
            if name not in NAMES:
                raise ValueError(f"{name}: unknown parameter; one of {', '.join(NAMES)}")
        for name, value in fixed.items():
            _check_value(name, value, name == "joint-damping")
        for name, bounds in free.items():
            if name in fixed:
                raise ValueError(f"{name}: given both fixed and free")
            try:
                lo, hi = (float(x) for x in bounds)
            except (TypeError, ValueError):
                raise ValueError(f"free {name}: a free range is MIN:MAX, got {bounds!r}") from None
            _check_value(f"free {name}", lo, name == "joint-damping", "MIN")
            _check_value(f"free {name}", hi, name == "joint-damping", "MAX")
            if not lo < hi:
                raise ValueError(
                    f"free {name}: empty or inverted range {lo:g}:{hi:g}; need MIN < MAX"
                )
            free[name] = (lo, hi)
        missing = [n for n in NAMES if n not in fixed and n not in free]
        if missing:
            raise ValueError(
                f"{missing[0]}: give it fixed (--{missing[0]} VALUE) or free "
                f"(--free {missing[0]}=MIN:MAX)"
            )
        if not free:
            raise ValueError("free: give at least one free parameter (--free NAME=MIN:MAX)")
        if sense not in ("maximize", "minimize"):
            raise ValueError(f"sense must be maximize or minimize, got {sense!r}")
        if objective not in OBJECTIVES and objective not in NAMES:
            raise ValueError(
                f"objective: unknown {objective!r}; one of {', '.join(OBJECTIVES)} or a free "
                "parameter"
            )
        if objective in NAMES and objective not in free:
            raise ValueError(f"objective: {objective} is fixed; only a free parameter can be one")
        constraints = tuple(
            c if isinstance(c, Constraint) else parse_constraint(str(c)) for c in require
        )
        used = {objective} | {c.quantity for c in constraints if c.kind == "inequality"}
        needs_state = sorted(used & set(STATE_OBJECTIVES))
        if needs_state and state is None:
            raise ValueError(f"state: {needs_state[0]} needs --state QDOT,PHI")
        if state is not None:
            if not needs_state:
                raise ValueError("state: --state is used only by brake_time and reach_time")
            try:
                state = tuple(float(x) for x in state)
            except (TypeError, ValueError):
                raise ValueError(f"state: QDOT,PHI must be two numbers, got {state!r}") from None
            if len(state) != 2 or not all(math.isfinite(x) for x in state):
                raise ValueError(f"state: QDOT,PHI must be two finite numbers, got {state!r}")
            phi_hi = fixed.get("phi-max", free.get("phi-max", (0, 0))[-1])
            if abs(state[1]) > phi_hi:
                raise ValueError(
                    f"state: |phi| = {abs(state[1]):g} rad exceeds every admissible phi_max "
                    f"(at most {phi_hi:g} rad): it lies outside every R and B"
                )
        if not (isinstance(starts, int) and 1 <= starts <= MAX_STARTS):
            raise ValueError(f"starts must be an integer in [1, {MAX_STARTS}], got {starts!r}")
        return cls(fixed, free, objective, sense, constraints, state, starts, screen)

    def to_dict(self) -> dict:
        return {
            "fixed": self.fixed,
            "free": {k: list(v) for k, v in self.free.items()},
            self.sense: self.objective,
            "require": [c.text for c in self.constraints],
            "state": None if self.state is None else list(self.state),
            "starts": self.starts,
        }


def _check_value(name, value, zero_ok, what="value"):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: {what} must be a number, got {value!r}") from None
    ok = math.isfinite(x) and (x >= 0 if zero_ok else x > 0)
    if not ok:
        rule = ">= 0" if zero_ok else "> 0"
        raise ValueError(f"{name}: {what} must be finite and {rule}, got {value!r}")
