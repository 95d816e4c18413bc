"""Rollout rasters (reachset.rollouts) against the exact polygons and independent references.

References:
* exact polygons of R and B, `reachset.sets` (checked against LP support functions in
  test_sets.py);
* tests/reference/lp.py: minimum time to a point by exact-ZOH LPs (scipy HiGHS), and, written
  here on the same discretization (`lp.zoh`), the minimum time to a CELL (target box), which
  is what a raster time bounds;
* tests/reference/ode.py: DOP853 replay of the rollout pieces.

All rasters come from one compiled executable (joint parameters are traced, not static).
"""

import functools
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
import scipy.sparse as sp
from matplotlib.path import Path
from scipy.spatial import cKDTree

from reachset import brake_case, reach_case
from reachset import rollouts as ro
from reachset.sets import brakable_boundary, reachable_boundary
from tests.reference import lp, ode
from tests.tiers import Lazy, slow, tiered

# (sqrt_esl, damping, reach case, brake case): every reaching and braking case, and D = 0
JOINTS = {
    "r1-b1": (2.31, 0.37, 1, 1),
    "r2-b1": (1.62, 0.213, 2, 1),
    "r2-b2": (0.87, 0.137, 2, 2),
    "r3-b2": (0.417, 0.283, 3, 2),
    "D0-r2-b1": (1.37, 0.0, 2, 1),
    "D0-r3-b2": (0.733, 0.0, 3, 2),
}
SETS = ("reach", "brake")
N_CELLS = (128, 128)
N_SEQUENCES = 16384
N_STEPS = 256
N_SUB = 8
IOU_MIN = 0.99
LP_DT = 0.02  # LP step (normalized time)


# --- fixtures ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def compiled():
    fn = jax.jit(ro.rollout_raster, static_argnames=ro.STATIC_ARGNAMES)
    kw = {"n_cells": N_CELLS, "n_sequences": N_SEQUENCES, "n_steps": N_STEPS, "n_sub": N_SUB}
    return fn.lower(1.0, 0.5, seed=0, **kw).compile()


@pytest.fixture(scope="module")
def rasters(compiled):
    """The rasters of JOINTS, each computed when a test first asks for it."""
    return Lazy(lambda name: jax.device_get(compiled(*JOINTS[name][:2], seed=0)))


# the default suite's joints (r3 / b2, and the r2-b2 joint of the determinism check); every
# case and D = 0 in the slow suite
DEFAULT_JOINTS = ("r3-b2", "r2-b2")


_BOUNDARY = {
    "reach": jax.jit(reachable_boundary, static_argnums=2),
    "brake": jax.jit(brakable_boundary, static_argnums=2),
}


def _polygon(name, which, n=2048):
    """Exact polygon of R or B (closed, CCW, n samples per arc)."""
    a, d = JOINTS[name][:2]
    return np.asarray(_BOUNDARY[which](a, d, n))


def _densify(poly, spacing):
    """Polygon vertices with every edge split to at most `spacing` (the top and bottom edges
    p = +-A are single long segments); the closing vertex is dropped."""
    seg = np.diff(poly, axis=0)
    k = np.maximum(1, np.ceil(np.hypot(*seg.T) / spacing).astype(int))
    edge = np.repeat(np.arange(len(seg)), k)
    frac = np.arange(len(edge)) - np.repeat(np.cumsum(k) - k, k)
    return poly[edge] + seg[edge] * (frac / k[edge])[:, None]


def _cells(raster):
    v, p = np.asarray(raster.v_edges), np.asarray(raster.p_edges)
    cell = np.array([v[1] - v[0], p[1] - p[0]])
    centres = np.stack(
        np.meshgrid(0.5 * (v[1:] + v[:-1]), 0.5 * (p[1:] + p[:-1]), indexing="ij"), -1
    )
    return centres, cell


def _classify(raster, poly):
    """Cell centres inside the polygon, distance of each centre to the polygon boundary in
    cells, and the cells the polygon meets (sub-points on a 5 x 5 lattice incl. the edges).
    256 samples per arc put the chords within 2e-5 r of the set: far below a cell."""
    centres, cell = _cells(raster)
    path = Path(poly)
    inside = path.contains_points(centres.reshape(-1, 2)).reshape(centres.shape[:2])
    tree = cKDTree(_densify(poly, 0.1 * cell.min()) / cell)
    dist = tree.query((centres / cell).reshape(-1, 2))[0].reshape(inside.shape)
    meets = inside.copy()
    band = np.argwhere(dist < 1.0)  # a cell farther than 0.71 cells meets it iff centre inside
    lattice = np.stack(np.meshgrid(*[np.linspace(-0.5, 0.5, 5)] * 2), -1).reshape(-1, 2) * cell
    pts = centres[band[:, 0], band[:, 1]][:, None, :] + lattice[None]
    hit = path.contains_points(pts.reshape(-1, 2)).reshape(len(band), -1).any(axis=1)
    meets[band[:, 0], band[:, 1]] |= hit
    return inside, dist, meets


def _mask(raster, which):
    return np.asarray(raster.mask_reach if which == "reach" else raster.mask_brake)


def _times(raster, which):
    return np.asarray(raster.min_time_reach if which == "reach" else raster.min_time_brake)


# --- raster against the exact polygon ---------------------------------------------------------


@pytest.mark.parametrize("name", JOINTS)
def test_joints_are_in_their_cases(name):
    a, d, r, b = JOINTS[name]
    assert int(reach_case(a, d)) == r and int(brake_case(a, d)) == b


@pytest.mark.parametrize("which", SETS)
@pytest.mark.parametrize("name", tiered(JOINTS, ["r3-b2"]))
def test_raster_matches_polygon(rasters, name, which):
    """A rollout marks a cell when it passes through it, i.e. when the cell meets the set. So
    the polygon side is the cells the polygon meets: IoU >= 0.99 against them; every cell
    more than two cells from the boundary is classified as its centre; and the common
    centre-based IoU is reported (it counts about half of each boundary cell as a miss)."""
    raster = rasters[name]
    inside, dist, meets = _classify(raster, _polygon(name, which, 256))
    mask = _mask(raster, which)
    iou = (mask & meets).sum() / (mask | meets).sum()
    iou_centre = (mask & inside).sum() / (mask | inside).sum()
    far = dist > 2.0
    wrong = np.argwhere(far & (mask != inside))
    print(
        f"{name} {which}: IoU {iou:.4f} (centres {iou_centre:.4f}), far misclassified {len(wrong)}"
    )
    assert len(wrong) == 0, wrong[:10]
    assert iou >= IOU_MIN


@pytest.mark.parametrize("name", tiered(JOINTS, DEFAULT_JOINTS))
def test_mask_is_where_time_is_finite(rasters, name):
    raster = rasters[name]
    for which in SETS:
        t = _times(raster, which)
        assert np.array_equal(_mask(raster, which), np.isfinite(t))
        assert np.nanmin(t) >= 0.0 and np.nanmax(t) <= float(raster.horizon)


# --- every recorded state is admissible and inside its set ------------------------------------


@functools.partial(jax.jit, static_argnums=1)
def _sample(key, n, a, d):
    return jax.vmap(lambda i: ro.sample_sequence(key, i, n, a, d))(jnp.arange(n))


def _sequences(name, n, seed=3):
    """n sequences as `rollout_raster` draws them: every family, both directions."""
    a, d = JOINTS[name][:2]
    return _sample(jax.random.key(seed), n, a, d)


@pytest.fixture(scope="module")
def states_fn():
    def run(seqs, a, d, horizon):
        return jax.vmap(lambda s: ro.rollout_states(s, a, d, horizon, 128, 4))(seqs)

    return jax.jit(run)


def _signed_distance(poly, coarse, pts, near=0.01, k=8):
    """Signed distance of points to a dense convex CCW polygon, exact within `near` of it (max
    over the lines of the edges at the k nearest vertices; the long edges p = +-A are split
    first); farther points get -near inside and +near outside `coarse`, a polygon of the same
    set whose chords err by far less than near."""
    poly = np.concatenate([_densify(poly, 0.5 * near), poly[-1:]])
    edges = np.diff(poly, axis=0)
    normals = np.stack([edges[:, 1], -edges[:, 0]], 1) / np.hypot(*edges.T)[:, None]
    dist, idx = cKDTree(poly[:-1]).query(pts, k=k, distance_upper_bound=near)
    close = np.isfinite(dist[:, 0])
    out = np.where(Path(coarse).contains_points(pts), -near, near)
    cand = np.concatenate([idx[close], idx[close] - 1], axis=1) % len(edges)
    lines = np.einsum("nkj,nkj->nk", normals[cand], pts[close][:, None, :] - poly[cand])
    out[close] = np.max(np.where(np.isfinite(np.tile(dist[close], 2)), lines, -np.inf), axis=1)
    return out


@slow  # compiles another rollout program (~8 s cold each)
@pytest.mark.parametrize("name", tiered(JOINTS, ["r3-b2"]))
def test_every_rollout_state_is_admissible_and_inside_its_set(states_fn, name):
    """|p| <= A and |s| <= 1 exactly at every recorded sample, and every state within 2e-9
    (scaled) of its exact set. The polygon has 2^16 vertices per arc: its chords lie inside
    the convex set by at most r (pi / 2^16)^2 / 8 ~ 3e-10 r."""
    a, d = JOINTS[name][:2]
    seqs = _sequences(name, 512)
    horizon = ro.default_horizon(a, d)
    st = jax.device_get(states_fn(seqs, a, d, horizon))
    live = st.live
    assert live.sum() > 0.5 * live.size
    assert np.all(np.abs(st.p[live]) <= a)
    assert np.all(np.abs(st.s[live]) <= 1.0)
    assert np.all(np.diff(st.t, axis=1) > 0.0)
    forward = np.asarray(seqs.direction) > 0
    for which, rows in (("reach", forward), ("brake", ~forward)):
        sel = live & rows[:, None]
        pts = np.stack([st.v[sel], st.p[sel]], 1)
        dist = _signed_distance(_polygon(name, which, 2**16), _polygon(name, which, 256), pts)
        scale = 1.0 + np.abs(pts[:, 0])
        assert np.max(dist / scale) <= 2e-9, (which, np.max(dist / scale))


@slow  # compiles another rollout program (~8 s cold each)
def test_rollout_states_vmap_equals_loop(states_fn):
    a, d = JOINTS["r3-b2"][:2]
    pick = jax.tree.map(lambda x: x[::97], _sequences("r3-b2", 512))  # all families
    horizon = ro.default_horizon(a, d)
    batched = jax.device_get(states_fn(pick, a, d, horizon))
    one = jax.jit(lambda s: ro.rollout_states(s, a, d, horizon, 128, 4))
    for i in range(len(pick.s0)):
        looped = jax.device_get(one(jax.tree.map(lambda x, i=i: x[i], pick)))
        np.testing.assert_array_equal(looped.live, batched.live[i])
        np.testing.assert_allclose(looped.v, batched.v[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(looped.p, batched.p[i], rtol=0, atol=1e-12)


@slow  # compiles another rollout program (~8 s cold each)
@pytest.mark.parametrize("name", tiered(["r2-b1", "r3-b2", "D0-r3-b2"], ["r3-b2"]))
def test_pieces_replayed_by_an_independent_integrator(name):
    """Replaying the pieces (bang arcs with DOP853, rides in closed form) lands on the start of
    every next piece; no bang arc exceeds |p| = A; contacts end exactly on |p| = A."""
    a, d = JOINTS[name][:2]
    seqs = _sequences(name, 256)
    horizon = ro.default_horizon(a, d)
    pieces = jax.device_get(jax.jit(jax.vmap(lambda s: ro.rollout_pieces(s, a, d, horizon)))(seqs))
    rides = np.flatnonzero((pieces.kind == ro.Kind.RIDE).any(axis=1))
    pick = np.concatenate([rides[:6], rides[-6:], [0, 1, 2, 3]])
    for i in pick:
        direction = float(seqs.direction[i])
        for k in range(len(pieces.t0[i]) - 1):
            kind, dur = pieces.kind[i, k], pieces.t0[i, k + 1] - pieces.t0[i, k]
            x0 = np.array([pieces.v0[i, k], pieces.p0[i, k]])
            nxt = np.array([pieces.v0[i, k + 1], pieces.p0[i, k + 1]])
            if kind == ro.Kind.END:
                break
            if kind == ro.Kind.RIDE:
                x1 = x0 + [direction * np.sign(x0[1]) * a * dur, 0.0]
                assert abs(x0[1]) == a and abs(x1[0]) <= 1.0 + 1e-12
            elif dur > 0:
                s = float(pieces.s[i, k])
                x1 = ode.integrate(x0, s, direction * dur, d)
                peak = ode.arc_max(x0, s, d, direction * dur, lambda x: np.abs(x[1]))[0]
                assert peak <= a * (1 + 1e-9), (i, k, peak)
            else:
                x1 = x0
            np.testing.assert_allclose(nxt, x1, rtol=0, atol=1e-8 * (1 + np.abs(x1).max()))
            if pieces.kind[i, k + 1] == ro.Kind.RIDE:
                assert abs(nxt[1]) == a


# --- minimum times against LPs ----------------------------------------------------------------


def _box_feasible(a, d, n, box, brake):
    """Some input reaches the cell `box` from the origin in n ZOH steps (or, braking, brings a
    state of the cell to the origin), |p_k| <= A, |s_k| <= 1 (the LP of tests/reference/lp.py
    with the fixed end state relaxed to a box)."""
    ad, bd = lp.zoh(d, LP_DT)
    nx = 2 * (n + 1)
    shift = sp.diags([np.ones(n)], [1], shape=(n, n + 1))
    diag = sp.diags([np.ones(n)], [0], shape=(n, n + 1))
    a_eq = sp.hstack(
        [
            sp.kron(shift, sp.eye(2)) - sp.kron(diag, sp.csr_matrix(ad)),
            sp.kron(sp.eye(n), sp.csr_matrix(-bd.reshape(2, 1))),
        ],
        format="csr",
    )
    lo = np.concatenate([np.tile([-np.inf, -a], n + 1), -np.ones(n)])
    hi = -lo
    fixed, free = (nx - 2, 0) if brake else (0, nx - 2)
    lo[fixed : fixed + 2] = hi[fixed : fixed + 2] = 0.0
    lo[free : free + 2] = np.maximum(lo[free : free + 2], box[0])
    hi[free : free + 2] = np.minimum(hi[free : free + 2], box[1])
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Unrecognized options", scipy.optimize.OptimizeWarning)
        res = scipy.optimize.linprog(
            np.zeros(nx + n),
            A_eq=a_eq,
            b_eq=np.zeros(2 * n),
            bounds=np.column_stack([lo, hi]),
            method="highs-ipm",
            options={"presolve": False, "run_crossover": "off"},
        )
    if res.status not in (0, 2):
        res = scipy.optimize.linprog(
            np.zeros(nx + n),
            A_eq=a_eq,
            b_eq=np.zeros(2 * n),
            bounds=np.column_stack([lo, hi]),
            method="highs",
        )
    assert res.status in (0, 2), res.message
    return res.status == 0


def _min_time_box(box, a, d, t_guess, brake):
    """Smallest n LP_DT with `_box_feasible`, by bisection on n (feasibility is monotone)."""
    hi = math.ceil(1.1 * t_guess / LP_DT) + 2
    while not _box_feasible(a, d, hi, box, brake):
        hi *= 2
    lo = 0
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if _box_feasible(a, d, mid, box, brake) else (mid, hi)
    return hi * LP_DT


def _lp_cells(raster, name, which, n_far, n_near, seed):
    inside, dist, _ = _classify(raster, _polygon(name, which, 256))
    t = _times(raster, which)
    rng = np.random.default_rng(seed)
    ok = inside & np.isfinite(t) & (t > 0.2)
    far = np.argwhere(ok & (dist > 3.0))
    near = np.argwhere(ok & (dist > 0.5) & (dist <= 3.0))
    return (
        [tuple(c) for c in far[rng.choice(len(far), n_far, replace=False)]],
        [tuple(c) for c in near[rng.choice(len(near), n_near, replace=False)]],
    )


def _check_min_times(raster, name, which, n_far, n_near, seed=5):
    """Lower: a raster time is never below the LP time to its cell by more than 2% (after
    2 LP steps for the LP's own discretization). Upper, away from the boundary: within 5% of
    the LP time to the cell and of the reference LP time to its centre."""
    a, d = JOINTS[name][:2]
    brake = which == "brake"
    t_raster = _times(raster, which)
    v, p = np.asarray(raster.v_edges), np.asarray(raster.p_edges)
    far, near = _lp_cells(raster, name, which, n_far, n_near, seed)
    lines = []
    for iv, ip in far + near:
        tr = float(t_raster[iv, ip])
        box = np.array([[v[iv], p[ip]], [v[iv + 1], p[ip + 1]]])
        t_box = _min_time_box(box, a, d, tr, brake)
        lines.append(f"{name} {which} cell ({iv},{ip}): raster {tr:.3f} box-LP {t_box:.3f}")
        assert tr >= 0.98 * (t_box - 2 * LP_DT), lines[-1]
        if (iv, ip) in far:
            centre = box.mean(axis=0)
            ref = lp.min_time_brake if brake else lp.min_time_reach
            t_point = ref(centre, a, d, LP_DT, 1.1 * tr + 0.2)
            lines[-1] += f" point-LP {t_point:.3f}"
            assert tr <= 1.05 * t_box and tr <= 1.05 * t_point, lines[-1]
    print("\n".join(lines))


@pytest.mark.parametrize(
    "name, which", tiered([(n, w) for n in ("r2-b1", "r3-b2") for w in SETS], [("r3-b2", "brake")])
)
def test_min_time_agrees_with_lp(rasters, name, which):
    _check_min_times(rasters[name], name, which, n_far=3, n_near=1)


@pytest.mark.slow
@pytest.mark.parametrize("name", JOINTS)
@pytest.mark.parametrize("which", SETS)
def test_min_time_agrees_with_lp_many_cells(rasters, name, which):
    _check_min_times(rasters[name], name, which, n_far=12, n_near=6, seed=11)


# --- determinism and plotting -----------------------------------------------------------------


@slow  # compiles another rollout program (~8 s cold each)
def test_same_seed_same_raster(compiled, rasters):
    a, d = JOINTS["r2-b2"][:2]
    again = jax.device_get(compiled(a, d, seed=0))
    other = jax.device_get(compiled(a, d, seed=1))
    for field in ("min_time_reach", "min_time_brake"):
        first = getattr(rasters["r2-b2"], field)
        np.testing.assert_array_equal(getattr(again, field), first)
        assert not np.array_equal(getattr(other, field), first, equal_nan=True)


def test_plot_draws_both_fields(rasters):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2)
    for ax, which in zip(axes, SETS, strict=False):
        mesh = rasters["r3-b2"].plot(ax, which=which)
        assert mesh.get_array().count() == np.isfinite(_times(rasters["r3-b2"], which)).sum()
    plt.close(fig)


@slow  # three raster compiles (~6 s); the explorer's browser tests use the same path
def test_rasters_of_disjoint_chunks_combine_into_the_whole_raster():
    """`chunks` rolls out a part of the sequences; the parts' rasters combined by
    `combine_rasters` are the raster of all of them, bit for bit (what the explorer computes
    on two devices at once), at a joint whose rollouts ride the deflection limit."""
    kw = dict(n_cells=(16, 16), n_sequences=64, n_steps=16, n_sub=2, chunk=32)
    whole = jax.device_get(ro.rollout_raster_jit(0.6, 0.3, **kw))
    parts = [
        jax.device_get(ro.rollout_raster_jit(0.6, 0.3, chunks=c, **kw)) for c in ((0, 1), (1, 2))
    ]
    assert not np.array_equal(parts[0].mask_reach, whole.mask_reach)  # each part misses cells
    combined = ro.combine_rasters(*parts)
    for name in whole._fields:
        np.testing.assert_array_equal(
            np.asarray(getattr(combined, name)), np.asarray(getattr(whole, name))
        )
    with pytest.raises(ValueError, match="chunks"):
        ro.rollout_raster_jit(0.6, 0.3, chunks=(1, 3), **kw)
