"""`geometry._path_within`, the solver's check of |p| <= A along a candidate path (its first and
last arcs, its chain of half periods, evaluated as one stacked `_arc_peak`), against scipy's
integration of eq. (8) (`tests/reference/ode.py`, no code shared): true with A just above the
integrated peak of the whole path, false just below it."""

import hypothesis
import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import strategies as st

from reachset.time_optimal import geometry
from tests.reference import ode

N_MAX = 3  # the chain's half-period slots (the solver's MAX_J)


@jax.jit
def _within(arcs, y0, s_first, j, sqrt_esl, delta):
    return geometry._path_within(arcs, (y0, s_first, j, N_MAX), sqrt_esl, delta)


def _arc_peak(x0, s, t, damping):
    if t == 0.0:
        return abs(x0[1])
    peak, _ = ode.arc_max(np.asarray(x0, float), s, damping, t, lambda x: np.abs(x[1]))
    return max(peak, abs(x0[1]))


def _chain_peak(y0, s_first, j, damping):
    """max |p| over j half periods from y0, inputs alternating from s_first, integrated."""
    h = np.pi / np.sqrt(1.0 - damping * damping)
    y, s, peak = np.asarray(y0, float), s_first, 0.0
    for _ in range(j):
        peak = max(peak, _arc_peak(y, s, h, damping))
        y, s = ode.integrate(y, s, h, damping), -s
    return peak


unit = st.floats(0.0, 1.0)
sign = st.sampled_from([-1.0, 1.0])
state = st.tuples(st.floats(-2.0, 2.0), st.floats(-1.0, 1.0))


@hypothesis.settings(max_examples=30, deadline=None)
@hypothesis.given(
    first=st.tuples(state, sign, unit),
    last=st.tuples(state, sign, unit),
    chain=st.tuples(state, sign, st.integers(0, N_MAX)),
    damping=st.floats(0.0, 0.97),
)
def test_path_within_against_integration(first, last, chain, damping):
    h = np.pi / np.sqrt(1.0 - damping * damping)
    arcs = [(x, s, frac * h) for x, s, frac in (first, last)]
    y0, s_first, j = chain
    peak = max(
        *(_arc_peak(x, s, t, damping) for x, s, t in arcs), _chain_peak(y0, s_first, j, damping)
    )
    hypothesis.assume(peak > 1e-3)
    traced = tuple((jnp.asarray(x), s, t) for x, s, t in arcs)
    args = (jnp.asarray(y0), s_first, float(j))
    assert bool(_within(traced, *args, peak * (1 + 1e-6), damping))
    assert not bool(_within(traced, *args, peak * (1 - 1e-4), damping))
