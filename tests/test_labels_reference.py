"""The batched labeller against independent references.

* tests/reference/slow_labels.py: scipy DOP853 integration of the set boundaries and polygon
  containment, sharing no code with reachset (labels, eps_max, r12/r23/b12, rsubb);
* tests/reference/lp.py: support functions of the exact-ZOH discretized sets by linear
  programming; R subset of B iff h_R(d) <= h_B(d) in every direction d.
"""

import math

import numpy as np
import pytest

from sweeps.studies import region_map as labeller
from tests.reference import lp, slow_labels
from tests.tiers import slow, tiered

# Coarse grid, values not "nice"; D = 0 is the limit the paper leaves out.
SQRT_ESL = [0.07, 0.23, 0.61, 0.95, 1.9, 2.9, 7.3, 26.0]
DAMPING = [0.0, 0.043, 0.14, 0.25, 0.41, 0.63, 0.87]
NEAR = 0.03  # skip points within 3 % (relative) of a boundary: labels flip there


def _near_boundary(a, curves, j):
    bounds = [curves[name][j] for name in labeller.CURVES]
    return any(0 < b < math.inf and abs(a - b) <= NEAR * b for b in bounds)


@pytest.fixture(scope="module")
def fast():
    return labeller.label_grid(SQRT_ESL, DAMPING), labeller.boundary_curves(DAMPING)


@slow  # the scipy-only labeller over a grid (~10 s)
def test_labels_agree_with_slow_reference_away_from_boundaries(fast):
    labels, curves = fast
    checked = 0
    for i, a in enumerate(SQRT_ESL):
        for j, d in enumerate(DAMPING):
            if _near_boundary(a, curves, j):
                continue
            slow = slow_labels.label(a, d)
            got = tuple(int(labels[name][i, j]) for name in labeller.LABELS)
            assert got == slow, f"sqrt_esl={a}, D={d}: fast {got}, slow {slow}"
            checked += 1
    assert checked >= 40
    regions_seen = {int(r) for r in np.unique(labels["region"])}
    assert regions_seen == set(range(1, 9))


def test_eps_max_is_the_largest_velocity_of_the_slow_reachable_set(fast):
    labels, _ = fast
    for i, a in enumerate(SQRT_ESL[::2]):
        for j, d in enumerate(DAMPING[::2]):
            assert labels["eps_max"][2 * i, 2 * j] == pytest.approx(
                slow_labels.eps_max(a, d), rel=1e-5
            )


def test_closed_form_boundaries_agree_with_slow_event_location(fast):
    _, curves = fast
    for j, d in enumerate(DAMPING):
        assert curves["r23"][j] == pytest.approx(slow_labels.sqrt_esl_r23(d), rel=1e-9)
        assert curves["b12"][j] == pytest.approx(slow_labels.sqrt_esl_b12(d), rel=1e-9)
        assert curves["r12"][j] == pytest.approx(slow_labels.sqrt_esl_r12(d), rel=1e-9)


@pytest.mark.parametrize("damping", tiered([0.031, 0.12, 0.271], [0.12]))
def test_rsubb_agrees_with_bisection_on_slow_containment(damping):
    fast = float(labeller.boundary_curves([damping])["rsubb"][0])
    assert 0 < fast < math.inf
    assert fast == pytest.approx(slow_labels.rsubb(damping, rtol=1e-5), rel=1e-4)


@slow  # the slow containment at the limits (~3 s)
def test_rsubb_limits_agree_with_slow_containment():
    curves = labeller.boundary_curves([0.0, 0.45])
    assert curves["rsubb"][0] == math.inf and slow_labels.rsubb(0.0) == math.inf
    assert curves["rsubb"][1] == 0.0 and slow_labels.rsubb(0.45) == 0.0


# 16 directions, offset so that none is (0, +-1), where both sets have support exactly A.
_ANGLES = 2 * np.pi * (np.arange(16) + 0.5) / 16
DIRECTIONS = np.stack([np.cos(_ANGLES), np.sin(_ANGLES)], axis=1)
LP_TOL = 2e-3  # the LP supports are within ~3e-4 of the exact ones at dt = 0.04 and 0.02


def _lp_subset(a, d, horizon, dt):
    """R subset of B judged by LP support functions, and the largest h_R - h_B seen."""
    excess = max(
        lp.support_reachable(a, d, x, horizon, dt) - lp.support_brakable(a, d, x, horizon, dt)
        for x in DIRECTIONS
    )
    return excess <= LP_TOL, excess


# (sqrt_esl, D, horizon, dt): the gaps are >= 0.05 in support, far above LP_TOL.
LP_POINTS = [
    (0.3, 0.5, 20.0, 0.02),  # region II, inside
    (1.5, 0.1, 40.0, 0.04),  # region V, outside
    pytest.param(1.2, 0.45, 20.0, 0.02, marks=pytest.mark.slow),  # region IV, inside
    pytest.param(0.5, 0.0, 20.0, 0.02, marks=pytest.mark.slow),  # region I at D = 0, outside
]


@slow  # LP support functions (~10 s each)
@pytest.mark.parametrize("a, d, horizon, dt", LP_POINTS)
def test_fast_containment_agrees_with_lp_support_functions(a, d, horizon, dt):
    fast = bool(labeller.label_points([a], [d])["r_subset_b"][0])
    subset, excess = _lp_subset(a, d, horizon, dt)
    assert abs(excess) > 0.02  # clearly inside or outside
    assert fast == subset


@pytest.mark.parametrize(
    "a, d", [(0.23, 0.043), (0.61, 0.14), (1.9, 0.043), (0.23, 0.41), (0.95, 0.25), (1.9, 0.25)]
)
def test_worded_test_of_sec_3c_has_its_inequality_reversed(a, d):
    """Sec. III-C: "R subset of B if R's boundary meets p = -phi_max at qdot >= u_max". On the
    slow reference sets (below r12, where R's corner lies on p = -A) containment holds exactly
    when that corner has qdot <= u_max: the worded test has the inequality the wrong way."""
    assert a < slow_labels.sqrt_esl_r12(d)
    corner_v = slow_labels.reachable_right(a, d)[-1, 0]
    assert abs(corner_v - 1.0) > 1e-3  # clear of the tie
    contained = slow_labels.r_subset_b(a, d)
    assert contained == (corner_v <= 1.0)
    assert contained != (corner_v >= 1.0)
