"""Tune the damping-injection baseline (``nbody.damping``) once per stiffness: a grid search.

``python -m sweeps.studies.tune_damping [--per-stiffness 64] [--seed 12345]`` draws scenarios
exactly as the braking study does (``sweeps.studies.braking.draw``: random configuration, push
1-5 N s, LWR4 velocity limits 1x, activation at 0.3 s, 1.5 s horizon), but from its own seed so
that the baseline is not tuned on the study's scenarios. For every stiffness and every zeta of
the grid it brakes them all (one compile: zeta is a traced column of
``sweeps.studies.braking.evaluate``) and prints the median and the 90th percentile of the
braking time (never braked and diverged count as inf); the tuned zeta minimizes the median,
ties broken by the p90. Paste the result into ``nbody.damping.TUNED_ZETA``.
"""

import argparse
import time

import numpy as np

from sweeps.engine import xla_env  # noqa: F401  (before jax)

STIFFNESSES = (50.0, 100.0, 200.0, 400.0)
ZETAS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 1.0, 1.2, 1.5, 2.0)


def tune(
    per_stiffness=64,
    seed=12345,
    stiffnesses=STIFFNESSES,
    zetas=ZETAS,
    block=128,
    activation_time=0.3,
    horizon=1.5,
    push=(1.0, 5.0),
    echo=print,
):
    """{stiffness: (best zeta, {zeta: (median, p90)})} of the grid search (module docstring)."""
    import reachset  # noqa: F401  (float64)
    from nbody import lwr4
    from nbody.scenario import scenario_columns
    from sweeps.studies import braking as bs

    shape = bs.BrakingSpec(
        axes=None,
        seed=seed,
        per_cell=per_stiffness,
        push_min=push[0],
        push_max=push[1],
        push_start=0.05,
        push_duration=0.02,
        activation_time=activation_time,
        horizon=horizon,
        block=block,
        gravity=True,
        controllers=("damping-injection",),
        lp_bound=False,
        lp_rest_every=0,
        lp_threads=1,
    )
    n = per_stiffness * len(stiffnesses)
    n_pad = -(-n // block) * block
    index = np.arange(n_pad)
    draws = [bs.draw(seed, int(i), *push) for i in index]
    k = np.resize(np.repeat(np.asarray(stiffnesses), per_stiffness), n_pad)
    arrays = {
        "q0": np.array([d[0] for d in draws]),
        "push": np.array([d[1] for d in draws]),
        "stiffness": k,
        "joint_damping": np.zeros(n_pad),
        "u_max": np.tile(lwr4.velocity_limits(), (n_pad, 1)),
    }
    fn = bs.point_function(
        "damping-injection", shape.n_steps, shape.k_activation, True, traced_gain=True
    )
    cols = scenario_columns(bs.scenarios_of(shape, arrays))
    times = {}
    for zeta in zetas:
        t0 = time.perf_counter()
        out = bs.evaluate(fn, [*cols, np.full(n_pad, float(zeta))], block)
        times[zeta] = out["braking_time"][:n]
        echo(f"zeta {zeta:4.2f}: {time.perf_counter() - t0:5.1f} s")
    result = {}
    for j, stiffness in enumerate(stiffnesses):
        rows = {
            z: _median_p90(t[j * per_stiffness : (j + 1) * per_stiffness]) for z, t in times.items()
        }
        best = min(rows, key=lambda z: rows[z])
        result[stiffness] = (best, rows)
    return result


def _median_p90(t):
    """(median, p90) with inf (never braked) and NaN (diverged) ranked as the slowest value."""
    big = np.finfo(float).max / 4
    q = np.quantile(np.minimum(np.nan_to_num(t, nan=np.inf), big), (0.5, 0.9))
    return tuple(float(x) if x < big else float("inf") for x in q)


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m sweeps.studies.tune_damping", description=__doc__
    )
    parser.add_argument("--per-stiffness", type=int, default=64)
    parser.add_argument("--seed", type=int, default=12345)
    args = parser.parse_args(argv)
    result = tune(args.per_stiffness, args.seed)
    print("\n| K_J [Nm/rad] | " + " | ".join(f"zeta {z:g}" for z in ZETAS) + " | best |")
    print("|---:|" + "---:|" * (len(ZETAS) + 1))
    for k, (best, rows) in result.items():
        cells = " | ".join(f"{1e3 * m:.0f} / {1e3 * p:.0f}" for m, p in rows.values())
        print(f"| {k:g} | {cells} | {best:g} |")
    print("\n(median / p90 braking time [ms]; inf: not braked within the horizon)")
    print("TUNED_ZETA = (" + ", ".join(f"({k:g}, {b:g})" for k, (b, _) in result.items()) + ")")


if __name__ == "__main__":
    main()
