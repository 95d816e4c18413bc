"""How far is the arm from its linearization? Replay the LP optimum on the nonlinear arm.

``python -m sweeps.studies.braking_replay STUDY.nc [--sample 60]`` takes evenly spaced scenarios
of a braking study (``sweeps.studies.braking``) and, at the recorded state at activation:

1. recomputes the bound's horizon with the simulator's own step map linearized
   (``lp_bound.plant(..., "euler")``) next to the study's exact ZOH: how much the bound depends on
   the discretization;
2. applies the Euler LP's optimal motor velocities open loop to the nonlinear MuJoCo arm
   (``lp_bound.replay_native``), with the same step map, so that what remains is the
   nonlinearity (M(q) along the path, Coriolis forces): the state at N relative to the 1 % box,
   max over joints of |qdot_i| / tol_qdot and |phi_i| / tol_phi (<= 1: the LP's own input brakes
   the real arm by its bound; the linear plant gives 1 up to the LP tolerance).

An open-loop minimum-time input is bang-bang and has no margin, so (2) is a harsh measure: it
says how far the frozen-M model is from the arm over one braking, not how much the bound is off.
"""

import argparse
import json

import numpy as np


def replay(path, sample=60, echo=print):
    """[(index, stiffness, scale, N zoh, N euler, linear residual, nonlinear residual)] for
    `sample` points."""
    import xarray as xr

    from nbody import lp_bound, lwr4
    from nbody.braking_metrics import BRAKED_FRACTION

    with xr.open_dataset(path) as ds:
        ds = ds.load()
    params = json.loads(ds.attrs["parameters"])
    gravity = params.get("scenarios", {}).get("gravity", True)
    m = lwr4.model(gravity)
    flat = ds.stack(point=[*(n for n in ds.lp_bound.dims)])
    n = flat.sizes["point"]
    rows = []
    for i in np.linspace(0, n - 1, sample).astype(int):
        p = flat.isel(point=i)
        bound = float(p.lp_bound)
        if not np.isfinite(bound) or bound == 0:
            continue
        N = round(bound / lwr4.DT)
        q, qdot, phi = (p[v].values for v in ("q_activation", "qdot_activation", "phi_activation"))
        k = float(p.stiffness) if "stiffness" in p.coords else 200.0
        c = float(p.joint_damping) if "joint_damping" in p.coords else 0.0
        scale = float(p.velocity_limit_scale) if "velocity_limit_scale" in p.coords else 1.0
        u_max = scale * lwr4.velocity_limits()
        M = lwr4.mass_matrix(q, m)
        tol = np.concatenate(
            [
                np.full(7, BRAKED_FRACTION * float(p.qdot_peak)),
                np.full(7, BRAKED_FRACTION * float(p.phi_peak)),
            ]
        )
        Ad, Bd = lp_bound.plant(M, np.full(7, k), np.full(7, c), lwr4.DT, "euler")
        x0 = np.concatenate([qdot, phi])
        n_euler = lp_bound.min_steps(Ad, Bd, x0, u_max, tol, 2 * N + 10, N)
        if n_euler is None:
            continue
        u = lp_bound.optimal_inputs(lp_bound.Condensed(Ad, Bd, x0, n_euler), n_euler, u_max, tol)
        x_lin = x0
        for u_k in u:
            x_lin = Ad @ x_lin + Bd @ u_k
        x_nl = lp_bound.replay_native(m, q, qdot, phi, u, np.full(7, k), np.full(7, c))[-1]
        rows.append(
            (
                int(i),
                k,
                scale,
                N,
                n_euler,
                float(np.max(np.abs(x_lin) / tol)),
                float(np.max(np.abs(x_nl) / tol)),
            )
        )
        echo(
            f"point {i:5d}  K {k:5g}  x{scale:g}  N zoh {N:4d}  euler {n_euler:4d}  "
            f"linear {rows[-1][5]:.3f}  nonlinear {rows[-1][6]:.3f}"
        )
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m sweeps.studies.braking_replay", description=__doc__
    )
    parser.add_argument("study")
    parser.add_argument("--sample", type=int, default=60)
    args = parser.parse_args(argv)
    rows = replay(args.study, args.sample)
    nl = np.array([r[6] for r in rows])
    lin = np.array([r[5] for r in rows])
    dn = np.array([r[4] - r[3] for r in rows])
    print(
        f"\n{len(rows)} scenarios: N euler - N zoh from {dn.min()} to {dn.max()} steps "
        f"(mean {dn.mean():+.2f}); linear residual max {lin.max():.3f}; nonlinear residual "
        f"median {np.median(nl):.2f}, p90 {np.percentile(nl, 90):.2f}, max {nl.max():.2f}; "
        f"{np.mean(nl <= 1):.0%} within the box (1 = the 1 % threshold)"
    )
    for k in sorted({r[1] for r in rows}):
        sel = np.array([r[6] for r in rows if r[1] == k])
        print(f"  K {k:g}: median {np.median(sel):.2f}, max {sel.max():.2f} ({sel.size})")


if __name__ == "__main__":
    main()
