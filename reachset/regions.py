"""R subset of B and the eight design regions of Fig. 10 (numbering: docs/theory.md, "Regions").

Containment. Both sets are convex, point-symmetric and span the slab |p| <= A (R only up to
|p| = min(A, r12)), so each is {(v, p): -g(-p) <= v <= g(p)} with g its right boundary, a graph
over p. Hence R subset of B iff g_R(p) <= g_B(p) for every p: `containment_gap` is
max_p (g_R - g_B), measured on the exact boundaries (`direct`). Over the whole (sqrt(e_SL), D)
plane the maximum sits at p = -A once the two boundaries touch, where g_B(-A) = 1 (x_ch^-): so
R subset of B iff R's corner on p = -A has qdot <= u_max (`corner_gap`, tested equal to the
direct test). The paper's worded test in Sec. III-C says ">= u_max": its inequality is reversed.
"""

import jax.numpy as jnp
import numpy as np

from reachset import roots
from reachset.closed_forms import brake_case, reach_case, sqrt_esl_r12
from reachset.flow import flow
from reachset.sets import brakable_right, reachable_arcs, reachable_right

# (reach case, brake case, R subset of B) -> region, as in docs/theory.md; anything else is 0.
REGION_TABLE = {
    (3, 2, 0): 1,
    (3, 2, 1): 2,
    (2, 2, 0): 3,
    (2, 2, 1): 4,
    (2, 1, 0): 5,
    (2, 1, 1): 6,
    (1, 1, 1): 7,
    (1, 2, 1): 8,
}
REGION_NAMES = ["none", "I", "II", "III", "IV", "V", "VI", "VII", "VIII"]

# numpy, not jnp: importing reachset must not start an XLA backend (jax.distributed needs that).
_LOOKUP = np.zeros((4, 3, 2), np.int8)
for (_r, _b, _s), _region in REGION_TABLE.items():
    _LOOKUP[_r, _b, _s] = _region


def containment_gap_direct(sqrt_esl, damping, n: int = 512):
    """max_p (g_R(p) - g_B(p)) on the sampled exact boundaries; <= 0 iff R subset of B."""
    r = reachable_right(sqrt_esl, damping, n)
    b = brakable_right(sqrt_esl, damping, n)[::-1]  # p increasing, for interp
    return jnp.max(r[:, 0] - jnp.interp(r[:, 1], b[:, 1], b[:, 0]))


def reach_corner(sqrt_esl, damping):
    """State where R's right boundary ends on p = -min(A, r12): (v_c, -A)."""
    arcs = reachable_arcs(sqrt_esl, damping)
    z = flow(*arcs.start, arcs.s1, arcs.t1, arcs.damping)
    return jnp.stack(flow(*z, -arcs.s1, arcs.t2, arcs.damping))


def corner_gap(sqrt_esl, damping):
    """v_c - 1 where R meets p = -A (so B's corner is x_ch^- = (1, -A)); <= 0 iff R subset of B.

    In case r1 (A >= r12) R is the limit cycle R(r12), whose corner is (-1, -r12): inside
    B(r12), and B grows with A, so R subset of B holds (the tests confirm it directly)."""
    in_r1 = sqrt_esl >= sqrt_esl_r12(damping)
    return jnp.where(in_r1, -2.0, reach_corner(sqrt_esl, damping)[0] - 1.0)


def r_subset_b(sqrt_esl, damping):
    """True iff R is a subset of B (fast, exact corner criterion)."""
    return corner_gap(sqrt_esl, damping) <= 0.0


def region(reach, brake, subset):
    """Region 1-8 from (reach case, brake case, R subset of B); 0 for any other combination."""
    return jnp.asarray(_LOOKUP)[reach, brake, subset.astype(jnp.int32)]


def label(sqrt_esl, damping):
    """All labels of one joint: (reach_case, brake_case, r_subset_b, region)."""
    r = reach_case(sqrt_esl, damping)
    b = brake_case(sqrt_esl, damping)
    s = r_subset_b(sqrt_esl, damping)
    return r, b, s.astype(jnp.int8), region(r, b, s)


_RSUBB_FLOOR = 1e-9  # below this sqrt(e_SL) the containment is taken as its A -> 0 limit
_RSUBB_STEPS = 80  # bisection in log(A): far below 1e-6 relative over a 1e9..1e15 wide bracket
_RSUBB_CEILING = 1e15  # the bisection's largest bracket end (beyond it: r12, see `rsubb`)


def rsubb(damping):
    """Smallest sqrt(e_SL) from which R is a subset of B, at damping D.

    Containment is monotone in sqrt(e_SL) (checked in the tests), so this is the root of
    `corner_gap` in (0, r12), found by bisection in log sqrt(e_SL) to far below 1e-6 relative.
    Returns 0 if R subset of B for every sqrt(e_SL) (down to 1e-9) and +inf if for none (D = 0,
    where B is the mirror image of R and the two are never nested).

    At small D the root lies about 1 below r12 (r12 - rsubb = 1.35, 1.03, 1.003 and 1.0003 at
    D = 0.1, 0.01, 0.001 and 1e-4; tests/test_regions.py). Where r12 exceeds 1e15 (D below about
    6e-16) that is below float64's resolution of r12, so rsubb is r12 itself, not the bracket's
    end: the bisection over (1e-9, r12) would overflow there. For D below about 1e-6 the corner
    gap itself loses its digits at A ~ r12 (flows of length ~ A), and the root found is r12, so
    rsubb is then within about 1 / r12 relative (1e-6 or better), not far below it.
    """
    r12 = sqrt_esl_r12(damping)
    hi0 = jnp.minimum(r12, _RSUBB_CEILING)
    lo0 = jnp.asarray(_RSUBB_FLOOR)

    def root_above(mid):
        return ~(corner_gap(mid, damping) <= 0.0)

    _, hi = roots.bisect(root_above, lo0, hi0, _RSUBB_STEPS, midpoint=roots.geometric_mean)
    hi = jnp.where(r12 > _RSUBB_CEILING, r12, hi)
    always = corner_gap(lo0, damping) <= 0.0
    never = damping <= 0.0
    return jnp.where(never, jnp.inf, jnp.where(always, 0.0, hi))


def region_summary(sqrt_esl: float, damping: float) -> dict:
    """The region fields of `reachset info --json` for one joint."""
    r, b, s, reg = (int(x) for x in label(sqrt_esl, damping))
    bound = float(rsubb(damping))
    return {
        "r_subset_b": bool(s),
        "region": reg,
        "region_name": REGION_NAMES[reg],
        "rsubb": None if bound == float("inf") else bound,
    }
