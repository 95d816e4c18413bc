"""`reachset solve`: time-optimal reaching or braking for a CSV of states (INTERFACE.md)."""

import csv
import json
import math

import click
import jax
import numpy as np

from reachset.arc_structure import to_record
from sweeps.cli.options import joint_from_options, joint_options
from sweeps.engine.output import atomic_path, save_figure
from sweeps.engine.solve_batch import solve as solve_batch


def read_states(path) -> np.ndarray:
    """(n, 2) array of (qdot, phi) from a CSV with header qdot,phi; bad rows are usage errors."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as err:
        raise click.UsageError(f"--states: cannot read {path}: {err.strerror}") from None
    if not rows or not {"qdot", "phi"} <= set(rows[0]):
        raise click.UsageError("--states: CSV must have a header with columns qdot,phi")
    out = []
    for i, row in enumerate(rows, start=2):
        try:
            q, phi = float(row["qdot"]), float(row["phi"])
        except (TypeError, ValueError):
            raise click.UsageError(f"--states: line {i}: qdot and phi must be numbers") from None
        if not (math.isfinite(q) and math.isfinite(phi)):
            raise click.UsageError(f"--states: line {i}: qdot and phi must be finite")
        out.append((q, phi))
    return np.array(out, float).reshape(-1, 2)


STRUCTURE_BOUND_REASON = ("state is inside the {where} but needs more than {n} half periods "
                          "(the solver's structure bound)")


def _inside_exact_set(joint, problem: str, v, p) -> np.ndarray:
    """Whether normalized states lie strictly inside the exact polygon of R or B."""
    from matplotlib.path import Path

    from reachset.sets import brakable_boundary, reachable_boundary

    boundary = reachable_boundary if problem == "reach" else brakable_boundary
    poly = np.asarray(boundary(float(joint.sqrt_esl), float(joint.damping)))
    return Path(poly).contains_points(np.stack([v, p], 1), radius=-1e-9)


def solve_states(joint, problem: str, states: np.ndarray) -> list[dict]:
    """Solve every state in batched calls over all devices; records in physical units, in
    input order. An infeasible state inside the exact set (one that needs more half periods
    than the solver's bound, MAX_HALF) says so in its reason."""
    from reachset.time_optimal import MAX_HALF

    v, p = (np.asarray(z, float) for z in joint.to_normalized_state(states[:, 0], states[:, 1]))
    sols = solve_batch(problem, v, p, float(joint.sqrt_esl), float(joint.damping))
    records = [to_record(joint, problem, q, phi,
                         jax.tree_util.tree_map(lambda a, i=i: a[i], sols))
               for i, (q, phi) in enumerate(states)]
    infeasible = np.nonzero(~np.asarray(sols.feasible))[0]
    if infeasible.size:
        where = "reachable set R" if problem == "reach" else "brakable set B"
        inside = _inside_exact_set(joint, problem, v[infeasible], p[infeasible])
        for i in infeasible[inside]:
            records[i]["reason"] = STRUCTURE_BOUND_REASON.format(where=where, n=MAX_HALF)
    return records


def _plot(joint, problem, records, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from reachset.trajectory import sample_record

    fig, (ax, axt) = plt.subplots(1, 2, figsize=(10, 4))
    for rec in records[:20]:
        if rec["feasible"]:
            t, x, u = sample_record(joint, problem, rec)
            ax.plot(x[:, 0], x[:, 1], lw=1)
            axt.plot(t, x[:, 0], lw=1)
            axt.step(t, u, where="post", lw=0.8, alpha=0.6)
    phi_max = float(joint.phi_max)
    for a in (ax,):
        a.axhline(phi_max, color="k", lw=0.6, ls="--")
        a.axhline(-phi_max, color="k", lw=0.6, ls="--")
    ax.set_xlabel(r"$\dot q$ [rad/s]")
    ax.set_ylabel(r"$\varphi$ [rad]")
    axt.set_xlabel("t [s]")
    axt.set_ylabel(r"$\dot q$ (lines), $u$ (steps) [rad/s]")
    ax.set_title(f"time-optimal {problem}")
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


@click.command("solve")
@joint_options
@click.option("--problem", type=click.Choice(["reach", "brake"]), required=True,
              help="reach: the CSV rows are targets; brake: they are initial states.")
@click.option("--states", "states_path", type=click.Path(dir_okay=False), required=True,
              help="CSV with header qdot,phi (physical units).")
@click.option("--out", type=click.Path(dir_okay=False), help="JSON Lines output (default stdout).")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False),
              help="PNG of the trajectories (first 20 rows).")
def solve(problem, states_path, out, plot_path, **joint_kw):
    """Time-optimal reaching or braking, one JSON line per CSV row."""
    joint = joint_from_options(**joint_kw)
    records = solve_states(joint, problem, read_states(states_path))
    text = "".join(json.dumps(r) + "\n" for r in records)
    if out:
        with atomic_path(out) as tmp:
            tmp.write_text(text)
    else:
        click.echo(text, nl=False)
    if plot_path:
        _plot(joint, problem, records, plot_path)
