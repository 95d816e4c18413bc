"""The region map of `reachset map` (Fig. 10): the registered map quantities over a product grid.

Every quantity of `sweeps.studies.joint_quantities` with ``in_map=True`` becomes a variable:
over (sqrt_esl, damping) if it reads sqrt(e_SL), over damping alone if it reads only D (the
boundary curves r12, r23, b12, rsubb; inf where there is no boundary). The batching is
`sweeps.engine.batching` (fixed blocks, one executable per device, a contiguous share of the
blocks per process and an all-gather), so a map is bit-identical for any block split across
devices and processes; the product grid is generated block by block, never materialized, so the
only O(n) storage is the output (12 bytes a point for the default quantities).
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import xarray as xr

from sweeps.engine import batching
from sweeps.studies import joint_quantities as jq
from sweeps.studies.joint_quantities import RegionZeroWarning

LABELS = tuple(jq.variables(("labels",)))  # reach_case, brake_case, r_subset_b, region
POINT_FIELDS = LABELS + ("eps_max",)
CURVES = tuple(jq.variables(("boundaries",)))  # r12, r23, b12, rsubb
CURVE_BLOCK_PER_DEVICE = 256  # rsubb costs ~80 labels a point, and damping axes are short
AXIS_ATTRS = {
    "sqrt_esl": {"long_name": "sqrt(e_SL) = omega phi_max / u_max", "units": "1"},
    "damping": {"long_name": "damping ratio D", "units": "1"},
}

__all__ = [
    "CURVES",
    "LABELS",
    "POINT_FIELDS",
    "RegionZeroWarning",
    "bench_map",
    "boundary_curves",
    "bytes_per_point",
    "label_grid",
    "label_points",
    "map_variables",
    "point_function",
    "region_map",
]


def point_function(quantities=None):
    """The map's per-point function `fn(sqrt_esl, damping) -> dict` (normalized units)."""
    return jq.grid_function(_split(quantities)[0])


def _split(quantities=None) -> tuple[tuple, tuple]:
    """(grid quantities, damping-only quantities) of the map."""
    quantities = jq.map_quantities() if quantities is None else tuple(quantities)
    curves = tuple(q for q in quantities if jq.REGISTRY[q].damping_only)
    return tuple(q for q in quantities if q not in curves), curves


def map_variables(quantities=None) -> dict:
    """name -> (dims, Variable) of the map's variables, in registry order."""
    grid, curves = _split(quantities)
    return {n: (("sqrt_esl", "damping"), v) for n, v in jq.variables(grid).items()} | {
        n: (("damping",), v) for n, v in jq.variables(curves).items()
    }


def bytes_per_point(quantities=None) -> int:
    """Output bytes per grid point (for the memory estimate of a map)."""
    grid, _ = _split(quantities)
    return sum(np.dtype(v.dtype).itemsize for v in jq.variables(grid).values())


def _checked(quantities, out: dict) -> dict:
    for q in quantities:
        if jq.REGISTRY[q].check is not None:
            jq.REGISTRY[q].check(out)
    return out


def label_points(
    sqrt_esl,
    damping,
    block_per_device: int | None = None,
    progress: bool | None = None,
    quantities=None,
) -> dict:
    """The map quantities at arbitrary points: 1-D arrays of equal length (normalized units)."""
    a, d = np.asarray(sqrt_esl, np.float64).ravel(), np.asarray(damping, np.float64).ravel()
    if a.shape != d.shape:
        raise ValueError(f"sqrt_esl and damping need equal lengths, got {a.size} and {d.size}")
    grid, _ = _split(quantities)
    block = block_per_device or batching.default_block_per_device()
    out = batching.evaluate(
        jq.grid_function(grid),
        a,
        d,
        processes=True,
        progress=progress,
        block_per_device=block,
        desc="labelling",
    )
    return _checked(grid, out)


def label_grid(
    sqrt_esl,
    damping,
    block_per_device: int | None = None,
    progress: bool | None = None,
    quantities=None,
) -> dict:
    """The map quantities over the product grid, each of shape (len(sqrt_esl), len(damping))."""
    a, d = np.asarray(sqrt_esl, np.float64).ravel(), np.asarray(damping, np.float64).ravel()
    grid, _ = _split(quantities)

    def inputs(lo, hi):
        k = np.arange(lo, hi)
        return a[k // d.size], d[k % d.size]

    out = batching.evaluate_range(
        jq.grid_function(grid),
        a.size * d.size,
        inputs,
        processes=True,
        progress=progress,
        block_per_device=block_per_device or batching.default_block_per_device(),
        desc="labelling",
    )
    _checked(grid, out)
    return {name: value.reshape(a.size, d.size) for name, value in out.items()}


def boundary_curves(
    damping, block_per_device: int = CURVE_BLOCK_PER_DEVICE, quantities=None
) -> dict:
    """The damping-only map quantities at each damping: r12, r23, b12 and rsubb (inf: no
    boundary; rsubb 0: R subset of B for every sqrt(e_SL))."""
    d = np.asarray(damping, np.float64).ravel()
    _, curves = _split(quantities)
    if not curves:
        return {}
    return batching.evaluate(
        jq.damping_function(curves),
        d,
        block_per_device=block_per_device,
        processes=True,
        progress=False,
    )


def region_map(
    sqrt_esl,
    damping,
    block_per_device: int | None = None,
    progress: bool | None = None,
    quantities=None,
) -> xr.Dataset:
    """Every map quantity over the product grid as an xarray Dataset (normalized units)."""
    a, d = np.asarray(sqrt_esl, np.float64), np.asarray(damping, np.float64)
    values = label_grid(a, d, block_per_device, progress, quantities) | boundary_curves(
        d, quantities=quantities
    )
    data = {
        name: (dims, values[name], var.attrs())
        for name, (dims, var) in map_variables(quantities).items()
    }
    coords = {name: (name, x, AXIS_ATTRS[name]) for name, x in (("sqrt_esl", a), ("damping", d))}
    return xr.Dataset(data, coords=coords)


def bench_map(n_side: int) -> dict:
    """Time an n_side x n_side map of the grid quantities: compile apart from the run."""
    a = np.geomspace(0.01, 100.0, n_side)
    d = np.linspace(0.0, 0.99, n_side)
    grid, _ = _split()
    engine = batching.compiled(
        jq.grid_function(grid),
        np.float64(0),
        np.float64(0),
        block_per_device=batching.default_block_per_device(),
    )
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RegionZeroWarning)
        label_grid(a, d, progress=False)
    run_s = time.perf_counter() - start
    return {
        "compile_s": engine.compile_s,
        "run_s": run_s,
        "points_per_s": n_side * n_side / run_s,
        "n_points": n_side * n_side,
        "devices": len(engine.devices),
    }
