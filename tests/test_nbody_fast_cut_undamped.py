"""The fast step's D = 0 branch: for a batch of undamped modes, the sampled-data layer leaves
out the spiral's atan2 and exp (at D = 0 the first piece of S_b is the unit circle about
(1, 0), its radius exactly 1) and cuts the step in closed form (``_crossing_undamped``: the
segment of end states against that circle) instead of bisecting. The located law must be
bitwise the general one (``reachset.switching.brake_sign_located``); the layer must stop short
of the first switch of the reference law along the segment by at most the bisection's bracket
(tests/cut_reference.py: brake_feedback, LAPACK deadbeat, a 60-step bisection). Max error
stated by each test: 0 (bitwise) for the located law, 2^-11 for the cut."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nbody import controller as C
from reachset.switching import brake_sign_located, law_constants
from tests.cut_reference import check_undamped_layer
from tests.tiers import slow

N = 4096

_located = jax.jit(brake_sign_located)
_undamped_located = jax.jit(C._undamped_sign_located)
_prepare = jax.jit(
    jax.vmap(lambda *a: C._prepare_cut(*a, "euler", located=C._undamped_sign_located))
)
_crossing = jax.jit(jax.vmap(C._crossing_undamped))
_fast = jax.jit(lambda *a: C._fast_sampled_modes(*a, "euler", C._FAST_LOOKAHEAD_STEPS))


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


@slow  # 14 s in a cold run; test_nbody_fast_cut.py checks the layer the same way by default
@settings(max_examples=3, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from((0.95, 1.5)))
def test_undamped_layer_stops_short_of_the_first_switch(seed, h_max):
    """The layer with the closed-form cut (``controller._crossing_undamped``; with h up to 1.5
    some batches take the searched bisection) against the reference law along the segment of
    end states (tests/cut_reference.py: brake_feedback, LAPACK deadbeat, 60-step bisection)."""
    v, p = _states(seed)
    h = np.random.default_rng(seed).uniform(1e-3, h_max, N)
    fast = _fast(v, p, np.zeros(N), h)
    n_cut, n_single = check_undamped_layer(fast, v, p, h)
    assert n_cut > 100 and n_single > 0.9 * n_cut


def test_closed_form_finds_every_switch_of_a_moving_mode():
    """``_crossing_undamped`` finds the switch of every switching cut outside rounding distance
    of the origin, so the batch-level fallback to the bisection is left for far steps (ends more
    than one piece apart) and for states at rounding level, which the deadbeat inputs capture."""
    rng = np.random.default_rng(5)
    scale = np.exp(rng.uniform(np.log(1e-9), np.log(1e2), N))
    v, p = rng.normal(size=N) * scale, rng.normal(size=N) * scale
    h = rng.uniform(1e-3, 0.95, N)
    cut = _prepare(v, p, np.zeros(N), h)
    _, found = _crossing(cut)
    switching = np.asarray(cut["switches"])
    assert switching.sum() > N // 4
    assert np.all(np.asarray(found)[switching])
