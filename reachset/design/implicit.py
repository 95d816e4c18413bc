"""Differentiable pieces of the theory, for gradient-based design (docs/design.md).

The closed forms of `reachset.closed_forms` (eqs. 19-28) differentiate with `jax.grad` as they
are. What is found by a root finder is differentiated here by the implicit function theorem
(IFT), around the existing solvers, which compute the primal values:

* event times of the exact flow (`time_to_deflection`, the zero-deflection time and the
  deflection extremum of `reachset.flow`): t* solves r(t, theta) = 0, so
  dt*/dtheta = -r_theta / r_t;
* rsubb(D) (`reachset.regions.rsubb`, a bisection on the R-corner gap): A* solves
  gap(A, D) = 0, so dA*/dD = -gap_D / gap_A;
* minimum braking and reaching times (`reachset.time_optimal`): the optimal arc list is a
  sequence of bang arcs (+-1), half periods (duration pi / wd, fixed by the switching function,
  eq. 17) and boundary rides; its free durations solve the switching-time equations "the path
  ends at the origin" plus one equation per junction with the limit (entry on p = +-A, a
  tangential touch (+-1, -+A), a tangential exit). IFT on that square system gives the
  derivative of t_f (`min_time`).

Everything is normalized (docs/theory.md): states (v, p), sqrt_esl A, damping D (signed as
delta for braking, as in `reachset.time_optimal`).
"""

import sys

import jax
import jax.numpy as jnp

import reachset.flow  # noqa: F401  (the module; `reachset.flow` the attribute is the function)
from reachset import regions, roots
from reachset.closed_forms import sqrt_esl_r12
from reachset.sets import Arcs
from reachset.time_optimal import brake_time_optimal_windows

_flow = sys.modules["reachset.flow"]


def _implicit(solve, residual):
    """solve(*args) -> t with residual(t, *args) = 0; returned with the IFT derivative.

    Where t is not finite or the residual's slope in t vanishes, the derivative is 0."""

    @jax.custom_jvp
    def f(*args):
        return solve(*args)

    @f.defjvp
    def jvp(args, targs):
        t = solve(*args)
        ok = jnp.isfinite(t)
        t_safe = jnp.where(ok, t, 0.0)
        _, dr = jax.jvp(lambda *a: residual(t_safe, *a), args, targs)
        rate = jax.grad(residual)(t_safe, *args)
        ok = ok & (rate != 0.0)
        return t, jnp.where(ok, -dr / jnp.where(ok, rate, 1.0), 0.0)

    return f


def _p_at(t, v, p, s, level, damping):
    return _flow.flow(v, p, s, t, damping)[1] - level


def _p_rate_at(t, v, p, s, damping):
    vt, _ = _flow.flow(v, p, s, t, damping)
    return s - vt


time_to_deflection = _implicit(_flow.time_to_deflection, _p_at)
time_to_deflection_extremum = _implicit(_flow.time_to_deflection_extremum, _p_rate_at)
time_to_zero_deflection = _implicit(
    _flow.time_to_zero_deflection, lambda t, v, p, s, d: _flow.flow(v, p, s, t, d)[1]
)


def deflection_bounded_arcs(sqrt_esl, damping) -> Arcs:
    """`reachset.sets.deflection_bounded_arcs` with differentiable event times."""
    a = jnp.asarray(sqrt_esl, float)
    t1 = time_to_zero_deflection(1.0, a, 1.0, damping)
    z = _flow.flow(1.0, a, 1.0, t1, damping)
    t2 = time_to_deflection(z[0], z[1], -1.0, -a, damping)
    return Arcs(jnp.stack([jnp.ones_like(a), a]), jnp.asarray(1.0), t1, t2, jnp.asarray(damping))


def reachable_arcs(sqrt_esl, damping) -> Arcs:
    """`reachset.sets.reachable_arcs` (right boundary of R) with differentiable event times."""
    r12 = sqrt_esl_r12(damping)
    arcs = deflection_bounded_arcs(jnp.minimum(sqrt_esl, r12), damping)
    z = _flow.flow(*arcs.start, arcs.s1, arcs.t1, damping)
    t_bottom = time_to_deflection_extremum(z[0], z[1], -arcs.s1, damping)
    return arcs._replace(t2=jnp.where(sqrt_esl >= r12, t_bottom, arcs.t2))


def boundary_point(arcs: Arcs, sigma):
    """Point of a set's right boundary (`arcs`) at sigma in [0, 2]: arc 1 for sigma < 1, then
    arc 2."""
    z = _flow.flow(*arcs.start, arcs.s1, arcs.t1, arcs.damping)
    first = _flow.flow(*arcs.start, arcs.s1, jnp.clip(sigma, 0, 1) * arcs.t1, arcs.damping)
    t2 = jnp.clip(sigma - 1.0, 0.0, 1.0) * arcs.t2
    second = _flow.flow(z[0], z[1], -arcs.s1, t2, arcs.damping)
    return jnp.where(sigma < 1.0, jnp.stack(first), jnp.stack(second))


def _cross(b, y):
    return b[0] * y[1] - b[1] * y[0]


def _ray_residual(sigma, sv, sp, s1, t1, t2, d, yv, yp):
    """cross(b(sigma), y): < 0 before the boundary point on the ray through y, > 0 after."""
    arcs = Arcs(jnp.stack([sv, sp]), s1, t1, t2, d)
    return _cross(boundary_point(arcs, sigma), jnp.stack([yv, yp]))


def _ray_solve(*args):
    lo, hi = roots.bisect(lambda m: _ray_residual(m, *args) < 0.0, 0.0, 2.0, 64)
    return 0.5 * (lo + hi)


_ray_sigma = _implicit(_ray_solve, _ray_residual)


def gauge(arcs: Arcs, x):
    """The gauge (Minkowski functional) of x for the convex, point-symmetric set whose right
    boundary is `arcs` (clockwise from (1, A') to its end on p = -A'), closed by its point
    reflection and the edges |p| = A' (A' = arcs.start[1]): x is inside iff gauge <= 1,
    and x / gauge is the boundary point on the ray through x. Differentiable: the ray meets
    the arcs at a sigma found by bisection, differentiated by the IFT; on the edges it is
    |p| / A'. R is `reachable_arcs`; B is the mirror p -> -p of the set of
    `deflection_bounded_arcs` with -D (`reachset.sets`)."""
    x = jnp.asarray(x, float)
    start, end = arcs.start, boundary_point(arcs, 2.0)

    def in_sector(y):  # clockwise from the start, counterclockwise from the end
        return (_cross(start, y) <= 0.0) & (_cross(end, y) >= 0.0)

    right, left = in_sector(x), in_sector(-x)
    y = jnp.where(left & ~right, -x, x)
    sigma = _ray_sigma(*start, arcs.s1, arcs.t1, arcs.t2, arcs.damping, *y)
    b = boundary_point(arcs, sigma)
    on_arcs = jnp.dot(y, b) / jnp.dot(b, b)
    on_edges = jnp.abs(x[1]) / start[1]
    return jnp.where(right | left, on_arcs, on_edges)


def corner_gap(sqrt_esl, damping):
    """v_c - 1 at R's corner on p = -A (deflection-bounded R), as `regions.corner_gap` below
    r12; <= 0 iff R subset of B. Differentiable."""
    arcs = deflection_bounded_arcs(sqrt_esl, damping)
    z = _flow.flow(*arcs.start, arcs.s1, arcs.t1, damping)
    return _flow.flow(*z, -arcs.s1, arcs.t2, damping)[0] - 1.0


def _rsubb_primal(damping):
    return regions.rsubb(damping)


@jax.custom_jvp
def rsubb(damping):
    """`reachset.regions.rsubb` (smallest sqrt_esl with R subset of B) with dA*/dD by the IFT
    on its root equation corner_gap(A*, D) = 0; 0 and +inf ends have derivative 0."""
    return _rsubb_primal(damping)


@rsubb.defjvp
def _rsubb_jvp(primals, tangents):
    (d,), (dd,) = primals, tangents
    a = _rsubb_primal(d)
    ok = jnp.isfinite(a) & (a > 0.0)
    a_safe = jnp.where(ok, a, 1.0)
    d_safe = jnp.where(ok, d, 0.1)
    g_a, g_d = jax.grad(corner_gap, argnums=(0, 1))(a_safe, d_safe)
    ok = ok & (g_a != 0.0)
    return a, jnp.where(ok, -g_d / jnp.where(ok, g_a, 1.0) * dd, 0.0)


# --------------------------------------------------------------------------------------------
# minimum times: IFT on the switching-time equations of the optimal arc list

_HALF_RTOL = 1e-9  # a bang arc of duration h within this is a half period (fixed by eq. 17)
_TOUCH_TOL = 1e-6  # a junction this close to (+-1, -+A) or v = +-1 is a tangency


def _segment(x, kind, duration, damping):
    """State after one arc: bang (kind +-1, exact flow) or boundary ride (kind 0: u = qdot, so
    p stays and v' = p)."""
    bang = jnp.stack(_flow.flow(x[0], x[1], jnp.where(kind == 0, 1.0, kind), duration, damping))
    ride = jnp.stack([x[0] + x[1] * duration, x[1]])
    return jnp.where(kind == 0, ride, bang)


def _states(x0, kinds, durations, damping):
    """States after each arc, shape (n, 2)."""

    def step(x, kd):
        y = _segment(x, kd[0], kd[1], damping)
        return y, y

    _, ys = jax.lax.scan(step, x0, jnp.stack([kinds, durations], axis=1))
    return ys


def _compress(kinds, durations):
    """Used arcs (duration > 0) first, in order; unused ones after with duration 0."""
    order = jnp.argsort(durations <= 0.0, stable=True)
    return kinds[order], jnp.where(durations[order] > 0.0, durations[order], 0.0)


def _equations(kinds, durations, theta, masks):
    """Residuals of the switching-time equations (2 + 2 (n - 1)); `masks` (primal constants)
    say which are active and the signs they use."""
    v, p, a, delta = theta
    eq_a, eq_b, sgn = masks
    ys = _states(jnp.stack([v, p]), kinds, durations, delta)
    final = ys[-1]
    y = ys[:-1]  # junction states after arc j (j + 1 < n)
    kb = kinds[:-1]
    # first equation of a junction: p = sgn A (entry into a ride, or a touch: sgn = -kind)
    # second: v = kind (tangential entry / touch) or v = sgn (tangential exit on p = sgn A)
    r_a = y[:, 1] - sgn * a
    r_b = jnp.where(kb == 0, y[:, 0] - sgn, y[:, 0] - kb)
    res = jnp.concatenate([final, jnp.where(eq_a, r_a, 0.0), jnp.where(eq_b, r_b, 0.0)])
    active = jnp.concatenate([jnp.array([True, True]), eq_a, eq_b])
    return res, active


def _junctions(kinds, durations, theta):
    """Which junction equations hold for this arc list (see `_equations`)."""
    v, p, a, delta = theta
    ys = _states(jnp.stack([v, p]), kinds, durations, delta)[:-1]
    ka, kn = kinds[:-1], kinds[1:]
    used_next = durations[1:] > 0.0
    tol = _TOUCH_TOL * (1.0 + a)
    sgn_p = jnp.sign(ys[:, 1])
    on_limit = jnp.abs(jnp.abs(ys[:, 1]) - a) <= tol
    bang_to_ride = (ka != 0) & (kn == 0) & used_next
    ride_to_bang = (ka == 0) & (kn != 0) & used_next
    bang_to_bang = (ka != 0) & (kn != 0) & used_next
    tangent_in = jnp.abs(ys[:, 0] - ka) <= _TOUCH_TOL
    touch = bang_to_bang & on_limit & tangent_in
    tangent_out = ride_to_bang & (jnp.abs(ys[:, 0] - sgn_p) <= _TOUCH_TOL)
    eq_a = bang_to_ride | touch
    eq_b = (bang_to_ride & tangent_in) | touch | tangent_out
    sgn = jnp.where(ka == 0, sgn_p, jnp.where(touch, -ka, sgn_p))
    return eq_a, eq_b, sgn


def _structure(kinds, durations, delta):
    """(free, half, h): the arcs whose durations are unknowns, the half periods, h = pi / wd."""
    h = jnp.pi / jnp.sqrt(1.0 - delta * delta)
    used = durations > 0.0
    first = jnp.arange(durations.shape[0]) == 0
    half = used & (kinds != 0) & ~first & (jnp.abs(durations - h) <= _HALF_RTOL * h)
    return used & ~half, half, h


def structure_counts(kinds, durations, v, p, sqrt_esl, delta):
    """(unknowns, equations) of the switching-time system of an arc list (equal when the
    structure is recognized; the tests check this on every family)."""
    kc, dc = _compress(kinds, durations)
    theta = (v, p, sqrt_esl, delta)
    free, _, _ = _structure(kc, dc, delta)
    eq_a, eq_b, _ = _junctions(kc, dc, theta)
    return jnp.sum(free), 2 + jnp.sum(eq_a) + jnp.sum(eq_b)


def _time_tangent(kinds, durations, theta, dtheta):
    """d t_f along dtheta by the IFT on the switching-time equations; NaN if the structure is
    not recognized (unknowns != equations; `_min_time_jvp` then takes `_secant_gradient`)."""
    kc, dc = _compress(kinds, durations)
    n = dc.shape[0]
    delta = theta[3]
    free, half, h = _structure(kc, dc, delta)
    masks = _junctions(kc, dc, theta)
    dh = jax.jvp(lambda d: jnp.pi / jnp.sqrt(1.0 - d * d), (delta,), (dtheta[3],))[1]
    d_fixed = jnp.where(half, dh, 0.0)

    def res(d, th):
        return _equations(kc, d, th, masks)[0]

    active = _equations(kc, dc, theta, masks)[1]
    jac_d = jax.jacfwd(res)(dc, theta)  # (m, n)
    _, r_theta = jax.jvp(lambda th: res(dc, th), (theta,), (dtheta,))
    rhs = r_theta + jac_d @ d_fixed
    rows = jnp.argsort(~active, stable=True)[:n]
    cols = jnp.argsort(~free, stable=True)
    nf = jnp.sum(free)
    keep = jnp.arange(n) < nf
    square = jac_d[rows][:, cols]
    square = jnp.where(keep[:, None] & keep[None, :], square, jnp.eye(n))
    step = jnp.linalg.solve(square, jnp.where(keep, -rhs[rows], 0.0))
    dt = jnp.sum(d_fixed) + jnp.sum(jnp.where(keep, step, 0.0))
    ok = nf == jnp.sum(active)
    return jnp.where(ok, dt, jnp.nan)


def _solve_brake(v, p, sqrt_esl, delta):
    return brake_time_optimal_windows(v, p, sqrt_esl, delta)


@jax.custom_jvp
def min_time(v, p, sqrt_esl, delta):
    """Minimum normalized time to brake (v, p) to the origin under |p| <= A with signed
    damping delta (`reachset.time_optimal.brake_time_optimal_windows`); reaching (v, p) is
    min_time(v, -p, A, -D). +inf outside B. Differentiable by the IFT (module docstring)."""
    return _solve_brake(v, p, sqrt_esl, delta).t_f


_SECANT_STEP = 1e-6  # relative step of the central differences where the IFT does not apply


def _secant_gradient(t, theta):
    """The gradient of t_f in (v, p, A, delta) by central differences of the solver, one per
    input (one-sided where a neighbour is outside B; 0 where both are).

    For arc lists whose switching-time system is not square: a state where two structures
    meet, such as a path that touches the limit at the point of Lambda where it starts (family
    c with a first arc of zero length). t_f has a kink there; the central difference is the
    mean of its one-sided slopes, so SLSQP moves on instead of stopping where a derivative of
    0 or NaN would say the point is stationary. A gradient, so the tangent map stays linear
    (reverse mode transposes it)."""
    steps = _SECANT_STEP * (1.0 + jnp.abs(theta))
    shifts = jnp.concatenate([jnp.diag(steps), -jnp.diag(steps)])
    times = jax.vmap(lambda q: _solve_brake(*q).t_f)(theta[None, :] + shifts)
    t_up, t_down = times[:4], times[4:]
    up, down = jnp.isfinite(t_up), jnp.isfinite(t_down)
    central = (t_up - t_down) / (2.0 * steps)
    one_sided = jnp.where(up, t_up - t, t - t_down) / steps
    return jnp.where(up & down, central, jnp.where(up | down, one_sided, 0.0))


@min_time.defjvp
def _min_time_jvp(primals, tangents):
    primals = tuple(jnp.asarray(x, float) for x in primals)
    tangents = tuple(jnp.asarray(x, float) for x in tangents)
    sol = _solve_brake(*primals)
    ok = jnp.isfinite(sol.t_f)
    unknowns, equations = structure_counts(sol.arcs.kind, sol.arcs.duration, *primals)
    square = unknowns == equations
    dt = jnp.where(
        square,
        _time_tangent(sol.arcs.kind, sol.arcs.duration, primals, tangents),
        _secant_gradient(sol.t_f, jnp.stack(primals)) @ jnp.stack(tangents),
    )
    return sol.t_f, jnp.where(ok, dt, 0.0)


def reach_time(v, p, sqrt_esl, damping):
    """Minimum normalized time to reach (v, p) from rest (time reversal + mirror)."""
    return min_time(v, -p, sqrt_esl, -damping)


def brake_time(v, p, sqrt_esl, damping):
    """Minimum normalized time to brake (v, p) to rest."""
    return min_time(v, p, sqrt_esl, damping)
