"""The extremal raster on two CPU devices (`extremals._split_fields`: each device rolls out its
own set, both sets' pieces gathered, every other level of both sets on each device, the two
devices' maxima merged) against the one-device path (`lax.map` over R and B, every level in
order): the same masks, and minimum times equal to rounding. In a subprocess with two host
devices (the device count is fixed when jax starts)."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.tiers import slow

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax, numpy as np
    from reachset import extremals as ex
    from reachset.rollouts import default_extent, default_horizon
    sizes = dict(n_cells=(48, 40), n_levels=32, n_dirs=256, sizes=(128, 8, 6, 32, 64))
    out = {"devices": jax.local_device_count(), "cases": []}
    for a, d in [(float(x), float(y)) for x, y in json.loads(sys.argv[1])]:
        two = jax.device_get(ex.extremal_raster(a, d, **sizes))
        one_fn = jax.jit(ex.extremal_raster_fn(**sizes, n_pieces=ex.pieces_needed(a, d)))
        one = jax.device_get(one_fn(a, d, float(default_horizon(a, d)), default_extent(a, d)))
        case = {"joint": [a, d]}
        for which in ("reach", "brake"):
            m1, m2 = (np.asarray(getattr(r, "mask_" + which)) for r in (one, two))
            t1, t2 = (np.asarray(getattr(r, "min_time_" + which)) for r in (one, two))
            case[which] = {
                "masks_equal": bool(np.array_equal(m1, m2)),
                "cells": int(m1.sum()),
                "max_diff": float(np.nanmax(np.abs(t1 - t2))) if m1.any() else 0.0,
                "t_max": float(np.nanmax(t1)) if m1.any() else 0.0,
            }
        out["cases"].append(case)
    print(json.dumps(out))
    """
)

# every case and both ends of D, sqrt_esl down to 0.05 (more event windows)
JOINTS = [(2.0, 0.3), (0.87, 0.137), (0.733, 0.0), (1.0, 0.97), (0.05, 0.5)]


@slow  # two cold compiles of the raster program (~1 min each on the 2-core machine)
def test_two_devices_give_the_one_device_raster(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env.update(
        PYTHONPATH=os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]),
        REACHSET_CACHE_DIR=str(tmp_path / "cache"),
        XLA_FLAGS="--xla_force_host_platform_device_count=2",
    )
    run = subprocess.run(
        [sys.executable, "-c", SCRIPT, json.dumps(JOINTS)],
        env=env,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["devices"] == 2
    for case in out["cases"]:
        for which in ("reach", "brake"):
            got = case[which]
            print(case["joint"], which, got)
            assert got["masks_equal"] and got["cells"] > 0, (case["joint"], which)
            assert got["max_diff"] <= 1e-10 * (1.0 + got["t_max"]), (case["joint"], which)


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-m", "slow", "-s"]))
