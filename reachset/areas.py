"""Areas of the reachable set R and the brakable set B (normalized units), from the exact arcs.

Both sets are convex and point-symmetric, and bounded by a right-hand boundary made of two
constant-input arcs plus its point reflection, closed by the edges p = +-A (`reachset.sets`:
the boundary construction of Sec. III-A-2c for R and of Sec. III-B-1 for B). By Green's theorem

    area = 1/2 * (closed integral of v dp - p dv).

The integrand is invariant under the point reflection, so the mirrored half contributes as much
as the right half. Along an arc of constant input s the state is the exact flow of eq. (8), so
v dp - p dv = (v p' - p v') dt with v' = 2D (s - v) + p and p' = s - v, integrated by
Gauss-Legendre quadrature on each arc (the integrand is a smooth exponential-trigonometric
function; 24 nodes give ~1e-13 relative, tests/test_areas.py). The closing edge on p = p_c from
the corner (v_c, p_c) to the mirrored start (-v_0, -p_0) (p_0 = -p_c) adds -p_c (-v_0 - v_c).

B is the mirror p -> -p of the deflection-bounded construction run with damping -D (time
reversal, `reachset.sets.brakable_right`), and a mirror keeps areas.

Written for one joint; jit- and vmap-able. Physical area [rad^2 / s]: multiply by u_max^2 / omega
(qdot = u_max v, phi = u_max p / omega).
"""

import jax.numpy as jnp
import numpy as np

from reachset.flow import flow
from reachset.sets import Arcs, deflection_bounded_arcs, reachable_arcs

N_NODES = 24
_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(N_NODES)


def _arc_integral(v0, p0, s, duration, damping):
    """Integral of v dp - p dv along the flow of constant input s for `duration` (Gauss-Legendre)."""
    t = 0.5 * duration * (jnp.asarray(_NODES) + 1.0)
    v, p = flow(v0, p0, s, t, damping)
    integrand = v * (s - v) - p * (2.0 * damping * (s - v) + p)
    return 0.5 * duration * jnp.sum(jnp.asarray(_WEIGHTS) * integrand)


def arcs_area(arcs: Arcs):
    """Area of the convex, point-symmetric set whose right boundary is `arcs` (Green's theorem).

    The boundary runs clockwise, so the signed integral is negated."""
    v0, p0 = arcs.start[0], arcs.start[1]
    first = _arc_integral(v0, p0, arcs.s1, arcs.t1, arcs.damping)
    v1, p1 = flow(v0, p0, arcs.s1, arcs.t1, arcs.damping)
    second = _arc_integral(v1, p1, -arcs.s1, arcs.t2, arcs.damping)
    vc, pc = flow(v1, p1, -arcs.s1, arcs.t2, arcs.damping)
    edge = -pc * (-v0 - vc)
    return -(first + second + edge)  # 1/2 * (twice the half boundary), clockwise -> negative


def reachable_area(sqrt_esl, damping):
    """Area of R in the normalized (v, p) plane."""
    return arcs_area(reachable_arcs(sqrt_esl, damping))


def brakable_area(sqrt_esl, damping):
    """Area of B in the normalized (v, p) plane (mirror image of the construction with -D)."""
    return arcs_area(deflection_bounded_arcs(sqrt_esl, -jnp.asarray(damping, float)))


def physical_area_factor(omega, u_max):
    """Area in (qdot [rad/s], phi [rad]) per unit normalized area: u_max^2 / omega."""
    return u_max * u_max / omega
