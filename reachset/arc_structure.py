"""Naming and unit conversion of time-optimal arc sequences (docs/cli.md, `reachset solve`)."""

import numpy as np

from reachset.closed_forms import brake_case, reach_case

_TOKEN = {1: "+max", -1: "-max", 0: "boundary"}


def compress(kinds, durations, eps: float = 0.0):
    """[(kind, duration)] without empty slots, merging equal neighbours."""
    out = []
    for k, d in zip(np.asarray(kinds), np.asarray(durations), strict=True):
        if d <= eps:
            continue
        k = int(round(float(k)))
        if out and out[-1][0] == k:
            out[-1] = (k, out[-1][1] + float(d))
        else:
            out.append((k, float(d)))
    return out


# relative: the replayed flows put a ride's link velocity up to 1.3e-12 past the bound (found at
# D = 0.97 by an audit); 1e-10 is far above that rounding and far below any real excess
_ROUNDING = 1e-10


def boundary_input(v):
    """The normalized motor velocity on a boundary arc: the link velocity v (u = qdot holds
    the deflection), which an admissible ride keeps within [-1, 1]. The flows that lead to the
    arc round, and a ride that ends where it meets u = -1 could report -1 - 2 ulp, beyond the
    input bound; within `_ROUNDING` of the bound it is the bound. A larger excess is left as it
    is (it would be a defect, not rounding). Vectorized."""
    v = np.asarray(v, np.float64)
    near = np.abs(v) <= 1.0 + _ROUNDING
    return np.where(near, np.clip(v, -1.0, 1.0), v)


def structure_name(arcs) -> str:
    """bang-bang (any number of switches), bang-singular-bang, bang-singular-bang-bang,
    bang-bang-singular-bang, or the arcs spelled out for rarer sequences."""
    tokens = ["singular" if k == 0 else "bang" for k, _ in arcs]
    if "singular" not in tokens:
        return "bang-bang" if len(tokens) > 1 else "bang"
    return "-".join(tokens)


def sub_case(problem: str, sqrt_esl: float, damping: float, arcs) -> str | None:
    """r3,1-3 (reach, case r3) or b2,1-3 (brake, case b2) from the structure; None otherwise."""
    name = structure_name(arcs)
    if problem == "reach" and int(reach_case(sqrt_esl, damping)) == 3:
        table = {
            "bang-singular": "r3,2",
            "bang-singular-bang": "r3,2",
            "bang-singular-bang-bang": "r3,3",
        }
        return "r3,1" if "singular" not in name else table.get(name, "r3,other")
    if problem == "brake" and int(brake_case(sqrt_esl, damping)) == 2:
        table = {
            "singular-bang": "b2,2",
            "bang-singular-bang": "b2,2",
            "bang-bang-singular-bang": "b2,3",
        }
        return "b2,1" if "singular" not in name else table.get(name, "b2,other")
    return None


def to_record(joint, problem: str, qdot: float, phi: float, solution) -> dict:
    """One JSON Lines record of `reachset solve` in physical units."""
    rec = {"qdot": float(qdot), "phi": float(phi)}
    if not bool(solution.feasible):
        where = "reachable set R" if problem == "reach" else "brakable set B"
        return rec | {
            "feasible": False,
            "t_f": None,
            "reason": f"state is outside the {where} of this joint",
        }
    arcs = compress(solution.arcs.kind, solution.arcs.duration)
    to_s = lambda t: float(joint.to_physical_time(t))  # noqa: E731
    a, d = float(joint.sqrt_esl), float(joint.damping)
    return rec | {
        "feasible": True,
        "t_f": to_s(float(solution.t_f)),
        "structure": structure_name(arcs),
        "switches": max(len(arcs) - 1, 0),
        "sub_case": sub_case(problem, a, d, arcs),
        "arcs": [{"u": _TOKEN[k], "duration": to_s(t)} for k, t in arcs],
    }
