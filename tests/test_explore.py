"""`reachset explore` without a browser: the values it draws against independent references, and
the server's refusals and bounds (starlette's TestClient).

References: `reachset info`'s `joint_summary` (eager library calls) for the info panel; the
closed-form areas of `reachset.areas` and matplotlib's point-in-polygon test for the overlap of
R and B; `reachset.manifolds.switching_manifold` for the clipped switching curves; the
`reachset sets --no-raster` file for the NetCDF export. The browser tests are
tests/test_explore_browser.py.
"""

import math
import threading
import time

import numpy as np
import pytest
import xarray as xr
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.path import Path
from starlette.testclient import TestClient

from reachset import Joint
from reachset.areas import brakable_area, reachable_area
from reachset.manifolds import switching_manifold
from reachset.sets import brakable_boundary, reachable_boundary
from sweeps.cli import main
from sweeps.cli.explore import make_backend, web_joint
from sweeps.cli.info import joint_summary
from sweeps.explore import app as app_module
from sweeps.explore import compute
from tests.tiers import slow, tiered

NORMAL = {"mode": "normalized", "sqrt_esl": "1.5", "damping": "0.1"}
PHYSICAL = {
    "mode": "physical",
    "stiffness": "1000",
    "inertia": "1",
    "joint_damping": "2",
    "phi_max": "0.1",
    "u_max": "2",
}


@pytest.fixture(scope="module")
def client():
    app = app_module.create_app(make_backend({}))
    with TestClient(app) as c:
        yield c


def _close_to_info(ours: dict, reference: dict) -> bool:
    """The page's summary equals `reachset info`'s on every key the page shows (info has more:
    the crossings and the region in words, which the page explains in its own panel)."""
    assert set(ours) <= set(reference), set(ours) - set(reference)
    return _close(ours, {k: reference[k] for k in ours})


def _close(a, b, rel=1e-9):
    if a is None or b is None:
        return a is b
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k], rel) for k in a)
    if isinstance(a, str | bool):
        return a == b
    return math.isclose(a, b, rel_tol=rel, abs_tol=1e-12)


EDGE_JOINTS = [(1.5, 0.1), (1e-3, 0.0), (1e3, 0.999), (0.5, 0.0), (3.0, 0.6), (0.05, 0.9)]


@pytest.mark.parametrize("a, d", tiered(EDGE_JOINTS, [(1e3, 0.999)]))
def test_summary_equals_reachset_info(a, d):
    """The info panel is `reachset info --json` for the joint (edges D = 0, D near 1, small
    and large sqrt(e_SL))."""
    joint = Joint.normalized(a, d)
    info = compute.jax.device_get(compute.view_arrays(a, d))["info"]
    assert _close_to_info(compute.summary(joint, info), joint_summary(joint))


@slow  # the physical summary (~9 s)
@settings(max_examples=4)
@given(
    st.floats(1e2, 1e4),
    st.floats(0.1, 10.0),
    st.floats(0.0, 5.0),
    st.floats(0.01, 0.3),
    st.floats(0.5, 3.0),
)
def test_summary_equals_reachset_info_physical(k, m, dj, phi, u):
    joint, _ = web_joint(
        {"mode": "physical", "stiffness": repr(k), "inertia": repr(m),
         "joint_damping": repr(dj), "phi_max": repr(phi), "u_max": repr(u)}
    )  # fmt: skip
    info = compute.jax.device_get(compute.view_arrays(float(joint.sqrt_esl), float(joint.damping)))
    assert _close_to_info(compute.summary(joint, info["info"]), joint_summary(joint))


@slow  # the overlap polygons (~8 s); the isochrone-level check stays
@pytest.mark.parametrize(
    "a, d", tiered([(1.5, 0.1), (0.3, 0.0), (20.0, 0.3), (1.0, 0.95)], [(1.0, 0.95)])
)
def test_overlap_areas_against_closed_forms_and_point_tests(a, d):
    """Areas from the two graphs equal the closed-form areas (reachset.areas); R and B (and the
    raster codes) agree with matplotlib's point-in-polygon test on the same polygons."""
    reach = np.asarray(reachable_boundary(a, d, compute.N_ARC))
    brake = np.asarray(brakable_boundary(a, d, compute.N_ARC))
    got = compute.overlap_areas(reach, brake)
    assert got["R"] == pytest.approx(float(reachable_area(a, d)), rel=2e-4)
    assert got["B"] == pytest.approx(float(brakable_area(a, d)), rel=2e-4)
    rng = np.random.default_rng(0)
    pts = np.concatenate([reach, brake])
    lo, hi = pts.min(0), pts.max(0)
    sample = lo + (hi - lo) * rng.random((200_000, 2))
    in_r = Path(reach).contains_points(sample)
    in_b = Path(brake).contains_points(sample)
    box = float(np.prod(hi - lo))
    both = box * np.mean(in_r & in_b)
    sigma = box * math.sqrt(np.mean(in_r & in_b) / sample.shape[0])
    assert abs(got["R_and_B"] - both) < 5 * sigma + 1e-3 * got["R"]
    # the drawn polygon of R and B: its inside is R and B by the point tests, its area too
    both_poly = compute.overlap_polygon(reach, brake)
    in_both = Path(both_poly).contains_points(sample)
    assert np.mean(in_both == (in_r & in_b)) > 0.999  # points within its chords may differ
    assert compute.polygon_area(both_poly) == pytest.approx(both, abs=5 * sigma + 1e-3 * got["R"])


@pytest.mark.parametrize("a, d", [(1000.0, 0.5), (1.0, 0.999), (5.0, 0.3)])
def test_overlap_lies_in_both_sets_in_case_r1(a, d):
    """R's polygon tops out an ulp above its right half's end; the width there was NaN and a
    NaN-ignoring min took B's: the drawn R and B spiked to B's edge (|v| 1833 against R's 1.7
    at sqrt(e_SL) = 1000) and its area exceeded R's (found by an audit). The reference: R's own
    polygon (shoelace area, point tests), since R lies in B at these joints."""
    reach = np.asarray(reachable_boundary(a, d, compute.N_ARC))
    brake = np.asarray(brakable_boundary(a, d, compute.N_ARC))
    both = compute.overlap_polygon(reach, brake)
    assert np.all(np.isfinite(both))
    assert np.abs(both[:, 0]).max() <= np.abs(reach[:, 0]).max() * (1 + 1e-9)
    near = Path(reach).contains_points(both[:, :2] * (1 - 1e-6))
    assert near.all()
    got = compute.overlap_areas(reach, brake)
    assert got["R_and_B"] <= got["R"] * (1 + 1e-6)
    if Path(brake).contains_points(reach[:-1] * (1 - 1e-9)).all():  # R inside B
        assert got["R_and_B"] == pytest.approx(compute.polygon_area(reach), rel=1e-4)


def test_a_click_may_lie_anywhere_in_b():
    """The click limit is 100 times the sets' extent, B's too (it was R's eps_max only, so a
    state inside B at sqrt(e_SL) = 1000 was refused)."""
    joint = Joint.normalized(1000.0, 0.5)
    brake = np.asarray(brakable_boundary(1000.0, 0.5, compute.N_ARC))
    q_lim, p_lim = compute.state_scale(joint)
    assert q_lim >= 100 * np.abs(brake[:, 0]).max() and p_lim >= 100 * 1000.0


def _on_grid_line(px, py, x, y, z):
    """The field's linear interpolation at a point on a grid line (numpy's interp along it)."""
    i, j = np.argmin(np.abs(x - px)), np.argmin(np.abs(y - py))
    if abs(x[i] - px) <= 1e-12 * np.ptp(x):  # on the column x[i]
        return np.interp(py, y, z[:, i])
    assert abs(y[j] - py) <= 1e-12 * np.ptp(y), (px, py)  # else on the row y[j]
    return np.interp(px, x, z[j, :])


@slow  # the isochrone raster's two programs (~16 s cold); the browser tests draw the lines
@pytest.mark.parametrize("a, d", [(1.5, 0.1), (0.3, 0.6)])
def test_isochrone_lines_lie_on_their_levels(a, d):
    """Every vertex of the drawn isochrones (contourpy) has its level as the field's linear
    interpolation along the grid line it lies on (numpy), and every level of the field is drawn."""
    joint = Joint.normalized(a, d)
    iso = compute.isochrones(joint, compute.normalized_raster(a, d))
    x, y = np.array(iso["x"]), np.array(iso["y"])
    for which in ("reach", "brake"):
        z = np.array(iso[which], float)  # [row = y][column = x], NaN outside
        lines = compute.isochrone_lines(x, y, z)
        levels = lines["levels"]
        assert 5 <= len(levels) <= compute.ISOCHRONE_LEVELS
        assert 0 < levels[0] and levels[-1] < np.nanmax(z)
        pts = np.column_stack([lines["x"], lines["y"]])
        gaps = np.isnan(pts[:, 0])
        # pieces in level order, NaN after each: the level of each vertex
        piece_level = []
        for level in levels:
            one = compute.isochrone_lines(x, y, z, levels=[level])
            piece_level += [level] * len(one["x"])
        assert len(piece_level) == len(pts)
        got = [_on_grid_line(px, py, x, y, z) for px, py in pts[~gaps]]
        np.testing.assert_allclose(got, np.array(piece_level)[~gaps], rtol=1e-9)
        assert {lv for lv, g in zip(piece_level, gaps, strict=True) if not g} == set(levels)


@pytest.mark.parametrize("a, d", tiered([(1.5, 0.1), (0.4, 0.0)], [(0.4, 0.0)]))
def test_switching_curves_equal_the_library_manifolds(a, d):
    out = compute.jax.device_get(compute.view_arrays(a, d))
    for kind, poly in (("reach", out["reach"]), ("brake", out["brake"])):
        ours = compute.clipped_curves(out["curves"][kind], poly, a)
        ref = switching_manifold(
            a, d, kind, n_curves=compute.MANIFOLD_CURVES, n=compute.MANIFOLD_POINTS
        )
        ref = ref[:, : ours.shape[1]]
        both = np.isfinite(ours[..., 0]) & np.isfinite(ref[..., 0])
        np.testing.assert_allclose(ours[both], ref[both], rtol=0, atol=1e-12)
        # the clip masks differ at most on points within a polygon chord of the boundary
        assert np.mean(np.isfinite(ours[..., 0]) != np.isfinite(ref[..., 0])) < 0.01


@slow  # 25 s cold (the isochrone raster compile); the physical summary stays default (above)
def test_view_is_physical(client):
    """The physical joint's view is the normalized one scaled: qdot = u_max v,
    phi = u_max p / omega, t = tau / omega."""
    phys = client.get("/api/view", params=PHYSICAL).json()
    s = phys["summary"]
    norm = client.get(
        "/api/view",
        params={
            "mode": "normalized",
            "sqrt_esl": repr(s["sqrt_esl"]),
            "damping": repr(s["damping"]),
        },
    ).json()
    u, w = s["u_max"], s["omega"]
    np.testing.assert_allclose(np.array(phys["reach"]["x"]), u * np.array(norm["reach"]["x"]))
    np.testing.assert_allclose(np.array(phys["brake"]["y"]), u / w * np.array(norm["brake"]["y"]))
    params = {"mode": "normalized", "sqrt_esl": repr(s["sqrt_esl"]), "damping": repr(s["damping"])}
    iso_p = client.get("/api/isochrones", params=PHYSICAL).json()["isochrones"]
    iso_n = client.get("/api/isochrones", params=params).json()["isochrones"]
    tp, tn = (np.array(iso["reach"], float) for iso in (iso_p, iso_n))
    np.testing.assert_allclose(tp, tn / w, rtol=1e-5)  # (both sent to 6 significant digits)
    np.testing.assert_allclose(np.array(iso_p["x"]), u * np.array(iso_n["x"]))
    assert phys["params"]["cli"].startswith("--stiffness 1000.0 --inertia 1.0 --joint-damping")


@pytest.mark.parametrize(
    "params, field, words",
    [
        (NORMAL | {"damping": "2"}, "damping", ["--damping", "[0, 0.999]", "got 2"]),
        (NORMAL | {"damping": "nan"}, "damping", ["--damping", "finite"]),
        (NORMAL | {"sqrt_esl": "0"}, "sqrt_esl", ["--sqrt-esl", "[0.001, 1000]"]),
        (NORMAL | {"sqrt_esl": "abc"}, "sqrt_esl", ["--sqrt-esl", "number"]),
        (NORMAL | {"mode": "x"}, "mode", ["mode"]),
        (NORMAL | {"evil": "1"}, "evil", ["unknown parameter"]),
        ({"mode": "normalized", "damping": "0.1"}, "sqrt_esl", ["--sqrt-esl", "missing"]),
        (PHYSICAL | {"stiffness": "-1"}, "stiffness", ["--stiffness", "(0, inf)"]),
        (PHYSICAL | {"u_max": "inf"}, "u_max", ["--u-max"]),
        (PHYSICAL | {"joint_damping": "1e6"}, "joint_damping", ["--joint-damping", "[0, 0.999]"]),
        (PHYSICAL | {"phi_max": "1e-9"}, "phi_max", ["--phi-max", "sqrt_esl", "[0.001, 1000]"]),
        (PHYSICAL | {"damping": "0.1"}, "joint_damping", ["exactly one"]),
        # a field of the other form is refused, not ignored (as the CLI refuses the mix)
        (NORMAL | {"stiffness": "abc"}, "stiffness", ["--stiffness", "not a parameter of the"]),
        (PHYSICAL | {"sqrt_esl": "nan"}, "sqrt_esl", ["--sqrt-esl", "physical form"]),
    ],
)
def test_bad_parameters_are_refused_with_the_range(client, params, field, words):
    res = client.get("/api/view", params=params)
    assert res.status_code == 400
    body = res.json()
    assert body["field"] == field
    assert "\n" not in body["error"]
    for word in words:
        assert word in body["error"]


def test_bad_state_and_problem_are_refused(client):
    for extra, field in [
        ({"problem": "reach", "qdot": "1e300", "phi": "0"}, "qdot"),
        ({"problem": "brake", "qdot": "0", "phi": "-inf"}, "phi"),
        ({"problem": "fly", "qdot": "0", "phi": "0"}, "problem"),
        ({"problem": "brake", "phi": "0"}, "qdot"),
    ]:
        res = client.get("/api/trajectory", params=NORMAL | extra)
        assert res.status_code == 400, extra
        assert res.json()["field"] == field


def test_repeated_empty_and_unknown_names_are_refused_on_every_route(client):
    """A second value was silently the one taken, and /api/config and /api/health took any
    parameter (found by an audit)."""
    res = client.get("/api/view?mode=normalized&sqrt_esl=1.5&damping=0.1&damping=0.2")
    assert res.status_code == 400 and res.json()["field"] == "damping"
    assert "more than once" in res.json()["error"]
    res = client.get("/api/view?&&&=&")
    assert res.status_code == 400 and "''" in res.json()["error"]
    for route in ("/api/config", "/api/health"):
        res = client.get(route, params={"evil": "1"})
        assert res.status_code == 400 and res.json()["field"] == "evil", route
        assert client.get(route).status_code == 200


def test_big_requests_are_bounded(client):
    res = client.get("/api/view", params=NORMAL | {"damping": "0." + "1" * 3000})
    assert res.status_code == 400 and "query string longer" in res.json()["error"]
    assert client.post("/api/view", params=NORMAL).status_code == 405
    assert client.get("/api/nothing").status_code == 404
    assert client.get("/static/../app.py").status_code == 404


@pytest.mark.slow  # two eager phase_sets; the browser test checks the export by default
def test_export_is_the_netcdf_of_reachset_sets(client, tmp_path):
    res = client.get("/api/sets.nc", params=NORMAL)
    assert res.status_code == 200
    got_path = tmp_path / "got.nc"
    got_path.write_bytes(res.content)
    ref_path = tmp_path / "ref.nc"
    assert (
        main(
            ["sets", "--sqrt-esl", "1.5", "--damping", "0.1", "--no-raster", "--out", str(ref_path)]
        )
        == 0
    )
    with xr.open_dataset(got_path) as got, xr.open_dataset(ref_path) as ref:
        xr.testing.assert_identical(got.drop_attrs(), ref.drop_attrs())
        assert got.attrs["parameters"] == ref.attrs["parameters"]
        assert got.attrs["command_line"] == (
            "reachset sets --sqrt-esl 1.5 --damping 0.1 --no-raster --out sets.nc"
        )


# --- the compute bounds, with a fake backend (no JAX work) ----------------------------------


def _fake_backend(delay: float):
    def joint(query):
        return Joint.normalized(1.5, 0.1), {"cli": ""}

    def solve(joint, problem, qdot, phi):
        time.sleep(delay)
        return {"qdot": qdot, "phi": phi, "feasible": False, "t_f": None, "reason": "fake"}

    return app_module.Backend(joint=joint, solve=solve, write_sets=None, ranges={}, initial={})


def test_a_slow_request_times_out_and_does_not_block_the_server(monkeypatch):
    monkeypatch.setitem(app_module.TIMEOUT_S, "trajectory", 0.5)
    monkeypatch.setattr(app_module, "BUSY_WAIT_S", 0.3)
    app = app_module.create_app(_fake_backend(delay=3.0))
    query = NORMAL | {"problem": "brake", "qdot": "0.1", "phi": "0"}
    with TestClient(app) as c:
        results = {}

        def slow(k):
            results[k] = c.get("/api/trajectory", params=query)

        # every compute slot held by a slow solve
        threads = [threading.Thread(target=slow, args=(k,)) for k in range(app_module.MAX_RUNNING)]
        t0 = time.perf_counter()
        for thread in threads:
            thread.start()
        time.sleep(0.1)
        assert c.get("/api/health").status_code == 200  # served while the solves run
        busy = c.get("/api/trajectory", params=query)  # no free slot: refused, not hung
        for thread in threads:
            thread.join()
        assert time.perf_counter() - t0 < 2.5
        for res in results.values():
            assert res.status_code == 503 and "timed out" in res.json()["error"]
        assert busy.status_code == 503 and "busy" in busy.json()["error"]


def test_the_command_refuses_bad_options_before_starting(capsys):
    assert main(["explore", "--host", "0.0.0.0"]) == 2
    assert "--host" in capsys.readouterr().err
    assert main(["explore", "--port", "80"]) == 2
    assert main(["explore", "--damping", "1.5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 2 and "--damping" in err


def test_the_page_starts_with_the_command_line_joint():
    kw = dict.fromkeys(("stiffness", "inertia", "damping", "joint_damping", "phi_max", "u_max"))
    kw |= {"sqrt_esl": None, "stiffness": 1e4, "inertia": 2.0, "damping": 0.05}
    kw |= {"phi_max": 0.02, "u_max": 2.0}
    with TestClient(app_module.create_app(make_backend(kw))) as c:
        cfg = c.get("/api/config").json()
    assert cfg["initial"]["mode"] == "physical"
    dj = cfg["initial"]["physical"]["joint_damping"]
    assert dj == pytest.approx(2 * 0.05 * math.sqrt(1e4 * 2.0))  # D = D_J / (2 sqrt(K M))
    assert cfg["ranges"]["sqrt_esl"]["lo"] == 1e-3 and cfg["ranges"]["damping"]["hi"] == 0.999
    kw = dict.fromkeys(kw) | {"sqrt_esl": 3.0, "damping": 0.2}
    with TestClient(app_module.create_app(make_backend(kw))) as c:
        cfg = c.get("/api/config").json()
    assert cfg["initial"]["mode"] == "normalized"
    assert cfg["initial"]["normalized"] == {"sqrt_esl": 3.0, "damping": 0.2}
