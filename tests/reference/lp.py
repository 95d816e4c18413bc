"""Sparse linear-programming reference for the normalized visco-elastic joint.

Independent of the ``reachset`` package (numpy + scipy only).

Model (Mansfeld & Haddadin, IROS 2014), state ``x = (v, p)``, input ``s`` in [-1, 1]::

    v' = 2 D (s - v) + p
    p' = s - v                  with  |p| <= A = sqrt(e_SL),  D in [0, 1).

The dynamics are discretized exactly with a zero-order hold of step ``dt``
(``x_{k+1} = Ad x_k + Bd s_k``), so every input sequence gives the exact
continuous trajectory of a piecewise-constant input.  The approximations are:

* The deflection constraint ``|p_k| <= A`` is enforced at the sample points
  ``k = 0..N`` only.  Between samples a bang arc can exceed ``|p| <= A`` by
  O(dt^2) (the sample points bracket a maximum of a smooth arc), so near
  the constraint the discrete sets can slightly *over*-approximate (while the
  piecewise-constant input below makes them slightly *under*-approximate).
* The input is piecewise constant.  A continuous optimal (bang-bang, or
  bang-singular-bang along ``|p| = A``) input can be approximated by a
  piecewise-constant one to O(dt) in the states, since a fractional value of
  ``s`` in the step that contains a switch reproduces the switch to first
  order.  Hence the discrete minimum time is an upper bound on the continuous
  one (up to the O(dt^2) sampling slack above) that exceeds it by O(dt):
  about one to two steps (observed 1.1-1.8 steps for single bang arcs at
  D = 0, dt = 0.01-0.02, since hitting a point *exactly* at a grid time needs
  slack).  The discrete support functions converge to the continuous ones as
  dt -> 0 (observed relative error ~1e-5 at dt = 0.01-0.02).

Both the reachable set (from the origin) and the brakable set (to the origin)
are monotone in the horizon: the origin is an equilibrium for ``s = 0``, so a
state reachable/brakable in N steps is also reachable/brakable in N + 1 steps.

LPs are solved by ``scipy.optimize.linprog`` with the HiGHS interior-point
solver (no presolve, no crossover; measured on 2 cores: 0.3-0.7 s for
N = 5000, 1-8 s for N = 20000, the spread being whether IPX needs its slower
basis-preconditioned final iterations; the default dual simplex took 15-25 s
and could fail at N = 20000) and the default
HiGHS tolerances (primal/dual feasibility 1e-7, IPM optimality 1e-8); it falls
back to the HiGHS dual simplex if the IPM ends neither optimal nor infeasible.
So an "exact" equality ``x_N == target`` holds to about 1e-7, and a target
within ~1e-7 outside the discrete set may be reported feasible.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse as sp

__all__ = ["zoh", "support_reachable", "support_brakable", "min_time_reach", "min_time_brake"]


def zoh(damping: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization ``(Ad (2x2), Bd (2,))`` of step ``dt``.

    Computed as ``expm([[Ac, Bc], [0, 0]] * dt)`` with
    ``Ac = [[-2D, 1], [-1, 0]]`` and ``Bc = [2D, 1]``.
    """
    d = float(damping)
    m = np.zeros((3, 3))
    m[:2, :2] = [[-2.0 * d, 1.0], [-1.0, 0.0]]
    m[:2, 2] = [2.0 * d, 1.0]
    e = scipy.linalg.expm(m * float(dt))
    return e[:2, :2].copy(), e[:2, 2].copy()


def _steps(horizon: float, dt: float) -> int:
    n = int(round(float(horizon) / float(dt)))
    if n < 1:
        raise ValueError(f"horizon/dt must round to >= 1 step, got {horizon}/{dt}")
    return n


def _solve(sqrt_esl, damping, dt, n, first, last, cost=None):
    """Solve the sparse LP over ``x_0..x_n`` (2(n+1) vars) and ``s_0..s_{n-1}`` (n vars).

    ``first``/``last`` fix ``x_0``/``x_n`` (array of 2) or leave them free (None).
    ``cost`` is the vector minimized over ``x_0`` (if ``last`` is fixed) or ``x_n``.
    Returns the scipy OptimizeResult (status 0: optimal, 2: infeasible).
    """
    a = float(sqrt_esl)
    if not a > 0.0:
        raise ValueError(f"sqrt_esl must be > 0, got {sqrt_esl}")
    if not 0.0 <= float(damping) < 1.0:
        raise ValueError(f"damping must be in [0, 1), got {damping}")
    ad, bd = zoh(damping, dt)
    nx = 2 * (n + 1)
    # Equalities  x_{k+1} - Ad x_k - Bd s_k = 0,  k = 0..n-1  (block bidiagonal).
    shift = sp.diags([np.ones(n)], [1], shape=(n, n + 1))
    diag = sp.diags([np.ones(n)], [0], shape=(n, n + 1))
    a_x = sp.kron(shift, sp.eye(2)) - sp.kron(diag, sp.csr_matrix(ad))
    a_s = sp.kron(sp.eye(n), sp.csr_matrix(-bd.reshape(2, 1)))
    a_eq = sp.hstack([a_x, a_s], format="csr")
    b_eq = np.zeros(2 * n)
    lo = np.empty(nx + n)
    hi = np.empty(nx + n)
    lo[0:nx:2], hi[0:nx:2] = -np.inf, np.inf  # v free
    lo[1:nx:2], hi[1:nx:2] = -a, a  # |p_k| <= A at every sample
    lo[nx:], hi[nx:] = -1.0, 1.0  # |s_k| <= 1
    for idx, fixed in ((0, first), (nx - 2, last)):
        if fixed is not None:
            lo[idx : idx + 2] = hi[idx : idx + 2] = np.asarray(fixed, dtype=float)
    c = np.zeros(nx + n)
    if cost is not None:
        at = nx - 2 if last is None else 0
        c[at : at + 2] = cost
    return _linprog(c, a_eq, b_eq, np.column_stack([lo, hi]))


def _linprog(c, a_eq, b_eq, bounds):
    """HiGHS interior point without presolve/crossover (banded KKT, ~linear in N).

    Falls back to the default HiGHS dual simplex if IPX ends with a status other
    than optimal (0) or infeasible (2).
    """
    with warnings.catch_warnings():
        # run_crossover is a HiGHS option that scipy forwards verbatim (with a warning).
        warnings.filterwarnings("ignore", "Unrecognized options", scipy.optimize.OptimizeWarning)
        res = scipy.optimize.linprog(
            c,
            A_eq=a_eq,
            b_eq=b_eq,
            bounds=bounds,
            method="highs-ipm",
            options={"presolve": False, "run_crossover": "off"},
        )
    if res.status in (0, 2):
        return res
    return scipy.optimize.linprog(c, A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs")


def _optimal(res) -> float:
    if res.status != 0:
        raise RuntimeError(f"LP failed (status {res.status}): {res.message}")
    return -float(res.fun)


def support_reachable(sqrt_esl, damping, direction, horizon, dt) -> float:
    """Support function ``max d . x_N`` of the N-step reachable set from ``x_0 = 0``.

    ``N = round(horizon / dt)``, ``|s_k| <= 1``, ``|p_k| <= A`` for ``k = 0..N``.
    Raises RuntimeError if the LP does not solve to optimality.
    """
    d = np.asarray(direction, dtype=float)
    n = _steps(horizon, dt)
    return _optimal(_solve(sqrt_esl, damping, dt, n, np.zeros(2), None, -d))


def support_brakable(sqrt_esl, damping, direction, horizon, dt) -> float:
    """Support function ``max d . x_0`` of the N-step brakable set (``x_N = 0``, ``x_0`` free).

    Same constraints as :func:`support_reachable`.  Raises RuntimeError on LP failure.
    """
    d = np.asarray(direction, dtype=float)
    n = _steps(horizon, dt)
    return _optimal(_solve(sqrt_esl, damping, dt, n, None, np.zeros(2), -d))


def _min_steps(feasible, n_max: int) -> int | None:
    """Smallest ``n`` in ``1..n_max`` with ``feasible(n)`` (monotone), or None.

    Exponential search from 1 then bisection: about 2 log2(N) feasibility LPs.
    """
    if not feasible(n_max):
        return None
    lo, hi = 0, 1  # invariant: infeasible at lo (lo = 0 means "not yet tested"), feasible at hi
    while hi < n_max and not feasible(hi):
        lo, hi = hi, min(2 * hi, n_max)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if feasible(mid) else (mid, hi)
    return hi


def _min_time(first, last, sqrt_esl, damping, dt, t_max) -> float:
    n_max = int(math.floor(float(t_max) / float(dt) + 1e-9))
    if np.allclose(first, last, rtol=0.0, atol=0.0):
        return 0.0
    if n_max < 1 or max(abs(first[1]), abs(last[1])) > float(sqrt_esl):
        return math.inf

    def feasible(n: int) -> bool:
        res = _solve(sqrt_esl, damping, dt, n, first, last)
        if res.status not in (0, 2):
            raise RuntimeError(f"LP failed (status {res.status}): {res.message}")
        return res.status == 0

    n = _min_steps(feasible, n_max)
    return math.inf if n is None else n * float(dt)


def min_time_reach(target, sqrt_esl, damping, dt, t_max) -> float:
    """Minimum time ``N dt`` with ``x_0 = 0`` and ``x_N == target`` (equality, HiGHS tol 1e-7).

    Bisection on the integer N (monotone feasibility) with N <= floor(t_max/dt);
    returns ``math.inf`` if infeasible at t_max.  Upper bound of the continuous
    minimum time, larger by O(dt), about 1-2 steps (see module docstring).
    """
    return _min_time(np.zeros(2), np.asarray(target, dtype=float), sqrt_esl, damping, dt, t_max)


def min_time_brake(initial, sqrt_esl, damping, dt, t_max) -> float:
    """Minimum time ``N dt`` with ``x_0 == initial`` and ``x_N = 0``; ``math.inf`` if none.

    Same method and tolerances as :func:`min_time_reach`.
    """
    return _min_time(np.asarray(initial, dtype=float), np.zeros(2), sqrt_esl, damping, dt, t_max)
