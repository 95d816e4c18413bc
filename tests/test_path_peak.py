"""The solver's peaks of |p| along a path, against scipy's integration of eq. (8)
(`tests/reference/ode.py`, no code shared):

* `geometry._path_within`, the check of |p| <= A along a candidate path (its first and last
  arcs, its chain of half periods, evaluated as one stacked `_arc_peak`): true with A just above
  the integrated peak of the whole path, false just below it;
* `near_origin.path_peak`, the peak along a two-arc path (its arcs stacked too)."""

import hypothesis
import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import strategies as st

from reachset import near_origin
from reachset.near_origin import NearOrigin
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
    traced = tuple((jnp.asarray(x), s, t, damping) for x, s, t in arcs)
    args = (jnp.asarray(y0), s_first, float(j))
    assert bool(_within(traced, *args, peak * (1 + 1e-6), damping))
    assert not bool(_within(traced, *args, peak * (1 - 1e-4), damping))


@hypothesis.settings(max_examples=30, deadline=None)
@hypothesis.given(x=state, s=sign, frac=unit, damping=st.floats(-0.97, 0.97))
def test_an_arc_given_by_its_end_has_the_integrated_peak(x, s, frac, damping):
    """`geometry._reversed_arc`: the arc that ends where scipy's integration from x ends, run
    from there (the solver checks a reaching path's last arc so), has the peak of |p| the
    integration finds along the arc from x, for either sign of the damping."""
    t = frac * np.pi / np.sqrt(1.0 - damping * damping)
    peak = _arc_peak(x, s, t, damping)
    hypothesis.assume(peak > 1e-3)
    end = ode.integrate(np.asarray(x, float), s, t, damping)
    arc = geometry._reversed_arc(jnp.asarray(end), s, t, damping)
    got = float(geometry._arc_peak(*arc))
    assert abs(got - max(peak, abs(end[1]))) <= 1e-8 * (1.0 + peak)


@jax.jit
def _two_arc_peak(v, p, s1, tau1, tau2, delta):
    path = NearOrigin(jnp.asarray(True), tau1 + tau2, s1, tau1, tau2)
    return near_origin.path_peak(v, p, path, delta)


@hypothesis.settings(max_examples=30, deadline=None)
@hypothesis.given(x=state, s1=sign, f1=unit, f2=unit, damping=st.floats(0.0, 0.97))
def test_two_arc_peak_against_integration(x, s1, f1, f2, damping):
    """`near_origin.path_peak` (its two arcs as one stacked `_arc_peak`): the integrated max |p|
    along s1 for tau1, then -s1 for tau2."""
    h = np.pi / np.sqrt(1.0 - damping * damping)
    tau1, tau2 = f1 * h, f2 * h
    x1 = ode.integrate(np.asarray(x, float), s1, tau1, damping)
    want = max(_arc_peak(x, s1, tau1, damping), _arc_peak(x1, -s1, tau2, damping))
    got = float(_two_arc_peak(*x, s1, tau1, tau2, damping))
    assert abs(got - want) <= 1e-9 * max(1.0, want)
