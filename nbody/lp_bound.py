"""The coupled linearized optimum (issue 7): minimum braking time of the arm frozen at activation;
``braking_bound_limited`` (issue 16) adds the joint deflection limits (see its section below).

Model. At the configuration q_a at activation the arm is linearized as in Sec. IV, (29)-(30):
M = M(q_a) constant, gravity compensated, Coriolis neglected, and the joint impedance law of the
position interface tau = K_J phi - D_J qdot with phi = theta_d - q. With the motor velocity
u = theta_dot_d as input, x = (qdot, phi) in R^2n obeys

    qdd = M^-1 (K phi - D qdot),  phi' = u - qdot,  |u_i| <= u_max,i,                   (LIN)

coupled through M. Unlike the controllers of Fig. 12 nothing is decoupled and the input box is
not shrunk: this is the problem (29)-(30) whose solution the paper calls out of reach in real time.

Method. Exact zero-order hold of (LIN) with the control period dt (``plant``): x_{k+1} = Ad x_k +
Bd u_k. In condensed form x_N = Ad^N x_0 + sum_k Ad^(N-1-k) Bd u_k, so "the target is reachable in
N steps" is an LP with 2n (exact rest) or 4n (box) rows and nN bounded columns. Each horizon is
solved as a gauge LP (``gauge``: the largest scale t of the free response that N steps can
bring into t times the target; reachable iff t >= 1; HiGHS dual simplex), and t(N), nearly
linear in N, guides the search for the least N (``min_steps``: about 5 LPs per scenario).

Targets. ``tol = 0`` asks for exact rest, x_N = 0 (equalities). The braking time the study
measures (``nbody.braking_metrics``) is the first time from which max_i |qdot_i| and max_i
|phi_i| stay below 1 % of their peaks, so the study's bound takes the box |qdot_i| <= tol_qdot,
|phi_i| <= tol_phi with those thresholds as the target: a run that stays in the box from time T
on is in it at T, so the least N with the box reachable is a lower bound of that braking time.

In what sense it is a bound (read before quoting a gap):

* Exact rest is an equilibrium, so its feasibility is monotone in N and the bracketing search
  finds the least N. For the box target monotonicity is not guaranteed (the box is not control
  invariant); the search returns an N with N feasible and N - 1 infeasible, and the tests scan
  every N below it on a sample case to check that none is feasible.
* ZOH at dt: the LP optimizes over inputs held for dt, exactly the class the sampled controllers
  (1 kHz) use, so on the linear plant (LIN) it is a true lower bound of every 1 kHz controller.
  The continuous-time optimum of (LIN) can be lower, by about one step (tests/reference/lp.py:
  1-2 steps observed for single arcs).
* The simulated arm is not (LIN): M(q) changes along the braking path, Coriolis forces act, and
  MuJoCo's 1 ms semi-implicit Euler step is not the exact flow (for the flange mode, omega dt
  ~ 1, a 40-step free response differs by 40 %; ``plant(..., "euler")`` is the simulator's map,
  tested against native stepping). A controller on the simulated arm can therefore beat the
  bound. Measured on the study (docs/data.md, braking study): none did (smallest gap 1.06); the
  bound with the simulator's step map differs by -6..+1 steps (mostly 0 or +1); the LP's own
  optimal input, replayed open loop on the nonlinear arm (``replay_native``), does not end in
  the 1 % box (median 4.8x the threshold): an open-loop bang-bang input has no margin.
* HiGHS' feasibility tolerance (1e-7, rows scaled to the target's tolerances) decides feasibility
  at the margin, i.e. to within a step.

Written for one scenario (numpy + scipy, no JAX; ``replay_native`` needs mujoco); callers loop
or use a thread pool (HiGHS releases the GIL).
"""

import math
import warnings

import numpy as np
import scipy.linalg
import scipy.optimize


def linear_model(M, stiffness, joint_damping):
    """(A, B) of (LIN): x = (qdot, phi), x' = A x + B u. M (n, n); stiffness, damping (n,)."""
    n = M.shape[0]
    K, D = np.diag(stiffness), np.diag(joint_damping)
    Minv = np.linalg.inv(M)
    A = np.block([[-Minv @ D, Minv @ K], [-np.eye(n), np.zeros((n, n))]])
    B = np.vstack([np.zeros((n, n)), np.eye(n)])
    return A, B


def plant(M, stiffness, joint_damping, dt, discretization="zoh"):
    """(Ad, Bd) of (LIN) over one step dt.

    "zoh": exact zero-order hold, from expm([[A, B], [0, 0]] dt) (the default: the continuous
    arm with the motor velocity held over each step). "euler": the simulator's step map
    linearized (``nbody.simulate``: theta_d += u dt first, then MuJoCo's semi-implicit Euler with
    tau = K phi - D qdot), qdot+ = qdot + dt M^-1 (K (phi + u dt) - D qdot), phi+ = phi + u dt -
    dt qdot+; it differs from the exact flow most for the fast flange mode (omega dt ~ 1).
    """
    M, k, c = (np.asarray(x, float) for x in (M, stiffness, joint_damping))
    A, B = linear_model(M, k, c)
    nx, nu = B.shape
    if discretization == "zoh":
        E = scipy.linalg.expm(np.block([[A, B], [np.zeros((nu, nx + nu))]]) * dt)
        return E[:nx, :nx], E[:nx, nx:]
    if discretization != "euler":
        raise ValueError(f"discretization must be 'zoh' or 'euler', got {discretization!r}")
    n = nu
    MK, MD = np.linalg.solve(M, np.diag(k)), np.linalg.solve(M, np.diag(c))
    Ad, Bd = np.zeros((nx, nx)), np.zeros((nx, nu))
    Ad[:n, :n], Ad[:n, n:], Bd[:n] = np.eye(n) - dt * MD, dt * MK, dt * dt * MK
    Ad[n:] = np.hstack([np.zeros((n, n)), np.eye(n)]) - dt * Ad[:n]
    Bd[n:] = dt * np.eye(n) - dt * Bd[:n]
    return Ad, Bd


class Condensed:
    """Free responses Ad^N x0 and input responses Ad^j Bd for N, j up to n_max (precomputed once,
    sliced per horizon)."""

    def __init__(self, Ad, Bd, x0, n_max):
        nx, nu = Bd.shape
        self.n_max, self.nu = n_max, nu
        self.free = np.empty((n_max + 1, nx))
        self.impulse = np.empty((n_max, nx, nu))
        x, g = np.asarray(x0, float), Bd
        for j in range(n_max + 1):
            self.free[j] = x
            x = Ad @ x
            if j < n_max:
                self.impulse[j] = g
                g = Ad @ g

    def rows(self, N):
        """(F (nx, N nu), a (nx,)) with x_N = F u + a, u = (u_0, ..., u_{N-1}) stacked."""
        F = self.impulse[N - 1 :: -1].transpose(1, 0, 2).reshape(self.free.shape[1], N * self.nu)
        return F, self.free[N]


def gauge(cond, N, u_max, tol):
    """Largest t >= 0 with t x_free,N reachable into t * target in N steps, |u| <= u_max (LP):

        max t  s.t.  -t tol <= F u + t a <= t tol,  |u_k,i| <= u_max,i.

    Dividing by t shows: t >= 1 iff the target is reachable in N steps with the real bounds
    (u / t is admissible). inf where the free response alone ends in the target.
    """
    if N == 0:
        return math.inf if np.all(np.abs(cond.free[0]) <= tol) else 0.0
    res = _gauge_lp(cond, N, u_max, tol)
    return math.inf if res.status == 3 else -float(res.fun)


def optimal_inputs(cond, N, u_max, tol):
    """(N, n) motor velocities [rad/s] that reach the target in N steps on the linear plant
    (u / t of the gauge LP's solution, t >= 1 required); None if N steps do not suffice."""
    res = _gauge_lp(cond, N, u_max, tol)
    t = math.inf if res.status == 3 else -float(res.fun)
    if res.status == 3:
        return np.zeros((N, cond.nu))
    return None if t < 1.0 else (res.x[:-1] / t).reshape(N, cond.nu)


def _gauge_lp(cond, N, u_max, tol):
    """The gauge LP's scipy result (status 0: optimal, 3: unbounded)."""
    F, a = cond.rows(N)
    box = tol > 0
    scale = np.where(box, tol, np.maximum(np.abs(cond.free[0]).max(), 1e-300))
    F, a = F / scale[:, None], a / scale
    half = box.astype(float)
    cost = np.zeros(F.shape[1] + 1)
    cost[-1] = -1.0
    bounds = np.vstack([np.tile(np.stack([-u_max, u_max], axis=1), (N, 1)), [[0.0, np.inf]]])
    eq, ub = ~box, box
    kw = {}
    if eq.any():
        kw |= {"A_eq": np.hstack([F[eq], a[eq, None]]), "b_eq": np.zeros(eq.sum())}
    if ub.any():
        kw |= {
            "A_ub": np.vstack(
                [
                    np.hstack([F[ub], (a[ub] - half[ub])[:, None]]),
                    np.hstack([-F[ub], (-a[ub] - half[ub])[:, None]]),
                ]
            ),
            "b_ub": np.zeros(2 * ub.sum()),
        }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", scipy.optimize.OptimizeWarning)
        res = scipy.optimize.linprog(cost, bounds=bounds, method="highs", **kw)
        if res.status not in (0, 3):
            res = scipy.optimize.linprog(cost, bounds=bounds, method="highs-ipm", **kw)
    if res.status not in (0, 3):  # 3, unbounded: the free response is in the target
        raise RuntimeError(f"LP failed at N = {N} (status {res.status}): {res.message}")
    return res


def min_steps(Ad, Bd, x0, u_max, tol, n_max, n_hint=None, stats=None):
    """Least N <= n_max with the target reachable, gauge(N) >= 1 (module docstring), or None.

    tol: (nx,) target half-widths (0: exact). n_hint: a guess of N (e.g. a controller's time).
    The search keeps a bracket lo < N* <= hi (gauge(lo) < 1 <= gauge(hi)) and proposes the next
    N by interpolating the gauge linearly in N (safeguarded by bisection); it ends when
    hi = lo + 1, typically after 3-6 LPs. ``stats`` (a dict) receives the LP count.
    """
    u_max, tol = np.asarray(u_max, float), np.broadcast_to(np.asarray(tol, float), Ad.shape[:1])
    if np.all(np.abs(x0) <= tol):
        return 0
    cond = Condensed(Ad, Bd, x0, n_max)
    lps = 0

    def g(N):
        nonlocal lps
        lps += 1
        return gauge(cond, N, u_max, tol)

    lo, g_lo, hi, g_hi = 0, 0.0, None, None
    N = int(min(max(n_hint if n_hint is not None else n_max // 8, 1), n_max))
    while hi is None or hi - lo > 1:
        t = g(N)
        if t >= 1.0:
            hi, g_hi = N, t
        else:
            lo, g_lo = N, t
            if hi is None and N >= n_max:
                break
        if hi is None:  # no feasible horizon yet: extrapolate from the origin and lo, at most x2
            guess = lo * min(max(1.0 / max(g_lo, 1e-12), 1.05), 2.0)
            N = min(max(math.ceil(guess), lo + 1), n_max)
            continue
        if hi - lo <= 1:
            break
        if math.isfinite(g_hi) and g_hi > g_lo:
            guess = lo + (1.0 - g_lo) * (hi - lo) / (g_hi - g_lo)
        else:
            guess = 0.5 * (lo + hi)
        # aim slightly past the interpolated crossing so the next bracket shrinks from both ends
        N = min(max(round(guess), lo + 1), hi - 1)
    if stats is not None:
        stats["lps"] = lps
    return hi


def braking_bound(
    M,
    stiffness,
    joint_damping,
    u_max,
    qdot,
    phi,
    dt,
    *,
    tol_qdot=0.0,
    tol_phi=0.0,
    t_max=3.0,
    t_hint=None,
    stats=None,
    discretization="zoh",
):
    """Minimum time [s] to bring (qdot, phi) into |qdot_i| <= tol_qdot, |phi_i| <= tol_phi
    (exact rest for 0) on the arm frozen at M, by the exact-ZOH LP (or the simulator's step
    map, ``plant``); inf beyond t_max."""
    Ad, Bd = plant(M, stiffness, joint_damping, dt, discretization)
    n = len(qdot)
    x0 = np.concatenate([qdot, phi])
    tol = np.concatenate([np.full(n, tol_qdot), np.full(n, tol_phi)])
    n_max = math.floor(t_max / dt + 1e-9)
    hint = None if t_hint is None or not math.isfinite(t_hint) else round(t_hint / dt)
    N = min_steps(Ad, Bd, x0, u_max, tol, n_max, hint, stats)
    return math.inf if N is None else N * dt


def replay_native(m, q, qdot, phi, u, stiffness, joint_damping):
    """Apply the motor velocities u (N, n) open loop to the nonlinear arm (native MuJoCo model m)
    from the state (q, qdot, phi = theta_d - q), with the time convention of
    ``nbody.simulate`` (theta_d integrated first, tau = K_J (theta_d - q) - D_J qdot over the
    step); returns the states (N + 1, 2n) of (qdot, phi). No push: the state is the one at
    activation. This measures how far the linearization (LIN) is from the arm it stands for.
    """
    import mujoco

    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = q, qdot
    mujoco.mj_forward(m, d)
    theta = np.asarray(q, float) + phi
    dt = m.opt.timestep
    out = [np.concatenate([d.qvel, theta - d.qpos])]
    for u_k in u:
        theta = theta + u_k * dt
        d.ctrl[:] = stiffness * (theta - d.qpos) - joint_damping * d.qvel
        mujoco.mj_step(m, d)
        out.append(np.concatenate([d.qvel, theta - d.qpos]))
    return np.array(out)


# --- the bound within joint deflection limits (issue 16, item 3) -------------------------------
#
# The coupled optimum that also keeps |phi_i| <= phi_max,i at every step k = 1..N: the same
# exact-ZOH plant (LIN), in the sparse (non-condensed) form with the states as variables,
#
#     x_1 = Ad x_0 + Bd u_0,  x_{k+1} = Ad x_k + Bd u_k,   |u_k,i| <= u_max,i,
#     |phi_k,i| <= phi_max,i (k = 1..N),   x_N in the target box,
#
# so every constraint but the dynamics is a variable bound (HiGHS, feasibility: no objective).
# The limits hold at the samples; between samples the ZOH flow can exceed them by O(dt^2)
# where a path rides the limit, as the sampled 1-DOF law does. It is a lower bound of every
# 1 kHz controller that respects the limits at the samples, on the linear plant, and it is never
# below the unconstrained bound (more constraints); with phi_max = inf the two coincide.
# Exact rest is an equilibrium within the limits, so its feasibility is monotone in N and the
# bisection finds the least N; for the box target, as above, N is feasible and N - 1 is not.
# The initial state is not constrained (k >= 1): a state already past a limit is braked back
# within it from the first step if the input allows, else no N is feasible (inf).


def limited_feasible(Ad, Bd, x0, u_max, tol, phi_max, N) -> bool:
    """Whether N steps bring x0 into the target box |x_N| <= tol with |phi_k| <= phi_max at
    k = 1..N and |u_k| <= u_max (sparse feasibility LP, HiGHS). tol: (2n,), phi_max: (n,)."""
    import scipy.sparse as sp

    nx, nu = Bd.shape
    n = nu
    eye = sp.identity(nx, format="csr")
    # rows: x_{k+1} - Ad x_k - Bd u_k = 0 (k = 0..N-1, x_0 given); columns: x_1..x_N, u_0..u_N-1
    states = sp.kron(sp.identity(N), eye) - sp.kron(sp.eye(N, k=-1), sp.csr_matrix(Ad))
    inputs = -sp.kron(sp.identity(N), sp.csr_matrix(Bd))
    A_eq = sp.hstack([states, inputs], format="csr")
    b_eq = np.zeros(N * nx)
    b_eq[:nx] = Ad @ np.asarray(x0, float)
    inf = np.full(n, np.inf)
    x_hi = np.tile(np.concatenate([inf, phi_max]), N)
    x_hi[-nx:] = np.minimum(x_hi[-nx:], tol)
    hi = np.concatenate([x_hi, np.tile(u_max, N)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", scipy.optimize.OptimizeWarning)
        for method in ("highs-ds", "highs-ipm"):  # the simplex; interior point where it stalls
            res = scipy.optimize.linprog(
                np.zeros(hi.size),
                A_eq=A_eq,
                b_eq=b_eq,
                bounds=np.stack([-hi, hi], axis=1),
                method=method,
            )
            if res.status in (0, 2):
                break
    if res.status not in (0, 2):  # 2: infeasible
        raise RuntimeError(f"limited LP failed at N = {N} (status {res.status}): {res.message}")
    return res.status == 0


def min_steps_limited(Ad, Bd, x0, u_max, tol, phi_max, n_max, n_hint=None, stats=None):
    """Least N <= n_max for ``limited_feasible`` (or None): doubling from the hint to a feasible
    N, then bisection (module note above). ``stats`` (a dict) receives the LP count."""
    lps = 0

    def ok(N):
        nonlocal lps
        lps += 1
        return limited_feasible(Ad, Bd, x0, u_max, tol, phi_max, N)

    n = Bd.shape[1]
    if np.all(np.abs(x0) <= tol) and np.all(np.abs(x0[n:]) <= phi_max):
        return 0
    lo, hi = 0, None
    N = int(min(max(n_hint if n_hint is not None else 16, 1), n_max))
    while hi is None:
        if ok(N):
            hi = N
        else:
            lo = N
            if N >= n_max:
                break
            N = min(2 * N, n_max)
    while hi is not None and hi - lo > 1:
        mid = (lo + hi) // 2
        if ok(mid):
            hi = mid
        else:
            lo = mid
    if stats is not None:
        stats["lps"] = lps
    return hi


def braking_bound_limited(
    M,
    stiffness,
    joint_damping,
    u_max,
    qdot,
    phi,
    dt,
    phi_max,
    *,
    tol_qdot=0.0,
    tol_phi=0.0,
    t_max=3.0,
    t_hint=None,
    stats=None,
    discretization="zoh",
):
    """``braking_bound`` with the joint deflection limits |phi_i| <= phi_max,i at every step
    (phi_max: (n,) [rad] or a number for all joints): minimum time [s] on the arm frozen at M,
    inf if no braking within the limits exists within t_max."""
    Ad, Bd = plant(M, stiffness, joint_damping, dt, discretization)
    n = len(qdot)
    x0 = np.concatenate([qdot, phi])
    tol = np.concatenate([np.full(n, tol_qdot), np.full(n, tol_phi)])
    limits = np.broadcast_to(np.asarray(phi_max, float), (n,))
    n_max = math.floor(t_max / dt + 1e-9)
    hint = None if t_hint is None or not math.isfinite(t_hint) else max(round(t_hint / dt), 1)
    N = min_steps_limited(Ad, Bd, x0, np.asarray(u_max, float), tol, limits, n_max, hint, stats)
    return math.inf if N is None else N * dt
