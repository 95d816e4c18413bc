"""What the explorer draws, computed by the library's own functions at fixed array sizes.

A slider move asks for two things at once (the page draws the first while the second computes):
`view`, the jitted `view_arrays` of `reachset` functions (the exact R and B boundaries of
`reachset.sets`, the switching-manifold flows of `reachset.manifolds`, the closed-form cases and
boundaries of `reachset.closed_forms`, the region labels and rsubb of `reachset.regions`, the
areas of `reachset.areas`; a few ms), and `isochrone_view`, the jitted `isochrone_raster`, a
small rollout raster of `reachset.rollouts` (most of the server's work: on a 2-core machine it
runs on one core while the browser draws the view on the other). Their sizes are constants, and
sqrt(e_SL) and D are traced, so they compile once for every joint. The last CACHE_JOINTS
normalized joints are kept (a slider moved back to where it was costs no rollout). The rest
(clipping, the R and B polygon, the isochrone lines by contourpy, JSON values) is numpy on the
host. Nothing of the theory is re-implemented here or in the browser.
"""

from __future__ import annotations

import functools
import math

import contourpy
import jax
import numpy as np
from matplotlib.ticker import MaxNLocator

import reachset as rs
from reachset import areas, manifolds, regions
from reachset.regions import REGION_NAMES
from reachset.rollouts import combine_rasters, rollout_raster
from reachset.sets import brakable_boundary, reachable_boundary

# fixed sizes (one compile): polygons of 4 N_ARC + 1 vertices (chord error below 2e-5 of the
# set's radius, `reachset.sets`); manifold curves as `reachset.manifolds` builds them
N_ARC = 256
MANIFOLD_CURVES = manifolds.MAX_CURVES
MANIFOLD_POINTS = 48
SHOWN_CURVES = 40  # at most this many curves of each manifold are drawn (every k-th beyond)
RASTER_CELLS = 48  # isochrones: rollout raster cells per axis
RASTER_SEQUENCES = 1024  # rollouts (half reach, half brake): they still cover every cell
RASTER_STEPS = 64
RASTER_SUB = 4
RASTER_PARTS = 2  # the raster's rollouts in this many chunks, each on its own CPU device at once
ISOCHRONE_LEVELS = 10  # at most this many isochrone lines (round times, matplotlib's MaxNLocator)
AREA_SAMPLES = 2001
OVERLAP_NODES = 257  # heights of the drawn R and B polygon (chords well below a pixel)
POLYGON_DIGITS = 10  # significant digits sent of R's and B's polygons (the tests compare them)
DISPLAY_DIGITS = 6  # significant digits sent of what is only drawn (not R's and B's polygons)
CACHE_JOINTS = 32  # normalized joints whose arrays are kept (a slider moved back)

CASE_TEXT = {
    "r1": "r1: R is bounded by the bang-bang limit cycle; qdot_max depends on D only (eq. 19)",
    "r2": "r2: R is bounded by the deflection limit and every state is reached bang-bang",
    "r3": "r3: R is bounded by the deflection limit; the fastest states need a boundary arc "
    "along phi = phi_max",
    "b1": "b1: braking is bang-bang (boundary arcs only near B's far corners, docs/theory.md)",
    "b2": "b2: braking needs boundary arcs along phi = +-phi_max",
}


def _view_arrays(sqrt_esl, damping):
    a, d = sqrt_esl, damping
    reach = reachable_boundary(a, d, N_ARC)
    brake = brakable_boundary(a, d, N_ARC)
    curves = {
        kind: manifolds._curves(d, direction, MANIFOLD_CURVES, MANIFOLD_POINTS)
        for kind, direction in (("reach", 1.0), ("brake", -1.0))
    }
    r, b, s, reg = regions.label(a, d)
    info = {
        "eps_max": rs.eps_max(a, d),
        "reach_case": r,
        "brake_case": b,
        "r_subset_b": s,
        "region": reg,
        "r12": rs.sqrt_esl_r12(d),
        "r23": rs.sqrt_esl_r23(d),
        "b12": rs.sqrt_esl_b12(d),
        "rsubb": regions.rsubb(d),
        "area_reach": areas.reachable_area(a, d),
        "area_brake": areas.brakable_area(a, d),
    }
    return {"reach": reach, "brake": brake, "curves": curves, "info": info}


def _isochrone_raster(sqrt_esl, damping, part: int = 0, parts: int = 1):
    """The rollout raster of the isochrones, or its chunk `part` of `parts` (the rasters of
    every part combine exactly into the whole one: `rollouts.combine_rasters`)."""
    return rollout_raster(
        sqrt_esl,
        damping,
        n_cells=(RASTER_CELLS, RASTER_CELLS),
        n_sequences=RASTER_SEQUENCES,
        n_steps=RASTER_STEPS,
        n_sub=RASTER_SUB,
        chunk=RASTER_SEQUENCES // parts,
        chunks=(part, part + 1),
    )


view_arrays = jax.jit(_view_arrays)
isochrone_raster = jax.jit(_isochrone_raster, static_argnames=("part", "parts"))


def normalized_sets(sqrt_esl: float, damping: float) -> dict:
    """`view_arrays` of one normalized joint as numpy, with the switching curves clipped to
    their sets (`clipped_curves`). It runs on the last CPU device, so that with one device
    per core it computes beside the isochrone raster's first part (`normalized_raster`)."""
    last = jax.local_devices()[-1]
    out = jax.device_get(view_arrays(*jax.device_put((sqrt_esl, damping), last)))
    out["clipped"] = {
        kind: clipped_curves(out["curves"][kind], out[kind], sqrt_esl)
        for kind in ("reach", "brake")
    }
    return out


def normalized_raster(sqrt_esl: float, damping: float):
    """The isochrone raster of one normalized joint (`isochrone_raster`, numpy): its
    RASTER_PARTS chunks of rollouts run at once, one per CPU device (the `reachset` command
    makes one device per core), and combine exactly."""
    devices = jax.local_devices()
    parts = [
        isochrone_raster(
            *jax.device_put((sqrt_esl, damping), devices[k % len(devices)]),
            part=k,
            parts=RASTER_PARTS,
        )
        for k in range(RASTER_PARTS)
    ]  # dispatched asynchronously: the parts compute side by side
    return jax.device_get(functools.reduce(combine_rasters, jax.device_get(parts)))


_cached_sets = functools.lru_cache(maxsize=CACHE_JOINTS)(normalized_sets)
_cached_raster = functools.lru_cache(maxsize=CACHE_JOINTS)(normalized_raster)


def warm_up() -> None:
    """Compile `view_arrays` and `isochrone_raster` (the persistent compile cache keeps them for the
    next start)."""
    normalized_sets(1.5, 0.1)
    normalized_raster(1.5, 0.1)


# --- host side: normalized arrays -> physical, JSON-ready values -----------------------------


def _finite_or_none(x: float):
    return x if math.isfinite(x) else None


def summary(joint, info: dict) -> dict:
    """The `reachset info --json` record (sweeps.cli.info.joint_summary) from `view_arrays`'
    jitted values; the tests check that the two agree."""
    joint = getattr(joint, "params", joint)  # reachset.Joint -> its normalized JointParams
    a, d = float(joint.sqrt_esl), float(joint.damping)
    eps = float(info["eps_max"])
    reg = int(info["region"])
    rsubb = float(info["rsubb"])
    return {
        "omega": float(joint.omega),
        "damping": d,
        "sqrt_esl": a,
        "u_max": float(joint.u_max),
        "phi_max": float(joint.phi_max),
        "reach_case": f"r{int(info['reach_case'])}",
        "brake_case": f"b{int(info['brake_case'])}",
        "qdot_max": eps * float(joint.u_max),
        "eps_max": eps,
        "boundaries": {
            "r12": _finite_or_none(float(info["r12"])),
            "r23": _finite_or_none(float(info["r23"])),
            "b12": _finite_or_none(float(info["b12"])),
            "rsubb": _finite_or_none(rsubb),
        },
        "r_subset_b": bool(info["r_subset_b"]),
        "region": reg,
        "region_name": REGION_NAMES[reg],
    }


def region_text(summary: dict) -> str:
    """Why the joint lies in its region: its two cases and whether R is a subset of B."""
    name = summary["region_name"]
    head = f"Region {name}" if summary["region"] else "Region 0 (none of the eight)"
    subset = (
        "R is a subset of B: every reachable state can be braked"
        if summary["r_subset_b"]
        else "R is not a subset of B: some states reached from rest cannot be braked"
    )
    return "; ".join(
        [head, CASE_TEXT[summary["reach_case"]], CASE_TEXT[summary["brake_case"]], subset]
    )


def right_boundary(poly: np.ndarray):
    """(p increasing, g(p)) of a convex point-symmetric set {-g(-p) <= v <= g(p)} from its
    closed CCW polygon (normalized or physical): the vertices with v >= their mirror's."""
    n = (len(poly) - 1) // 2  # the closed polygon is one half, then its point reflection
    halves = poly[:n], poly[n : 2 * n]
    right = max(halves, key=lambda h: float(h[:, 0].mean()))
    order = np.argsort(right[:, 1], kind="stable")
    return right[order, 1], right[order, 0]


def inside(poly: np.ndarray, v, p, tol: float = 0.0):
    """Whether (v, p) lies in the convex point-symmetric set bounded by `poly` (its right
    boundary g as a graph over p, `right_boundary`)."""
    pp, g = right_boundary(poly)
    v, p = np.asarray(v), np.asarray(p)
    in_slab = (p >= pp[0] - tol) & (p <= pp[-1] + tol)
    hi = np.interp(p, pp, g)
    lo = -np.interp(-p, pp, g)
    return in_slab & (v <= hi + tol) & (v >= lo - tol)


def _width(poly: np.ndarray, p):
    pp, g = right_boundary(poly)
    ok = (p >= pp[0]) & (p <= pp[-1]) & (-p >= pp[0]) & (-p <= pp[-1])
    return np.where(ok, np.interp(p, pp, g), np.nan), np.where(ok, np.interp(-p, pp, g), np.nan)


def _common_top(reach: np.ndarray, brake: np.ndarray) -> float:
    """The half-height of the slab both right boundaries cover (`right_boundary`): the top of
    the polygons themselves lies up to an ulp above their right halves' ends, where `_width`
    is NaN (and a min with NaN took the other set's width: R and B spiked to B's edge)."""
    tops = []
    for poly in (reach, brake):
        pp, _ = right_boundary(poly)
        tops += [pp[-1], -pp[0]]
    return float(min(tops))


def polygon_area(poly: np.ndarray) -> float:
    """Shoelace area of a closed polygon."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x[:-1], y[1:]) - np.dot(x[1:], y[:-1])))


def overlap_areas(reach: np.ndarray, brake: np.ndarray) -> dict:
    """Areas of R, B, R and B, R only and B only (same units as the polygons). R and B by the
    shoelace formula; R and B together by the trapezoidal rule over p of the width
    min(g_R(p), g_B(p)) + min(g_R(-p), g_B(-p)) on the common slab, with nodes clustered at its
    ends, where a limit-cycle boundary turns."""
    top = _common_top(reach, brake)
    p = top * np.sin(np.linspace(-0.5 * np.pi, 0.5 * np.pi, AREA_SAMPLES))
    p = np.clip(p, -top, top)
    (gr, gr_m), (gb, gb_m) = _width(reach, p), _width(brake, p)
    w_both = np.clip(np.minimum(gr, gb) + np.minimum(gr_m, gb_m), 0.0, None)
    both = float(np.trapezoid(w_both, p))
    area_r, area_b = polygon_area(reach), polygon_area(brake)
    return {
        "R": area_r,
        "B": area_b,
        "R_and_B": both,
        "R_only": max(area_r - both, 0.0),
        "B_only": max(area_b - both, 0.0),
    }


def overlap_polygon(reach: np.ndarray, brake: np.ndarray, n: int = OVERLAP_NODES) -> np.ndarray:
    """The closed polygon of R and B (both convex and point-symmetric, `right_boundary`), for
    drawing: its right boundary min(g_R(p), g_B(p)) at n heights on the common slab, clustered
    at its ends like `overlap_areas`' nodes, then the point reflection."""
    top = _common_top(reach, brake)
    p = np.clip(top * np.sin(np.linspace(-0.5 * np.pi, 0.5 * np.pi, n)), -top, top)
    (gr, _), (gb, _) = _width(reach, p), _width(brake, p)
    right = np.stack([np.minimum(gr, gb), p], axis=-1)
    return np.concatenate([right, -right, right[:1]])


def clipped_curves(curves: np.ndarray, boundary: np.ndarray, sqrt_esl: float) -> np.ndarray:
    """`reachset.manifolds.switching_manifold`'s clipping (NaN outside the set or the slab,
    curves beyond the last needed one dropped), on the convex set's graph."""
    scale = float(np.abs(boundary).max())
    ok = inside(boundary, curves[..., 0], curves[..., 1], tol=1e-9 * scale)
    ok &= np.abs(curves[..., 1]) <= sqrt_esl * (1 + 1e-12)
    pts = np.where(ok[..., None], curves, np.nan)
    return pts[:, : manifolds._curves_needed(pts)]


def _scalar_joint(joint):
    """The joint with float leaves (its conversions then stay in numpy)."""
    return type(joint)(*(float(x) for x in joint))


def _physical(joint, pts: np.ndarray) -> np.ndarray:
    q, phi = _scalar_joint(joint).to_physical_state(pts[..., 0], pts[..., 1])
    return np.stack([np.asarray(q), np.asarray(phi)], axis=-1)


def _polylines(curves: np.ndarray) -> dict:
    """Curves (sign, curve, point, xy) as one x/y list each, None between curves (plotly gaps);
    at most SHOWN_CURVES per sign (every k-th)."""
    step = max(1, math.ceil(curves.shape[1] / SHOWN_CURVES))
    shown = curves[:, ::step]
    pad = np.full(shown.shape[:2] + (1, 2), np.nan)
    flat = np.concatenate([shown, pad], axis=2).reshape(-1, 2)
    return {
        "x": _list(flat[:, 0], DISPLAY_DIGITS),
        "y": _list(flat[:, 1], DISPLAY_DIGITS),
        "every": step,
        "curves": curves.shape[1],
    }


def _list(x, digits: int | None = None) -> list:
    """A float list for JSON (nested for an n-d array): None where not finite (strict JSON,
    plotly gaps); `digits` significant digits (display-only values: less to send)."""
    x = np.asarray(x, float)
    if digits is not None:
        x = significant(x, digits)
    out = x.astype(object)
    out[~np.isfinite(x)] = None
    return out.tolist()


def significant(x, digits: int) -> np.ndarray:
    """x rounded to `digits` significant digits (the nearest float to that decimal, so that
    JSON writes it short); NaN stays NaN."""
    x = np.asarray(x, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = digits - 1 - np.floor(np.log10(np.abs(x)))
    k = np.where(np.isfinite(k), np.clip(k, -300, 300), 0.0)
    scale = 10.0 ** np.abs(k)  # exact for |k| <= 22
    up = k >= 0
    r = np.round(np.where(up, x * scale, x / scale))
    return np.where(up, r / scale, r * scale)


def isochrone_lines(x, y, z, levels=None) -> dict:
    """Isochrones of a minimum-time field z[row = y][column = x] (NaN outside) as one polyline
    (NaN between pieces), by contourpy (matplotlib's contouring), at `levels` (default: at most
    ISOCHRONE_LEVELS round times strictly between 0 and the largest time)."""
    z = np.asarray(z, float)
    finite = z[np.isfinite(z)]
    if levels is None:
        top = float(finite.max()) if finite.size else 0.0
        ticks = MaxNLocator(ISOCHRONE_LEVELS + 1).tick_values(0.0, top) if top > 0 else []
        levels = [float(t) for t in ticks if 0.0 < t < top]
    gen = contourpy.contour_generator(  # no corner masking: every vertex on a grid line
        np.asarray(x, float),
        np.asarray(y, float),
        z,
        line_type="ChunkCombinedNan",
        corner_mask=False,
    )
    pieces = []
    for level in levels:
        for chunk in gen.lines(level)[0]:
            if chunk is not None:
                pieces += [chunk, np.full((1, 2), np.nan)]
    pts = np.concatenate(pieces) if pieces else np.zeros((0, 2))
    return {"x": pts[:, 0], "y": pts[:, 1], "levels": list(levels)}


def isochrones(joint, raster) -> dict:
    """Minimum-time fields [s] of the rollout raster, on physical cell centres (NaN outside),
    with their isochrones (`isochrone_lines`)."""
    joint = _scalar_joint(getattr(joint, "params", joint))
    v, p = np.asarray(raster.v_centres), np.asarray(raster.p_centres)
    q, _ = joint.to_physical_state(v, 0.0)
    _, phi = joint.to_physical_state(0.0, p)
    to_s = lambda t: np.asarray(joint.to_physical_time(np.asarray(t)))  # noqa: E731
    # plotly's and contourpy's z are [row = y][column = x]; the raster is indexed [i_v, i_p]
    fields = {k: to_s(getattr(raster, f"min_time_{k}")).T for k in ("reach", "brake")}
    lines = {k: isochrone_lines(q, phi, z) for k, z in fields.items()}
    return {
        "x": _list(q),
        "y": _list(phi),
        "reach": _list(fields["reach"], DISPLAY_DIGITS),
        "brake": _list(fields["brake"], DISPLAY_DIGITS),
        "lines": {
            k: {
                "x": _list(v["x"], DISPLAY_DIGITS),
                "y": _list(v["y"], DISPLAY_DIGITS),
                "levels": v["levels"],
            }
            for k, v in lines.items()
        },
        "cells": RASTER_CELLS,
        "sequences": RASTER_SEQUENCES,
    }


def view(joint, cache: bool = True) -> dict:
    """Everything the page draws for one joint but the isochrones (`isochrone_view`),
    JSON-ready, physical units (`cache`: reuse the normalized arrays of the last CACHE_JOINTS
    joints)."""
    joint = getattr(joint, "params", joint)  # reachset.Joint -> its normalized JointParams
    a, d = float(joint.sqrt_esl), float(joint.damping)
    out = (_cached_sets if cache else normalized_sets)(a, d)
    reach, brake = _physical(joint, out["reach"]), _physical(joint, out["brake"])
    info = summary(joint, out["info"])
    manifold = {kind: _polylines(_physical(joint, out["clipped"][kind])) for kind in out["clipped"]}
    overlap = overlap_polygon(reach, brake)
    return {
        "summary": info,
        "region_text": region_text(info),
        "areas": overlap_areas(reach, brake),
        "reach": {"x": _list(reach[:, 0], POLYGON_DIGITS), "y": _list(reach[:, 1], POLYGON_DIGITS)},
        "brake": {"x": _list(brake[:, 0], POLYGON_DIGITS), "y": _list(brake[:, 1], POLYGON_DIGITS)},
        "overlap": {
            "x": _list(overlap[:, 0], DISPLAY_DIGITS),
            "y": _list(overlap[:, 1], DISPLAY_DIGITS),
        },
        "s_r": manifold["reach"],
        "s_b": manifold["brake"],
    }


def isochrone_view(joint, cache: bool = True) -> dict:
    """The isochrone panels of one joint (`isochrones`), JSON-ready, physical units."""
    joint = getattr(joint, "params", joint)
    a, d = float(joint.sqrt_esl), float(joint.damping)
    raster = (_cached_raster if cache else normalized_raster)(a, d)
    return {"isochrones": isochrones(joint, raster)}


# --- the region map (Fig. 10), computed once -------------------------------------------------

MAP_SQRT_ESL = np.geomspace(rs.SQRT_ESL_RANGE[0], rs.SQRT_ESL_RANGE[1], 121)
MAP_DAMPING = np.linspace(rs.DAMPING_RANGE[0], rs.DAMPING_RANGE[1], 81)


def region_map_data(sqrt_esl=MAP_SQRT_ESL, damping=MAP_DAMPING) -> dict:
    """The labels of `reachset map` (sweeps.studies.region_map) over the supported range, with
    the boundary curves, for the page's Fig. 10 panel."""
    import warnings

    from sweeps.plots import REGION_COLORS, _label_spots
    from sweeps.studies.region_map import RegionZeroWarning, region_map

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RegionZeroWarning)
        ds = region_map(sqrt_esl, damping, progress=False)
    return {
        "sqrt_esl": _list(ds.sqrt_esl.values),
        "damping": _list(ds.damping.values),
        "region": [[int(r) for r in row] for row in ds.region.values.T],  # [damping][sqrt_esl]
        "curves": {name: _list(ds[name].values) for name in ("r12", "r23", "b12", "rsubb")},
        "names": list(REGION_NAMES),
        "labels": [  # where Fig. 10 writes each region's name
            {"region": r, "name": REGION_NAMES[r] if r else "0", "sqrt_esl": x, "damping": y}
            for r, (x, y) in sorted(_label_spots(ds).items())
        ],
        "colors": list(REGION_COLORS),
    }


# --- a clicked state: the time-optimal trajectory --------------------------------------------


def trajectory(joint, problem: str, record: dict, n_per_arc: int = 60) -> dict:
    """A `reachset solve` record with its sampled path (t, qdot, phi, u), physical units."""
    from reachset.trajectory import sample_record

    out = {"record": record, "problem": problem}
    if record.get("feasible"):
        t, x, u = sample_record(joint, problem, record, n_per_arc)
        out |= {"t": _list(t), "qdot": _list(x[:, 0]), "phi": _list(x[:, 1]), "u": _list(u)}
        # arc boundaries, for the time plot
        ends = np.cumsum([a["duration"] for a in record["arcs"]])
        out["switch_times"] = _list(ends[:-1])
    return out


def state_scale(joint) -> tuple[float, float]:
    """Largest |qdot| and |phi| a clicked state may have: 100x the sets' extent (a state
    further out is outside both sets; the limit keeps the solver's inputs sane). The extent
    in v is B's as well as R's (B reaches |v| ~ sqrt(e_SL) at large sqrt(e_SL), R only
    eps_max: clicks inside B were refused)."""
    a, d = float(joint.sqrt_esl), float(joint.damping)
    sets = _cached_sets(a, d)
    v_max = max(float(np.abs(sets[k][:, 0]).max()) for k in ("reach", "brake"))
    q, phi = joint.to_physical_state(max(v_max, 1.0) * 100.0 + 100.0, a * 100.0)
    return float(q), float(phi)


__all__ = [
    "N_ARC",
    "inside",
    "isochrone_lines",
    "isochrone_view",
    "normalized_raster",
    "normalized_sets",
    "overlap_areas",
    "overlap_polygon",
    "region_map_data",
    "region_text",
    "summary",
    "trajectory",
    "view",
    "view_arrays",
    "warm_up",
]
