"""Exact R and B polygons against LP support functions (exact ZOH, HiGHS) and their properties."""

import jax
import numpy as np
import pytest

import reachset as rs
from reachset.sets import brakable_boundary, reachable_boundary
from tests.reference import lp, ode
from tests.tiers import slow, tiered

# (sqrt_esl, D) with the case each one exercises; none is a round number.
JOINTS = {
    "r1,b1": (3.1, 0.37),
    "r2,b1": (1.3, 0.12),
    "r3,b2": (0.43, 0.21),
    "r2,b2": (0.93, 0.16),
    "D=0": (0.77, 0.0),
    "D near 1": (0.58, 0.93),
}
DIRECTIONS = [
    np.array([np.cos(t), np.sin(t)]) for t in np.linspace(0, 2 * np.pi, 16, endpoint=False) + 0.1
]


def test_joints_cover_every_case():
    cases = {(int(rs.reach_case(a, d)), int(rs.brake_case(a, d))) for a, d in JOINTS.values()}
    assert {r for r, _ in cases} == {1, 2, 3} and {b for _, b in cases} == {1, 2}


# the default suite: r3/b2 at 4 of the 16 directions; every case at all 16 in the slow suite
@pytest.mark.parametrize("every", tiered([4, 1], [4]))
@pytest.mark.parametrize("name", tiered(JOINTS, ["r3,b2"]))
def test_support_function_matches_lp(name, every):
    a, d = JOINTS[name]
    polygons = {"R": np.asarray(reachable_boundary(a, d)), "B": np.asarray(brakable_boundary(a, d))}
    support = {"R": lp.support_reachable, "B": lp.support_brakable}
    # Long enough for R(T) and B(T) to converge (F2^(T wd / pi) << 1e-4); dt = 0.02 keeps the
    # LP's sampled-constraint relaxation at O(dt^2) ~ 1e-4.
    horizon = 30.0 if d < 0.9 else 60.0
    for key in "RB":
        for direction in DIRECTIONS[::every]:
            exact = np.max(polygons[key] @ direction)
            ref = support[key](a, d, direction, horizon, 0.02)
            assert exact == pytest.approx(ref, abs=1e-3), (name, key, direction)


def _signed_area(poly):
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * np.sum(x[:-1] * y[1:] - x[1:] * y[:-1])


def _support(poly, n=180):
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    dirs = np.stack([np.cos(angles), np.sin(angles)], 1)
    return (poly @ dirs.T).max(0)


EDGE_JOINTS = [
    (1e-3, 0.0),
    (1e3, 0.0),
    (1e-3, 0.999),
    (1e3, 0.999),
    (0.7, 0.999),
    (2.2, 0.5),
    (1e3, 0.02),
    (0.05, 0.3),
]


@pytest.mark.parametrize("a,d", list(JOINTS.values()) + EDGE_JOINTS)
def test_polygons_are_convex_symmetric_ccw_and_contain_origin(a, d):
    for build in (reachable_boundary, brakable_boundary):
        poly = np.asarray(build(a, d))
        assert np.all(np.isfinite(poly))
        np.testing.assert_array_equal(poly[0], poly[-1])  # closed
        assert _signed_area(poly) > 0  # counter-clockwise
        edges = np.diff(poly, axis=0)
        keep = np.linalg.norm(edges, axis=1) > 1e-12 * np.abs(poly).max()
        e = edges[keep]
        turn = e[:-1, 0] * e[1:, 1] - e[:-1, 1] * e[1:, 0]
        lengths = np.linalg.norm(e[:-1], axis=1) * np.linalg.norm(e[1:], axis=1)
        assert np.all(turn >= -1e-9 * lengths), build.__name__  # convex
        h = _support(poly)
        np.testing.assert_allclose(h, np.roll(h, 90), rtol=1e-9, atol=1e-12)  # point symmetric
        assert h.min() > 0  # origin inside
        assert np.all(np.abs(poly[:, 1]) <= a * (1 + 1e-12))


@pytest.mark.parametrize("d", tiered([0.0, 0.07, 0.41, 0.88], []))
def test_sets_grow_with_sqrt_esl(d):
    prev_r = prev_b = None
    for a in [0.2, 0.6, 1.1, 2.5, 7.0]:
        hr = _support(np.asarray(reachable_boundary(a, d)))
        hb = _support(np.asarray(brakable_boundary(a, d)))
        if prev_r is not None:
            assert np.all(hr >= prev_r - 1e-9) and np.all(hb >= prev_b - 1e-9)
        prev_r, prev_b = hr, hb


@pytest.mark.parametrize("a,d", list(JOINTS.values()) + [(0.002, 0.6), (400.0, 0.0)])
def test_peak_velocity_is_eps_max(a, d):
    poly = np.asarray(reachable_boundary(a, d))
    assert poly[:, 0].max() == pytest.approx(float(rs.eps_max(a, d)), rel=1e-6)


def test_undamped_brakable_set_is_mirror_of_reachable():
    a = 0.77
    r = np.asarray(reachable_boundary(a, 0.0)) * np.array([1.0, -1.0])
    b = np.asarray(brakable_boundary(a, 0.0))
    np.testing.assert_allclose(_support(r), _support(b), atol=1e-9)


def test_r1_boundary_is_the_limit_cycle():
    """In case r1 every boundary vertex lies on the bang-bang limit cycle, integrated by scipy."""
    a, d = 3.1, 0.37
    f2 = np.exp(-np.pi * d / np.sqrt(1 - d * d))
    c = (1 + f2) / (1 - f2)
    end = ode.integrate([-c, 0.0], 1.0, np.pi / np.sqrt(1 - d * d), d)
    np.testing.assert_allclose(end, [c, 0.0], atol=1e-9)  # periodic, switching on p = 0
    t = np.linspace(0, np.pi / np.sqrt(1 - d * d), 400)
    from scipy.integrate import solve_ivp

    arc = solve_ivp(
        ode.rhs(d, 1.0), (0, t[-1]), [-c, 0.0], t_eval=t, method="DOP853", rtol=1e-12, atol=1e-12
    ).y.T
    cycle = np.concatenate([arc, -arc])
    poly = np.asarray(reachable_boundary(a, d))
    np.testing.assert_allclose(_support(poly), _support(cycle), atol=2e-4)


@slow  # compiles the vmapped polygons apart (~5 s)
def test_batched_polygons_equal_looped():
    a = np.array([0.3, 1.2, 5.0])
    d = np.array([0.0, 0.2, 0.6])
    batched = jax.jit(jax.vmap(lambda x, y: reachable_boundary(x, y, 64)))(a, d)
    for k in range(3):
        np.testing.assert_allclose(
            batched[k], reachable_boundary(a[k], d[k], 64), rtol=1e-12, atol=1e-13
        )


# --- the polygons lie within 1e-4 of the true boundary (docs/data.md), at the range's ends ---
EXTREME_JOINTS = [(0.0013, 0.31), (977.0, 0.07), (640.0, 0.91), (47.3, 0.968), (2.2, 0.9987)]


def _max_distance_to_edges(points, polygon) -> float:
    """The largest distance from `points` to the closed polygon's edges (point to segment)."""
    a, b = polygon[:-1], polygon[1:]
    ab = b - a
    length2 = np.maximum((ab**2).sum(1), 1e-300)
    worst = 0.0
    for q in np.array_split(points, max(1, len(points) // 256)):
        t = np.clip(((q[:, None, :] - a[None]) * ab[None]).sum(-1) / length2[None], 0.0, 1.0)
        d = np.linalg.norm(q[:, None, :] - (a[None] + t[..., None] * ab[None]), axis=-1)
        worst = max(worst, float(d.min(axis=1).max()))
    return worst


@slow
@pytest.mark.parametrize("which", ["reach", "brake"])
@pytest.mark.parametrize("a, d", EXTREME_JOINTS)
def test_polygon_within_1e4_of_the_scipy_boundary(a, d, which):
    """Both ways: the points of scipy's boundary (tests/reference/slow_labels: solve_ivp arcs
    and events, 3000 samples per arc) lie within 1e-4 of the polygon's edges, and the polygon's
    vertices within 1e-4 of scipy's."""
    from tests.reference import slow_labels

    ours = reachable_boundary if which == "reach" else brakable_boundary
    ref = slow_labels.reachable_right if which == "reach" else slow_labels.brakable_right
    polygon = np.asarray(ours(a, d))
    exact = slow_labels._polygon(ref(a, d, 3000))
    assert _max_distance_to_edges(exact, polygon) <= 1e-4
    assert _max_distance_to_edges(polygon[:-1], exact) <= 1e-4
