"""`reachset solve`: time-optimal reaching or braking for a CSV of states (docs/cli.md, "solve").

The CSV is read and checked whole before anything is solved (its size is bounded by the memory
limit, `sweeps.cli.validate.memory_limit`). The states are then solved in chunks of
`CHUNK_STATES` (or more: one solver block per device), and each chunk's JSON lines are built
vectorized from the Solution arrays and written at once (streamed), so memory stays bounded and
progress is shown for long jobs.

One JSON line per CSV row, in input order, in physical units (the record of
`reachset.api.Solution.to_record`, which `reachset.Joint.brake` / `.reach` give for one state):

    {"qdot", "phi", "feasible": true, "t_f", "structure", "switches", "sub_case",
     "arcs": [{"u": "+max" | "-max" | "boundary", "duration", "u_start", "u_end"}]}
    {"qdot", "phi", "feasible": false, "t_f": null, "reason"}

u_start and u_end are the motor velocity [rad/s] at the ends of each arc: +-u_max on bang
arcs, the link velocity qdot on boundary arcs (u = qdot holds the deflection).
"""

import csv
import json
import math
from array import array

import click
import numpy as np

from reachset.arc_structure import structure_name, sub_case
from sweeps.cli.options import joint_from_options, joint_options
from sweeps.cli.progress import Progress
from sweeps.cli.validate import InputPath, OutputPath, jsonable, memory_limit, plot_path
from sweeps.engine.numbers import user_float

CHUNK_STATES = 1 << 14  # states solved, built and written together (at least one block
# of the solver on every device: see `_chunk_states`)
BYTES_PER_STATE = 16 * 4  # states and their normalized copies, float64, while solving
MIN_BYTES_PER_ROW = 4  # "0,0\n": a CSV of N bytes holds at most N / 4 rows
_TOKEN = {1: "+max", -1: "-max", 0: "boundary"}
OUTSIDE_REASON = "state is outside the {where} of this joint"
STRUCTURE_BOUND_REASON = (
    "state is inside the {where} but needs more than {n} half periods "
    "(the solver's structure bound)"
)


def max_csv_bytes() -> int:
    """The largest states CSV one solve accepts: its rows must fit the memory limit."""
    return memory_limit() // BYTES_PER_STATE * MIN_BYTES_PER_ROW


# --- reading -------------------------------------------------------------------------------
def _decoded_lines(f, path):
    """The lines of a binary file as text; a byte that is not UTF-8 is a usage error naming
    the file and line. A UTF-8 byte order mark (Excel's "CSV UTF-8") is dropped."""
    for lineno, raw in enumerate(f, start=1):
        if lineno == 1 and raw.startswith(b"\xef\xbb\xbf"):
            raw = raw[3:]
        try:
            yield raw.decode("utf-8")
        except UnicodeDecodeError as err:
            raise click.UsageError(
                f"--states: {path}: line {lineno}: byte 0x{raw[err.start]:02x} at column "
                f"{err.start + 1} is not UTF-8 text; save the file as UTF-8 (or ASCII)"
            ) from None


def read_states(path) -> np.ndarray:
    """(n, 2) array of (qdot, phi) from a CSV with a header naming the columns qdot and phi
    (any order, other columns ignored). Every bad line is a usage error naming the file and
    line: not UTF-8, more or fewer fields than the header, not a number, not finite."""
    where = f"--states: {path}"
    try:
        f = open(path, "rb")
    except OSError as err:
        raise click.UsageError(f"{where}: cannot read: {err.strerror}") from None
    values = array("d")
    try:
        with f:
            reader = csv.reader(_decoded_lines(f, path))
            try:
                header = next(reader, None)
                while header is not None and not any(h.strip() for h in header):
                    header = next(reader, None)  # blank lines before the header
                names = [h.strip().lower() for h in header] if header else []
                if "qdot" not in names or "phi" not in names:
                    raise click.UsageError(
                        f"{where}: the CSV needs a header line with the columns qdot,phi"
                    )
                iq, ip, width = names.index("qdot"), names.index("phi"), len(names)
                for row in reader:
                    if len(row) != width:
                        if not row or len(row) == 1 and not row[0].strip():
                            continue  # a blank line
                        raise click.UsageError(
                            f"{where}: line {reader.line_num}: {len(row)} fields, the header "
                            f"has {width}"
                        )
                    try:
                        q, p = user_float(row[iq]), user_float(row[ip])
                    except ValueError:
                        raise click.UsageError(
                            f"{where}: line {reader.line_num}: qdot and phi must be numbers, got "
                            f"{row[iq].strip()!r}, {row[ip].strip()!r}"
                        ) from None
                    if not (math.isfinite(q) and math.isfinite(p)):
                        raise click.UsageError(
                            f"{where}: line {reader.line_num}: qdot and phi must be finite"
                        )
                    values.append(q)
                    values.append(p)
            except csv.Error as err:
                raise click.UsageError(f"{where}: line {reader.line_num}: {err}") from None
    except OSError as err:
        raise click.UsageError(f"{where}: cannot read: {err.strerror}") from None
    if not values:
        raise click.UsageError(f"{where}: the CSV has no data rows")
    return np.frombuffer(values, np.float64).reshape(-1, 2).copy()


# --- solving -------------------------------------------------------------------------------
def _where(problem: str) -> str:
    return "reachable set R" if problem == "reach" else "brakable set B"


def _exact_polygon(joint, problem: str) -> np.ndarray:
    from reachset.sets import brakable_boundary, reachable_boundary

    boundary = reachable_boundary if problem == "reach" else brakable_boundary
    return np.asarray(boundary(float(joint.sqrt_esl), float(joint.damping)))


def _inside(poly: np.ndarray, v, p) -> np.ndarray:
    """Whether normalized states lie strictly inside the polygon."""
    from matplotlib.path import Path

    if not len(v):
        return np.zeros(0, bool)
    return Path(poly).contains_points(np.stack([v, p], 1), radius=-1e-9)


def solve_chunk(joint, problem: str, states: np.ndarray, block_per_device=None, poly=None):
    """Solve the (qdot, phi) rows of one chunk; returns (Solution of numpy arrays, whether
    each infeasible state lies inside the exact set). States whose normalized values do not
    fit a float are outside every set and are not sent to the solver."""
    from sweeps.engine.solve_batch import solve as solve_batch

    with np.errstate(over="ignore", invalid="ignore"):
        v, p = (
            np.asarray(z, np.float64) for z in joint.to_normalized_state(states[:, 0], states[:, 1])
        )
    finite = np.isfinite(v) & np.isfinite(p)
    sols = solve_batch(
        problem,
        np.where(finite, v, 0.0),
        np.where(finite, p, 0.0),
        float(joint.sqrt_esl),
        float(joint.damping),
        block_per_device=block_per_device,
        progress=False,
    )
    feasible = np.asarray(sols.feasible, bool) & finite
    sols = sols._replace(feasible=feasible)
    inside = np.zeros(len(states), bool)
    bad = np.nonzero(~feasible & finite)[0]
    if bad.size:
        poly = _exact_polygon(joint, problem) if poly is None else poly
        inside[bad] = _inside(poly, v[bad], p[bad])
    return sols, inside


def _merged_arcs(kind, duration):
    """Vectorized `reachset.arc_structure.compress`: per row, the arcs with a positive
    duration, equal neighbours merged (durations summed left to right, as compress does).
    Returns (kinds (n, S) int8 padded with 9, durations (n, S), number of arcs (n,))."""
    kind = np.rint(np.asarray(kind, np.float64)).astype(np.int8)
    duration = np.asarray(duration, np.float64)
    n, s = duration.shape
    keep = ~(duration <= 0.0)  # compress drops d <= 0 (a NaN duration is kept, as there)
    order = np.argsort(~keep, axis=1, kind="stable")
    packed_k = np.take_along_axis(kind, order, 1)
    packed_d = np.take_along_axis(duration, order, 1)
    count = keep.sum(1)
    valid = np.arange(s)[None, :] < count[:, None]
    start = valid.copy()
    start[:, 1:] &= packed_k[:, 1:] != packed_k[:, :-1]
    run = np.cumsum(start, 1) - 1
    n_runs = start.sum(1)
    kinds = np.full((n, s), 9, np.int8)
    rows, cols = np.nonzero(start)
    kinds[rows, run[rows, cols]] = packed_k[rows, cols]
    durations = np.zeros((n, s))
    rows, cols = np.nonzero(valid)  # row-major: each row's slots in order
    np.add.at(durations, (rows, run[rows, cols]), packed_d[rows, cols])
    return kinds, durations, n_runs


def record_lines(joint, problem: str, states: np.ndarray, sols, inside=None) -> list[str]:
    """The JSON lines (no newline) of solved states, built vectorized: equal, text for text,
    to `json.dumps(reachset.arc_structure.to_record(...))` where that is finite (tested), and
    strict JSON (null) where a value is not finite."""
    from reachset.time_optimal import MAX_HALF

    n = len(states)
    lines: list = [None] * n
    omega = float(joint.omega)
    a, d = float(joint.sqrt_esl), float(joint.damping)
    q_all, p_all = states[:, 0].tolist(), states[:, 1].tolist()
    feasible = np.asarray(sols.feasible, bool)
    inside = np.zeros(n, bool) if inside is None else np.asarray(inside, bool)

    where = _where(problem)
    for mask, reason in [
        (~feasible & ~inside, OUTSIDE_REASON.format(where=where)),
        (~feasible & inside, STRUCTURE_BOUND_REASON.format(where=where, n=MAX_HALF)),
    ]:
        tpl = (
            '{"qdot": %r, "phi": %r, "feasible": false, "t_f": null, "reason": '
            + _lit(reason)
            + "}"
        )
        for i in np.nonzero(mask)[0].tolist():
            lines[i] = tpl % (q_all[i], p_all[i])

    idx = np.nonzero(feasible)[0]
    if idx.size:
        kinds, durs, n_runs = _merged_arcs(
            np.asarray(sols.arcs.kind)[idx], np.asarray(sols.arcs.duration)[idx]
        )
        u_start, u_end = arc_inputs(joint, problem, states[idx], kinds, durs)
        t_f = np.asarray(sols.t_f, np.float64)[idx] / omega
        durs = durs / omega
        finite = np.isfinite(t_f) & np.all(np.isfinite(durs), 1)
        finite &= np.all(np.isfinite(u_start) & np.isfinite(u_end), 1)
        width = int(n_runs.max(initial=0))
        keys, group = np.unique(kinds[:, : max(width, 1)], axis=0, return_inverse=True)
        group = group.reshape(-1)
        for g, key in enumerate(keys):
            members = np.nonzero((group == g) & finite)[0]
            if not members.size:
                continue
            seq = [int(k) for k in key if k != 9]
            tpl = _feasible_template(seq, problem, a, d)
            cols = [
                states[idx[members], 0].tolist(),
                states[idx[members], 1].tolist(),
                t_f[members].tolist(),
            ]
            for j in range(len(seq)):
                cols += [x[members, j].tolist() for x in (durs, u_start, u_end)]
            for i, values in zip(idx[members].tolist(), zip(*cols, strict=True), strict=True):
                lines[i] = tpl % values
        for m in np.nonzero(~finite)[0]:  # (a solver defect: keep the line strict JSON)
            i = int(idx[m])
            seq = [int(k) for k in kinds[m] if k != 9]
            arcs = [(k, float(durs[m, j])) for j, k in enumerate(seq)]
            ends = [(float(u_start[m, j]), float(u_end[m, j])) for j in range(len(seq))]
            lines[i] = json.dumps(
                jsonable(
                    {
                        "qdot": q_all[i],
                        "phi": p_all[i],
                        "feasible": True,
                        "t_f": float(t_f[m]),
                        "structure": structure_name(arcs),
                        "switches": max(len(arcs) - 1, 0),
                        "sub_case": sub_case(problem, a, d, arcs),
                        "arcs": [
                            {"u": _TOKEN[k], "duration": t, "u_start": u0, "u_end": u1}
                            for (k, t), (u0, u1) in zip(arcs, ends, strict=True)
                        ],
                    }
                ),
                allow_nan=False,
            )
    return lines


def arc_inputs(joint, problem: str, states: np.ndarray, kinds, durations):
    """The motor velocity [rad/s] at the start and end of every merged arc (kinds padded with 9,
    normalized durations), for physical states (the start for brake; reach starts at rest):
    +-u_max on bang arcs, u = qdot on boundary arcs. Vectorized over states, exact flows."""
    from reachset.arc_structure import boundary_input
    from reachset.flow import flow

    n, width = np.shape(kinds)
    u_max, d = float(joint.u_max), float(joint.damping)
    if problem == "reach":
        v, p = np.zeros(n), np.zeros(n)
    else:
        v, p = (
            np.asarray(z, np.float64) for z in joint.to_normalized_state(states[:, 0], states[:, 1])
        )
    u_start, u_end = np.zeros((n, width)), np.zeros((n, width))
    for j in range(width):
        k = np.asarray(kinds[:, j], np.float64)
        tau = np.where(k == 9, 0.0, durations[:, j])
        bang = np.abs(k) == 1
        s = np.where(bang, k, 1.0)
        with np.errstate(all="ignore"):
            fv, fp = (np.asarray(z) for z in flow(v, p, s, tau, d))
        v1, p1 = np.where(bang, fv, v + p * tau), np.where(bang, fp, p)
        u_start[:, j] = np.where(bang, k, boundary_input(v)) * u_max
        u_end[:, j] = np.where(bang, k, boundary_input(v1)) * u_max
        v, p = v1, p1
    return u_start, u_end


def _lit(x) -> str:
    """A JSON literal safe inside a %-template."""
    return json.dumps(x).replace("%", "%%")


def _feasible_template(seq: list[int], problem: str, a: float, d: float) -> str:
    arcs = [(k, 1.0) for k in seq]
    arc_parts = ", ".join(
        '{"u": ' + _lit(_TOKEN[k]) + ', "duration": %r, "u_start": %r, "u_end": %r}' for k in seq
    )
    return (
        '{"qdot": %r, "phi": %r, "feasible": true, "t_f": %r, "structure": '
        + _lit(structure_name(arcs))
        + ', "switches": '
        + str(max(len(seq) - 1, 0))
        + ', "sub_case": '
        + _lit(sub_case(problem, a, d, arcs))
        + ', "arcs": ['
        + arc_parts
        + "]}"
    )


def solve_lines(
    joint, problem: str, states: np.ndarray, chunk: int | None = None, progress: bool | None = None
):
    """Yield the JSON lines of every state, chunk by chunk, in input order."""
    chunk = chunk or _chunk_states()
    n = len(states)
    # one executable for every chunk when there are several (a state's solution does not
    # depend on the block size); one call shaped to the input when it fits one chunk
    block = _chunk_block(chunk) if n > chunk else None
    poly = None
    with Progress(n, f"solve ({problem})", "states", disable=progress is False or n < 2) as bar:
        for lo in range(0, n, chunk):
            part = states[lo : lo + chunk]
            sols, inside = solve_chunk(joint, problem, part, block, poly)
            if inside.any() and poly is None:
                poly = _exact_polygon(joint, problem)
            yield from record_lines(joint, problem, part, sols, inside)
            bar.update(len(part))


def _chunk_states() -> int:
    """CHUNK_STATES, or one full block of the solver on every local device if that is more."""
    import jax

    from sweeps.engine.solve_batch import BLOCK_PER_DEVICE

    return max(CHUNK_STATES, BLOCK_PER_DEVICE * jax.local_device_count())


def _chunk_block(chunk: int) -> int:
    """States per device and call for chunks of `chunk` states: what the solver picks for
    one chunk alone (so a small input and its chunks share one executable)."""
    import jax

    from sweeps.engine.solve_batch import BLOCK_PER_DEVICE, BLOCK_QUANTUM

    per = math.ceil(chunk / jax.local_device_count() / BLOCK_QUANTUM) * BLOCK_QUANTUM
    return min(per, BLOCK_PER_DEVICE)


def solve_states(joint, problem: str, states: np.ndarray) -> list[dict]:
    """Solve every state; records in physical units, in input order (the JSON lines, parsed).
    An infeasible state inside the exact set (one that needs more half periods than the
    solver's bound, MAX_HALF) says so in its reason."""
    return [json.loads(line) for line in solve_lines(joint, problem, states, progress=False)]


def _plot(joint, problem, records, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from reachset.trajectory import sample_record
    from sweeps.engine.output import save_figure

    fig, (ax, axt) = plt.subplots(1, 2, figsize=(10, 4))
    for rec in records[:20]:
        if rec["feasible"]:
            t, x, u = sample_record(joint, problem, rec)
            ax.plot(x[:, 0], x[:, 1], lw=1)
            axt.plot(t, x[:, 0], lw=1)
            axt.step(t, u, where="post", lw=0.8, alpha=0.6)
    phi_max = float(joint.phi_max)
    ax.axhline(phi_max, color="k", lw=0.6, ls="--")
    ax.axhline(-phi_max, color="k", lw=0.6, ls="--")
    ax.set_xlabel(r"$\dot q$ [rad/s]")
    ax.set_ylabel(r"$\varphi$ [rad]")
    axt.set_xlabel("t [s]")
    axt.set_ylabel(r"$\dot q$ (lines), $u$ (steps) [rad/s]")
    ax.set_title(f"time-optimal {problem}")
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


PLOT_ROWS = 20


@click.command("solve")
@joint_options
@click.option(
    "--problem",
    type=click.Choice(["reach", "brake"]),
    required=True,
    help="reach: the CSV rows are targets; brake: they are initial states.",
)
@click.option(
    "--states",
    "states_path",
    required=True,
    metavar="FILE.csv",
    type=InputPath(what="a states CSV", max_bytes=max_csv_bytes),
    help="CSV with header qdot,phi (physical units; UTF-8, a BOM is fine).",
)
@click.option(
    "--out",
    type=OutputPath((), "a JSON Lines file"),
    metavar="FILE.jsonl",
    help="JSON Lines output (default stdout).",
)
@click.option(
    "--plot",
    "plot_file",
    type=plot_path(),
    metavar="FILE.png",
    help=f"Plot of the trajectories (first {PLOT_ROWS} rows; .png, .pdf, .svg, ...).",
)
def solve(problem, states_path, out, plot_file, **joint_kw):
    """Time-optimal reaching or braking, one JSON line per CSV row."""
    joint = joint_from_options(**joint_kw)
    states = read_states(states_path)
    first: list[str] = []

    def lines():
        for line in solve_lines(joint, problem, states):
            if len(first) < PLOT_ROWS:
                first.append(line)
            yield line

    if out:
        from sweeps.engine.output import atomic_path

        with atomic_path(out) as tmp, open(tmp, "w", encoding="utf-8") as f:
            _write_chunks(f.write, lines())
    else:
        _write_chunks(lambda text: click.echo(text, nl=False), lines())
    if plot_file:
        _plot(joint, problem, [json.loads(line) for line in first], plot_file)


def _write_chunks(write, lines, per_write: int = 4096) -> None:
    buf = []
    for line in lines:
        buf.append(line)
        if len(buf) >= per_write:
            write("\n".join(buf) + "\n")
            buf.clear()
    if buf:
        write("\n".join(buf) + "\n")
