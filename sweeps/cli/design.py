"""`reachset design`: the joint for a wanted behaviour (docs/cli.md, "design"; docs/design.md).

    reachset design [fixed joint options] --free NAME=MIN:MAX [--free ...]
                    (--maximize | --minimize) OBJECTIVE [--require CONSTRAINT ...]
                    [--state QDOT,PHI] [--starts N] [--json] [--out F.nc] [--plot F.png]
    reachset design CONFIG.toml        # the same problem as a [design] table

Every problem is checked before anything is computed; a bad one is one line and exit 2.
"""

import math
import tomllib
from pathlib import Path

import click

from reachset.design import NAMES, Admissibility, Problem, solve
from sweeps.cli.options import joint_options
from sweeps.cli.validate import BoundedInt, netcdf_path, number, plot_path, strict_json
from sweeps.engine.config import ConfigError, StrictModel, validate
from sweeps.engine.numbers import user_float
from sweeps.engine.output import save_figure, write_netcdf


class DesignTable(StrictModel):
    """The [design] table of a config: the same fields as the command line."""

    fixed: dict[str, float] = {}
    free: dict[str, list[float]]
    maximize: str | None = None
    minimize: str | None = None
    require: list[str] = []
    state: list[float] | None = None
    starts: int = 8


class DesignConfig(StrictModel):
    design: DesignTable


def _parse_free(values) -> dict:
    free = {}
    for text in values:
        name, eq, rng = text.partition("=")
        lo, colon, hi = rng.partition(":")
        name = name.strip()
        if not eq or not colon:
            raise click.UsageError(f"--free: expected NAME=MIN:MAX, got {text!r}")
        if name not in NAMES:
            raise click.UsageError(f"--free: unknown name {name!r}; one of {', '.join(NAMES)}")
        try:
            lo_f, hi_f = float(lo), float(hi)
        except ValueError:
            raise click.UsageError(
                f"--free {name}: MIN and MAX must be numbers, got {rng!r}"
            ) from None
        if not (math.isfinite(lo_f) and math.isfinite(hi_f)) or not lo_f < hi_f:
            raise click.UsageError(
                f"--free {name}: empty or inverted range {rng!r}; need finite MIN < MAX"
            )
        if name in free:
            raise click.UsageError(f"--free: {name} given twice")
        free[name] = (lo_f, hi_f)
    return free


def _parse_state(text):
    if text is None:
        return None
    parts = text.split(",")
    try:
        state = tuple(user_float(x) for x in parts)
    except ValueError:
        state = ()
    if len(state) != 2 or not all(math.isfinite(x) for x in state):
        raise click.UsageError(f"--state: expected QDOT,PHI (two finite numbers), got {text!r}")
    return state


def _from_config(path: Path) -> dict:
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise click.UsageError(f"{path}: not valid TOML: {err}") from None
    except UnicodeDecodeError:
        raise click.UsageError(f"{path}: not a UTF-8 text file") from None
    try:
        cfg = validate(DesignConfig, data, "")
    except ConfigError as err:
        raise click.UsageError(f"{path}: {err}") from None
    t = cfg.design
    if (t.maximize is None) == (t.minimize is None):
        raise click.UsageError(f"{path}: design: give exactly one of maximize or minimize")
    free = {}
    for name, rng in t.free.items():
        if len(rng) != 2:
            raise click.UsageError(f"{path}: design.free.{name}: expected [MIN, MAX]")
        free[name] = tuple(rng)
    return {
        "fixed": dict(t.fixed),
        "free": free,
        "objective": t.maximize or t.minimize,
        "sense": "maximize" if t.maximize else "minimize",
        "require": list(t.require),
        "state": None if t.state is None else tuple(t.state),
        "starts": t.starts,
    }


def _text(design) -> str:
    d = design.to_dict()
    if not d["feasible"]:
        return f"infeasible: {d['reason']}"
    opt = d["optimum"]
    lines = [
        f"{design.objective['sense']} {d['objective']['name']}: {number(d['objective']['value'])}",
        "optimum: " + ", ".join(f"{k} = {number(v)}" for k, v in opt.items()),
        f"normalized: sqrt_esl = {number(d['normalized']['sqrt_esl'])}, "
        f"D = {number(d['normalized']['D'])}",
        f"region {d['region']} ({d['cases']['reach']}, {d['cases']['brake']}, R subset of B: "
        f"{'yes' if d['cases']['r_subset_b'] else 'no'})",
        "active: " + ("; ".join(d["active"]) or "none"),
        f"{d['evaluations']} evaluations in {d['seconds']:.2f} s",
    ]
    return "\n".join(lines)


@click.command("design")
@click.argument("config", required=False, type=click.Path(dir_okay=False, path_type=Path))
@joint_options
@click.option(
    "--free",
    "free",
    multiple=True,
    metavar="NAME=MIN:MAX",
    help=f"A free parameter and its bounds; NAME one of {', '.join(NAMES)}.",
)
@click.option("--maximize", metavar="OBJECTIVE", help="Objective to maximize.")
@click.option("--minimize", metavar="OBJECTIVE", help="Objective to minimize.")
@click.option(
    "--require",
    multiple=True,
    metavar="CONSTRAINT",
    help="r_subset_b, brake_case=b1|b2, reach_case=r1|r2|r3, region=I,II,..., "
    "or QUANTITY>=X / QUANTITY<=X.",
)
@click.option("--state", metavar="QDOT,PHI", help="State [rad/s],[rad] of brake_time/reach_time.")
@click.option(
    "--starts",
    type=BoundedInt(1, 256),
    default=8,
    show_default=True,
    help="SLSQP starts per branch (from the best screened designs).",
)
@click.option("--json", "as_json", is_flag=True, help="Print the result as one JSON object.")
@click.option("--out", type=netcdf_path(), metavar="FILE.nc", help="NetCDF file of the optimum.")
@click.option(
    "--plot",
    "plot_file",
    type=plot_path(),
    metavar="FILE.png",
    help="The optimum on the objective landscape.",
)
def design(
    config, free, maximize, minimize, require, state, starts, as_json, out, plot_file, **joint_kw
):
    """Find the joint parameters that optimize an objective under constraints."""
    if joint_kw.get("damping") is not None or joint_kw.get("sqrt_esl") is not None:
        raise click.UsageError(
            "--damping, --sqrt-esl: design works in physical parameters; fix --joint-damping "
            "(or free it) instead"
        )
    fixed = {k.replace("_", "-"): v for k, v in joint_kw.items() if v is not None}
    if config is not None:
        if free or maximize or minimize or require or state or fixed:
            raise click.UsageError("CONFIG.toml: give the problem either as a file or as options")
        if not config.is_file():
            raise click.UsageError(f"{config}: no such file")
        spec = _from_config(config)
    else:
        if (maximize is None) == (minimize is None):
            raise click.UsageError("give exactly one of --maximize or --minimize")
        spec = {
            "fixed": fixed,
            "free": _parse_free(free),
            "objective": maximize or minimize,
            "sense": "maximize" if maximize else "minimize",
            "require": list(require),
            "state": _parse_state(state),
            "starts": starts,
        }
    try:
        problem = Problem.make(**spec)
        result = solve(problem)
    except Admissibility as err:
        raise click.UsageError(str(err)) from None
    except ValueError as err:
        msg = str(err)
        name = msg.split(":")[0]
        option = name.split(" ")[0]  # "free stiffness: ..." names --free
        prefix = "--" if option in NAMES or option in ("state", "require", "free", "starts") else ""
        raise click.UsageError(prefix + msg) from None
    if out:
        write_netcdf(result.to_xarray(), out, problem.to_dict())
    if plot_file:
        import matplotlib.pyplot as plt

        fig = result.plot()
        save_figure(fig, plot_file, dpi=120)
        plt.close(fig)
    click.echo(strict_json(result.to_dict(), indent=2) if as_json else _text(result))
