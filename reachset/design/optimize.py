"""Gradient-based design: scipy's SLSQP fed with JAX values and forward-mode Jacobians,
multi-start, best feasible kept (docs/design.md).

The free parameters are mapped to the unit cube (log scale where the lower bound is > 0, linear
for a joint damping from 0). One traced function F(u) returns the scaled objective and every
constraint margin of every branch (a `region=` list is a disjunction: one branch per region);
it is compiled twice, vmapped for the screening of `Problem.screen` quasi-random starting
designs, and with its Jacobian (`jax.jacfwd`) for SLSQP. Bounds that make the joint leave the
supported range (D > 0.999, i.e. near-critical or overdamped, or sqrt_esl outside
[1e-3, 1e3]) are masked by constraints, not refused, unless no admissible design remains.
"""

import itertools
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize
import scipy.stats

from reachset.design import quantities as Q
from reachset.design.problem import Constraint, Problem, region_cases
from reachset.design.quantities import LABEL, normalized_np
from reachset.joint import DAMPING_RANGE, SQRT_ESL_RANGE
from reachset.regions import REGION_NAMES
from reachset.time_optimal import FAST_COMPILE

BIG = 1e6  # stand-in (zero gradient) for an infinite objective value, e.g. a state outside B
FEAS_TOL = 1e-8  # a margin above -FEAS_TOL holds
ACTIVE_TOL = 1e-6  # a margin or unit coordinate within this of its limit binds
HEAVY = ("worst_brake_time", *Q.STATE_OBJECTIVES)
HEAVY_SCREEN = 16  # screened designs of a minimum-time problem (one at a time, see `solve`)


class Admissibility(ValueError):
    """No design within the bounds lies in the supported range (one line, names the cause)."""


class Program:
    """The traced functions of one problem (see the module docstring)."""

    def __init__(self, problem: Problem):
        self.problem = problem
        self.free = list(problem.free)
        lo = np.array([problem.free[n][0] for n in self.free])
        hi = np.array([problem.free[n][1] for n in self.free])
        self.log = lo > 0
        self.lo = np.where(self.log, np.log(np.where(self.log, lo, 1.0)), lo)
        self.hi = np.where(self.log, np.log(hi), hi)
        self.base = np.array([float(problem.fixed.get(n, 0.0)) for n in Q.NAMES])
        self.index = [Q.NAMES.index(n) for n in self.free]
        self.margins, self.branches = self._margins()
        heavy = {problem.objective} | {
            c.quantity for c in problem.constraints if c.kind == "inequality"
        }
        self.heavy = bool(heavy & set(HEAVY))
        options = FAST_COMPILE if self.heavy else None
        self.scale = 1.0
        self.bounds = np.array(
            [c.bound for c in problem.constraints if c.kind == "inequality"] or [0.0]
        )
        self.consts = self._consts()
        key = _structure_key(problem)
        if key not in _COMPILED:  # one compile per problem shape: bounds and values are inputs
            _COMPILED[key] = (
                jax.jit(jax.vmap(self._f, in_axes=(0, None, None)), compiler_options=options),
                jax.jit(self._f_and_jac, compiler_options=options),
            )
        self._screen, self._value_jac = _COMPILED[key]
        self.evaluations = 0

    # --- parameters ----------------------------------------------------------------------
    def _consts(self) -> dict:
        """The problem's numbers, inputs of the compiled functions (not constants in them)."""
        state = (0.0, 0.0) if self.problem.state is None else self.problem.state
        return {
            "lo": jnp.asarray(self.lo, float),
            "hi": jnp.asarray(self.hi, float),
            "log": jnp.asarray(self.log),
            "base": jnp.asarray(self.base, float),
            "state": jnp.asarray(state, float),
        }

    def params(self, u, consts=None):
        """Full parameter vector (NAMES order) at unit-cube point u."""
        c = self.consts if consts is None else consts
        x = c["lo"] + jnp.asarray(u) * (c["hi"] - c["lo"])
        x = jnp.where(c["log"], jnp.exp(x), x)
        return c["base"].at[jnp.asarray(self.index)].set(x)

    def params_np(self, u) -> dict:
        x = self.lo + np.asarray(u, float) * (self.hi - self.lo)
        x = np.where(self.log, np.exp(x), x)
        out = dict(zip(Q.NAMES, self.base.tolist(), strict=True))
        out.update(zip(self.free, x.tolist(), strict=True))
        return out

    # --- constraints -----------------------------------------------------------------------
    def _margins(self):
        """[(label, fn(params) -> margin)] and the branches (lists of indices into it)."""
        p = self.problem
        items, common, choices = [], [], []
        n_inequalities = 0

        def add(text, fn):
            items.append((text, fn))
            return len(items) - 1

        def case(key):
            return lambda x, _b, _s: Q.case_margins(*Q.normalized(x)[:2])[key]

        for key, text in [
            ("damping", "D <= 0.999 (supported range; masks near-critical and overdamped designs)"),
            ("sqrt_esl_low", f"sqrt_esl >= {SQRT_ESL_RANGE[0]:g} (supported range)"),
            ("sqrt_esl_high", f"sqrt_esl <= {SQRT_ESL_RANGE[1]:g} (supported range)"),
        ]:
            common.append(
                add(text, lambda x, _b, _s, k=key: Q.admissible_margins(*Q.normalized(x)[:2])[k])
            )
        uses_worst = p.objective == "worst_brake_time" or any(
            c.quantity == "worst_brake_time" for c in p.constraints
        )
        if uses_worst and not any(c.kind == "subset" for c in p.constraints):
            common.append(
                add("r_subset_b (implied: worst_brake_time is finite only then)", case("subset"))
            )
        for name in Q.STATE_OBJECTIVES:  # the state's time is finite only inside R (B)
            if p.objective == name or any(c.quantity == name for c in p.constraints):
                where = "R" if name == "reach_time" else "B"
                common.append(
                    add(
                        f"state in {where} (implied: {name} is finite only there)",
                        lambda x, _b, s, n=name: Q.inside_margin(n, x, s),
                    )
                )
        for c in p.constraints:
            if c.kind == "subset":
                common.append(add(c.text, case("subset")))
            elif c.kind in ("brake_case", "reach_case"):
                key = ("b" if c.kind == "brake_case" else "r") + str(c.values[0])
                common.append(add(c.text, case(key)))
            elif c.kind == "inequality":
                common.append(add(c.text, self._inequality(c, n_inequalities)))
                n_inequalities += 1
            elif c.kind == "region":
                options = []
                for r in c.values:
                    reach, brake, subset = region_cases(r)
                    name = REGION_NAMES[r]
                    options.append(
                        [
                            add(f"region {name}: reach_case=r{reach}", case(f"r{reach}")),
                            add(f"region {name}: brake_case=b{brake}", case(f"b{brake}")),
                            add(
                                f"region {name}: " + ("r_subset_b" if subset else "not r_subset_b"),
                                case("subset" if subset else "not_subset"),
                            ),
                        ]
                    )
                choices.append(options)
        branches = [common + sum(combo, []) for combo in itertools.product(*choices)]
        return items, branches

    def _inequality(self, c: Constraint, i: int):
        """Margin of the i-th inequality; its bound is an argument of the traced function.

        worst_brake_time is finite only where R subset of B and jumps to +inf where R's corner
        leaves B; there its margin continues as the (small, negative) R-subset-of-B margin,
        not as -BIG: a step of SLSQP just across that boundary then sees a tiny violation
        with a useful gradient, instead of a huge one with none that ends the line search at
        an infeasible point (the cause of the failed Pareto front, docs/design.md)."""
        sign = 1.0 if c.sense == ">=" else -1.0

        def margin(x, bounds, state):
            bound = bounds[i]
            scale = jnp.where(bound != 0, jnp.abs(bound), 1.0)
            q = Q.quantity(c.quantity, x, state)
            q = jnp.where(jnp.isnan(q), jnp.inf * -sign, q)
            m = sign * (q - bound) / scale
            outside = jnp.where(m > 0, 1.0, -BIG)
            if c.quantity == "worst_brake_time":
                sub = Q.case_margins(*Q.normalized(x)[:2])["subset"]
                outside = jnp.minimum(sub, -Q.STRICT)
            return jnp.where(jnp.isfinite(m), m, outside)

        return margin

    # --- the traced function -----------------------------------------------------------------
    def objective_value(self, x, state=None):
        state = self.consts["state"] if state is None else state
        return Q.quantity(self.problem.objective, x, state)

    def _f(self, u, bounds, consts):
        x = self.params(u, consts)
        q = self.objective_value(x, consts["state"])
        sign = -1.0 if self.problem.sense == "maximize" else 1.0
        obj = jnp.where(jnp.isfinite(q), sign * q, BIG)
        ms = jnp.stack([fn(x, bounds, consts["state"]) for _, fn in self.margins])
        return jnp.concatenate([jnp.stack([obj]), ms])

    def _f_and_jac(self, u, bounds, consts):
        """F and its forward-mode Jacobian from one trace: the value is jacfwd's auxiliary
        output, so a minimum-time solver inside F is traced and compiled once, not twice."""

        def twice(uu):
            y = self._f(uu, bounds, consts)
            return y, y

        jac, y = jax.jacfwd(twice, has_aux=True)(u)
        return y, jac

    def screen(self, us):
        self.evaluations += len(us)
        return np.asarray(self._screen(jnp.asarray(us), jnp.asarray(self.bounds), self.consts))

    def value_jac(self, u):
        self.evaluations += 1
        f, j = self._value_jac(jnp.asarray(u, float), jnp.asarray(self.bounds), self.consts)
        # a guard: SLSQP fails on NaN. No quantity is known to give one (a minimum time's kink
        # takes a central difference, `implicit._secant_gradient`), and a zero would stall it
        return np.asarray(f), np.nan_to_num(np.asarray(j), nan=0.0, posinf=0.0, neginf=0.0)


_COMPILED: dict = {}


def _structure_key(problem: Problem):
    """What the traced functions depend on: the free names, the objective and the kinds of
    the constraints; the fixed values, the bounds, the state and the inequality bounds are
    inputs, so problems of one shape (a Pareto sequence, a study over a fixed value) share
    one compiled program (and JAX's persistent cache serves it to the next process)."""
    return (
        tuple(problem.free),
        problem.objective,
        problem.sense,
        tuple((c.kind, c.values, c.quantity, c.sense) for c in problem.constraints),
        problem.state is None,
    )


def check_admissible(program: Program) -> None:
    """Refuse (Admissibility) only when no design in the bounds is in the supported range.

    D and sqrt_esl are monomials of the parameters, so their extremes over the box are at its
    corners."""
    k = len(program.free)
    corners = np.array(list(itertools.product([0.0, 1.0], repeat=k)))
    a, d = [], []
    for u in corners:
        x = program.params_np(u)
        omega = math.sqrt(x["stiffness"] / x["inertia"])
        a.append(omega * x["phi-max"] / x["u-max"])
        d.append(x["joint-damping"] / (2 * math.sqrt(x["stiffness"] * x["inertia"])))
    if min(d) > DAMPING_RANGE[1]:
        raise Admissibility(
            f"joint-damping: every design within the bounds has D = D_J/(2 sqrt(K_J M)) >= "
            f"{min(d):.6g} > {DAMPING_RANGE[1]:g} (near-critical or overdamped); no admissible "
            "design remains"
        )
    lo, hi = SQRT_ESL_RANGE
    if max(a) < lo or min(a) > hi:
        raise Admissibility(
            f"phi-max: every design within the bounds has sqrt_esl = omega phi_max/u_max outside "
            f"[{lo:g}, {hi:g}] (from {min(a):.6g} to {max(a):.6g}); no admissible design remains"
        )


def _violation(f, branch):
    return float(np.max(np.maximum(-f[1:][branch], 0.0))) if branch else 0.0


def _exact_labels_ok(program: Program, x: dict, branch) -> bool:
    """The cases and R subset of B at x, by `reachset.regions.label`, agree with the branch."""
    a, d = normalized_np(x)
    if not (0 <= d <= DAMPING_RANGE[1] and SQRT_ESL_RANGE[0] <= a <= SQRT_ESL_RANGE[1]):
        return False
    r, b, s, _ = (int(v) for v in LABEL(a, d))
    for i in branch:
        text = program.margins[i][0]
        want = text.split(": ")[-1].split(" (")[0]
        if want == "r_subset_b" and not s or want == "not r_subset_b" and s:
            return False
        if want.startswith("reach_case=r") and r != int(want[-1]):
            return False
        if want.startswith("brake_case=b") and b != int(want[-1]):
            return False
    return True


def _slsqp(program: Program, u0, branch):
    cache = {}

    def ev(u):
        key = np.asarray(u, float).tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = program.value_jac(u)
        return cache[key]

    k = len(program.free)
    cons = []
    if branch:
        cons.append(
            {
                "type": "ineq",
                "fun": lambda u: ev(u)[0][1:][branch],
                "jac": lambda u: ev(u)[1][1:][branch],
            }
        )
    res = scipy.optimize.minimize(
        lambda u: ev(u)[0][0] / program.scale,
        np.asarray(u0, float),
        jac=lambda u: ev(u)[1][0] / program.scale,
        method="SLSQP",
        bounds=[(0.0, 1.0)] * k,
        constraints=cons,
        options={"maxiter": 200, "ftol": 1e-14},
    )
    return np.clip(res.x, 0.0, 1.0)


def solve(problem: Problem, seed: int = 0):
    """Solve a design problem; returns a `reachset.design.Design`."""
    from reachset.design.result import Design

    start = time.perf_counter()
    program = Program(problem)
    check_admissible(program)
    k = len(program.free)
    sobol = scipy.stats.qmc.Sobol(k, scramble=True, seed=seed)
    us = sobol.random_base2(max(int(math.ceil(math.log2(problem.screen))), 1))
    us[0] = 0.5  # the centre of the box is always screened
    if program.heavy:  # one compiled function (with its Jacobian) serves screening and SLSQP
        us = us[:HEAVY_SCREEN]
        fs = np.array([program.value_jac(u)[0] for u in us])
    else:
        fs = program.screen(us)
    finite = np.abs(fs[:, 0]) < BIG
    program.scale = float(np.median(np.abs(fs[finite, 0]))) if finite.any() else 1.0
    program.scale = program.scale if program.scale > 0 else 1.0

    best, best_key, least = None, None, (math.inf, None, None)
    for branch in program.branches:
        viol = np.array([_violation(f, branch) for f in fs])
        order = np.lexsort((fs[:, 0], viol))
        for i in order[: problem.starts]:
            u = _slsqp(program, us[i], branch)
            f, jac = program.value_jac(u)
            v = _violation(f, branch)
            x = program.params_np(u)
            ok = v <= FEAS_TOL and abs(f[0]) < BIG and _exact_labels_ok(program, x, branch)
            if v < least[0]:
                least = (v, branch, f)
            if ok and (best is None or f[0] < best_key):
                best, best_key = (u, f, jac, branch), f[0]
    seconds = time.perf_counter() - start
    if best is None:
        return Design.infeasible(program, least, program.evaluations, seconds)
    return Design.from_optimum(program, *best, program.evaluations, seconds)
