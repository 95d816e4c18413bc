"""`extremals.raise_support` (blocks of directions skipped by a bound from coarse directions)
and `extremals.level_pieces` (the piece of every extremal at every level in one pass) against
the plain computations they replace: numpy's max over every direction, and `state_at`'s own
search, on random and adversarial inputs (hypothesis). The maxima agree to an FMA's rounding,
the pieces exactly. Dropping a term of the skip bound, or its rounding margin, fails them."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from reachset import extremals as ex

DIRS = np.asarray(ex.directions(256))
raise_jit = jax.jit(ex.raise_support)
plain_jit = jax.jit(lambda h, u, q, dirs: jnp.maximum(h, ex._max_dots(u, q, dirs)))
pieces_jit = jax.jit(ex.level_pieces)

# No subnormal numbers: XLA's CPU backend flushes them to zero (denormals-are-zero), so a point
# or a support of 2.2e-311 reads as 0 there and not in numpy (hypothesis found both).
coords = st.floats(-3.0, 3.0, allow_nan=False, allow_subnormal=False, width=64)


@st.composite
def clouds(draw):
    """States (u, q): random, collinear, all equal, a few points, on a circle (every state a
    maximizer somewhere), with a previous support h: none, above the cloud's own, above but
    for one direction (a block of one direction to raise), or noisy around it."""
    n = draw(st.sampled_from([1, 2, 3, 17, 64]))
    kind = draw(st.sampled_from(["random", "collinear", "equal", "circle"]))
    if kind == "random":
        pts = draw(hnp.arrays(np.float64, (n, 2), elements=coords))
    elif kind == "collinear":
        t = draw(hnp.arrays(np.float64, (n,), elements=coords))
        c = draw(hnp.arrays(np.float64, (2,), elements=coords))
        pts = np.stack([c[0] * t, c[1] * t + 0.5], axis=1)
    elif kind == "equal":
        pts = np.tile(draw(hnp.arrays(np.float64, (1, 2), elements=coords)), (n, 1))
    else:
        ang = np.sort(draw(hnp.arrays(np.float64, (n,), elements=st.floats(0, 2 * np.pi))))
        pts = draw(st.floats(0.01, 3.0)) * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    own = np.max(pts @ DIRS.T, axis=0)
    mode = draw(st.sampled_from(["none", "above", "one below", "noisy"]))
    if mode == "none":
        h = np.full(DIRS.shape[0], -np.inf)
    elif mode == "above":
        h = own + 1e-3
    elif mode == "one below":  # a single direction to raise, by a little or a lot
        h = own + 1e-3
        m = draw(st.integers(0, DIRS.shape[0] - 1))
        h[m] = own[m] - draw(st.sampled_from([1e-12, 1e-6, 0.01]))
    else:
        noise = st.floats(-0.02, 0.02, allow_subnormal=False)
        h = own + draw(hnp.arrays(np.float64, (DIRS.shape[0],), elements=noise))
    return pts, h


@settings(max_examples=60, deadline=None)
@given(clouds())
def test_raise_support_equals_the_plain_max(cloud):
    pts, h = cloud
    pts = np.resize(pts, (64, 2))  # repeated to one shape (one compile): the maxima are the same
    u, q = jnp.asarray(pts[:, 0]), jnp.asarray(pts[:, 1])
    got = np.asarray(raise_jit(jnp.asarray(h), u, q, jnp.asarray(DIRS)))
    plain = np.asarray(plain_jit(jnp.asarray(h), u, q, jnp.asarray(DIRS)))
    brute = np.maximum(h, np.max(pts @ DIRS.T, axis=0))
    # the same dot products, compiled in other fusions: equal up to an FMA's rounding
    tol = 4e-16 * (1.0 + np.max(np.abs(pts)))
    np.testing.assert_allclose(got, plain, rtol=0, atol=tol)
    np.testing.assert_allclose(got, brute, rtol=0, atol=tol)
    assert np.all(got >= h)


@st.composite
def starts(draw):
    """Sorted piece start times (repeats, a late first start, inf tails) and sorted levels."""
    n_ext, n_pieces = draw(st.integers(1, 5)), draw(st.integers(1, 9))
    t0 = np.sort(
        draw(
            hnp.arrays(
                np.float64,
                (n_ext, n_pieces),
                elements=st.sampled_from([0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 3.75, np.inf])
                # XLA's CPU backend flushes subnormals to zero (2.2e-309 <= 0 there), numpy
                # does not; no time of an extremal is subnormal
                | st.floats(0.0, 4.0, allow_subnormal=False),
            )
        ),
        axis=1,
    )
    levels = np.sort(
        draw(
            hnp.arrays(
                np.float64,
                (draw(st.integers(1, 12)),),
                elements=st.sampled_from([0.0, 0.5, 2.0])
                | st.floats(0.0, 4.5, allow_subnormal=False),
            )
        )
    )
    return t0, levels


@settings(max_examples=60, deadline=None)
@given(starts())
def test_level_pieces_is_the_search_of_state_at(case):
    t0, levels = case
    # one shape (one compile): later pieces start at inf, the last level repeats
    t0 = np.pad(t0, ((0, 5 - t0.shape[0]), (0, 9 - t0.shape[1])), constant_values=np.inf)
    t0[:, 0] = np.where(np.isinf(t0[:, 0]), 0.0, t0[:, 0])
    t0 = np.sort(t0, axis=1)
    levels = np.pad(levels, (0, 12 - levels.size), mode="edge")
    got = np.asarray(pieces_jit(jnp.asarray(t0), jnp.asarray(levels)))
    for i, row in enumerate(t0):
        for j, t in enumerate(levels):
            if t < row[0]:  # before the extremal starts: its state is the origin, any piece
                assert got[i, j] == 0
                continue
            # what `state_at` finds at t clipped to the extremal's span
            tc = min(t, row[-1])
            assert got[i, j] == np.sum(row <= tc) - 1, (row, t)
