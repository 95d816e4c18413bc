"""Areas of R and B (reachset.areas, Green's theorem on the exact arcs) against independent
computations: the shoelace formula on polygons from scipy's DOP853 integration of the boundary
(tests/reference/slow_labels.py, no reachset code), Richardson-extrapolated in the number of
vertices, and a raster count."""

import jax
import numpy as np
import pytest

from reachset import Joint, areas, closed_forms, sets
from tests.reference import slow_labels
from tests.tiers import tiered

# Edge parameters covering every case (reach case, brake case) noted beside each point.
EDGES = [
    (0.5, 0.0),  # r3 b2, D = 0
    (1e-3, 0.0),  # r3 b2, tiny sqrt(e_SL)
    (1e3, 0.0),  # r2 b1, D = 0 (no limit cycle), huge sqrt(e_SL)
    (1e-3, 0.99),  # r3 b2, D = 0.99
    (1e3, 0.99),  # r1 b2
    (3.0, 0.3),  # r1 b1
    (1.5, 0.05),  # r2 b1
    (1.0, 0.5),  # r2 b2
    (0.2, 0.99),  # r3 b2, D = 0.99
]


def _shoelace(right: np.ndarray) -> float:
    """|area| of the polygon right boundary + its point reflection."""
    x, y = np.vstack([right, -right, right[:1]]).T
    return abs(0.5 * np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))


def _richardson(make, n: int) -> float:
    """Chord error ~ 1/n^2: extrapolate the shoelace areas with n and 2n vertices per arc."""
    coarse, fine = _shoelace(make(n)), _shoelace(make(2 * n))
    return (4.0 * fine - coarse) / 3.0


@pytest.fixture(scope="module")
def computed():
    a, d = np.array(EDGES).T
    return (
        np.asarray(jax.jit(jax.vmap(areas.reachable_area))(a, d)),
        np.asarray(jax.jit(jax.vmap(areas.brakable_area))(a, d)),
    )


def test_edges_cover_every_case():
    a, d = np.array(EDGES).T
    assert set(np.asarray(closed_forms.reach_case(a, d))) == {1, 2, 3}
    assert set(np.asarray(closed_forms.brake_case(a, d))) == {1, 2}


@pytest.mark.parametrize("i", tiered(range(len(EDGES)), [2, 3, 5]))
def test_areas_match_scipy_boundary(computed, i):
    a, d = EDGES[i]
    r_ref = _richardson(lambda n: slow_labels.reachable_right(a, d, n), 1000)
    b_ref = _richardson(lambda n: slow_labels.brakable_right(a, d, n), 1000)
    assert computed[0][i] == pytest.approx(r_ref, rel=1e-9)
    assert computed[1][i] == pytest.approx(b_ref, rel=1e-9)


@pytest.mark.parametrize("i", tiered(range(len(EDGES)), [7]))
def test_areas_match_dense_exact_polygon(computed, i):
    """Same exact arcs, different integration (the extrapolated polygon is good to ~1e-10)."""
    a, d = EDGES[i]
    r_ref = _richardson(lambda n: np.asarray(sets.reachable_right(a, d, n)), 4096)
    b_ref = _richardson(lambda n: np.asarray(sets.brakable_right(a, d, n)), 4096)
    assert computed[0][i] == pytest.approx(r_ref, rel=1e-9)
    assert computed[1][i] == pytest.approx(b_ref, rel=1e-9)


def test_raster_count_and_physical_units():
    """A raster count of the scipy boundary in physical (qdot, phi) units agrees to its
    resolution; the physical factor is u_max^2 / omega. R is convex, so each raster row is the
    interval between the reflected and the direct right boundary."""
    joint = Joint.physical(stiffness=400.0, inertia=0.8, phi_max=0.05, u_max=1.5, damping=0.2)
    a, d = float(joint.sqrt_esl), float(joint.damping)
    right = slow_labels.reachable_right(a, d, 2000)[::-1]  # p increasing
    qdot, phi = (np.asarray(x) for x in joint.to_physical_state(right[:, 0], right[:, 1]))
    n = 3000
    xs = np.linspace(-qdot.max(), qdot.max(), n)
    ys = np.linspace(phi.min(), phi.max(), n)
    hi = np.interp(ys, phi, qdot)
    lo = -np.interp(-ys, phi, qdot)
    inside = (xs[None, :] >= lo[:, None]) & (xs[None, :] <= hi[:, None])
    raster = inside.sum() * (xs[1] - xs[0]) * (ys[1] - ys[0])
    phys = float(areas.reachable_area(a, d) * areas.physical_area_factor(joint.omega, joint.u_max))
    assert phys == pytest.approx(raster, rel=2e-3)


def test_d0_sets_are_mirror_images(computed):
    """At D = 0 B is the mirror image of R (docs/theory.md), so the areas agree."""
    for i, (_, d) in enumerate(EDGES):
        if d == 0.0:
            assert computed[0][i] == pytest.approx(computed[1][i], rel=1e-13)


def test_vmap_equals_loop(computed):
    for i, (a, d) in enumerate(EDGES[:4]):
        assert float(areas.reachable_area(a, d)) == pytest.approx(computed[0][i], rel=1e-14)
        assert float(areas.brakable_area(a, d)) == pytest.approx(computed[1][i], rel=1e-14)


def test_closed_form_arc_integral_matches_gauss_legendre():
    """The closed-form integral of v dp - p dv along an arc equals 64-node Gauss-Legendre
    quadrature of the integrand on the exact flow, including negative damping (used for B)."""
    from reachset.flow import flow

    nodes, weights = np.polynomial.legendre.leggauss(64)
    rng = np.random.default_rng(1)
    for _ in range(20):
        v0, p0 = rng.normal(size=2) * rng.choice([1e-3, 1.0, 1e3])
        s, t = rng.choice([-1.0, 1.0]), rng.uniform(1e-4, 6.0)
        d = rng.choice([0.0, 0.3, -0.3, 0.99, -0.99])
        tt = 0.5 * t * (nodes + 1.0)
        v, p = (np.asarray(x) for x in flow(v0, p0, s, tt, d))
        ref = 0.5 * t * np.sum(weights * (v * (s - v) - p * (2 * d * (s - v) + p)))
        got = float(areas._arc_integral(v0, p0, s, t, d))
        scale = 1e-13 * (v0 * v0 + p0 * p0 + 1.0)
        assert got == pytest.approx(ref, rel=1e-11, abs=scale), (v0, p0, s, t, d)
