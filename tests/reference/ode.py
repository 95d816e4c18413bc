"""Independent numerical integration of eq. (8) with scipy (DOP853); shares no code with
reachset."""

import numpy as np
from scipy.integrate import solve_ivp

RTOL = 1e-12
ATOL = 1e-13


def rhs(damping, s):
    def f(_, x):
        v, p = x
        return [2.0 * damping * (s - v) + p, s - v]

    return f


def integrate(x0, s, t, damping, **kw):
    """State after time t (t may be negative) under constant s."""
    if t == 0:
        return np.asarray(x0, float)
    sol = solve_ivp(rhs(damping, s), (0.0, t), x0, method="DOP853", rtol=RTOL, atol=ATOL, **kw)
    return sol.y[:, -1]


def first_event(x0, s, damping, event, t_max, direction=0.0):
    """First time in (0, t_max] (or [t_max, 0) backward) at which event(x) crosses 0; inf if
    none."""

    def ev(_, x):
        return event(x)

    ev.terminal = True
    ev.direction = direction
    sol = solve_ivp(
        rhs(damping, s), (0.0, t_max), x0, method="DOP853", rtol=RTOL, atol=ATOL, events=ev
    )
    times = sol.t_events[0]
    times = times[np.abs(times) > 1e-12]
    return float(times[0]) if len(times) else np.inf


def arc_max(x0, s, damping, duration, key):
    """Max of key(x) over a constant-input arc, by event location of the extrema of key."""
    t = np.linspace(0.0, duration, 4001)
    sol = solve_ivp(
        rhs(damping, s),
        (0.0, duration),
        x0,
        method="DOP853",
        rtol=RTOL,
        atol=ATOL,
        dense_output=True,
    )
    vals = key(sol.sol(t))
    i = int(np.argmax(vals))
    lo, hi = t[max(i - 1, 0)], t[min(i + 1, len(t) - 1)]
    for _ in range(200):  # golden-section refinement of the sampled maximum
        m1, m2 = lo + 0.382 * (hi - lo), lo + 0.618 * (hi - lo)
        if key(sol.sol(m1)) < key(sol.sol(m2)):
            lo = m1
        else:
            hi = m2
    return float(key(sol.sol(0.5 * (lo + hi)))), sol.sol(0.5 * (lo + hi))
