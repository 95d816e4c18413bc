"""reachset.design and `reachset design`: gradients against central finite differences, optima
against a dense brute-force sweep, bad input (docs/design.md).

The brute-force reference shares no code with the optimizer: it evaluates the objective with the
package's plain functions (`reachset.eps_max`, `reachset.areas`) on a dense grid, decides the
constraints by the exact labels (`reachset.regions.label`: direct case tests and the corner
criterion of R subset of B), and takes the best admissible grid point. The heavier problems
(minimum times, two free parameters) are in tests/test_design_slow.py.
"""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reachset as rs
from reachset import areas, regions
from reachset.design import Problem, implicit, solve
from reachset.design import quantities as Q
from sweeps.cli import main
from tests.tiers import slow

# --- brute force (independent of reachset.design) ---------------------------------------------


def physical_to_normalized(k, m, dj, phi, u):
    """docs/theory.md: omega = sqrt(K/M), D = D_J/(2 sqrt(K M)), sqrt_esl = omega phi / u."""
    omega = np.sqrt(k / m)
    return omega * phi / u, dj / (2 * np.sqrt(k * m)), omega


@jax.jit
def _labels(a, d):
    return jax.vmap(regions.label)(a, d)


@jax.jit
def _reach_area(a, d):
    return jax.vmap(areas.reachable_area)(a, d)


@jax.jit
def _brake_area(a, d):
    return jax.vmap(areas.brakable_area)(a, d)


def brute_force(fixed, free, objective, sense, checks, n=2001):
    """Best admissible point of a dense grid (log axes for positive lower bounds).

    checks: list of fn(values: dict of arrays) -> bool array. Returns (best value, best
    parameters dict, grid steps in log/linear units per free name), or (None, None, steps)."""
    names = list(free)
    axes = []
    for name in names:
        lo, hi = free[name]
        axes.append(np.geomspace(lo, hi, n) if lo > 0 else np.linspace(lo, hi, n))
    mesh = np.meshgrid(*axes, indexing="ij")
    vals = {k: np.full(mesh[0].shape, float(v)) for k, v in fixed.items()}
    vals.update(dict(zip(names, mesh, strict=True)))
    a, d, omega = physical_to_normalized(
        vals["stiffness"], vals["inertia"], vals["joint-damping"], vals["phi-max"], vals["u-max"]
    )
    shape = a.shape
    a, d, omega = a.ravel(), d.ravel(), omega.ravel()
    ok = (d <= 0.999) & (a >= 1e-3) & (a <= 1e3)
    a_s, d_s = np.where(ok, a, 1.0), np.where(ok, d, 0.1)
    r, b, s, reg = (np.asarray(x) for x in _labels(jnp.asarray(a_s), jnp.asarray(d_s)))
    u = vals["u-max"].ravel()
    out = {
        "a": a,
        "d": d,
        "reach": r,
        "brake": b,
        "subset": s.astype(bool),
        "region": reg,
        "qdot_max": u * np.asarray(rs.eps_max(a_s, d_s)),
    }
    if objective in ("reach_area", "brake_area") or any("area" in str(c) for c in checks):
        factor = u * u / omega
        out["reach_area"] = np.asarray(_reach_area(jnp.asarray(a_s), jnp.asarray(d_s))) * factor
        out["brake_area"] = np.asarray(_brake_area(jnp.asarray(a_s), jnp.asarray(d_s))) * factor
    for name in Q.NAMES:
        out[name] = vals[name].ravel()
    for check in checks:
        ok = ok & check(out)
    steps = {
        nm: (math.log(free[nm][1] / free[nm][0]) if free[nm][0] > 0 else free[nm][1] - free[nm][0])
        / (n - 1)
        for nm in names
    }
    if not ok.any():
        return None, None, steps
    obj = out[objective]
    i = (
        np.argmax(np.where(ok, obj, -np.inf))
        if sense == "maximize"
        else np.argmin(np.where(ok, obj, np.inf))
    )
    del shape
    return float(obj[i]), {nm: float(out[nm][i]) for nm in names}, steps


def assert_matches_sweep(design, best, where, steps, sense, rtol=1e-9, cells=1.5):
    """The optimum equals or beats the sweep's best point, and lies within its grid spacing."""
    assert design.feasible, design.reason
    value = design.objective["value"]
    if sense == "maximize":
        assert value >= best - rtol * abs(best)
    else:
        assert value <= best + rtol * abs(best)
    for name, x in where.items():
        lo = design.problem.free[name][0]
        got = design.optimum[name]
        dist = abs(math.log(got / x)) if lo > 0 else abs(got - x)
        assert dist <= cells * steps[name], (name, got, x)


# --- gradients ---------------------------------------------------------------------------------


def rel_err(g, fd):
    return abs(g - fd) / max(abs(fd), 1e-3)


# (sqrt_esl, D): every reach case and brake case, and both sides of R subset of B
POINTS = [
    (0.3, 0.2),  # r3, b2, subset
    (0.3, 0.05),  # r3, b2, not subset
    (1.5, 0.1),  # r2, b2 / b1 edge region
    (2.5, 0.3),  # r2, b1, subset
    (8.0, 0.25),  # r1, b1
    (1.0, 0.0),  # D = 0
    (1.2, 0.95),  # D near 1
    (0.05, 0.4),  # small sqrt_esl
    (300.0, 0.6),  # large sqrt_esl
]


def _scalars(x):
    aa, dd = jnp.exp(x[0]), x[1]
    m = Q.case_margins(aa, dd)
    return jnp.stack(
        [Q.qdot_max(aa, dd), Q.reach_area(aa, dd), Q.brake_area(aa, dd)]
        + [m[k] for k in ("r1", "r2", "r3", "b1", "b2", "subset")]
    )


_SCALARS = jax.jit(jax.vmap(_scalars))
_JACOBIAN = jax.jit(jax.vmap(jax.jacrev(_scalars)))  # reverse mode: jax.grad per output


def _check_gradients(points):
    """jax.grad (reverse mode) of `_scalars` against central differences in (log sqrt_esl,
    D) at `points`, 1e-6 relative (one-sided, 1e-4, in D at D = 0)."""
    x = np.array([[math.log(a), d] for a, d in points])
    jac = np.asarray(_JACOBIAN(jnp.asarray(x)))
    for i in range(2):
        h = np.where(x[:, 1] > 0, np.minimum(1e-6, (1 - x[:, 1]) / 10), 1e-6)
        e = np.zeros_like(x)
        e[:, i] = h
        # D = 0 is the edge of the domain: one-sided differences there
        lo = np.where((x[:, 1] == 0)[:, None] & (i == 1), x, x - e)
        width = np.where((x[:, 1] == 0) & (i == 1), 1.0, 2.0) * h
        fd = np.asarray(_SCALARS(jnp.asarray(x + e))) - np.asarray(_SCALARS(jnp.asarray(lo)))
        fd = fd / width[:, None]
        for p in range(len(points)):
            for k in range(fd.shape[1]):
                if not (np.isfinite(fd[p, k]) and np.isfinite(jac[p, k, i])):
                    continue
                if (x[p, 1] == 0) & (i == 1):
                    assert rel_err(jac[p, k, i], fd[p, k]) <= 1e-4, (points[p], k, i)
                    continue
                assert rel_err(jac[p, k, i], fd[p, k]) <= 1e-6, (points[p], k, i)


@pytest.mark.slow
def test_closed_form_and_area_gradients_match_finite_differences():
    """jax.grad of qdot_max, both areas and every case margin (r12, r23, b12, rsubb inside)
    against central differences in (log sqrt_esl, D) at POINTS (every case, D = 0, D near 1,
    small and large sqrt_esl); 1e-6 relative."""
    _check_gradients(POINTS)


@pytest.mark.slow
def test_gradients_in_every_region_and_near_every_boundary():
    """The same check at one point inside each of the regions I..VIII (the middle point of
    each region on a 48 x 48 grid in (log sqrt_esl, D), labelled by `regions.label`) and at
    1e-3 relative on both sides of r12, r23, b12 and rsubb (D = 0.1, 0.2; b12 at 0.3)."""
    aa, dd = np.meshgrid(np.geomspace(0.05, 50.0, 48), np.linspace(0.01, 0.95, 48))
    aa, dd = aa.ravel(), dd.ravel()
    reg = np.asarray(_labels(jnp.asarray(aa), jnp.asarray(dd))[3])
    points = []
    for r in range(1, 9):
        idx = np.nonzero(reg == r)[0]
        assert len(idx), f"region {regions.REGION_NAMES[r]} not on the grid"
        i = idx[len(idx) // 2]
        points.append((float(aa[i]), float(dd[i])))
    from reachset import closed_forms as cf

    for d in (0.1, 0.2):
        for bound in (cf.sqrt_esl_r12(d), cf.sqrt_esl_r23(d), regions.rsubb(d)):
            points += [(float(bound) * (1 - 1e-3), d), (float(bound) * (1 + 1e-3), d)]
    b12 = float(cf.sqrt_esl_b12(0.3))
    points += [(b12 * (1 - 1e-3), 0.3), (b12 * (1 + 1e-3), 0.3)]
    assert all(math.isfinite(a) and a > 0 for a, _ in points), points
    _check_gradients(points)


_RSUBB_GRAD = jax.jit(jax.vmap(jax.grad(implicit.rsubb)))
_RSUBB = jax.jit(jax.vmap(regions.rsubb))


@pytest.mark.slow
def test_rsubb_gradient_by_implicit_differentiation():
    """d rsubb / dD (IFT on the corner equation) against central differences of the
    bisection itself (regions.rsubb), from small D to just below its zero (~0.28)."""
    d = jnp.array([0.02, 0.08, 0.15, 0.25, 0.27])
    g = np.asarray(_RSUBB_GRAD(d))
    h = 1e-6 * d
    fd = (np.asarray(_RSUBB(d + h)) - np.asarray(_RSUBB(d - h))) / (2 * np.asarray(h))
    for gi, fi in zip(g, fd, strict=True):
        assert rel_err(gi, fi) <= 1e-6


@pytest.mark.slow
def test_rsubb_ends_are_finite_in_the_margin():
    """At D = 0 rsubb = inf and above ~0.28 it is 0: the subset margin is -1 and +1 there,
    with finite (zero) gradients."""
    margin = jax.jit(jax.vmap(jax.value_and_grad(lambda d: Q.case_margins(1.0, d)["subset"])))
    m, g = (np.asarray(x) for x in margin(jnp.array([0.0, 0.5])))
    assert m == pytest.approx([-1 - Q.STRICT, 1 - Q.STRICT])
    assert np.all(np.isfinite(g))


def test_normalization_agrees_with_joint_physical():
    x = jnp.array([300.0, 0.7, 2.0, 0.1, 2.0])
    a, d, omega = (float(v) for v in Q.normalized(x))
    j = rs.Joint.physical(300.0, 0.7, 0.1, 2.0, joint_damping=2.0)
    assert (a, d, omega) == pytest.approx(
        (float(j.sqrt_esl), float(j.damping), float(j.omega)), rel=1e-14
    )


# --- optima against the dense sweep -----------------------------------------------------------

USER = {"inertia": 0.8, "joint-damping": 5.0, "phi-max": 0.15, "u-max": 2.5}


@slow  # the design solve (~14 s)
def test_user_question_r_subset_b_active():
    """The new user's question: K in 100..2000 maximizing qdot_max with R subset of B. The
    constraint binds; the optimum beats the 2001-point sweep's best and lies within one cell."""
    free = {"stiffness": (100.0, 2000.0)}
    design = solve(Problem.make(USER, free, "qdot_max", "maximize", ["r_subset_b"]))
    best, where, steps = brute_force(USER, free, "qdot_max", "maximize", [lambda o: o["subset"]])
    assert_matches_sweep(design, best, where, steps, "maximize")
    assert "r_subset_b" in design.active
    assert design.cases["r_subset_b"]


@slow  # a design solve through the CLI (~10 s cold)
@pytest.mark.parametrize("with_plot", [False, True])
def test_json_and_netcdf_outputs(tmp_path, with_plot):
    out, plot = tmp_path / "d.nc", tmp_path / "d.png"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(
            [
                "design", "--inertia", "0.8", "--joint-damping", "5", "--phi-max", "0.15",
                "--u-max", "2.5", "--free", "stiffness=100:2000", "--maximize", "qdot_max",
                "--require", "r_subset_b", "--json", "--out", str(out),
            ] + (["--plot", str(plot)] if with_plot else [])
        )  # fmt: skip
    assert rc == 0
    d = json.loads(buf.getvalue())
    assert set(d) >= {"optimum", "objective", "normalized", "region", "cases", "active"}
    assert set(d["optimum"]) == set(Q.NAMES) and d["feasible"] is True
    assert d["region"] == "IV" and d["active"] == ["r_subset_b"]
    import xarray as xr

    ds = xr.open_dataset(out)
    assert ds.attrs["Conventions"] == "CF-1.10"
    for name in list(ds.data_vars) + list(ds.coords):
        assert "units" in ds[name].attrs and "long_name" in ds[name].attrs, name
    assert "flag_meanings" in ds["region"].attrs
    assert float(ds["stiffness"]) == pytest.approx(d["optimum"]["stiffness"])
    assert plot.stat().st_size > 1000 if with_plot else not plot.exists()


# --- bad input: one line, exit 2, nothing computed or written ---------------------------------

FREE = ["--free", "stiffness=100:2000"]
BASE = ["design", "--inertia", "0.8", "--joint-damping", "5", "--phi-max", "0.15", "--u-max", "2.5"]


@pytest.mark.parametrize(
    "extra,needle",
    [
        (["--free", "stiff=1:2", "--maximize", "qdot_max"], "--free"),
        (["--free", "stiffness=2000:100", "--maximize", "qdot_max"], "inverted"),
        (["--free", "stiffness=5:5", "--maximize", "qdot_max"], "empty"),
        (["--free", "stiffness=a:b", "--maximize", "qdot_max"], "numbers"),
        (["--free", "stiffness=-7:640", "--maximize", "qdot_max"], "--free stiffness: MIN"),
        (FREE + ["--maximize", "speed"], "objective"),
        (FREE + ["--maximize", "qdot_max", "--require", "x>>1"], "parse"),
        (FREE + ["--maximize", "qdot_max", "--require", "region=IX"], "region"),
        (FREE + ["--maximize", "qdot_max", "--require", "brake_case=b3"], "brake_case"),
        (FREE + ["--minimize", "brake_time"], "--state"),
        (FREE + ["--minimize", "brake_time", "--state", "1,0.3"], "outside"),
        (FREE + ["--minimize", "brake_time", "--state", "1"], "--state"),
        (FREE, "--maximize"),
        (["--free", "inertia=1:2", "--maximize", "qdot_max"], "inertia"),
    ],
)  # fmt: skip
def test_bad_input_is_one_line_exit_2(extra, needle, capsys, tmp_path):
    out = tmp_path / "x.nc"
    rc = main(BASE + extra + ["--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not out.exists()


def test_entirely_overdamped_bounds_are_refused(capsys):
    """A box in which every design has D > 0.999 is refused in one line (a partly overdamped
    box is masked instead: tests/test_design_slow.py)."""
    rc = main(
        ["design", "--inertia", "0.8", "--phi-max", "0.15", "--u-max", "2.5", "--stiffness",
         "100", "--free", "joint-damping=30:40", "--maximize", "qdot_max"]
    )  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "overdamped" in err and len(err.splitlines()) == 1


@pytest.mark.slow  # 9.5 s (two solves); the config's refusal stays in the default suite below
def test_config_file_is_the_same_problem(tmp_path, capsys):
    cfg = tmp_path / "d.toml"
    cfg.write_text(
        "[design]\n"
        "fixed = { inertia = 0.8, joint-damping = 5.0, phi-max = 0.15, u-max = 2.5 }\n"
        "free = { stiffness = [100.0, 2000.0] }\n"
        'maximize = "qdot_max"\nrequire = ["r_subset_b"]\n'
    )
    assert main(["design", str(cfg), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    same = solve(Problem.make(USER, {"stiffness": (100.0, 2000.0)}, "qdot_max", "maximize",
                              ["r_subset_b"]))  # fmt: skip
    assert d["optimum"]["stiffness"] == pytest.approx(same.optimum["stiffness"], rel=1e-9)


def test_config_file_with_a_misspelt_key_is_one_line(tmp_path, capsys):
    cfg = tmp_path / "d.toml"
    cfg.write_text('[design]\nfree = { stiffness = [100.0, 2000.0] }\nmaximise = "qdot_max"\n')
    assert main(["design", str(cfg)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


# --- the state objectives' set margin and kinks of the minimum time ------------------------------


@jax.jit
def _gauges(a, d, x):
    """The gauges of states x (n, 2) in R and in B of one joint (`implicit.gauge`)."""
    r = implicit.reachable_arcs(a, d)
    b = implicit.deflection_bounded_arcs(a, -d)
    mirror = jnp.array([1.0, -1.0])
    return (
        jax.vmap(lambda y: implicit.gauge(r, y))(x),
        jax.vmap(lambda y: implicit.gauge(b, y * mirror))(x),
    )


# D = 0, D near 1, tiny and large sqrt_esl, both sides of r12 and b12
GAUGE_JOINTS = [(0.37, 0.0), (1.41, 0.113), (3.7, 0.41), (17.0, 0.07), (0.004, 0.97), (600.0, 0.3)]


@pytest.mark.parametrize("a,d", GAUGE_JOINTS)
def test_set_gauge_against_the_exact_polygons(a, d):
    """x is in R (B) iff its gauge is <= 1, and x / gauge lies on the boundary, against the
    sampled exact polygons of `reachset.sets` (a point-in-polygon test of matplotlib; chord
    error below 2e-8 at 8192 samples per arc), at random states out to 1.3 times the sets'
    extent, and on both sides of the boundary by 1e-5."""
    from matplotlib.path import Path

    from reachset.sets import brakable_boundary, reachable_boundary

    rng = np.random.default_rng(int(100 * a + 10 * d))
    for polygon, which in (
        (np.asarray(reachable_boundary(a, d, n=8192)), 0),
        (np.asarray(brakable_boundary(a, d, n=8192)), 1),
    ):
        path = Path(polygon)
        x = rng.uniform(-1.3, 1.3, (600, 2)) * np.abs(polygon).max(axis=0)
        g = np.asarray(_gauges(a, d, jnp.asarray(x))[which])
        assert np.all(np.isfinite(g))
        clear = np.abs(g - 1.0) > 1e-4
        np.testing.assert_array_equal(path.contains_points(x[clear]), g[clear] <= 1.0)
        on = x / g[:, None]
        assert path.contains_points(on * (1 - 1e-5)).all()
        assert not path.contains_points(on * (1 + 1e-5)).any()


def test_set_gauge_gradient_matches_central_differences():
    """The gauge's derivative (bisection on the ray, IFT) in sqrt_esl and D against central
    differences of its value, for states on the arcs and on the edges of R and B."""

    def value(a, d, x):
        g_r, g_b = _gauges(a, d, x)
        return jnp.concatenate([g_r, g_b])

    x = jnp.array([[1.2, 0.3], [0.4, -0.9], [-0.2, 1.1], [2.0, 0.05]])
    for a, d in [(1.41, 0.113), (0.7, 0.55)]:
        jac = jax.jacfwd(value, argnums=(0, 1))(a, d, x)
        for k, h in ((0, 1e-6 * a), (1, 1e-6)):
            up = value(*(np.array([a, d]) + h * np.eye(2)[k]), x)
            down = value(*(np.array([a, d]) - h * np.eye(2)[k]), x)
            np.testing.assert_allclose(jac[k], (up - down) / (2 * h), rtol=1e-5, atol=1e-7)


def test_reach_margins_differentiable_at_zero_damping():
    """At D_J = 0 (a free joint damping may start there) the R-based quantities have finite
    gradients that match the one-sided difference into D_J > 0 (r12 is +inf at D = 0; its
    formula's 0/0 must not reach the derivative)."""
    state = jnp.array([1.3, 0.05])
    x0 = jnp.array([23.9, 0.047, 0.0, 0.0538, 0.86])
    h = 1e-7
    for f in (
        lambda x: Q.inside_margin("reach_time", x, state),
        lambda x: Q.reach_area(*Q.normalized(x)[:2]),
    ):
        g = np.asarray(jax.jit(jax.grad(f))(x0))  # compiled: eager dispatch took 10 s
        assert np.all(np.isfinite(g)), g
        value = jax.jit(f)
        one_sided = (float(value(x0.at[2].set(h))) - float(value(x0))) / h
        assert abs(g[2] - one_sided) <= 1e-5 * max(abs(one_sided), 1.0), (g[2], one_sided)
