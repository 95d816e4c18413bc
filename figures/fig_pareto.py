"""Pareto front of the link speed qdot_max against worst_brake_time (the time to stop from any
state the joint can reach) over stiffness K_J in 100..2000 Nm/rad and joint damping D_J in
0.5..40 Nms/rad, for M = 0.8 kg m^2, phi_max = 0.15 rad, u_max = 2.5 rad/s (the README's
"Designing a joint"): a sequence of constrained optimizations, maximize qdot_max subject to
worst_brake_time <= c, by `reachset.design.solve`.

D_J goes to 40 Nms/rad, not 10 as in the README's question: with D_J <= 10 the front is one
point (a 15 x 15 brute-force sweep: the fastest joint with R subset of B, at D_J = 10, also has
the smallest worst_brake_time; more damping would trade speed for braking, and the bound
stops it), and every tighter bound is infeasible, as `solve` reports too.

Each bound is one `solve` of the same problem shape, so the sequence compiles once (the bound
is an input of the compiled program; docs/design.md). tests/test_design_slow.py checks the
front against a dense brute-force sweep of the same two parameters.
The front is computed into ``figures/data/pareto.nc`` and drawn from there.
"""

import sys
from pathlib import Path

import numpy as np

from figures import common

NAME = "fig_pareto"
OUT_DIR = Path(__file__).resolve().parent
DATA = OUT_DIR / "data" / "pareto.nc"
FIXED = {"inertia": 0.8, "phi-max": 0.15, "u-max": 2.5}
FREE = {"stiffness": (100.0, 2000.0), "joint-damping": (0.5, 40.0)}
FRACTIONS = (1.0, 0.95, 0.9, 0.85, 0.8, 0.75, 0.7)


def _worst(design):
    return next(v for k, v in design.values.items() if k.startswith("worst_brake_time"))


def compute(path=DATA, starts: int = 3, fractions=FRACTIONS):
    """Solve the sequence (bounds `fractions` of the loose optimum's worst_brake_time) and
    write it to `path` (NetCDF); returns the Dataset."""
    import xarray as xr

    from reachset.design import Problem, solve

    def solve_at(c):
        req = ["r_subset_b", f"worst_brake_time<={c!r}"]
        return solve(Problem.make(FIXED, FREE, "qdot_max", "maximize", req, starts=starts))

    loose = solve_at(100.0)  # the constraint is inactive: the fastest joint with R subset of B
    if not loose.feasible:
        raise RuntimeError(f"the loose problem is infeasible: {loose.reason}")
    c_max = _worst(loose)
    rows = []
    for frac in fractions:
        d = loose if frac == 1.0 else solve_at(float(c_max * frac))
        c = c_max * frac
        if not d.feasible:
            rows.append((c, np.nan, np.nan, np.nan, np.nan, np.nan))
            continue
        worst = _worst(d)
        rows.append(
            (
                c,
                d.objective["value"],
                worst,
                d.optimum["stiffness"],
                d.optimum["joint-damping"],
                d.normalized["D"],
            )
        )
    rows = np.array(rows)
    attrs = lambda u, n: {"units": u, "long_name": n}  # noqa: E731
    ds = xr.Dataset(
        {
            "qdot_max": ("bound", rows[:, 1], attrs("rad s-1", "maximum link velocity")),
            "worst_brake_time": (
                "bound",
                rows[:, 2],
                attrs("s", "largest minimum braking time over R"),
            ),
            "stiffness": ("bound", rows[:, 3], attrs("N m rad-1", "joint stiffness K_J")),
            "joint_damping": ("bound", rows[:, 4], attrs("N m s rad-1", "joint damping D_J")),
            "damping": ("bound", rows[:, 5], attrs("1", "damping ratio D")),
        },
        coords={"bound": ("bound", rows[:, 0], attrs("s", "bound on worst_brake_time"))},
        attrs={
            "Conventions": "CF-1.10",
            "title": "Pareto front qdot_max vs worst_brake_time (reachset.design)",
            "fixed": str(FIXED),
            "free": str(FREE),
        },
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    ds.to_netcdf(path, engine="scipy")
    return ds


def load(path=DATA):
    import xarray as xr

    if not Path(path).exists():
        return compute(path)
    with xr.open_dataset(path, engine="scipy") as ds:
        return ds.load()


def draw(ds, out_path):
    plt = common.plt
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.4), constrained_layout=True)
    ok = np.isfinite(ds["qdot_max"].values)
    w, q = ds["worst_brake_time"].values[ok], ds["qdot_max"].values[ok]
    ax.plot(w * 1e3, q, "o-", color="#08519c")
    for wi, qi, k, dj in zip(
        w, q, ds["stiffness"].values[ok], ds["joint_damping"].values[ok], strict=True
    ):
        ax.annotate(f"K={k:.0f}\nD_J={dj:.2g}", (wi * 1e3, qi), fontsize=6,
                    textcoords="offset points", xytext=(4, -10))  # fmt: skip
    ax.set_xlabel("worst_brake_time: largest minimum braking time over R [ms]")
    ax.set_ylabel(r"$\dot q_{max}$ [rad/s]")
    ax.set_title("max qdot_max s.t. worst_brake_time <= bound", fontsize=9)
    ax.grid(alpha=0.3)
    # the designs: D_J (and the damping ratio D) against the bound; K_J is annotated, since
    # along this front it sits at its upper bound
    bx.plot(w * 1e3, ds["joint_damping"].values[ok], "s-", color="#a50f15")
    for wi, dj, k, dd in zip(
        w,
        ds["joint_damping"].values[ok],
        ds["stiffness"].values[ok],
        ds["damping"].values[ok],
        strict=True,
    ):
        bx.annotate(f"K={k:.0f}, D={dd:.3f}", (wi * 1e3, dj), fontsize=6,
                    textcoords="offset points", xytext=(4, 4))  # fmt: skip
    bx.set_xlabel("worst_brake_time [ms]")
    bx.set_ylabel("joint damping D_J [N m s/rad]")
    bx.set_title("the designs along the front")
    bx.grid(alpha=0.3)
    fig.suptitle("M = 0.8 kg m^2, phi_max = 0.15 rad, u_max = 2.5 rad/s, R subset of B")
    fig.savefig(out_path, dpi=common.DPI)
    plt.close(fig)
    return out_path


def render_pareto(out_dir=OUT_DIR, recompute: bool = False):
    ds = compute() if recompute else load()
    return draw(ds, Path(out_dir) / f"{NAME}.png")


def main(out_dir=OUT_DIR):
    """`python -m figures.render fig_pareto`: draw from figures/data/pareto.nc (computed once
    if missing; `python -m figures.fig_pareto --recompute` recomputes it)."""
    return render_pareto(out_dir)


if __name__ == "__main__":
    render_pareto(recompute="--recompute" in sys.argv[1:])
