"""What the explorer draws, computed by the library's own functions at fixed array sizes.

Every slider move runs `view_arrays`: one jitted call of `reachset` functions (the exact R and B
boundaries of `reachset.sets`, the switching-manifold flows of `reachset.manifolds`, the
closed-form cases and boundaries of `reachset.closed_forms`, the region labels and rsubb of
`reachset.regions`, the areas of `reachset.areas` and a small rollout raster of
`reachset.rollouts` for the isochrones). Its sizes are constants, and sqrt(e_SL) and D are
traced, so it compiles once for every joint. The rest (clipping, the overlap raster, JSON) is
numpy on the host. Nothing of the theory is re-implemented here or in the browser.
"""

from __future__ import annotations

import math

import jax
import numpy as np

import reachset as rs
from reachset import areas, manifolds, regions
from reachset.regions import REGION_NAMES
from reachset.rollouts import rollout_raster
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
OVERLAP_CELLS = 128  # the R and B / R only / B only raster
AREA_SAMPLES = 2001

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
    raster = rollout_raster(
        a,
        d,
        n_cells=(RASTER_CELLS, RASTER_CELLS),
        n_sequences=RASTER_SEQUENCES,
        n_steps=RASTER_STEPS,
        n_sub=RASTER_SUB,
        chunk=RASTER_SEQUENCES,
    )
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
    return {"reach": reach, "brake": brake, "curves": curves, "raster": raster, "info": info}


view_arrays = jax.jit(_view_arrays)


def warm_up() -> None:
    """Compile `view_arrays` (the persistent compile cache keeps it for the next start)."""
    jax.block_until_ready(view_arrays(1.5, 0.1))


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


def polygon_area(poly: np.ndarray) -> float:
    """Shoelace area of a closed polygon."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x[:-1], y[1:]) - np.dot(x[1:], y[:-1])))


def overlap_areas(reach: np.ndarray, brake: np.ndarray) -> dict:
    """Areas of R, B, R and B, R only and B only (same units as the polygons). R and B by the
    shoelace formula; R and B together by the trapezoidal rule over p of the width
    min(g_R(p), g_B(p)) + min(g_R(-p), g_B(-p)) on the common slab, with nodes clustered at its
    ends, where a limit-cycle boundary turns."""
    top = min(np.abs(reach[:, 1]).max(), np.abs(brake[:, 1]).max())
    p = top * np.sin(np.linspace(-0.5 * np.pi, 0.5 * np.pi, AREA_SAMPLES))
    p = np.clip(p, -top, top)
    (gr, gr_m), (gb, gb_m) = _width(reach, p), _width(brake, p)
    w_both = np.clip(np.nan_to_num(np.fmin(gr, gb) + np.fmin(gr_m, gb_m)), 0.0, None)
    both = float(np.trapezoid(w_both, p))
    area_r, area_b = polygon_area(reach), polygon_area(brake)
    return {
        "R": area_r,
        "B": area_b,
        "R_and_B": both,
        "R_only": max(area_r - both, 0.0),
        "B_only": max(area_b - both, 0.0),
    }


def overlap_raster(reach: np.ndarray, brake: np.ndarray, n: int = OVERLAP_CELLS) -> dict:
    """Cell codes 0 (R and B), 1 (R only), 2 (B only), None (neither) on an n x n grid."""
    pts = np.concatenate([reach, brake])
    lo, hi = pts.min(0) * 1.05, pts.max(0) * 1.05
    x, y = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)
    gx, gy = np.meshgrid(x, y)
    in_r, in_b = inside(reach, gx, gy), inside(brake, gx, gy)
    code = np.full(gx.shape, np.nan)
    code[in_r & in_b], code[in_r & ~in_b], code[~in_r & in_b] = 0, 1, 2
    return {"x": x, "y": y, "z": code}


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
        "x": _list(flat[:, 0]),
        "y": _list(flat[:, 1]),
        "every": step,
        "curves": curves.shape[1],
    }


def _list(x) -> list:
    """A float list for JSON: None where not finite (strict JSON, plotly gaps)."""
    return [float(v) if math.isfinite(v) else None for v in np.asarray(x, float).ravel().tolist()]


def _grid(z, digits: int | None = None) -> list:
    """Rows of a 2-D field; `digits` significant digits (display-only fields: less to send)."""
    z = np.asarray(z, float)
    if digits is None:
        return [_list(row) for row in z]
    return [[float(f"{v:.{digits}g}") if math.isfinite(v) else None for v in row] for row in z]


def _codes(z) -> list:
    """Rows of integer codes, None where NaN."""
    return [[None if math.isnan(v) else int(v) for v in row] for row in np.asarray(z).tolist()]


def isochrones(joint, raster) -> dict:
    """Minimum-time fields [s] of the rollout raster, on physical cell centres (NaN outside)."""
    joint = _scalar_joint(joint)
    v, p = np.asarray(raster.v_centres), np.asarray(raster.p_centres)
    q, _ = joint.to_physical_state(v, 0.0)
    _, phi = joint.to_physical_state(0.0, p)
    to_s = lambda t: np.asarray(joint.to_physical_time(np.asarray(t)))  # noqa: E731
    return {
        "x": _list(q),
        "y": _list(phi),
        # plotly's z is [row = y][column = x]; the raster is indexed [i_v, i_p]
        "reach": _grid(to_s(raster.min_time_reach).T, digits=6),
        "brake": _grid(to_s(raster.min_time_brake).T, digits=6),
        "cells": RASTER_CELLS,
        "sequences": RASTER_SEQUENCES,
    }


def view(joint) -> dict:
    """Everything the page draws for one joint, JSON-ready, physical units."""
    joint = getattr(joint, "params", joint)  # reachset.Joint -> its normalized JointParams
    a, d = float(joint.sqrt_esl), float(joint.damping)
    out = jax.device_get(view_arrays(a, d))
    reach_n, brake_n = out["reach"], out["brake"]
    reach, brake = _physical(joint, reach_n), _physical(joint, brake_n)
    info = summary(joint, out["info"])
    manifold = {
        kind: _polylines(_physical(joint, clipped_curves(out["curves"][kind], poly, a)))
        for kind, poly in (("reach", reach_n), ("brake", brake_n))
    }
    overlap = overlap_raster(reach, brake)
    return {
        "summary": info,
        "region_text": region_text(info),
        "areas": overlap_areas(reach, brake),
        "reach": {"x": _list(reach[:, 0]), "y": _list(reach[:, 1])},
        "brake": {"x": _list(brake[:, 0]), "y": _list(brake[:, 1])},
        "overlap": {"x": _list(overlap["x"]), "y": _list(overlap["y"]), "z": _codes(overlap["z"])},
        "s_r": manifold["reach"],
        "s_b": manifold["brake"],
        "isochrones": isochrones(joint, out["raster"]),
    }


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
    further out is outside both sets; the limit keeps the solver's inputs sane)."""
    a, d = float(joint.sqrt_esl), float(joint.damping)
    eps = float(rs.eps_max(a, d))
    q, phi = joint.to_physical_state(max(eps, 1.0) * 100.0 + 100.0, a * 100.0)
    return float(q), float(phi)


__all__ = [
    "N_ARC",
    "inside",
    "overlap_areas",
    "region_map_data",
    "region_text",
    "summary",
    "trajectory",
    "view",
    "view_arrays",
    "warm_up",
]
