"""The fast step's sampled-data layer (``controller._fast_sampled_modes``: brake_sign, pieces
read off the end states, batch-level fallback) against the reference step's layer
(``_mode_inputs(..., fast=False)``: brake_feedback, searched bisection, LAPACK deadbeat), on
hypothesis-generated modes over the whole range of omega dt (the fallback included), damping
and state scale, and on states just off the switching curve. Undamped batches (D = 0) are cut
in closed form and checked against the reference law along the step's end states instead
(tests/cut_reference.py: within the bisection's bracket of the first switch)."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nbody import controller as C
from reachset.feedback import brake_feedback
from tests.cut_reference import check_undamped_layer
from tests.tiers import slow

N = 512


def _reference(v, p, d, h):
    law = jax.vmap(lambda *a: C._mode_inputs(brake_feedback, *a, True, "euler", False))
    return np.asarray(jax.jit(law)(v, p, d, h))


_fast = jax.jit(lambda *a: C._fast_sampled_modes(*a, "euler", C._FAST_LOOKAHEAD_STEPS))


def _assert_like_reference(fast, v, p, d, h):
    """A damped batch equals the reference layer to 1e-12 (the deadbeat inputs, Cramer against
    LAPACK, differ by rounding; the cut does not); an undamped one is cut in closed form and
    checked against the reference law (tests/cut_reference.py)."""
    if np.all(d < np.finfo(float).tiny):  # XLA's CPU code flushes subnormal D to 0
        check_undamped_layer(fast, v, p, h)
    else:
        np.testing.assert_allclose(fast, _reference(v, p, d, h), rtol=0, atol=1e-12)


@slow  # hypothesis over both layers, ~21 s of compiles; test_fast_cut_just_off_the_curve stays
@settings(max_examples=25, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from((0.0, 0.05, 0.3, 0.9)) | st.floats(0.0, 0.95),
    st.sampled_from((0.95, 1.5)),
)
def test_fast_cut_equals_reference_cut(seed, damping, h_max):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=N) * np.exp(rng.uniform(-5, 4, N))
    p = rng.normal(size=N) * np.exp(rng.uniform(-5, 4, N))
    h = rng.uniform(1e-3, h_max, N)
    d = np.full(N, damping)
    v[:4], p[:4] = 0.0, 0.0  # the origin
    _assert_like_reference(np.asarray(_fast(v, p, d, h)), v, p, d, h)


def test_fast_cut_just_off_the_curve():
    """Modes one step before S_b: the cut is where it matters (D = 0: S_b's first piece is the
    circle (y - 1)^2 + p^2 = 1, p <= 0; states on it flown back a little under s = -1)."""
    rng = np.random.default_rng(7)
    angle = rng.uniform(0.01, np.pi - 0.01, N)
    v, p = 1.0 - np.cos(angle), -np.sin(angle)
    v, p = v + rng.uniform(1e-6, 0.05, N), p + rng.uniform(1e-6, 0.05, N)  # just above
    h = rng.uniform(0.01, 0.95, N)
    d = np.zeros(N)
    fast = np.asarray(_fast(v, p, d, h))
    n_cut, _ = check_undamped_layer(fast, v, p, h)
    assert n_cut > 0.05 * N  # some cuts are inside (-1, 1)
    assert float(jnp.max(jnp.abs(fast))) <= 1.0


def test_skipped_work_changes_no_input():
    """Batches of one kind each against the reference layer: modes near rest (all captured
    by the deadbeat inputs), captured modes plus modes far from S_b (no uncaptured mode
    switches within the step), and modes far from S_b plus modes one step before it (the
    bisection decides). (A batch-level skip of the work the capture discards was tried on
    these batches and not kept: docs/nbody.md.)"""
    rng = np.random.default_rng(11)
    h = rng.uniform(0.01, 0.5, N)
    d = np.zeros(N)
    rest_v, rest_p = rng.normal(size=N) * 1e-3 * h, rng.normal(size=N) * 1e-3 * h
    far_v, far_p = rng.uniform(3.0, 6.0, N), rng.uniform(-3.0, -1.5, N)  # deep below S_b
    angle = rng.uniform(0.01, np.pi - 0.01, N)
    near_v, near_p = 1.0 - np.cos(angle) + 1e-3, -np.sin(angle) + 1e-3
    half = N // 2
    batches = [
        (rest_v, rest_p),
        (np.r_[rest_v[:half], far_v[half:]], np.r_[rest_p[:half], far_p[half:]]),
        (np.r_[far_v[:half], near_v[half:]], np.r_[far_p[:half], near_p[half:]]),
    ]
    for v, p in batches:
        check_undamped_layer(np.asarray(_fast(v, p, d, h)), v, p, h)
