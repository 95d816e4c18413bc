"""Figure scripts: each main() writes a non-empty PNG, render finds every figure module, and
figures/ only draws (no scipy, no home-made integration; the layout is in docs/cli.md).

Figures whose main takes more than ~10 s here are marked slow; run them with `-m slow`.
"""

import ast
import importlib
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

FIGURES = Path(__file__).resolve().parents[1] / "figures"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

FAST = ["fig02_r1", "fig04_r2"]
SLOW = ["fig07_b1", "fig09_sets", "fig_isochrones"]


def _check_png(path, name):
    path = Path(path)
    assert path.name == f"{name}.png"
    data = path.read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 10_000


def _run(name, out_dir, **kw):
    module = importlib.import_module(f"figures.{name}")
    path = module.main(out_dir=str(out_dir), **kw)
    _check_png(path, name)
    assert (Path(out_dir) / f"{name}.png").exists()


@pytest.mark.parametrize("name", FAST)
def test_fast_figure_writes_png(name, tmp_path):
    _run(name, tmp_path)


# slow: ~150 s of cold compile on a 2-core machine; the raster itself is checked in test_extremals
@pytest.mark.slow
def test_isochrones_small_raster_writes_png(tmp_path):
    """The isochrone script at a tiny raster (the full one is in the slow suite)."""
    _run("fig_isochrones", tmp_path, n_sequences=4096, n_cells=(32, 32))


@pytest.mark.slow
@pytest.mark.parametrize("name", SLOW)
def test_slow_figure_writes_png(name, tmp_path):
    _run(name, tmp_path)


@pytest.mark.slow
def test_render_renders_every_figure(tmp_path):
    from figures import render

    assert render.main(out_dir=tmp_path) == 0
    for name in render.figure_names():
        _check_png(tmp_path / f"{name}.png", name)


def test_render_discovers_figure_modules():
    from figures import render

    names = render.figure_names()
    assert set(FAST + SLOW) <= set(names)
    assert not {"common", "render", "__init__"} & set(names)


def test_render_reports_a_failing_figure(tmp_path, monkeypatch, capsys):
    """A broken module is reported and counted, and does not stop the others."""
    from figures import render

    def fake_render(name, out_dir):
        if name == "broken":
            raise RuntimeError("boom")

    monkeypatch.setattr(render, "render", fake_render)
    assert render.main(out_dir=tmp_path, names=["broken", "fine"]) == 1
    assert "FAILED  broken" in capsys.readouterr().out


def _sources():
    files = sorted(FIGURES.glob("*.py"))
    assert files
    return files


FORBIDDEN_MODULES = {"scipy", "diffrax", "torchdiffeq", "sympy"}
FORBIDDEN_CALLS = {
    "solve_ivp",
    "odeint",
    "ode",
    "RK45",
    "DOP853",
    "cumtrapz",
    "cumulative_trapezoid",
    "trapezoid",
    "trapz",
    "quad",
    "expm",
}


@pytest.mark.parametrize("path", _sources(), ids=lambda p: p.name)
def test_figures_only_draw(path):
    """No figure imports an integrator or calls one: trajectories come from reachset.flow."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots = {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            roots = {(node.module or "").split(".")[0]}
        else:
            roots = set()
        assert not roots & FORBIDDEN_MODULES, f"{path.name}:{node.lineno} imports {roots}"
        if isinstance(node, ast.Call):
            f = node.func
            called = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
            assert called not in FORBIDDEN_CALLS, f"{path.name}:{node.lineno} calls {called}"
