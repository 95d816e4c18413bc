"""Inverse design: the joint for a wanted behaviour, by gradients through the theory
(docs/design.md).

    from reachset.design import Problem, solve
    problem = Problem.make(
        fixed={"inertia": 0.8, "joint-damping": 5.0, "phi-max": 0.15, "u-max": 2.5},
        free={"stiffness": (100, 2000)},
        objective="qdot_max", sense="maximize", require=["r_subset_b"],
    )
    design = solve(problem)   # a Design: .to_dict(), .to_xarray(), .plot()

Modules: `implicit` (implicit differentiation of rsubb, event times and minimum times),
`quantities` (objectives and constraint margins of the physical parameters), `problem`
(parsing and checks), `optimize` (multi-start SLSQP with JAX Jacobians), `result` (`Design`).
"""

from reachset.design.optimize import Admissibility, solve
from reachset.design.problem import Constraint, Problem, parse_constraint
from reachset.design.quantities import NAMES, OBJECTIVES
from reachset.design.result import Design

__all__ = [
    "NAMES",
    "OBJECTIVES",
    "Admissibility",
    "Constraint",
    "Design",
    "Problem",
    "parse_constraint",
    "solve",
]
