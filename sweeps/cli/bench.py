"""`reachset bench`: every capability against its baseline, in one run, as a Markdown table."""

import math
import platform

import click
import jax

from sweeps.cli.validate import OutputPath, strict_json


def _discover() -> tuple[str, ...]:
    """Every `sweeps/benchmarks/<name>_bench.py` is a benchmark: adding one is adding its file."""
    import pkgutil

    import sweeps.benchmarks as package

    modules = (m.name for m in pkgutil.iter_modules(package.__path__))
    found = {m.removesuffix("_bench") for m in modules if m.endswith("_bench")}
    first = ("flow", "sets", "map", "braking", "nbody", "sweep", "study")  # the README's order
    return tuple(n for n in first if n in found) + tuple(sorted(found - set(first)))


BENCHES = _discover()


def _load(name):
    from importlib import import_module

    return import_module(f"sweeps.benchmarks.{name}_bench")


def _fmt(x, unit="s"):
    if x is None:
        return "-"
    if isinstance(x, float) and math.isnan(x):
        return "n/a"
    return f"{x:.3g} {unit}".strip()


def table(rows) -> str:
    lines = [
        "| capability | method | items | compile | run (median) | items/s | ratio | note |",
        "|---|---|---:|---:|---:|---:|---:|---|",
    ]
    base = {}
    for r in rows:
        base.setdefault(r.capability, r.run_s)
        ratio = r.run_s / base[r.capability] if base[r.capability] else float("nan")
        lines.append(
            f"| {r.capability} | {r.method} | {r.items:,} | {_fmt(r.compile_s)} | "
            f"{_fmt(r.run_s)} | {r.rate:.3g} | {ratio:.3g}x | {r.note} |"
        )
    return "\n".join(lines)


@click.command("bench")
@click.option(
    "--only",
    type=click.Choice(BENCHES),
    multiple=True,
    help="Run only these benchmarks (repeatable). Default: all.",
)
@click.option(
    "--json",
    "json_path",
    type=OutputPath((".json",), "a JSON file"),
    metavar="FILE.json",
    help="Also write the rows as JSON (strict: null for n/a).",
)
def bench(only, json_path):
    """Time each capability side by side with its named baseline (medians; compile apart).

    The ratio column is run time relative to the first row of the same capability (ours), so a
    baseline's ratio says how many times slower it is."""
    rows = []
    for name in only or BENCHES:
        click.echo(f"running {name} ...", err=True)
        rows += _load(name).run()
    click.echo(
        f"machine: {platform.processor() or platform.machine()}, "
        f"{jax.device_count()} JAX device(s) [{jax.default_backend()}], "
        f"jax {jax.__version__}\n"
    )
    click.echo(table(rows))
    if json_path:
        from sweeps.engine.output import atomic_path

        with atomic_path(json_path) as tmp:
            tmp.write_text(strict_json([r._asdict() for r in rows], indent=1) + "\n")
