"""The physical Python API (`reachset.Joint`, `reachset.api`) against independent references:

* time-optimal solutions replayed by scipy's DOP853 on the PHYSICAL model
  M qdd = K_J phi + D_J (u - qdot), phid = u - qdot (docs/theory.md; u = qdot on boundary
  arcs), and their t_f against the exact-ZOH LP minimum time (tests/reference/lp.py);
* the boundary crossings of `info` against the scipy-only boundaries of
  tests/reference/slow_labels.py, evaluated at the physical joint each crossing names.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import reachset
from reachset import Joint, JointParams, api_cf
from tests.reference import lp, slow_labels
from tests.tiers import slow

# region I (r3, b2): boundary arcs in both problems
K, M, DJ, PHI, U = 100.0, 0.5, 2.0, 0.1, 2.0


def joint(**kw):
    return Joint(
        **({"stiffness": K, "inertia": M, "joint_damping": DJ, "phi_max": PHI, "u_max": U} | kw)
    )


# --- the joint ---------------------------------------------------------------------------------
def test_physical_keywords_give_the_normalization_of_docs_theory():
    j = joint()
    omega = math.sqrt(K / M)
    assert float(j.omega) == pytest.approx(omega, rel=1e-15)
    assert float(j.sqrt_esl) == pytest.approx(omega * PHI / U, rel=1e-15)
    assert float(j.damping) == pytest.approx(DJ / (2 * math.sqrt(K * M)), rel=1e-15)
    assert float(j.phi_max) == PHI and float(j.u_max) == U  # as given, no round trip
    assert j.physical_parameters() == {
        "stiffness": K,
        "inertia": M,
        "joint_damping": DJ,
        "phi_max": PHI,
        "u_max": U,
    }
    assert reachset.Joint is Joint and reachset.joint.Joint is JointParams  # (the old name)
    # the damping ratio instead of D_J; the positional classmethod; the normalized form
    d = float(j.damping)
    by_ratio = Joint(stiffness=K, inertia=M, damping=d, phi_max=PHI, u_max=U)
    assert float(by_ratio.joint_damping) == pytest.approx(DJ, rel=1e-14)
    assert Joint.physical(K, M, PHI, U, joint_damping=DJ) == j
    n = Joint.normalized(1.5, 0.1)
    assert (float(n.omega), float(n.u_max), float(n.phi_max)) == (1.0, 1.0, 1.5)
    assert n.is_normalized and not j.is_normalized
    assert isinstance(n.params, JointParams)
    assert "stiffness=100" in repr(j) and "0.1000000" not in repr(j)


def test_joint_is_a_pytree_and_immutable():
    import jax

    j = joint()
    assert float(jax.jit(lambda x: x.sqrt_esl * x.u_max)(j)) == pytest.approx(float(j.sqrt_esl) * U)
    assert jax.tree_util.tree_map(lambda x: x, j) == j
    with pytest.raises(AttributeError):
        j.u_max = 3.0
    batch = Joint.normalized(np.array([0.5, 2.0]), 0.2)
    assert np.shape(batch.sqrt_esl) == (2,)
    with pytest.raises(ValueError, match="single joint"):
        batch.info()


@pytest.mark.parametrize(
    "kw,starts",
    [
        ({"stiffness": -1.0}, "stiffness"),
        ({"inertia": math.nan}, "inertia"),
        ({"phi_max": 0.0}, "phi_max"),
        ({"joint_damping": 1e4}, "joint_damping"),
        ({"damping": 0.2}, "give exactly one"),
    ],
)
def test_bad_parameters_name_themselves(kw, starts):
    with pytest.raises(ValueError) as err:
        joint(**kw)
    assert str(err.value).startswith(starts) and "\n" not in str(err.value)


# --- solutions against scipy on the physical model ---------------------------------------------
def replay(sol, n_check=40):
    """Integrate the physical ODE through the solution's arcs with DOP853; returns the end
    state, the largest |phi| seen and the qdot at every arc end."""
    j = sol.joint
    k, m, dj, u_max = (float(x) for x in (j.stiffness, j.inertia, j.joint_damping, j.u_max))
    x = np.zeros(2) if sol.problem == "reach" else np.array(sol.state, float)
    peak, ends = abs(x[1]), []
    for arc in sol.arcs:
        if arc.u == "boundary":

            def rhs(t, y):
                return [k * y[1] / m, 0.0]  # u = qdot: the deflection is held

        else:
            u = u_max if arc.u == "+max" else -u_max

            def rhs(t, y, u=u):
                return [(k * y[1] + dj * (u - y[0])) / m, u - y[0]]

        r = solve_ivp(
            rhs,
            (0.0, arc.duration),
            x,
            method="DOP853",
            rtol=1e-12,
            atol=1e-14,
            t_eval=np.linspace(0.0, arc.duration, n_check),
        )
        assert r.success
        peak = max(peak, float(np.abs(r.y[1]).max()))
        x = r.y[:, -1]
        ends.append(float(x[0]))
    return x, peak, ends


# the first case runs by default (one solver compile); the others are slow
CASES = [
    ("brake", joint(), (1.5, 0.02)),  # b2,2: bang-singular-bang
    pytest.param("reach", joint(), (1.5, 0.02), marks=pytest.mark.slow),  # r3,2
    pytest.param("brake", joint(joint_damping=0.0), (0.6, -0.03), marks=pytest.mark.slow),  # D = 0
    pytest.param(
        "reach", joint(phi_max=2.0), (2.0, 0.05), marks=pytest.mark.slow
    ),  # large sqrt(e_SL): r2, bang-bang
    pytest.param(
        "brake",
        joint(joint_damping=2.0 * 0.95 * math.sqrt(K * M)),
        (0.5, 0.01),
        marks=pytest.mark.slow,
    ),  # D = 0.95
    pytest.param(
        "brake", joint(phi_max=0.004), (0.1, 0.001), marks=pytest.mark.slow
    ),  # small sqrt(e_SL) = 0.028
]


@slow  # the exact solver (~1 min to trace and compile cold)
@pytest.mark.parametrize("problem,j,state", CASES)
def test_solution_replays_on_the_physical_ode(problem, j, state):
    sol = j.brake(state) if problem == "brake" else j.reach(state)
    assert sol.feasible and sol.reason is None
    end, peak, ends = replay(sol)
    target = np.zeros(2) if problem == "brake" else np.array(state)
    scale = np.array([float(j.u_max), float(j.phi_max)])
    np.testing.assert_allclose(end / scale, target / scale, atol=2e-6)
    assert peak <= float(j.phi_max) * (1 + 1e-7)
    assert sol.t_f == pytest.approx(sum(a.duration for a in sol.arcs), rel=1e-12)
    starts = np.cumsum([0.0] + [a.duration for a in sol.arcs[:-1]])
    np.testing.assert_allclose([a.start for a in sol.arcs], starts, rtol=1e-12, atol=1e-15)
    for arc, q_end in zip(sol.arcs, ends, strict=True):
        if arc.u == "boundary":  # u = qdot: the input follows the link velocity
            assert arc.u_end == pytest.approx(q_end, abs=1e-6 * float(j.u_max))
            assert abs(arc.u_start) <= float(j.u_max)  # the bound itself, not rounding past it
        else:
            assert arc.u_start == arc.u_end == (1 if arc.u == "+max" else -1) * float(j.u_max)
    rec = sol.to_record()
    assert rec["t_f"] == sol.t_f and [a["u"] for a in rec["arcs"]] == [a.u for a in sol.arcs]


@slow  # the exact solver (~1 min to trace and compile cold)
def test_minimum_time_against_the_lp():
    """t_f of the physical API against the exact-ZOH LP in normalized time (the LP's N dt is an
    upper bound larger by ~1-2 steps)."""
    j = joint()
    state = (1.5, 0.02)
    sol = j.brake(state)
    dt = 0.01
    v, p = (float(x) for x in j.to_normalized_state(*state))
    t_lp = lp.min_time_brake((v, p), float(j.sqrt_esl), float(j.damping), dt, 6.0)
    tau = sol.t_f * float(j.omega)
    assert tau <= t_lp + 1e-9 and t_lp - tau <= 3 * dt


@pytest.mark.slow  # (infeasible states run every later window of the solver: its own compile)
def test_infeasible_state_and_its_outputs():
    j = joint()
    sol = j.reach((15.0, 0.0))
    assert not sol.feasible and sol.t_f == math.inf and "outside" in sol.reason
    assert sol.to_record()["t_f"] is None
    ds = sol.to_xarray()
    assert ds.sizes["time"] == 0 and api_cf.problems(ds) == []
    sol.plot()
    with pytest.raises(ValueError, match="finite"):
        j.brake((math.nan, 0.0))


@slow  # the exact solver
def test_solution_to_xarray_is_the_trajectory():
    j = joint()
    sol = j.reach((1.5, 0.02))
    ds = sol.to_xarray()
    assert api_cf.problems(ds) == []
    assert float(ds.time[-1]) == pytest.approx(sol.t_f, rel=1e-12)
    assert (float(ds.qdot[-1]), float(ds.phi[-1])) == pytest.approx((1.5, 0.02), abs=1e-9)
    assert float(np.abs(ds.phi).max()) <= PHI * (1 + 1e-9)
    ds.qdot.plot()  # xarray's own plot works on every variable
    assert len(sol.plot().axes) == 2


# --- info: the boundaries in physical parameters -------------------------------------------
REFERENCE = {"r23": slow_labels.sqrt_esl_r23, "b12": slow_labels.sqrt_esl_b12}


def _with(j, param, value):
    p = j.physical_parameters() | {param: value}
    return Joint(**p)


@pytest.mark.parametrize("boundary", ["r23", "b12"])
def test_crossings_lie_on_the_scipy_boundaries(boundary):
    """At every crossing `info` names, the joint with that parameter value lies on the
    boundary computed by scipy alone; just inside the stated interval the property holds, just
    outside it does not (by the same scipy boundary)."""
    j = joint()
    info = j.info()
    checked = 0
    for param, c in info.crossings[boundary].items():
        for x in c.ends():
            at = _with(j, param, x)
            a, d = float(at.sqrt_esl), float(at.damping)
            assert a == pytest.approx(REFERENCE[boundary](d), rel=2e-6), (param, x)
            for factor in (1 - 1e-3, 1 + 1e-3):
                y = x * factor
                near = _with(j, param, y)
                holds = float(near.sqrt_esl) >= REFERENCE[boundary](float(near.damping))
                inside = any(lo <= y <= hi for lo, hi in c.intervals)
                assert holds == inside, (param, y)
            checked += 1
    assert checked >= 3
    # the joint's own side
    assert info.crossings[boundary]["phi_max"].holds_now == (
        float(j.sqrt_esl) >= REFERENCE[boundary](float(j.damping))
    )


def test_info_text_json_and_xarray():
    j = joint()
    info = j.info()
    text = info.text()
    assert "design region I" in text and "phi_max >= " in text and "0000000" not in text
    rec = info.to_dict()
    assert rec["region_name"] == "I" and rec["crossings"]["rsubb"]["holds"] is False
    phi_at = rec["crossings"]["rsubb"]["parameters"]["phi_max"]["holds_for"][0][0]
    assert float(j.sqrt_esl) * phi_at / PHI == pytest.approx(info.boundaries["rsubb"], rel=1e-12)
    ds = info.to_xarray()
    assert api_cf.problems(ds) == []
    for name in ds.data_vars:
        if ds[name].ndim:
            ds[name].plot()
    assert len(info.plot().axes) == 1
    assert "region I" in j.region.describe() and str(j.region) == "I"


def test_undamped_joint_never_has_r_subset_b_by_stiffness_or_inertia():
    j = joint(joint_damping=0.0)  # D = 0: rsubb = inf, and K, M keep D = 0
    c = j.info().crossings["rsubb"]
    for param in ("phi_max", "u_max", "stiffness", "inertia"):
        assert c[param].intervals == () and c[param].text().startswith("never")
    assert c["joint_damping"].intervals and c["joint_damping"].text().startswith("joint_damping >=")


@pytest.mark.slow
@pytest.mark.parametrize("d_j", [0.5, 2.0, 8.0])
def test_rsubb_crossings_against_scipy_containment(d_j):
    j = joint(joint_damping=d_j)
    for param, c in j.info().crossings["rsubb"].items():
        for x in c.ends():
            at = _with(j, param, x)
            ref = slow_labels.rsubb(float(at.damping))
            assert float(at.sqrt_esl) == pytest.approx(ref, rel=1e-4), (param, x)


# --- sets -----------------------------------------------------------------------------------
@pytest.mark.slow  # (the CLI tests write and check the same layout by default)
def test_sets_xarray_and_plot():
    j = joint()
    s = j.sets()
    ds = s.to_xarray()
    assert api_cf.problems(ds) == []
    assert float(ds.reachable_phi.max()) == pytest.approx(PHI, rel=1e-9)
    for name in ds.data_vars:
        ds[name].plot()
    assert len(s.plot().axes) == 1


def test_raster_extent_is_the_box_of_the_chosen_set_or_the_given_half_widths():
    """`extent=` of `Joint.sets`: a set's own box is its LP support along the axes (HiGHS,
    exact discretization) enlarged by 4 %; physical half-widths are normalized as in docs/theory.md
    (v = qdot / u_max, p = omega phi / u_max)."""
    from reachset.api import raster_half_width

    j = joint()
    a, d = float(j.sqrt_esl), float(j.damping)
    assert raster_half_width(j, "both") is None
    for which, support in (("reachable", lp.support_reachable), ("brakable", lp.support_brakable)):
        box = raster_half_width(j, which)
        ref = [support(a, d, axis, 40.0, 0.02) for axis in ((1.0, 0.0), (0.0, 1.0))]
        np.testing.assert_allclose(box / 1.04, ref, rtol=5e-3, err_msg=which)
    omega = math.sqrt(K / M)
    np.testing.assert_allclose(raster_half_width(j, (3.0, 0.05)), [3.0 / U, omega * 0.05 / U])
    for bad in ("all", (1.0,), (1.0, 0.0), (1.0, math.nan), (-1.0, 1.0), "1,2"):
        with pytest.raises(ValueError, match="extent"):
            raster_half_width(j, bad)


# --- property: any supported physical joint --------------------------------------------------
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@st.composite
def physical_joint(draw):
    """K_J, M, phi_max, u_max log-uniform and D uniform over [0, 0.99], kept in the supported
    range of sqrt(e_SL)."""
    logs = st.floats(-2.0, 2.0, allow_nan=False)
    k, m, u = (10.0 ** draw(logs) for _ in range(3))
    a = 10.0 ** draw(st.floats(-1.5, 1.5, allow_nan=False))
    d = draw(st.floats(0.0, 0.99, allow_nan=False))
    phi = a * u / math.sqrt(k / m)
    return Joint(
        stiffness=k, inertia=m, joint_damping=2 * d * math.sqrt(k * m), phi_max=phi, u_max=u
    )


@slow  # hypothesis over physical joints (~6 s)
@settings(max_examples=4)
@given(physical_joint())
def test_any_joint_states_its_r23_crossings_at_the_scipy_boundary(j):
    """phi_max and u_max move sqrt(e_SL) only, so their r23 crossing is where sqrt(e_SL) equals
    scipy's r23 at this D; the text and JSON hold no NaN and no long float reprs."""
    info = j.info()
    a, d = float(j.sqrt_esl), float(j.damping)
    ref = slow_labels.sqrt_esl_r23(d)
    phi = info.crossings["r23"]["phi_max"]
    u = info.crossings["r23"]["u_max"]
    lo, hi = SQRT_ESL_RANGE_
    if lo < ref < hi:
        assert phi.ends() == pytest.approx([float(j.phi_max) * ref / a], rel=1e-6)
        assert u.ends() == pytest.approx([float(j.u_max) * a / ref], rel=1e-6)
        if abs(a - ref) > 1e-6 * ref:  # (on the boundary itself either side is right)
            assert phi.holds_now == (a >= ref)
    text = info.text()
    assert "nan" not in text.lower() and "0000000" not in text and "np." not in text
    assert api_cf.problems(info.to_xarray()) == []


SQRT_ESL_RANGE_ = reachset.SQRT_ESL_RANGE
