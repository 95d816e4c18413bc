"""R subset of B: the fast corner criterion against direct containment of the exact boundaries,
monotonicity in sqrt(e_SL) (which rsubb relies on), and the region table."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reachset as rs
from reachset import regions
from tests.tiers import slow

A_AXIS = jnp.geomspace(0.011, 90.0, 60)
D_AXIS = jnp.linspace(0.0, 0.985, 24)


@pytest.fixture(scope="module")
def gaps():
    f = jax.jit(
        jax.vmap(
            jax.vmap(
                lambda a, d: (regions.containment_gap_direct(a, d, 256), regions.corner_gap(a, d)),
                (0, None),
            ),
            (None, 0),
        )
    )
    direct, corner = f(A_AXIS, D_AXIS)
    return np.asarray(direct), np.asarray(corner)


def test_corner_criterion_equals_direct_containment(gaps):
    direct, corner = gaps
    clear = np.abs(direct) > 1e-9  # the sampled direct gap is exact only up to rounding
    np.testing.assert_array_equal((direct <= 0)[clear], (corner <= 0)[clear])


def test_containment_is_monotone_in_sqrt_esl(gaps):
    inside = gaps[0] <= 1e-12
    # Once R is a subset of B at some sqrt(e_SL), it stays so for larger values.
    assert np.all(np.diff(inside.astype(int), axis=1) >= 0)


@slow  # the containment grid (~6 s)
def test_rsubb_separates_the_containment_grid(gaps):
    bound = np.asarray(jax.vmap(regions.rsubb)(D_AXIS))
    inside = gaps[0] <= 1e-12
    a = np.asarray(A_AXIS)[None, :]
    far = (
        np.abs(np.log(a / np.where(np.isfinite(bound), np.maximum(bound, 1e-300), 1.0)[:, None]))
        > 1e-3
    )
    expected = a >= bound[:, None]
    np.testing.assert_array_equal(
        inside[far | ~np.isfinite(bound)[:, None]], expected[far | ~np.isfinite(bound)[:, None]]
    )
    assert np.isinf(bound[0])  # D = 0: never nested


@slow  # brentq on the corner gap (~7 s); test_corner_criterion_equals_direct_containment stays
def test_rsubb_is_a_root_of_the_corner_gap():
    for d in [0.013, 0.09, 0.2, 0.26]:
        b = float(regions.rsubb(d))
        assert 0 < b < float(rs.sqrt_esl_r12(d))
        assert (
            float(regions.corner_gap(b * (1 + 1e-7), d))
            <= 0
            < float(regions.corner_gap(b * (1 - 1e-7), d))
        )


def test_only_the_eight_regions_occur():
    a = jnp.geomspace(1e-3, 1e3, 300)
    d = jnp.linspace(0.0, 0.999, 300)
    labels = jax.jit(jax.vmap(jax.vmap(regions.label, (0, None)), (None, 0)))(a, d)
    region = np.asarray(labels[3])
    assert region.min() >= 1 and set(np.unique(region)) == set(range(1, 9))


def test_region_table_matches_notes():
    expected = {
        1: (3, 2, 0),
        2: (3, 2, 1),
        3: (2, 2, 0),
        4: (2, 2, 1),
        5: (2, 1, 0),
        6: (2, 1, 1),
        7: (1, 1, 1),
        8: (1, 2, 1),
    }
    for reg, (r, b, s) in expected.items():
        assert int(regions.region(r, b, jnp.asarray(bool(s)))) == reg
    assert int(regions.region(3, 1, jnp.asarray(True))) == 0
    assert int(regions.region(1, 2, jnp.asarray(False))) == 0


def test_rsubb_lies_about_one_below_r12_at_small_damping():
    """The fact `rsubb` extends beyond its bracket: at small D, r12 - rsubb -> 1 (the root of the
    corner gap, bisected where the gap keeps its digits), and the bracket's end is never
    returned as if it were the root (it was: rsubb = 1e15 for every D below 6e-16)."""
    for d in [1e-2, 1e-3, 1e-4, 1e-5]:
        r12, b = float(rs.sqrt_esl_r12(d)), float(regions.rsubb(d))
        assert 1.0 < r12 - b < 1.0 + 4.0 * d
    for d in [1e-16, 1e-20, 1e-100, 1e-300]:
        r12, b = float(rs.sqrt_esl_r12(d)), float(regions.rsubb(d))
        assert np.isfinite(b) and abs(b - r12) <= 1e-15 * r12
        assert b != regions._RSUBB_CEILING
