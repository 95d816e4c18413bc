"""Exact braking of states near the origin, in relative precision.

The closed-form switching curve (`switching`, `braking`) and the candidates of
`reachset.time_optimal` work in absolute coordinates with absolute tolerances: for a state of
size eps they lose about 16 + log10(eps) digits, and below eps ~ 1e-10 they return times that
are far off (pi/wd for eps -> 0). Near the origin the answer is known in structure.
A state x0 of size eps is braked in a time T ~ sqrt(eps), far below the half period h = pi/wd,
so the unconstrained optimum has at most one switch (switches are h apart, eq. 17): a first arc
s1 for tau1, then the final arc -s1 for tau2 into the origin. Where that path keeps |p| <= A it
is also the constrained optimum (the constraint can only slow the unconstrained optimum).

Equations. In y = v - 2 delta p, eq. (8) reads y' = p, p' = -y - 2 delta p + s, i.e.
x' = M x + b s with b = e_p. Braking to the origin with the two arcs means

    x0 = s1 (K(T) - 2 K(tau1)),   K(t) = int_0^t exp(-M r) b dr,   T = tau1 + tau2.

exp(-M r) b = (-e(r), e'(r)) with e(r) = exp(delta r) sin(wd r) / wd = sum_{n>=1} U_{n-1}(delta)
r^n / n!, where U_n are the Chebyshev polynomials of the second kind (delta = cos theta, and
sin(n theta) / sin(theta) = U_{n-1}(cos theta)). So K and its derivative are power series with
positive leading terms, K(t) = (-t^2/2, t) + O(t^3): no cancellation, every digit kept for any
tiny t. To leading order this is the double integrator y'' = s, whose minimum time from (y, p)
is T = -q + sqrt(2 q^2 - 4 r) with (q, r) = s1 (p, y), s1 = -sign(y + p |p| / 2); Newton on the
exact equations refines that guess (quadratically, in relative terms).

`near_origin_brake` returns that path, valid where its time is below T_NEAR (the series then
converges to rounding in N_SERIES terms). `reachset.braking.brake_unconstrained` takes it there;
`reachset.time_optimal` takes it where its path also keeps |p| <= A (`within_slab`). Both
problems use it: reaching x with damping D is braking (v, -p) with delta = -D.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from reachset import roots
from reachset.flow import flow, time_to_deflection_extremum

# Terms of the series. With |U_m| <= m + 1 the first term left out is at most (N + 1) t^N / N!
# of the leading one: 6.6e-24 at t <= T_NEAR, far below an ulp, so more terms change no bit
# (24 until 2026-12-24: the same results, bit for bit, on 72,000 solver states; 12 take 1,164
# of the first window's 10,281 compiled instructions off, docs/performance.md).
N_SERIES = 12
T_NEAR = 0.05  # the candidate is used for braking times up to this (normalized)
_NEWTON = 8  # quadratic from a guess with relative error O(T): 0.05 -> 1e-16 in 4-5 steps
_RESIDUAL = 1e-12  # relative residual of the equations accepted as a solution


class NearOrigin(NamedTuple):
    ok: jnp.ndarray  # the two-arc path exists, is exact, and takes at most T_NEAR
    t_f: jnp.ndarray
    s1: jnp.ndarray  # first arc's input; the final arc has -s1
    tau1: jnp.ndarray
    tau2: jnp.ndarray


def _chebyshev_u(delta, n: int):
    """U_0(delta) .. U_{n-1}(delta) by the three-term recurrence (|U_m| <= m + 1)."""
    u = [jnp.ones_like(delta), 2.0 * delta]
    for _ in range(n - 2):
        u.append(2.0 * delta * u[-1] - u[-2])
    return jnp.stack(u[:n])


def _horner(coeffs, t):
    """sum_k coeffs[k] t^k, for a short static coefficient list."""
    acc = coeffs[-1]
    for c in coeffs[-2::-1]:
        acc = acc * t + c
    return acc


def _series(delta):
    """Coefficient lists of e(t)/t, e'(t), int_0^t e / t^2 and int_0^t e' / t."""
    u = _chebyshev_u(delta, N_SERIES + 1)
    inv = np.array([1.0 / math.factorial(k) for k in range(N_SERIES + 3)])
    n = np.arange(1, N_SERIES + 1)
    e_over_t = u[n - 1] * inv[n]  # e = sum U_{n-1} t^n / n!
    de = u[n - 1] * inv[n - 1]  # e' = sum U_m t^m / m!
    int_e = u[n - 1] * inv[n + 1]  # t^(n+1) / (n+1)!
    int_de = u[n - 1] * inv[n]  # t^(m+1) / (m+1)!
    return tuple(list(c) for c in (e_over_t, de, int_e, int_de))


def _k_and_dk(t, series):
    """K(t) and K'(t) = exp(-M t) b in (y, p) components."""
    e_over_t, de, int_e, int_de = series
    k = jnp.stack([-t * t * _horner(int_e, t), t * _horner(int_de, t)])
    dk = jnp.stack([-t * _horner(e_over_t, t), _horner(de, t)])
    return k, dk


def _two_arc(y, p, s1, series, refine):
    """(tau1, T, ok) solving (y, p) = s1 (K(T) - 2 K(tau1)): the double-integrator solution,
    refined by Newton on the exact equations where `refine`."""
    q, r = s1 * p, s1 * y
    disc = 2.0 * q * q - 4.0 * r
    t = -q + jnp.sqrt(jnp.maximum(disc, 0.0))
    tau1 = 0.5 * (t - q)  # tau1 < 0 or tau1 > T: this s1 has no path (checked below)

    def residual(tau1, t):
        k_t, dk_t = _k_and_dk(t, series)
        k_1, dk_1 = _k_and_dk(tau1, series)
        f = s1 * (k_t - 2.0 * k_1) - jnp.stack([y, p])
        return f, s1 * dk_t, -2.0 * s1 * dk_1  # F, dF/dT, dF/dtau1

    def newton(i, st):  # _NEWTON steps, then the residual at the result (one copy of it)
        tau1, t, _ = st
        f, d_t, d_1 = residual(tau1, t)
        det = d_1[0] * d_t[1] - d_1[1] * d_t[0]
        det = jnp.where(det != 0.0, det, 1.0)
        step1 = (f[0] * d_t[1] - f[1] * d_t[0]) / det
        step_t = (d_1[0] * f[1] - d_1[1] * f[0]) / det
        last = i == _NEWTON
        return jnp.where(last, tau1, tau1 - step1), jnp.where(last, t, t - step_t), f

    start = roots.varying_with((tau1, t, jnp.zeros(2)), t)  # one batching pass (trace time)
    tau1_n, t_n, f = jax.lax.fori_loop(0, _NEWTON + 1, newton, start)
    scale = jnp.stack([t_n * t_n, t_n])  # sizes of the two components of K
    converged = jnp.all(jnp.abs(f) <= _RESIDUAL * scale) & jnp.isfinite(t_n)
    tau1, t = jnp.where(refine, tau1_n, tau1), jnp.where(refine, t_n, t)
    slack = 1e-12 * t
    ok = (disc >= 0.0) & (converged | ~refine) & (t > 0.0)
    ok = ok & (tau1 >= -slack) & (t - tau1 >= -slack)
    return jnp.clip(tau1, 0.0, t), t, ok


def far_from_origin(v, p, delta):
    """True where no braking path of `near_origin_brake` can exist: max(|y|, |p|) >
    T_NEAR exp(3 T_NEAR) (about 0.058), y = v - 2 delta p.

    Braking x0 = (y, p) to the origin in time T with |s| <= 1 means x0 = -int_0^T exp(-M r) b
    s(r) dr (x' = M x + b s, the module docstring), so |x0| <= int_0^T |exp(-M r) b| dr <=
    T exp(|M| T) in the max norm, where |M| = 1 + 2 |delta| < 3. A state beyond T_NEAR exp(3
    T_NEAR) is therefore braked in more than T_NEAR, and the path is not ok there. The
    tangent points (+-1, -A) of the time-optimal solver are such states for every A and
    delta: |p| = A, and |y| = |+-1 + 2 delta A| >= 1 - 2 A > 1/3 where A < 1/3."""
    y = v - 2.0 * delta * p
    return jnp.maximum(jnp.abs(y), jnp.abs(p)) > T_NEAR * math.exp(3.0 * T_NEAR)


def near_origin_brake(v, p, delta) -> NearOrigin:
    """The unconstrained two-arc braking of (v, p) near the origin (module docstring), signed
    damping delta; ok = False where the braking time exceeds T_NEAR or no such path exists."""
    delta = jnp.asarray(delta, float)
    series = _series(delta)
    v, p = jnp.asarray(v, float), jnp.asarray(p, float)
    # Below sqrt|y|, |p| ~ 1e-100 (T < 1e-100) the double integrator is exact to rounding; it
    # is solved in coordinates scaled by an exact power of two lam ~ 1 / max(sqrt|y|, |p|)
    # (y lam^2, p lam, T lam are then O(1)), so that nothing underflows (p^2 would). y itself
    # is formed from the state scaled by mu = 2^500 (exact), so that it is never subnormal
    # (XLA flushes subnormals to zero). Elsewhere mu = lam = 1 and nothing changes.
    small = jnp.maximum(jnp.abs(v), jnp.abs(p)) < 1e-100
    mu, root_mu = jnp.where(small, 2.0**500, 1.0), jnp.where(small, 2.0**250, 1.0)
    v_mu, p_mu = v * mu, p * mu
    y_mu = v_mu - 2.0 * delta * p_mu
    size = jnp.maximum(jnp.sqrt(jnp.abs(y_mu)) / root_mu, jnp.abs(p_mu) / mu)
    tiny = size < 1e-100
    lam = jnp.where(tiny, jnp.exp2(-jnp.round(jnp.log2(jnp.where(tiny, size, 1.0)))), 1.0)
    lam = jnp.where(size > 0.0, lam, 1.0)
    y_s, p_s = (y_mu * (lam / mu)) * lam, p_mu * (lam / mu)
    signs = jnp.array([1.0, -1.0])
    tau1, t, ok = jax.vmap(lambda s: _two_arc(y_s, p_s, s, series, ~tiny))(signs)
    tau1, t = tau1 / lam, t / lam
    t = jnp.where(ok, t, jnp.inf)
    i = jnp.argmin(t)
    s1, tau1, t_f = signs[i], tau1[i], t[i]
    tau2 = jnp.maximum(t_f - tau1, 0.0)
    ok = jnp.isfinite(t_f) & (t_f <= T_NEAR)
    tau1, tau2 = jnp.where(ok, tau1, 0.0), jnp.where(ok, tau2, 0.0)
    return NearOrigin(ok, jnp.where(ok, t_f, jnp.inf), s1, tau1, tau2)


def _arc_peak(x, s, t, delta):
    """max |p| along the s-arc from x over [0, t] (endpoints and the interior extremum), with
    one flow over both times (as `time_optimal.geometry._arc_peak`, with libm sin and cos)."""
    te = time_to_deflection_extremum(x[0], x[1], s, delta)
    both = jnp.stack(jnp.broadcast_arrays(jnp.where(te < t, te, 0.0), t))
    pe, pt = flow(x[0], x[1], s, both, delta)[1]
    return jnp.maximum(jnp.maximum(jnp.abs(x[1]), jnp.abs(pt)), jnp.abs(pe))


def path_peak(v, p, path: NearOrigin, delta):
    """max |p| along the two arcs of `path` from (v, p), as one `_arc_peak` over the pair of
    arcs (one copy of its machinery in a compiled program; the same bits)."""
    x = jnp.stack([jnp.asarray(v, float), jnp.asarray(p, float)])
    x1 = jnp.stack(flow(x[0], x[1], path.s1, path.tau1, delta))
    signs = jnp.stack(jnp.broadcast_arrays(path.s1, -path.s1))
    times = jnp.stack(jnp.broadcast_arrays(path.tau1, path.tau2))
    peaks = jax.vmap(_arc_peak, in_axes=(0, 0, 0, None))(jnp.stack([x, x1]), signs, times, delta)
    return jnp.maximum(peaks[0], peaks[1])
