"""The fast step's D = 0 branch (``controller._undamped_sign_located``, ``_bisect_undamped``):
for a batch of undamped modes, the sampled-data layer leaves out the spiral's atan2 and exp
(at D = 0 the first piece of S_b is the unit circle about (1, 0), its radius exactly 1). It must
give bitwise the inputs of the general branch (``reachset.switching.brake_sign_located``,
``_bisect_in_pieces``), and the layer must still equal the reference layer (``_mode_inputs``
with ``fast=False``: ``brake_feedback`` and its searched bisection, LAPACK deadbeat) to 1e-12.
Max error stated by each test: 0 (bitwise) for the branch, 1e-12 for the layer."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nbody import controller as C
from reachset.feedback import brake_feedback
from reachset.switching import brake_sign_located, law_constants
from tests.tiers import slow

N = 4096

_located = jax.jit(brake_sign_located)
_undamped_located = jax.jit(C._undamped_sign_located)
_prepare = jax.jit(jax.vmap(lambda v, p, d, h: C._prepare_cut(v, p, d, h, "euler")))
_in_pieces = jax.jit(jax.vmap(lambda cut: C._bisect_in_pieces(cut, C._FAST_LOOKAHEAD_STEPS)))
_undamped = jax.jit(jax.vmap(lambda cut: C._bisect_undamped(cut, C._FAST_LOOKAHEAD_STEPS)))
_fast = jax.jit(lambda *a: C._fast_sampled_modes(*a, "euler", C._FAST_LOOKAHEAD_STEPS))
_reference = jax.jit(jax.vmap(lambda *a: C._mode_inputs(brake_feedback, *a, True, "euler", False)))


def _states(seed):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=N) * np.exp(rng.uniform(-5, 4, N))
    p = rng.normal(size=N) * np.exp(rng.uniform(-5, 4, N))
    angle = rng.uniform(0.0, np.pi, 512)  # on and just off the first piece (the circle)
    v[:512], p[:512] = 1.0 - np.cos(angle), -np.sin(angle)
    v[512:1024] = v[:512] + rng.uniform(-1e-3, 1e-3, 512)
    v[1024:1032], p[1024:1032] = 0.0, [0.0, 1.0, -1.0, 0.0, 2.0, -2.0, 0.0, 0.0]  # axes, origin
    p[1032:1036] = 0.0
    return v, p


@settings(max_examples=5, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_undamped_located_is_bitwise_the_general_law(seed):
    v, p = _states(seed)
    law = law_constants(jnp.zeros(N))
    general, undamped = _located(v, p, law), _undamped_located(v, p, law)
    for name, a, b in zip(general._fields, general, undamped, strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b)), name


@settings(max_examples=5, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from((0.95, 1.5)))
def test_undamped_bisection_is_bitwise_the_general_one(seed, h_max):
    v, p = _states(seed)
    h = np.random.default_rng(seed).uniform(1e-3, h_max, N)
    cut = _prepare(v, p, np.zeros(N), h)
    assert np.array_equal(np.asarray(_in_pieces(cut)), np.asarray(_undamped(cut)))


@slow  # ~9 s of compiles; test_nbody_fast_cut.py::test_fast_cut_just_off_the_curve (D = 0) stays
def test_undamped_layer_equals_the_reference_layer():
    """The whole fast layer on an all-undamped batch (the D = 0 branch) against the reference
    layer, which shares none of the fast path's code (brake_feedback, searched bisection)."""
    v, p = _states(11)
    h = np.random.default_rng(11).uniform(1e-3, 0.95, N)
    d = np.zeros(N)
    fast, ref = np.asarray(_fast(v, p, d, h)), np.asarray(_reference(v, p, d, h))
    assert np.mean(np.abs(ref) < 1.0) > 0.01  # some cuts are inside (-1, 1)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12)
