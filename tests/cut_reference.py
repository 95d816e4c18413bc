"""The reference for the fast sampled-data layer at D = 0 (``controller._fast_sampled_modes``
with ``_crossing_undamped``), built from code that the fast layer does not use: the product law
``reachset.feedback.brake_feedback``, evaluated along the segment of a step's end states, and
the LAPACK deadbeat solve ``controller.deadbeat``.

What the layer must give, per mode (the definition in ``controller._sampled``): the two-step
deadbeat input where it is admissible; else the law's input s if the step's end under s keeps
the law's value or the other end has it too; else an input that stops short of the first
switch of the law along the segment of end states from s towards -s, on the side of s, by at
most ``BRACKET`` (the 12-step bisection's bracket, 2^-11: the closed form stops 2^-12 short, the
batch-level fallback to the bisection anywhere within its bracket).
"""

import jax
import jax.numpy as jnp
import numpy as np

from nbody import controller as C
from reachset.feedback import brake_feedback

BRACKET = 2.0**-11
SAMPLES = 257  # points of the end-state segment at which the reference law is evaluated

_law = jax.jit(jax.vmap(lambda v, p: brake_feedback(v, p, jnp.inf, 0.0)))
_deadbeat = jax.jit(jax.vmap(lambda v, p, h: jnp.stack(C.deadbeat(v, p, h))))


_step = jax.jit(jax.vmap(C.step_matrices))


def _ends(v, p, h, u):
    """End states (v1, p1) of one Euler step (``controller.step_matrices``) under inputs u."""
    ad, bd = (np.asarray(m) for m in _step(np.asarray(h, dtype=float)))
    u = np.asarray(u, dtype=float).reshape(len(ad), -1)
    free = np.einsum("nij,nj->ni", ad, np.stack([v, p], axis=1))
    return free[:, :1] + bd[:, :1] * u, free[:, 1:] + bd[:, 1:] * u


def _law_at(v, p, h, u):
    v1, p1 = _ends(v, p, h, u)
    return np.asarray(_law(v1.ravel(), p1.ravel())).reshape(v1.shape)


def check_undamped_layer(fast, v, p, h):
    """Assert that ``fast`` (N,) are the layer's inputs at the D = 0 modes (v, p, h) (N,) each.

    Returns (n_cut, n_single): the cuts inside (-1, 1) checked, and those of them whose
    segment has a single switch of the law (there ``fast`` is also within BRACKET of the
    60-step bisection of the reference layer, ``controller._sampled``)."""
    fast, v, p, h = (np.asarray(x, dtype=float) for x in (fast, v, p, h))
    s = np.asarray(_law(v, p))
    s0, s1 = np.asarray(_deadbeat(v, p, h)).T
    capture = (np.abs(s0) <= 1.0) & (np.abs(s1) <= 1.0)
    np.testing.assert_allclose(fast[capture], s0[capture], rtol=0, atol=1e-12)
    ends = _law_at(v, p, h, np.stack([s, -s], axis=1))
    switching = ~capture & (ends[:, 0] != s) & (ends[:, 1] != ends[:, 0])
    keep = ~capture & ~switching
    np.testing.assert_array_equal(fast[keep], s[keep])
    if not np.any(switching):
        return 0, 0
    g = ends[switching, 0]
    sv, vv, pv, hv, cut = s[switching], v[switching], p[switching], h[switching], fast[switching]
    # on the side of s, within [-1, 1]: the stop's own end state keeps the law's value g
    assert np.all(np.abs(cut) <= 1.0)
    assert np.array_equal(_law_at(vv, pv, hv, cut)[:, 0], g), "the stop is past a switch"
    # no switch between s and the stop
    frac = np.linspace(0.0, 1.0, SAMPLES)[None, :]
    before = _law_at(vv, pv, hv, sv[:, None] + (cut - sv)[:, None] * frac)
    assert np.all(before == g[:, None]), "a switch between s and the stop"
    # a switch within BRACKET beyond the stop, towards -s
    beyond = _law_at(vv, pv, hv, cut - sv * BRACKET * (1.0 + 1e-9))[:, 0]
    assert np.all(beyond != g), "the stop is more than one bracket short of the switch"
    # segments with one switch: the reference layer's bisection, run to 60 steps
    along = _law_at(vv, pv, hv, sv[:, None] * (1.0 - 2.0 * frac))
    single = np.sum(along[:, 1:] != along[:, :-1], axis=1) == 1
    if np.any(single):
        fine = _bisection_60(vv[single], pv[single], hv[single])
        np.testing.assert_allclose(cut[single], fine, rtol=0, atol=BRACKET + 1e-12)
    return int(switching.sum()), int(single.sum())


@jax.jit
@jax.vmap
def _bisection_60(v, p, h):
    law = lambda v, p, _sqrt_esl, _d: brake_feedback(v, p, jnp.inf, 0.0)  # noqa: E731
    return C._sampled(law, v, p, 0.0, h, "euler", steps=60)
