"""Extremal rasters (reachset.extremals) against independent references.

References:
* exact polygons of R and B, `reachset.sets` (checked against LP support functions in
  test_sets.py): IoU of the rasters, cell centres classified by the polygon;
* `reachset.time_optimal` (checked against LP minimum times in test_time_optimal.py): the
  minimum time at sampled cell centres, with the tolerance "one cell's travel time + 0.5 %",
  the travel time being the spread of the solver's times over the cell's corners;
* tests/reference/lp.py: exact-ZOH LP minimum times at a few cell centres;
* tests/reference/ode.py (DOP853): the costate switching and the tangential corner arrival;
* the random-sequence rollout rasters (`reachset.rollouts`), an independent construction
  (slow).

All default rasters come from one compiled executable (joint, horizon and extent traced).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from matplotlib.path import Path

from reachset import brake_case, reach_case
from reachset import extremals as ex
from reachset.rollouts import default_extent, default_horizon
from reachset.sets import brakable_boundary, reachable_boundary
from reachset.time_optimal import batched_brake, batched_reach
from tests.reference import lp, ode
from tests.tiers import Lazy, slow, tiered

# (sqrt_esl, damping): every reaching and braking case, D = 0 and D >= 0.7 (the issue's
# example is (2.0, 0.7): B covered about 80 % with random sequences)
JOINTS = {
    "r1-b1": (2.31, 0.37),
    "r2-b2": (0.87, 0.137),
    "r3-b2": (0.417, 0.283),
    "D0-r3-b2": (0.733, 0.0),
    "r1-b2-D0.7": (2.0, 0.7),
    "r1-b2-D0.97": (1.0, 0.97),
}
# the extremes of the supported ranges: sqrt_esl 0.01 and 50, D 0 to 0.97
SLOW_JOINTS = {
    "r2-b1": (1.62, 0.213),
    "A0.01-D0.5": (0.01, 0.5),
    "A0.01-D0.97": (0.01, 0.97),
    "A50-D0": (50.0, 0.0),
    "A50-D0.97": (50.0, 0.97),
    # B is complete at t = 24.5, R needs the horizon 79: B's levels must stop at its own end
    "A50-D0.1": (50.0, 0.1),
    # B's corners are reached only tangentially, after three arcs (entry corner at D = 0.7,
    # far corner at D = 0.45): `arrival_at_corner`
    "A50-D0.7": (50.0, 0.7),
    "A50-D0.45": (50.0, 0.45),
    # B's entry corner is reached by a contact with |v| = 1 at the end of a shortened arc
    "A39-D0.78": (39.3989, 0.7826),
    # ... and by a tangency just after a switch, in a window of tau0 narrower than the search
    # grid's spacing: `_tangent_gap_across`
    "A39.4-D0.78": (39.4, 0.78),
    "r3-b2-D0.9": (0.3, 0.9),
    "D0-r2-b1": (1.37, 0.0),
    "r2-b2-D0.5": (0.25, 0.5),
    "A5-D0.6": (5.0, 0.6),
}
SETS = ("reach", "brake")
# joints where B's tangential corner arrival needs a first arc that ends just before the first
# arc's own contact with the limit (found by a scan of 14 x 9 joints: with the search grid
# straddling that contact, B's raster covered 20-46 % of B there)
HUGGING = [(1.0, 0.7), (0.7, 0.9), (0.7, 0.97), (1.5, 0.6)]
N_CELLS = (256, 256)
N_PIECES = 64  # enough windows for the default joints (ex.pieces_needed <= 64)
IOU_MIN = 0.99
BOUNDARY = {"reach": reachable_boundary, "brake": brakable_boundary}
SOLVER = {"reach": batched_reach, "brake": batched_brake}


@pytest.fixture(scope="module")
def compiled():
    fn = jax.jit(ex.extremal_raster_fn(N_CELLS, n_pieces=N_PIECES))
    a, d = JOINTS["r2-b2"]
    return fn.lower(a, d, 1.0, jnp.ones(2)).compile()


def _raster(compiled, a, d):
    return jax.device_get(compiled(a, d, float(default_horizon(a, d)), default_extent(a, d)))


@pytest.fixture(scope="module")
def rasters(compiled):
    """The rasters of JOINTS, each computed when a test first asks for it."""
    return Lazy(lambda name: _raster(compiled, *JOINTS[name]))


def _centres(raster):
    v, p = np.asarray(raster.v_edges), np.asarray(raster.p_edges)
    c = np.stack(np.meshgrid(0.5 * (v[1:] + v[:-1]), 0.5 * (p[1:] + p[:-1]), indexing="ij"), -1)
    return c, np.array([v[1] - v[0], p[1] - p[0]])


def _inside(raster, a, d, which):
    c, _ = _centres(raster)
    poly = np.asarray(BOUNDARY[which](a, d, 2048))
    return Path(poly).contains_points(c.reshape(-1, 2)).reshape(c.shape[:2])


def _field(raster, which):
    return np.asarray(raster.min_time_reach if which == "reach" else raster.min_time_brake)


def _check_iou(raster, a, d, which):
    mask = np.asarray(raster.mask_reach if which == "reach" else raster.mask_brake)
    inside = _inside(raster, a, d, which)
    iou = (mask & inside).sum() / (mask | inside).sum()
    print(f"({a}, {d}) {which}: IoU {iou:.4f}, {(inside & ~mask).sum()} missed cells")
    assert iou >= IOU_MIN


def test_joints_span_every_case():
    cases = {(int(reach_case(a, d)), int(brake_case(a, d))) for a, d in JOINTS.values()}
    assert {r for r, _ in cases} == {1, 2, 3} and {b for _, b in cases} == {1, 2}
    assert all(ex.pieces_needed(a, d) <= N_PIECES for a, d in JOINTS.values())


@slow  # the extremal raster program (~70 s to compile cold)
@pytest.mark.parametrize("which", SETS)
@pytest.mark.parametrize("name", JOINTS)
def test_raster_iou_against_exact_polygon(rasters, name, which):
    _check_iou(rasters[name], *JOINTS[name], which)


@slow  # the extremal raster program (~70 s to compile cold)
@pytest.mark.parametrize("name", JOINTS)
def test_fields_are_consistent(rasters, name):
    raster = rasters[name]
    for which in SETS:
        t = _field(raster, which)
        mask = np.asarray(raster.mask_reach if which == "reach" else raster.mask_brake)
        assert np.array_equal(mask, np.isfinite(t))
        assert np.nanmin(t) >= 0.0 and np.nanmax(t) <= float(raster.horizon)


def _solver_times(which, pts, a, d):
    sol = SOLVER[which](pts[:, 0], pts[:, 1], a, d)
    return np.where(np.asarray(sol.feasible), np.asarray(sol.t_f), np.nan)


def _check_min_times(raster, a, d, which, n, seed):
    """At n random cells whose corners all lie in the set: |raster - solver(centre)| <=
    (spread of the solver's times over the cell corners) + 0.5 % of the time."""
    c, cell = _centres(raster)
    t_r = _field(raster, which)
    rng = np.random.default_rng(seed)
    cand = np.argwhere(np.isfinite(t_r))
    pick = cand[rng.choice(len(cand), min(4 * n, len(cand)), replace=False)]
    corners = np.array([[-0.5, -0.5], [0.5, -0.5], [-0.5, 0.5], [0.5, 0.5]]) * cell
    centre = c[pick[:, 0], pick[:, 1]]
    pts = np.concatenate([centre[:, None, :], centre[:, None, :] + corners[None]], axis=1)
    t_ex = _solver_times(which, pts.reshape(-1, 2), a, d).reshape(len(pick), 5)
    whole = np.all(np.isfinite(t_ex), axis=1)
    assert whole.sum() >= n, whole.sum()
    rows = np.flatnonzero(whole)[:n]
    travel = np.max(np.abs(t_ex[rows, 1:] - t_ex[rows, :1]), axis=1)
    got = t_r[pick[rows, 0], pick[rows, 1]]
    err = np.abs(got - t_ex[rows, 0])
    tol = travel + 0.005 * t_ex[rows, 0] + 1e-9
    worst = int(np.argmax(err / tol))
    msg = (
        f"({a}, {d}) {which}: worst cell {pick[rows[worst]]} raster {got[worst]:.4f} "
        f"solver {t_ex[rows[worst], 0]:.4f} tol {tol[worst]:.4f}"
    )
    print(msg, f"median error {np.median(err):.2e}")
    assert np.all(err <= tol), msg


# every case, both sets: the cases that once missed (r2-b2 and r3-b2 braking next to the
# limit: the push from the far corner; D = 0.97 braking: the K-gon's overshoot) are included
SOLVER_CASES = [(name, which) for name in JOINTS for which in SETS]


@slow  # the solver's two window programs take ~2 min to trace and compile cold
@pytest.mark.parametrize("name, which", SOLVER_CASES)
def test_min_time_agrees_with_exact_solver(rasters, name, which):
    _check_min_times(rasters[name], *JOINTS[name], which, n=24, seed=1)


# joints where a class of cells was once off (theory.md, "Where the levels lie", "Pushes end at
# their next contact"): boundary cells at (1, 0.2) B; cells next to the opposite limit at
# (0.3, 0.6) R and (0.05, 0.9) R; early cells at (0.05, 0.9) R, (0.7, 0.97) R, (0.15, 0) B;
# and the solver's false "infeasible" next to Lambda's corner at (0.05, 0.9) B
# (tests/test_time_optimal.py, "first arcs past the corner")
EVERY_CELL_JOINTS = [
    ((1.0, 0.2), "brake"),
    ((1.0, 0.2), "reach"),
    ((2.31, 0.37), "brake"),
    ((0.3, 0.6), "reach"),
    ((0.15, 0.0), "brake"),
    ((0.7, 0.97), "reach"),
    ((0.05, 0.9), "reach"),
    ((0.05, 0.9), "brake"),
]


@slow  # the solver on every covered cell and its corners (~250,000 states, 30-60 s a joint)
@pytest.mark.parametrize(("joint", "which"), EVERY_CELL_JOINTS)
def test_min_time_on_every_cell_agrees_with_exact_solver(joint, which):
    """Every covered cell of the default 256 x 256 raster (`extremal_raster`) wholly inside the
    exact set is solved at its centre, and every one whose centre the solver brakes or
    reaches has |raster - solver(centre)| <= the spread of the solver's times over the cell's
    corners in the set + 0.5 % (the issue's "one cell's travel time"); cells cut by the
    boundary included. At (1, 0.2) a cell whose centre lies 3e-8 inside B got
    4.10 against 3.30 before `extremals.TIME_SLACK`; the other joints failed before the
    levels were placed by the sets' growth or the pushes ended at their next contact."""
    a, d = joint
    raster = jax.device_get(ex.extremal_raster(a, d))
    c, cell = _centres(raster)
    t_r = _field(raster, which)
    idx = np.argwhere(np.isfinite(t_r))
    corners = np.array([[0, 0], [-0.5, -0.5], [0.5, -0.5], [-0.5, 0.5], [0.5, 0.5]]) * cell
    pts = c[idx[:, 0], idx[:, 1]][:, None, :] + corners[None]
    t_ex = _solver_times(which, pts.reshape(-1, 2), a, d).reshape(len(idx), 5)
    solved = np.isfinite(t_ex[:, 0])
    # a covered centre the solver finds no path for lies in a cell cut by the exact boundary
    # (the raster's K-gon overshoots it): every cell wholly inside the exact set is solved
    whole = Path(np.asarray(BOUNDARY[which](a, d, 2048))).contains_points(pts.reshape(-1, 2))
    whole = np.all(whole.reshape(len(idx), 5), axis=1)
    assert not np.any(whole & ~solved), pts[whole & ~solved][:, 0]
    got = t_r[idx[solved, 0], idx[solved, 1]]
    some = np.isfinite(t_ex[solved, 1:])
    diff = np.abs(t_ex[solved, 1:] - t_ex[solved, :1])
    spread = np.max(np.where(some, diff, 0.0), axis=1)
    err = np.abs(got - t_ex[solved, 0])
    tol = spread + 0.005 * t_ex[solved, 0] + 1e-9
    worst = int(np.argmax(err / tol))
    cut = int(np.sum(~np.all(some, axis=1)))
    print(
        f"{joint} {which}: {solved.sum()} cells ({cut} cut by the boundary), worst "
        f"{got[worst]:.4f} vs {t_ex[solved][worst, 0]:.4f} (tol {tol[worst]:.4f}), median "
        f"error {np.median(err):.1e}"
    )
    assert np.all(err <= tol), (got[worst], t_ex[solved][worst], tol[worst])


@slow  # the extremal raster program (~70 s to compile cold)
@pytest.mark.parametrize(
    "name, which",
    tiered([(n, w) for n in ("r2-b2", "r1-b2-D0.7") for w in SETS], [("r1-b2-D0.7", "brake")]),
)
def test_min_time_agrees_with_lp(rasters, name, which):
    """Exact-ZOH LP minimum time (upper bound on the continuous one by 1-2 steps) at two
    cell centres: within 2 LP steps + 0.5 % + the raster's own spread to its neighbours."""
    a, d = JOINTS[name]
    raster = rasters[name]
    c, _ = _centres(raster)
    t_r = _field(raster, which)
    rng = np.random.default_rng(7)
    ok = np.isfinite(t_r) & (t_r > 0.5)
    ok[1:-1, 1:-1] &= (
        np.isfinite(t_r[:-2, 1:-1])
        & np.isfinite(t_r[2:, 1:-1])
        & np.isfinite(t_r[1:-1, :-2])
        & np.isfinite(t_r[1:-1, 2:])
    )
    cand = np.argwhere(ok[1:-1, 1:-1]) + 1
    dt = 0.02
    ref = lp.min_time_reach if which == "reach" else lp.min_time_brake
    for iv, ip in cand[rng.choice(len(cand), 2, replace=False)]:
        t = float(t_r[iv, ip])
        spread = np.nanmax(np.abs(t_r[iv - 1 : iv + 2, ip - 1 : ip + 2] - t))
        t_lp = ref(c[iv, ip], a, d, dt, 1.2 * t + 0.5)
        print(f"{name} {which} cell ({iv},{ip}): raster {t:.4f} LP {t_lp:.4f}")
        assert abs(t - t_lp) <= 2 * dt + 0.005 * t_lp + spread


@pytest.mark.parametrize("damping", tiered([0.0, 0.3, 0.9], [0.3]))
def test_costate_switch_is_the_zero_of_the_switching_function(damping):
    """sigma(t) = (2D, 1) . expm(-A^T t) lambda0 (scipy), sign s0 at 0+ and first zero tau0."""
    a_mat = np.array([[-2.0 * damping, 1.0], [-1.0, 0.0]])
    b = np.array([2.0 * damping, 1.0])
    for theta in np.linspace(0.1, 2 * np.pi, 7):
        s0, tau0 = (float(x) for x in ex.costate_switch(theta, damping))
        lam0 = np.array([np.cos(theta), np.sin(theta)])

        def sigma(t, lam0=lam0):
            return b @ scipy.linalg.expm(-a_mat.T * t) @ lam0

        ts = np.linspace(1e-6, tau0 * (1 - 1e-6), 200)
        assert all(np.sign(sigma(t)) == s0 for t in ts)
        assert abs(sigma(tau0)) <= 1e-9 * max(1.0, abs(sigma(0.0)))
        assert np.sign(sigma(tau0 * (1 + 1e-4) + 1e-6)) == -s0


CORNER_JIT = jax.jit(ex.corner_arrival)
ARRIVAL_JIT = jax.jit(ex.arrival_at_corner)


def _replay_arrival(a, d, v_corner, t_c, tau0, s_first, n_full):
    """DOP853 replay of an arrival at (v_corner, -A), backward in time: s_first for tau0, then
    n_full half-period arcs and a last one up to t_c, of alternating input (the last one's
    input is v_corner for a tangential arrival, -v_corner for a contact at |v| = 1). It lands
    on the corner and no arc leaves |p| <= A."""
    assert np.isfinite(t_c)
    h = np.pi / np.sqrt(1.0 - d * d)
    n_full = int(n_full)
    arcs = [(s_first, tau0)] + [(s_first * (-1) ** (k + 1), h) for k in range(n_full + 1)]
    arcs[-1] = (arcs[-1][0], t_c - tau0 - n_full * h)
    assert 0.0 <= arcs[-1][1] <= h * (1 + 1e-9)
    x = np.zeros(2)
    for s, dur in arcs:
        assert ode.arc_max(x, s, d, -dur, lambda y: np.abs(y[1]))[0] <= a * (1 + 1e-7)
        x = ode.integrate(x, s, -dur, d)
    np.testing.assert_allclose(x, [v_corner, -a], atol=1e-7 * max(1.0, a))


def _replayed_corner_arrival(a, d):
    """B's corner arrival (v_c, p_c, t_c), replayed by DOP853 (`_replay_arrival`)."""
    v_c, p_c, t_c, tau0, s_first, n_full = (float(x) for x in CORNER_JIT(a, d, -1.0))
    _replay_arrival(a, d, v_c, t_c, tau0, s_first, n_full)
    return v_c, p_c, t_c


@slow  # the exact solver's first window: ~1 min to trace and compile cold
@pytest.mark.parametrize(
    "a, d",
    [(2.0, 0.7), (1.0, 0.97), (50.0, 0.97), (50.0, 0.7), (39.3989, 0.7826), (39.4, 0.78), *HUGGING],
)
def test_corner_arrival_replayed_by_dop853(a, d):
    """Backward (B): the arcs of the arrival, replayed by DOP853, land on (v_c, -A) with
    p' = 0 and never leave |p| <= A; the exact solver's braking time of the corner is t_c.
    At (50, 0.7) the arrival takes three arcs; at (39.3989, 0.7826) it is a contact with |v| = 1
    at the end of a second arc shorter than pi/wd."""
    v_c, p_c, t_c = _replayed_corner_arrival(a, d)
    t_ex = _solver_times("brake", np.array([[v_c, p_c * (1 - 1e-9)]]), a, d)[0]
    assert abs(t_ex - t_c) <= 1e-5 * t_c


@slow  # the exact solver's first window: ~1 min to trace and compile cold
@pytest.mark.parametrize("a, d", [(50.0, 0.45), (20.0, 0.45)])
def test_far_corner_arrival_at_corner(a, d):
    """Backward at (50, 0.45) no contact admits a ride and the entry corner is never touched:
    B's paths through the far corner (+1, -A) arrive there tangentially (three arcs). DOP853
    replays the arrival; the exact solver's braking time of that corner is its time."""
    t_c, tau0, s_first, n_full = (float(x) for x in ARRIVAL_JIT(a, d, -1.0, 1.0))
    _replay_arrival(a, d, 1.0, t_c, tau0, s_first, n_full)
    t_ex = _solver_times("brake", np.array([[1.0, -a * (1 - 1e-9)]]), a, d)[0]
    assert abs(t_ex - t_c) <= 1e-5 * t_c


@pytest.mark.parametrize("a, d", tiered(HUGGING, HUGGING[:1]))
def test_corner_arrival_next_to_the_first_contact(a, d):
    """The two-arc tangential arrival exists there: DOP853 replays it onto (v_c, -A), both
    arcs inside |p| <= A (its first arc ends just before that arc's contact with the limit)."""
    _replayed_corner_arrival(a, d)


def test_corner_arrival_just_after_a_switch():
    """At (39.4, 0.78) the arrival's tangency comes 0.0017 after a switch (-1 for 0.529, +1
    for pi/wd, -1), in a window of tau0 narrower than the search grid's spacing: it is found
    (`_tangent_gap_across`), after one full arc, and DOP853 replays it onto (-1, -A)."""
    v_c, _, t_c, tau0, s_first, n_full = (float(x) for x in CORNER_JIT(39.4, 0.78, -1.0))
    assert (v_c, s_first, n_full) == (-1.0, -1.0, 1.0)
    h = np.pi / np.sqrt(1.0 - 0.78**2)
    assert 0.0 < t_c - tau0 - h < 0.01  # the last arc is short
    _replay_arrival(39.4, 0.78, v_c, t_c, tau0, s_first, n_full)


@slow  # a raster program of medium sizes (~1 min to compile cold)
def test_raster_where_the_arrival_hugs_the_contact():
    """IoU and minimum times against the exact polygons and solver at the HUGGING joints."""
    fn = jax.jit(ex.extremal_raster_fn((64, 64), 64, 512, (256, 16, 8, 64, 128), N_PIECES))
    for a, d in HUGGING:
        raster = jax.device_get(fn(a, d, float(default_horizon(a, d)), default_extent(a, d)))
        for which in SETS:
            _check_iou(raster, a, d, which)
            _check_min_times(raster, a, d, which, n=12, seed=5)


@slow  # the extremal raster program (~70 s to compile cold)
def test_plot_draws_both_fields(rasters):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2)
    for ax, which in zip(axes, SETS, strict=True):
        mesh = rasters["r1-b2-D0.7"].plot(ax, which=which)
        assert mesh.get_array().count() == np.isfinite(_field(rasters["r1-b2-D0.7"], which)).sum()
    plt.close(fig)


# --- slow: the extremes of the supported ranges, a dense grid, the random families ------------


# joints where one set covers only a few cells of the default extent (that of R and B
# together): at sqrt_esl = 50, D = 0.97 R spans 4 of 256 x 256 cells (B reaches |v| ~ 170),
# (16 cells at D = 0.45 and 0.7), so its checks there take a raster on R's own bounding box
# (enlarged by 4 %)
OWN_EXTENT = {
    ("A50-D0.97", "reach"),
    ("A50-D0.7", "reach"),
    ("A50-D0.45", "reach"),
    ("A39-D0.78", "reach"),
    ("A39.4-D0.78", "reach"),
}


def _own_extent(a, d, which, margin=0.04):
    return (1.0 + margin) * np.max(np.abs(np.asarray(BOUNDARY[which](a, d, 2048))), axis=0)


@pytest.fixture(scope="module")
def slow_rasters():
    out = {
        name: jax.device_get(ex.extremal_raster(a, d, n_cells=N_CELLS))
        for name, (a, d) in SLOW_JOINTS.items()
    }
    for name, which in OWN_EXTENT:
        a, d = SLOW_JOINTS[name]
        extent = _own_extent(a, d, which)
        out[name, which] = jax.device_get(ex.extremal_raster(a, d, n_cells=N_CELLS, extent=extent))
    return out


def _slow_raster(slow_rasters, name, which):
    return slow_rasters.get((name, which), slow_rasters[name])


@pytest.mark.slow
@pytest.mark.parametrize("which", SETS)
@pytest.mark.parametrize("name", SLOW_JOINTS)
def test_raster_iou_at_range_extremes(slow_rasters, name, which):
    _check_iou(_slow_raster(slow_rasters, name, which), *SLOW_JOINTS[name], which)


@pytest.mark.slow
@pytest.mark.parametrize("which", SETS)
@pytest.mark.parametrize("name", SLOW_JOINTS)
def test_min_time_at_range_extremes(slow_rasters, name, which):
    _check_min_times(_slow_raster(slow_rasters, name, which), *SLOW_JOINTS[name], which, 24, 3)


@pytest.mark.slow
@pytest.mark.parametrize("d", [0.0, 0.2, 0.45, 0.7, 0.85, 0.97])
def test_raster_iou_dense_grid(d):
    for a in (0.01, 0.1, 0.5, 1.0, 2.0, 5.0, 20.0, 50.0):
        raster = jax.device_get(ex.extremal_raster(a, d, n_cells=N_CELLS))
        for which in SETS:
            _check_iou(raster, a, d, which)


@pytest.mark.slow
def test_random_sequence_rasters_agree():
    """The random-sequence rollout raster (independent construction, upper bounds per cell)
    never beats the extremal field by more than a level step plus 0.5 %, and covers no cell
    that the extremal raster misses away from the boundary."""
    from reachset.rollouts import rollout_raster_jit

    a, d = JOINTS["r2-b2"]
    rnd = jax.device_get(rollout_raster_jit(a, d, n_cells=N_CELLS, n_sequences=32768))
    ext = jax.device_get(ex.extremal_raster(a, d, n_cells=N_CELLS))
    step = float(ext.horizon) / (ex.N_LEVELS - 1)
    for which in SETS:
        t_rnd, t_ext = _field(rnd, which), _field(ext, which)
        both = np.isfinite(t_rnd) & np.isfinite(t_ext)
        assert np.all(t_ext[both] <= t_rnd[both] * 1.005 + step)
        only_rnd = np.isfinite(t_rnd) & ~np.isfinite(t_ext)
        assert only_rnd.sum() <= 0.01 * np.isfinite(t_ext).sum()


@pytest.mark.slow
@pytest.mark.parametrize("which", SETS)
def test_far_corner_time_is_the_solvers(which):
    """The push family starts at the far corner of the limit at the earliest time an extremal
    gets there: never before the exact solver's time of that corner (that would be a bug),
    and not far after it. Measured with these small families: braking within 1 %, reaching
    3.0 % late (1.9924 against 1.9346; the earliest ride to the corner, not the optimal
    path to it), so the bound is 5 %."""
    a, d = JOINTS["r2-b2"]
    direction = 1.0 if which == "reach" else -1.0
    pieces = jax.jit(
        lambda a, d, hz: ex.extremal_pieces(a, d, direction, hz, (256, 32, 24), 64),
    )(a, d, float(default_horizon(a, d)))
    t_far, v_far, p_far = (float(x) for x in ex.far_corner_time(pieces, a, direction))
    assert np.isfinite(t_far) and abs(v_far) == 1.0 and abs(p_far) == a
    # just inside the slab: the solver's time of the corner itself
    t_ex = _solver_times(which, np.array([[v_far, p_far * (1 - 1e-9)]]), a, d)[0]
    print(f"({a}, {d}) {which}: far corner ({v_far}, {p_far}) t {t_far:.5f} solver {t_ex:.5f}")
    assert t_ex * (1 - 1e-6) <= t_far <= 1.05 * t_ex


# --- the fast paths against the plain ones they replace (small sizes: a few seconds) ----------

SMALL = (64, 8, 4)  # (n_bang, n_first, n_ride)


@pytest.fixture(scope="module")
def small_pieces():
    """Pieces of every family of the small sizes, forward and backward, at a joint where
    rides, corners and early ends all occur (r2-b2)."""
    a, d = JOINTS["r2-b2"]
    hz = float(default_horizon(a, d))
    fn = jax.jit(lambda a, d, hz, m: ex.extremal_pieces(a, d, m, hz, SMALL, 32), static_argnums=3)
    return Lazy(lambda m: jax.device_get(fn(a, d, hz, m)))


# slow: compiles of 12-24 s each on the 2-core machine (the default suite keeps 5 minutes)
DIRECTIONS = tiered([1.0, -1.0], [])


# backward in the default tier: the batch of both kinds (from rest and from a start) and the
# fast flows, which the extremal raster uses, are checked in every run
@pytest.mark.parametrize("direction", tiered([1.0, -1.0], [-1.0]))
def test_batched_pieces_equal_the_full_scan(direction):
    """`rollout_pieces_batch` (stops when every rollout has ended) gives the pieces of
    `rollout_pieces` (all n_pieces windows), bit for bit, from the origin and from a start."""
    from reachset.rollouts import rollout_pieces, rollout_pieces_batch

    a, d = JOINTS["r2-b2"]
    hz = float(default_horizon(a, d))
    seqs = ex.ride_sequences(jnp.linspace(0.1, 3.0, 8).reshape(2, 4), d, direction, 3)
    n = seqs.s0.shape[0]
    start = (jnp.linspace(0.5, 2.0, n), jnp.linspace(-1.0, 1.0, n), jnp.full(n, -a))
    for st in (None, start):
        full = jax.jit(jax.vmap(lambda q, *x: rollout_pieces(q, a, d, hz, 32, x if x else None)))(
            seqs, *(st or ())
        )
        fast = jax.jit(lambda q, *x: rollout_pieces_batch(q, a, d, hz, 32, x if x else None))(
            seqs, *(st or ())
        )
        for x, y in zip(full, fast, strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert np.any(np.asarray(fast.kind) == 1)  # some rollouts ride the limit
    # one batch of both kinds (`from_rest`: the first half from the origin, the rest from
    # their start) gives the pieces of the two batches, bit for bit
    at_rest = np.arange(n) < n // 2
    both = jax.jit(lambda q, *x: rollout_pieces_batch(q, a, d, hz, 32, x, jnp.asarray(at_rest)))(
        seqs, *start
    )
    for st, rows in ((None, at_rest), (start, ~at_rest)):
        alone = jax.jit(lambda q, *x: rollout_pieces_batch(q, a, d, hz, 32, x if x else None))(
            seqs, *(st or ())
        )
        for x, y in zip(alone, both, strict=True):
            np.testing.assert_array_equal(np.asarray(x)[rows], np.asarray(y)[rows])
    # the vectorizable sin/cos/atan2 (fast, the extremal raster's) against libm's: the same
    # kinds, times and states to rounding
    for st in (None, start):
        libm, quick = (
            jax.jit(
                lambda q, *x, f=f: rollout_pieces_batch(q, a, d, hz, 32, x if x else None, fast=f)
            )(seqs, *(st or ()))
            for f in (False, True)
        )
        np.testing.assert_array_equal(np.asarray(libm.kind), np.asarray(quick.kind))
        for name in ("t0", "v0", "p0", "s"):
            x, y = np.asarray(getattr(libm, name)), np.asarray(getattr(quick, name))
            np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-12, err_msg=name)


def _brute_support(pieces, direction, a, d, t_levels, scale, dirs, since=None):
    """numpy's max of dirs . (v / scale_v, p / scale_p) over every extremal at every level
    (states from `rollouts.state_at`; an extremal stands at the origin before its start, and
    before `since` where given), cumulated over the levels."""
    from reachset.rollouts import state_at

    def one(pc, t):
        st = state_at(pc, jnp.clip(t, pc.t0[0], pc.t0[-1]), direction, a, d)
        early = t < pc.t0[0]
        return jnp.where(early, 0.0, st.v), jnp.where(early, 0.0, st.p)

    states = jax.jit(jax.vmap(lambda t: jax.vmap(lambda pc: one(pc, t))(pieces)))(t_levels)
    since = np.full(pieces.t0.shape[0], -np.inf) if since is None else np.asarray(since)
    ref, acc = [], np.full(dirs.shape[0], -np.inf)
    for t, v, p in zip(np.asarray(t_levels), *(np.asarray(x) for x in states), strict=True):
        pts = np.stack([v / scale[0], p / scale[1]], axis=1)
        pts = np.where((t >= since)[:, None], pts, 0.0)  # before `since`: at the origin
        acc = np.maximum(acc, np.max(pts @ np.asarray(dirs).T, axis=0))
        ref.append(acc)
    return np.array(ref)


def _test_levels(pieces):
    """24 levels to 1.1 times the last finite end (B has extremals whose corner is never
    reached, t0 = inf: a level at inf made every support NaN, which equalled NaN)."""
    t_end = np.asarray(pieces.t0[:, -1])
    return jnp.linspace(0.0, float(np.max(t_end[np.isfinite(t_end)])) * 1.1, 24)


@pytest.mark.parametrize("direction", DIRECTIONS)
def test_support_levels_equal_brute_force(small_pieces, direction):
    """`support_levels` (live extremals only, chunks inside the previous level skipped)
    against numpy's max over every extremal at every level (states from
    `rollouts.state_at`), cumulated over the levels."""

    a, d = JOINTS["r2-b2"]
    pieces = small_pieces[direction]
    scale = np.asarray(default_extent(a, d))
    t_levels = _test_levels(pieces)
    dirs = ex.directions(64)
    h = np.asarray(ex.support_levels(pieces, direction, a, d, t_levels, scale, dirs, chunk=16))
    assert np.any(ex.last_levels(pieces, t_levels) < len(t_levels) // 2)  # some end early

    ref = _brute_support(pieces, direction, a, d, t_levels, scale, dirs)
    assert np.all(np.isfinite(h))
    np.testing.assert_allclose(h, ref, rtol=0, atol=1e-13)


@pytest.mark.parametrize("direction", DIRECTIONS)
def test_support_levels_leave_out_dormant_extremals(small_pieces, direction):
    """With `since` (`ride_dormancy`: the ride families before their first contact),
    `support_levels` equals numpy's max over the extremals at the levels, each taken to stand
    at the origin before its time `since`, cumulated; and leaving the rides out before their
    contact moves no support by more than 1e-3 of the raster's half-width (a 256-cell raster's
    cell is 7.8e-3): the bang family traces those states already."""

    a, d = JOINTS["r2-b2"]
    pieces = small_pieces[direction]
    scale = np.asarray(default_extent(a, d))
    t_levels = _test_levels(pieces)
    dirs = ex.directions(64)
    since = np.asarray(ex.ride_dormancy(pieces, a, ex.leave_sizes(a, SMALL)))
    n_bang, n_first, n_ride = SMALL
    rides = slice(2 * n_bang, 2 * n_bang + 4 * n_first * n_ride)
    assert np.all(since[rides] > 0.0) and np.all(np.isfinite(since[rides]))
    assert np.all(since[: 2 * n_bang] == 0.0)
    h = np.asarray(
        ex.support_levels(pieces, direction, a, d, t_levels, scale, dirs, chunk=16, since=since)
    )

    ref = _brute_support(pieces, direction, a, d, t_levels, scale, dirs, since)
    assert np.all(np.isfinite(h))
    np.testing.assert_allclose(h, ref, rtol=0, atol=1e-13)
    full = np.asarray(ex.support_levels(pieces, direction, a, d, t_levels, scale, dirs, chunk=16))
    assert np.all(h <= full + 1e-13)
    assert np.max(full - h) <= 1e-3, np.max(full - h)
