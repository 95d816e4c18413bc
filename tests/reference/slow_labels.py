"""Slow, independent design-region labels: scipy integration of the set boundaries plus polygon
containment. Shares no code with `reachset` (numpy and scipy only).

Normalized model (docs/theory.md): v' = 2D (s - v) + p, p' = s - v, |s| <= 1, |p| <= A = sqrt(e_SL).

* Boundaries in A, each found from event locations of DOP853 trajectories:
  - r23: the largest deflection of the first arc of S_r (from the origin, s = +1, until p' = 0);
  - b12: the largest |p| of the first backward arc of S_b (from the origin, backward, s = +1);
  - r12: the A at which the reachable-set construction below stops reaching p = -A, i.e. the
    root of A + min p(second arc) (brentq); beyond it R is the limit cycle.
* R (Sec. III-A-2c): from x_ch = (1, A') with A' = min(A, r12), s = +1 until p = 0, then s = -1
  until p = -A' (or, at A' = r12, until the arc's lowest point); mirror through the origin.
* B (Sec. III-B-1), the paper's recipe literally: from x_ch^- = (1, -A) backward in time with
  s = +1 until p = 0, then s = -1 until p = +A; mirror through the origin.
* R subset of B: both sets are convex and point-symmetric, so it holds iff every vertex of R's
  right-hand boundary lies in the convex polygon B (point-in-convex-polygon by half planes).
* Regions: the table of docs/theory.md.
"""

import functools
import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

RTOL, ATOL = 1e-11, 1e-13
N_PER_ARC = 600  # vertices per arc; chord error ~ r (pi / n)^2 / 8 ~ 3e-6 r
# A vertex this far outside B (normalized units) still counts as inside. It must be tiny: where
# R first fits into B its corner touches x_ch^- = (1, -A), at which B's boundary is tangent to
# p = -A, so a corner overshoot d lies only ~ d^2 / (2A) outside B. 1e-12 resolves d ~ 1e-6,
# far above the rounding of the corners themselves (~1e-14).
INSIDE_TOL = 1e-12

REGIONS = {
    (3, 2, 0): 1,
    (3, 2, 1): 2,
    (2, 2, 0): 3,
    (2, 2, 1): 4,
    (2, 1, 0): 5,
    (2, 1, 1): 6,
    (1, 1, 1): 7,
    (1, 2, 1): 8,
}


def _rhs(damping, s):
    return lambda _, x: [2.0 * damping * (s - x[0]) + x[1], s - x[0]]


def _horizon(damping):
    return 4.0 * math.pi / math.sqrt(1.0 - damping * damping) + 10.0  # two full turns


def _arc(x0, s, damping, events, backward=False):
    """Integrate from x0 under constant s until the first terminal event; return the solution."""
    for ev in events:
        ev.terminal = True
    span = (0.0, -_horizon(damping) if backward else _horizon(damping))
    return solve_ivp(
        _rhs(damping, s),
        span,
        x0,
        method="DOP853",
        rtol=RTOL,
        atol=ATOL,
        events=events,
        dense_output=True,
    )


def _event(fn, direction=0.0):
    def ev(_, x):
        return fn(x)

    ev.direction = direction
    return ev


def _first(sol):
    """(time, state, index of the event) of the first event that fired."""
    events = zip(sol.t_events, sol.y_events, strict=True)
    hits = [(abs(t[0]), t[0], y[0], i) for i, (t, y) in enumerate(events) if len(t)]
    if not hits:
        raise RuntimeError("no event within the horizon")
    _, t, y, i = min(hits)
    return t, y, i


def sqrt_esl_r23(damping):
    """Largest p on the s = +1 arc from the origin (its first extremum, p' = 1 - v = 0)."""
    sol = _arc([0.0, 0.0], 1.0, damping, [_event(lambda x: 1.0 - x[0], -1.0)])
    return float(_first(sol)[1][1])


def sqrt_esl_b12(damping):
    """Largest |p| on the backward s = +1 arc from the origin (first extremum of p)."""
    sol = _arc([0.0, 0.0], 1.0, damping, [_event(lambda x: 1.0 - x[0])], backward=True)
    return float(abs(_first(sol)[1][1]))


def _first_arc_end(a, damping):
    """From (1, A) with s = +1 until p = 0 (p falls: p' = 1 - v < 0 once v > 1)."""
    sol = _arc([1.0, a], 1.0, damping, [_event(lambda x: x[1], -1.0)])
    return sol, _first(sol)


def _to_extremum(z, s, damping, backward=False):
    """From z with constant s until the first extremum of p (p' = s - v = 0): p is monotone on
    the whole piece, so a level on it is found reliably by root bracketing on the dense output
    (an event function p - level can miss a near-tangent crossing inside one step)."""
    sol = _arc(z, s, damping, [_event(lambda x: s - x[0])], backward)
    return sol, _first(sol)[0]


def _crossing(sol, t_end, level):
    """Time of p = level on a monotone piece [0, t_end] of `sol`, or None if not reached."""

    def g(t):
        return float(sol.sol(t)[1]) - level

    if g(0.0) * g(t_end) > 0.0:
        return None
    return brentq(g, 0.0, t_end, xtol=1e-14, rtol=1e-14)


def _second_arc(z, a, damping):
    """From z on p = 0 with s = -1 until p = -A, or until the lowest point of p if A is out of
    reach (case r1 at A' = r12). Returns the solution and the end time."""
    sol, t_low = _to_extremum(z, -1.0, damping)
    t = _crossing(sol, t_low, -a)
    return sol, t_low if t is None else t


def _overshoot(a, damping):
    """A + min p along the second arc (negative: the arc reaches p = -A)."""
    _, (_, z, _) = _first_arc_end(a, damping)
    sol, t_low = _to_extremum(z, -1.0, damping)
    return a + float(sol.sol(t_low)[1])


@functools.cache
def sqrt_esl_r12(damping):
    """Root of A + min p(second arc) in A; inf if none below 1e8 (D = 0: no limit cycle)."""
    if damping == 0.0:
        return math.inf
    lo, hi = 1e-3, 1.0
    while _overshoot(hi, damping) < 0.0:
        lo, hi = hi, 4.0 * hi
        if hi > 1e8:
            return math.inf
    return brentq(_overshoot, lo, hi, args=(damping,), xtol=1e-13, rtol=1e-12)


def _sample(sol, t_end, n, endpoint):
    t = np.linspace(0.0, t_end, n, endpoint=endpoint)
    return sol.sol(t).T


def reachable_right(a, damping, n=N_PER_ARC):
    """R's right boundary, clockwise from (1, A') to its corner on p = -A'."""
    a_eff = min(a, sqrt_esl_r12(damping))
    sol1, (t1, z, _) = _first_arc_end(a_eff, damping)
    sol2, t2 = _second_arc(z, a_eff, damping)
    return np.vstack([_sample(sol1, t1, n, False), _sample(sol2, t2, n, True)])


def brakable_right(a, damping, n=N_PER_ARC):
    """B's right boundary, from x_ch^- = (1, -A) backward in time to its corner on p = +A."""
    sol1 = _arc([1.0, -a], 1.0, damping, [_event(lambda x: x[1], 1.0)], backward=True)
    t1, z, _ = _first(sol1)
    sol2, t_high = _to_extremum(z, -1.0, damping, backward=True)
    t2 = _crossing(sol2, t_high, a)
    if t2 is None:
        raise RuntimeError(f"B's second arc misses p = A at A = {a}, D = {damping}")
    return np.vstack([_sample(sol1, t1, n, False), _sample(sol2, t2, n, True)])


def _polygon(right):
    """Closed convex polygon from a right-hand boundary and its point reflection."""
    return np.vstack([right, -right])


def _outside(points, polygon):
    """Largest signed distance of `points` beyond the half planes of a convex polygon."""
    edges = np.roll(polygon, -1, axis=0) - polygon
    length = np.hypot(edges[:, 0], edges[:, 1])
    keep = length > 1e-14
    p0, edges, length = polygon[keep], edges[keep], length[keep]
    normal = np.stack([edges[:, 1], -edges[:, 0]], axis=1) / length[:, None]
    centre = polygon.mean(axis=0)
    if np.sum(normal * (centre - p0), axis=1).mean() > 0:  # make the normals point outward
        normal = -normal
    worst = -np.inf
    for chunk in np.array_split(points, max(1, len(points) // 256)):
        dist = np.einsum("ijk,jk->ij", chunk[:, None, :] - p0[None], normal)
        worst = max(worst, float(dist.max(axis=1).max()))
    return worst


def containment_gap(a, damping, n=N_PER_ARC):
    """How far R's boundary reaches outside B (<= INSIDE_TOL: R subset of B)."""
    return _outside(reachable_right(a, damping, n), _polygon(brakable_right(a, damping, n)))


def r_subset_b(a, damping):
    return containment_gap(a, damping) <= INSIDE_TOL


def label(a, damping):
    """(reach case, brake case, R subset of B, region) of one joint."""
    reach = 1 if a >= sqrt_esl_r12(damping) else (3 if a < sqrt_esl_r23(damping) else 2)
    brake = 1 if a >= sqrt_esl_b12(damping) else 2
    subset = int(r_subset_b(a, damping))
    return reach, brake, subset, REGIONS.get((reach, brake, subset), 0)


def eps_max(a, damping):
    """Largest velocity on R's boundary (the right boundary's maximum of v)."""
    return float(reachable_right(a, damping)[:, 0].max())


def rsubb(damping, rtol=1e-5, floor=1e-6):
    """Smallest A from which R subset of B, by bisection in log A on `r_subset_b`.

    0 if it already holds at `floor`; inf if it fails at every probe up to r12 (D = 0)."""
    hi = sqrt_esl_r12(damping)
    if not math.isfinite(hi):  # no limit cycle: no upper end to bracket; probe instead
        probes = np.geomspace(floor, 1e3, 10)
        if any(r_subset_b(a, damping) for a in probes):
            raise ValueError(f"R subset of B somewhere at D = {damping}, but no bracket")
        return math.inf
    if r_subset_b(floor, damping):
        return 0.0
    lo = floor
    while hi / lo > 1.0 + rtol:
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if r_subset_b(mid, damping) else (mid, hi)
    return hi
