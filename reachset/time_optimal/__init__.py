"""Time-optimal reaching and braking with the deflection limit (Sec. II-D, III-A, III-B).

Both problems are one: time reversal plus the mirror p -> -p maps reaching x_d with damping D
to braking M x_d with damping -D, with the same input signs and boundary arcs in reverse order
(see `sets`). So everything here is braking to the origin with a signed damping `delta`.

Structure (Pontryagin with a first-order state constraint). On unconstrained arcs the input is
bang-bang and the switching function's zeros are h = pi/wd apart (eq. 17). A boundary arc
(u = qdot, holding p = -A; v falls at rate A; |v| <= 1) is entered transversally or tangentially
and left where the switching function vanishes. Hence every optimal path is

    first arc (s1, 0 <= tau1 <= h)  ->  j half periods  ->  terminal piece,

with the terminal pieces (and their point reflections)

* C_1: the final arc into the origin (family "a");
* the ride segment p = -A, entered transversally by a -1 arc (family "b");
* Lambda, the +1 arc that meets p = -A tangentially at (1, -A), then the ride or, at the touch
  point, the unconstrained remainder (family "c");

and a ride that leaves the boundary at an exit E_k (from which k half periods and a final arc
reach the origin) or tangentially at (-1, -A). Every candidate is built from exact flows, checked
against |p| <= A on every arc, and the fastest is returned. The enumeration is tested against the
exact-discretization LP minimum time in every case (tests/test_time_optimal.py).

Families a and c need the first-arc duration tau1 at which the arc, continued by j half periods,
meets a terminal trajectory: the roots of a gap function of tau1 on (0, h]. All those root
problems (both mirrors, every j and s1) are one vectorized array program, parametrized by the
time along the terminal arc pulled back through the chain, against the first arc's spiral
(`_rooted`): a shared grid locates sign changes (`_brackets`, which also finds near-double
zeros), and Illinois (modified regula falsi, `reachset.roots`) refines the brackets found, a
few at a time over all root problems (`_refine_all`: a state has about one).
docs/performance.md ("Time-optimal solver") has the profile.

Braking with delta >= 0 adds one more candidate: the unconstrained optimum (`braking`), taken
when its whole trajectory respects |p| <= A (it is then optimal for the constrained problem
too), with up to MAX_HALF half periods. It replaces family a there: a family-a path has its
switches pi/wd apart, so it is an extremal of the unconstrained (linear) problem, hence its
unique optimum; family a's root problems are searched for delta < 0 only (`solver`), which
halves the root problems of braking and avoids the near-double zeros that their grid misses
(tests/test_time_optimal_paths.py). For the same reason the ways on from the two tangent
points of p = -A (after Lambda, and the ride's tangential end), which are family-a paths, are
the unconstrained optima from those points when delta >= 0 (`_tangent_tails`); under vmap
over the states of one joint they are evaluated in the states' batch (`_with_tangents_batched`,
two more points), so the program holds one copy of the unconstrained machinery, and the
states' near-origin path (below) is the one the unconstrained optimum takes. One call
enumerates j0..j0+J half periods before the terminal piece (static J = MAX_J; j0 = 0 by
default), and the ways on from the limit (after an exit, from the touch point, from the ride's
tangential end: per joint) up to MAX_HALF half periods, as the unconstrained candidate;
`windows` searches the further windows up to MAX_HALF for the states that need them. A state
that needs more reports infeasible. A caller that knows the sign of delta on the host passes
it (`sign`, static: `FIRST_WINDOW`, `LATER_WINDOW`, `damping_sign`), and the program holds
only that problem's candidates: the braking program compiles in about 3/4 of the time of the
one for either sign (docs/performance.md).

Near the origin the candidates lose their digits (absolute tolerances); there the exact two-arc
path of `reachset.near_origin` is taken, so t_f -> 0 continuously as the state does.

Modules: `geometry` (half-period chains, arc peaks, the spiral test), `candidates` (the families
and their arc lists), `solver` (`brake_time_optimal`, `reach_time_optimal`), `windows` (the
window kernels, merge rule and drivers), `fast_math` (a vectorizable arctan2). The root
finders are `reachset.roots`.
"""

from reachset.time_optimal.candidates import MAX_HALF, MAX_J, MAX_K, n_arcs, n_half
from reachset.time_optimal.geometry import BANG_MINUS, BANG_PLUS, BOUNDARY, Arcs
from reachset.time_optimal.solver import (
    FAMILY_A,
    FAMILY_B,
    FAMILY_C,
    Solution,
    brake_time_optimal,
    damping_sign,
    reach_time_optimal,
    reversed_arcs,
)
from reachset.time_optimal.windows import (
    DEEP_BLOCK,
    FAST_COMPILE,
    FIRST_WINDOW,
    FIRST_WINDOW_STAGES,
    LATER_WINDOW,
    LATER_WINDOW_STAGES,
    MAX_DEPTH,
    WINDOW_OFFSETS,
    WINDOW_STEP,
    WithBatch,
    as_columns,
    batched_brake,
    batched_reach,
    brake_time_optimal_windows,
    first_window,
    from_columns,
    later_window,
    merge_windows,
    needs_window,
    outside_slab,
    reach_time_optimal_windows,
    widen,
    widen_batch,
)

__all__ = [
    "BANG_MINUS",
    "BANG_PLUS",
    "BOUNDARY",
    "DEEP_BLOCK",
    "FAMILY_A",
    "FAMILY_B",
    "FAMILY_C",
    "FAST_COMPILE",
    "FIRST_WINDOW",
    "FIRST_WINDOW_STAGES",
    "LATER_WINDOW",
    "LATER_WINDOW_STAGES",
    "MAX_DEPTH",
    "MAX_HALF",
    "MAX_J",
    "MAX_K",
    "WINDOW_OFFSETS",
    "WINDOW_STEP",
    "Arcs",
    "Solution",
    "WithBatch",
    "as_columns",
    "batched_brake",
    "batched_reach",
    "brake_time_optimal",
    "brake_time_optimal_windows",
    "damping_sign",
    "first_window",
    "from_columns",
    "later_window",
    "merge_windows",
    "n_arcs",
    "n_half",
    "needs_window",
    "outside_slab",
    "reach_time_optimal",
    "reach_time_optimal_windows",
    "reversed_arcs",
    "widen",
    "widen_batch",
]
