"""`reachset explore` in a real browser: Playwright driving Debian's Chromium, headless.

A `reachset explore` server runs in a subprocess; the page is loaded and driven like a user
would (keyboard on a slider, a mouse click in the phase plane, typing in a number field). The
references are the CLI's own outputs for the same joint and state: `reachset sets --no-raster`
for the drawn R and B boundaries, `reachset solve` for the clicked state's t_f.

Update latency (input event -> every plot redrawn and the next frame painted) is measured and
printed (and written as JSON to $REACHSET_EXPLORE_LATENCY when set); it is not asserted. With
REACHSET_EXPLORE_SCREENSHOT=figures/explore.png the click test (slow: run with -m slow) saves the
README's screenshot.

Skipped, with the reason, only when /usr/bin/chromium is missing outside CI (`.ci/run`
installs it).
"""

import json
import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from scipy.spatial import cKDTree

from sweeps.cli import main

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-quic",
    "--no-first-run",
    "--disable-component-update",
    "--disable-sync",
]
# In the slow suite (`pytest -m slow tests/test_explore_browser.py`): each start of the server
# compiles the solver and the view in a fresh process, minutes on a cold 2-core machine.
pytestmark = pytest.mark.slow

READY_TIMEOUT_S = 1200  # a cold start compiles the solver (the compile cache makes it seconds)
WAIT_MS = 180_000

if not Path(CHROMIUM).exists() and not os.environ.get("CI"):
    pytest.skip(
        f"{CHROMIUM} is missing (install it: apt-get install chromium; .ci/run does)",
        allow_module_level=True,
    )

if not os.environ.get("CI"):
    pytest.importorskip(
        "playwright.sync_api", reason="playwright is missing: pip install -e '.[test]'"
    )
import playwright.sync_api as playwright_api  # noqa: E402


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server():
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sweeps", "explore", "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + READY_TIMEOUT_S
    try:
        while True:
            assert proc.poll() is None, f"the server exited: {proc.stdout.read()}"
            try:
                with urllib.request.urlopen(url + "/api/health", timeout=5) as res:
                    if json.loads(res.read())["ready"]:
                        break
            except OSError:
                pass
            assert time.monotonic() < deadline, "the server did not get ready"
            time.sleep(1.0)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


@pytest.fixture
def page(server, browser):
    page = browser.new_page(viewport={"width": 1400, "height": 1100}, accept_downloads=True)
    errors = []
    page.on("pageerror", lambda err: errors.append(str(err)))
    page.goto(server + "/")
    page.wait_for_function(
        "window.explorer && window.explorer.views >= 1 && window.explorer.state.regions"
        " && window.explorer.drawTimes && 'regions' in window.explorer.drawTimes",
        timeout=WAIT_MS,
    )
    yield page
    page.close()
    assert not errors, f"errors in the page: {errors}"


def _settled(page, views_before: int):
    """Wait until a newer view is drawn and nothing is queued."""
    page.wait_for_function(
        f"window.explorer.views > {views_before} && !window.explorer.state.inFlight"
        " && !window.explorer.state.pending",
        timeout=WAIT_MS,
    )


def _trace(page, name: str) -> np.ndarray:
    xy = page.evaluate(
        "(name) => { const t = document.getElementById('phase').data.find((t) => t.name === name);"
        " return [t.x, t.y]; }",
        name,
    )
    return np.array(xy, float).T


def _field(page, name: str) -> str:
    return page.locator(f"#num-{name}").input_value()


def _distance_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance of each point to the closed polyline (its two segments at the nearest vertex)."""
    _, i = cKDTree(line[:-1]).query(points)
    n = len(line) - 1
    best = np.full(len(points), np.inf)
    for a, b in ((i - 1) % n, i), (i, (i + 1) % n):
        p, q = line[a], line[b]
        d = q - p
        t = np.clip(np.sum((points - p) * d, 1) / np.maximum(np.sum(d * d, 1), 1e-300), 0, 1)
        best = np.minimum(best, np.linalg.norm(points - (p + t[:, None] * d), axis=1))
    return best


def _reference_sets(tmp_path, cli_args: list[str]) -> xr.Dataset:
    out = tmp_path / "ref.nc"
    assert main(["sets", *cli_args, "--no-raster", "--out", str(out)]) == 0
    return xr.load_dataset(out)


def _polygon(ds: xr.Dataset, name: str) -> np.ndarray:
    """The (qdot, phi) vertices of a `reachset sets` polygon (docs/data.md: NAME_qdot, NAME_phi)."""
    return np.column_stack([ds[f"{name}_qdot"].values, ds[f"{name}_phi"].values])


def _cli_args(page, mode: str) -> list[str]:
    names = {
        "normalized": [("sqrt_esl", "--sqrt-esl"), ("damping", "--damping")],
        "physical": [
            ("stiffness", "--stiffness"),
            ("inertia", "--inertia"),
            ("joint_damping", "--joint-damping"),
            ("phi_max", "--phi-max"),
            ("u_max", "--u-max"),
        ],
    }[mode]
    args = []
    for name, option in names:
        args += [option, _field(page, name)]
    return args


@pytest.mark.parametrize("mode, slider", [("normalized", "sqrt_esl"), ("physical", "stiffness")])
def test_slider_move_draws_the_sets_of_reachset_sets(page, tmp_path, mode, slider):
    if mode == "physical":
        views = page.evaluate("window.explorer.views")
        page.locator("#mode-physical").check()
        _settled(page, views)
    views = page.evaluate("window.explorer.views")
    page.locator(f"#slider-{slider}").focus()
    for _ in range(3):
        page.keyboard.press("ArrowRight")  # real input events
    _settled(page, views)
    assert page.evaluate("window.explorer.params")[slider] == float(_field(page, slider))
    summary = page.evaluate("window.explorer.state.view.summary")
    marker = page.evaluate("window.explorer.marker")  # the joint marked on the region map
    assert marker["region"] == summary["region_name"]
    assert marker["x"] == pytest.approx(np.log10(summary["sqrt_esl"]))
    assert page.locator("#region-text").inner_text().startswith(f"Region {summary['region_name']}")
    ref = _reference_sets(tmp_path, _cli_args(page, mode))
    for trace, var in (("R boundary", "reachable"), ("B boundary", "brakable")):
        drawn = _trace(page, trace)
        exact = _polygon(ref, var)
        scale = np.abs(exact).max(0)  # per axis: qdot and phi have their own units
        # drawn vertices are exact boundary points: on the reference polygon (its chords are
        # within 3e-7 of the set); the reference's vertices lie within the drawn chords' error
        on_ref = _distance_to_polyline(drawn / scale, exact / scale)
        on_drawn = _distance_to_polyline(exact / scale, drawn / scale)
        assert on_ref.max() < 1e-6, (trace, on_ref.max())
        assert on_drawn.max() < 5e-5, (trace, on_drawn.max())


def _click_state(page, qdot: float, phi: float):
    x, y = page.evaluate(
        """([x, y]) => { const gd = document.getElementById('phase'), fl = gd._fullLayout;
           const box = gd.getBoundingClientRect();
           return [box.left + fl._size.l + fl.xaxis.c2p(x),
                   box.top + fl._size.t + fl.yaxis.c2p(y)]; }""",
        [qdot, phi],
    )
    before = page.evaluate("window.explorer.trajectories || 0")
    page.mouse.click(x, y)
    page.wait_for_function(f"(window.explorer.trajectories || 0) > {before}", timeout=WAIT_MS)
    return page.evaluate("window.explorer.trajectory")


@pytest.mark.parametrize("problem", ["brake", "reach"])
def test_clicked_state_has_the_t_f_of_reachset_solve(page, tmp_path, problem):
    page.locator("#problem").select_option(problem)
    summary = page.evaluate("window.explorer.state.view.summary")
    out = _click_state(page, 0.45 * summary["qdot_max"], 0.3 * summary["phi_max"])
    rec = out["record"]
    assert rec["feasible"], rec
    csv = tmp_path / "state.csv"
    csv.write_text(f"qdot,phi\n{rec['qdot']!r},{rec['phi']!r}\n")
    jsonl = tmp_path / "out.jsonl"
    cli = _cli_args(page, "normalized")
    assert (
        main(["solve", *cli, "--problem", problem, "--states", str(csv), "--out", str(jsonl)]) == 0
    )
    ref = json.loads(jsonl.read_text())
    assert rec["t_f"] == pytest.approx(ref["t_f"], rel=1e-12)
    assert [a["u"] for a in rec["arcs"]] == [a["u"] for a in ref["arcs"]]
    # the drawn path: from the state to rest (brake) or from rest to the state (reach)
    t, q, p = (np.array(out[k], float) for k in ("t", "qdot", "phi"))
    assert t[-1] == pytest.approx(ref["t_f"], rel=1e-9)
    end = (q[-1], p[-1]) if problem == "brake" else (q[-1] - rec["qdot"], p[-1] - rec["phi"])
    assert np.hypot(*end) < 1e-6
    title = page.evaluate("document.getElementById('time').layout.title.text")
    assert "t_f" in title
    shot = os.environ.get("REACHSET_EXPLORE_SCREENSHOT")
    if shot and problem == "brake":
        page.screenshot(path=shot, full_page=True)


def test_invalid_number_shows_an_inline_error_and_keeps_the_view(page):
    before = _trace(page, "R boundary")
    views = page.evaluate("window.explorer.views")
    field = page.locator("#num-damping")
    field.fill("2")
    field.press("Enter")
    error = page.locator("#err-damping")
    error.wait_for(state="visible", timeout=WAIT_MS)
    text = error.inner_text()
    assert "--damping" in text and "[0, 0.999]" in text and "2" in text
    assert "invalid" in field.get_attribute("class")
    page.wait_for_timeout(300)
    assert page.evaluate("window.explorer.views") == views
    np.testing.assert_array_equal(_trace(page, "R boundary"), before)
    # a valid value clears the error and redraws
    field.fill("0.2")
    field.press("Enter")
    _settled(page, views)
    assert error.inner_text() == ""


def test_exports_png_and_netcdf(page, tmp_path):
    with page.expect_download(timeout=WAIT_MS) as info:
        page.locator("#export-png").click()
    png = Path(info.value.path()).read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    with page.expect_download(timeout=WAIT_MS) as info:
        page.locator("#export-nc").click()
    path = tmp_path / "sets.nc"
    info.value.save_as(path)
    ref = _reference_sets(tmp_path, _cli_args(page, "normalized"))
    with xr.open_dataset(path) as got:
        np.testing.assert_array_equal(_polygon(got, "reachable"), _polygon(ref, "reachable"))
        assert got.attrs["command_line"].startswith("reachset sets --sqrt-esl")


def test_update_latency_is_measured(page):
    """Input event -> every plot redrawn and the next frame painted, per slider move (reported,
    not asserted), with its parts: the two requests, the server's compute and JSON encoding,
    each plot's redraw."""
    slider = page.locator("#slider-damping")
    slider.focus()
    page.evaluate("window.explorer.latencies = []")
    moves = 10
    for _ in range(moves):
        views = page.evaluate("window.explorer.views")
        page.keyboard.press("ArrowRight")
        _settled(page, views)
    lat = page.evaluate("window.explorer.latencies")
    assert len(lat) == moves
    keys = [k for k, x in lat[0].items() if isinstance(x, int | float)]
    medians = {k: float(np.median([m[k] for m in lat])) for k in keys}
    draw = {k: float(np.median([m["draw"][k] for m in lat])) for k in lat[0]["draw"]}
    # ms from the input event to each stage: requests sent, received, computed, answered (the
    # server's clock), parsed, plots drawn
    stages = {k for m in lat for k, x in m["marks"].items() if isinstance(x, int | float)}
    marks = {
        k: float(
            np.median([m["marks"][k] for m in lat if isinstance(m["marks"].get(k), int | float)])
        )
        for k in stages
    }
    report = {
        "moves": moves,
        "total_ms_median": medians["total_ms"],
        "total_ms_max": float(max(m["total_ms"] for m in lat)),
        "medians": medians,  # server_ms: view, iso_server_ms: isochrones (wall, server side)
        "draw_ms_median": draw,
        "marks_ms_median": dict(sorted(marks.items(), key=lambda kv: kv[1])),
        "load_average": os.getloadavg(),
        "moves_ms": lat,
    }
    print(
        "explore update latency:", json.dumps({k: v for k, v in report.items() if k != "moves_ms"})
    )
    if os.environ.get("REACHSET_EXPLORE_LATENCY"):
        Path(os.environ["REACHSET_EXPLORE_LATENCY"]).write_text(json.dumps(report, indent=1))
