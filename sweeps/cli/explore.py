"""`reachset explore`: the interactive explorer in the browser (docs/explore.md).

This module is the explorer's tie to the command line: the page's parameters are checked by
the CLI's own option types and `joint_from_options` (same ranges, same messages), a clicked
state is solved by `reachset solve`'s `solve_states`, the info panel is checked against
`reachset info`'s `joint_summary` (tests) and the NetCDF export is `reachset sets --no-raster`.
The app itself is `sweeps.explore.app`.
"""

from __future__ import annotations

import math
import os
import shlex
import threading
from pathlib import Path

import click

from sweeps.cli.options import (
    DAMPING_RATIO,
    DEFAULT_NORMALIZED,
    NONNEGATIVE,
    POSITIVE,
    SQRT_ESL,
    joint_from_options,
    joint_options,
    joint_params,
)
from sweeps.cli.validate import BoundedInt

LOOPBACK = ("127.0.0.1", "localhost", "::1")
DEFAULT_PORT = 8050

# API name -> (CLI option, click type, slider: (lo, hi, log scale), unit)
FIELDS = {
    "stiffness": ("--stiffness", POSITIVE, (1.0, 1e5, True), "Nm/rad"),
    "inertia": ("--inertia", POSITIVE, (1e-2, 1e2, True), "kg m^2"),
    "joint_damping": ("--joint-damping", NONNEGATIVE, (0.0, 50.0, False), "Nms/rad"),
    "damping": ("--damping", DAMPING_RATIO, (0.0, DAMPING_RATIO.hi, False), ""),
    "phi_max": ("--phi-max", POSITIVE, (1e-3, 1.0, True), "rad"),
    "u_max": ("--u-max", POSITIVE, (0.1, 10.0, True), "rad/s"),
    "sqrt_esl": ("--sqrt-esl", SQRT_ESL, (SQRT_ESL.lo, SQRT_ESL.hi, True), ""),
}
PHYSICAL = ("stiffness", "inertia", "joint_damping", "phi_max", "u_max")
NORMALIZED = ("sqrt_esl", "damping")
# the physical panel's starting joint when the command line gives a normalized one
EXAMPLE_PHYSICAL = {
    "stiffness": 1000.0,
    "inertia": 1.0,
    "joint_damping": 2.0,
    "phi_max": 0.1,
    "u_max": 2.0,
}


def _field_of(message: str) -> str | None:
    """The API field a CLI message starts with ('--phi-max, --u-max: ...' -> 'phi_max')."""
    for name, (option, *_rest) in FIELDS.items():
        if message.startswith(option):
            return name
    return None


def web_joint(query) -> tuple:
    """Page parameters -> (Joint, their CLI spelling): every value through the CLI's option
    type, then `joint_from_options`; errors are ParamError naming the field."""
    from sweeps.explore.app import ParamError

    mode = query.get("mode", "normalized")
    if mode not in ("normalized", "physical"):
        raise ParamError("mode", f"mode: must be normalized or physical, got {str(mode)[:20]!r}")
    if mode == "normalized":
        needed = NORMALIZED
    else:
        dampings = [k for k in ("joint_damping", "damping") if k in query]
        if len(dampings) != 1:
            raise ParamError("joint_damping", "physical form needs exactly one of D_J or D")
        needed = ("stiffness", "inertia", dampings[0], "phi_max", "u_max")
    for name in FIELDS:  # as the CLI refuses --sqrt-esl with --stiffness: never ignored
        if name in query and name not in needed:
            raise ParamError(
                name,
                f"{FIELDS[name][0]}: not a parameter of the {mode} form "
                f"(it takes {', '.join(FIELDS[n][0] for n in needed)})",
            )
    values = {}
    for name in needed:
        option, kind, _slider, _unit = FIELDS[name]
        if name not in query:
            raise ParamError(name, f"{option}: missing")
        try:
            values[name] = kind.convert(query[name], None, None)
        except click.BadParameter as err:
            raise ParamError(name, f"{option}: {err.message}") from None
    kw = dict.fromkeys(
        ("stiffness", "inertia", "damping", "joint_damping", "phi_max", "u_max", "sqrt_esl")
    )
    try:
        joint = joint_from_options(**(kw | values))
    except click.UsageError as err:
        msg = " ".join(err.format_message().split())
        raise ParamError(_field_of(msg) or needed[0], msg) from None
    cli = []
    for name, value in values.items():
        cli += [FIELDS[name][0], repr(float(value))]
    return joint, {"mode": mode, **values, "cli": shlex.join(cli)}


def solve_state(joint, problem: str, qdot: float, phi: float) -> dict:
    """The `reachset solve` record of one state."""
    import numpy as np

    from sweeps.cli.solve import solve_states

    return solve_states(joint, problem, np.array([[qdot, phi]], np.float64))[0]


def write_sets(joint, path: Path, cli: str = "") -> None:
    """The NetCDF file `reachset sets [joint] --no-raster` writes, with its provenance."""
    from reachset.api import sets as compute_sets
    from sweeps.engine.output import write_netcdf

    result = compute_sets(joint)
    params = joint_params(joint) | result.settings
    line = f"reachset sets {cli} --no-raster --out {shlex.quote(Path(path).name)}"
    write_netcdf(result.to_xarray(), path, params, command_line=" ".join(line.split()))


def warm_solver() -> None:
    """Compile what a click runs: the first window and (a state outside B needs every window)
    the later ones, for both problems."""
    import numpy as np

    from reachset import Joint
    from sweeps.cli.solve import solve_states

    joint = Joint.normalized(1.5, 0.1)
    for problem in ("brake", "reach"):
        solve_states(joint, problem, np.array([[0.1, 0.0], [1e3, 0.0]]))


def ranges() -> dict:
    return {
        name: {"option": opt, "lo": lo, "hi": hi, "log": log, "unit": unit}
        for name, (opt, _kind, (lo, hi, log), unit) in FIELDS.items()
    }


def initial_params(joint_kw: dict) -> dict:
    """The page's starting parameters: the command line's joint, the other panel an example."""
    physical = {k: joint_kw.get(k) for k in ("stiffness", "inertia", "phi_max", "u_max")}
    normalized = {
        "sqrt_esl": joint_kw.get("sqrt_esl") or DEFAULT_NORMALIZED["sqrt_esl"],
        "damping": DEFAULT_NORMALIZED["damping"],
    }
    if all(v is not None for v in physical.values()):
        dj = joint_kw.get("joint_damping")
        if dj is None:  # given as the ratio D: the panel's slider is D_J
            dj = 2.0 * joint_kw["damping"] * math.sqrt(physical["stiffness"] * physical["inertia"])
        return {
            "mode": "physical",
            "physical": physical | {"joint_damping": dj},
            "normalized": normalized,
        }
    if joint_kw.get("damping") is not None:
        normalized["damping"] = joint_kw["damping"]
    return {"mode": "normalized", "physical": dict(EXAMPLE_PHYSICAL), "normalized": normalized}


def make_backend(joint_kw: dict | None = None):
    from sweeps.explore.app import Backend

    return Backend(
        joint=web_joint,
        solve=solve_state,
        write_sets=lambda joint, params, path: write_sets(joint, path, params["cli"]),
        ranges=ranges(),
        initial=initial_params(joint_kw or {}),
        warm=warm_solver,
    )


def use_compile_cache() -> None:
    """JAX's persistent compilation cache, so that a second start skips the compiles.
    (sweeps.engine.xla_env does not offer one yet; JAX_COMPILATION_CACHE_DIR wins if set.)"""
    import jax

    default = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "reachset" / "jax"
    path = os.environ.get("JAX_COMPILATION_CACHE_DIR") or str(default)
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # no cache: only slower starts
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def check_host(host: str) -> str:
    if host not in LOOPBACK:
        raise click.BadParameter(
            f"must be a loopback address ({', '.join(LOOPBACK)}); the explorer is for this "
            f"machine only (reach it from elsewhere through an SSH tunnel), got {host!r}",
            param_hint="--host",
        )
    return host


@click.command("explore")
@joint_options
@click.option(
    "--port",
    type=BoundedInt(1024, 65535),
    default=DEFAULT_PORT,
    show_default=True,
    help="TCP port on 127.0.0.1.",
)
@click.option(
    "--host",
    default="127.0.0.1",
    show_default=True,
    callback=lambda ctx, param, value: check_host(value),
    help=f"Loopback address to bind ({', '.join(LOOPBACK)}).",
)
@click.option("--open", "open_browser", is_flag=True, help="Open the page in a web browser.")
def explore(port, host, open_browser, **joint_kw):
    """Interactive explorer in the browser: sliders, live sets, click a state to solve it."""
    joint_from_options(**joint_kw)  # a bad joint exits 2 before anything starts
    import socket

    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        try:
            s.bind((host, port))
        except OSError as err:
            raise click.BadParameter(
                f"cannot listen on {host}:{port}: {err.strerror}", param_hint="--port"
            ) from None
    use_compile_cache()
    import uvicorn

    from sweeps.explore.app import create_app

    app = create_app(make_backend(joint_kw))
    threading.Thread(target=app.state.warm_up, name="warm-up", daemon=True).start()
    url = f"http://{'[::1]' if host == '::1' else host}:{port}/"
    click.echo(f"reachset explore: {url} (compiling in the background; Ctrl-C stops)")
    if open_browser:
        import webbrowser

        threading.Timer(1.0, webbrowser.open, (url,)).start()
    uvicorn.run(
        app,
        host=host,
        port=port,
        log_level="warning",
        limit_concurrency=64,  # more open connections get 503 (bounded memory)
        timeout_keep_alive=5,
        h11_max_incomplete_event_size=16 * 1024,  # bounds a request's headers
    )
