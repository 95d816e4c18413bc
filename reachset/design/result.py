"""The result of `reachset.design.solve`: the optimum, what binds, and how it was found; with
`.to_dict()` (the `reachset design --json` object), `.to_xarray()` and `.plot()`."""

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from reachset.design import quantities as Q
from reachset.design.quantities import LABEL, normalized_np
from reachset.regions import REGION_NAMES, label

ACTIVE_TOL = 1e-6


@dataclass
class Design:
    problem: object
    feasible: bool
    optimum: dict | None
    objective: dict
    normalized: dict | None
    region: str | None
    cases: dict | None
    active: list
    evaluations: int
    seconds: float
    reason: str | None = None
    unit: np.ndarray | None = None
    program: object = field(default=None, repr=False)
    gradient: np.ndarray | None = None
    values: dict = field(default_factory=dict)  # inequality quantities at the optimum

    @classmethod
    def from_optimum(cls, program, u, f, jac, branch, evaluations, seconds) -> "Design":
        p = program.problem
        x = program.params_np(u)
        a, d = normalized_np(x)
        r, b, s, reg = (int(v) for v in LABEL(a, d))
        value = float(-f[0] if p.sense == "maximize" else f[0])  # F's scaled objective
        values, i = {}, 0
        for c in p.constraints:  # the inequality quantities, from their margins
            if c.kind != "inequality":
                continue
            m = float(f[1 + next(j for j, (t, _) in enumerate(program.margins) if t == c.text)])
            scale = abs(c.bound) if c.bound != 0 else 1.0
            values[c.text] = c.bound + (1.0 if c.sense == ">=" else -1.0) * m * scale
            i += 1
        active = []
        for name, ui, (lo, hi) in zip(program.free, u, p.free.values(), strict=True):
            if ui <= ACTIVE_TOL:
                active.append(f"{name}={lo:g} (lower bound)")
            elif ui >= 1 - ACTIVE_TOL:
                active.append(f"{name}={hi:g} (upper bound)")
        for i in branch:
            m = float(f[1 + i])
            if abs(m) <= ACTIVE_TOL + Q.STRICT:
                active.append(program.margins[i][0])
        return cls(
            problem=p,
            feasible=True,
            optimum=x,
            objective={"name": p.objective, "value": value, "sense": p.sense},
            normalized={"sqrt_esl": a, "D": d},
            region=REGION_NAMES[reg] if reg else "0",
            cases={"reach": f"r{r}", "brake": f"b{b}", "r_subset_b": bool(s)},
            active=active,
            evaluations=evaluations,
            seconds=seconds,
            unit=np.asarray(u),
            program=program,
            gradient=np.asarray(jac[0]),
            values=values,
        )

    @classmethod
    def infeasible(cls, program, least, evaluations, seconds) -> "Design":
        viol, branch, f = least
        reason = "no design within the bounds satisfies the constraints"
        if branch is not None and f is not None:
            ms = f[1:]
            worst = max(branch, key=lambda i: -ms[i]) if branch else None
            if worst is not None:
                reason += (
                    f"; closest: {program.margins[worst][0]} misses by {max(-ms[worst], 0):.3g}"
                    " (its margin: (Q - c) / |c| for an inequality)"
                )
        p = program.problem
        return cls(
            problem=p,
            feasible=False,
            optimum=None,
            objective={"name": p.objective, "value": None, "sense": p.sense},
            normalized=None,
            region=None,
            cases=None,
            active=[],
            evaluations=evaluations,
            seconds=seconds,
            reason=reason,
            program=program,
        )

    def to_dict(self) -> dict:
        """The `reachset design --json` object (docs/cli.md)."""
        out = {
            "feasible": self.feasible,
            "optimum": self.optimum,
            "objective": {"name": self.objective["name"], "value": self.objective["value"]},
            "normalized": self.normalized,
            "region": self.region,
            "cases": self.cases,
            "active": self.active,
            "evaluations": self.evaluations,
            "seconds": self.seconds,
        }
        if not self.feasible:
            out["reason"] = self.reason
        return out

    def to_xarray(self):
        """A CF-1.10 Dataset of scalars: the optimum's parameters, objective, normalized values
        and labels (NaN / 0 where infeasible)."""
        import xarray as xr

        def scalar(value, units, long_name, dtype=float):
            return xr.Variable(
                (),
                np.asarray(np.nan if value is None else value, dtype),
                {"units": units, "long_name": long_name},
            )

        opt = self.optimum or {}
        data = {
            n.replace("-", "_"): scalar(opt.get(n), Q.UNITS[n], Q.LONG_NAMES[n]) for n in Q.NAMES
        }
        name = self.objective["name"]
        unit = Q.OBJECTIVE_UNITS.get(name) or Q.UNITS.get(name, "1")
        data["objective"] = scalar(
            self.objective["value"], unit, f"objective: {Q.OBJECTIVE_LONG_NAMES.get(name, name)}"
        )
        norm = self.normalized or {}
        data["sqrt_esl"] = scalar(norm.get("sqrt_esl"), "1", "energy ratio sqrt(e_SL)")
        data["damping"] = scalar(norm.get("D"), "1", "damping ratio D")
        reg = REGION_NAMES.index(self.region) if self.region in REGION_NAMES else 0
        data["region"] = xr.Variable(
            (),
            np.int8(reg),
            {
                "units": "1",
                "long_name": "design region (Fig. 10)",
                "flag_values": np.arange(9, dtype=np.int8),
                "flag_meanings": " ".join(REGION_NAMES),
            },
        )
        data["feasible"] = xr.Variable(
            (),
            np.int8(self.feasible),
            {
                "units": "1",
                "long_name": "a design satisfies the constraints",
                "flag_values": np.array([0, 1], np.int8),
                "flag_meanings": "infeasible feasible",
            },
        )
        data["evaluations"] = scalar(self.evaluations, "1", "function evaluations", np.int64)
        data["seconds"] = scalar(self.seconds, "s", "wall time of the solve")
        import json

        attrs = {
            "Conventions": "CF-1.10",
            "title": "reachset design optimum",
            "problem": json.dumps(self.problem.to_dict()),
            "objective_name": name,
            "sense": self.objective["sense"],
            "active": "; ".join(self.active),
            "cases": json.dumps(self.cases),
        }
        if self.reason:
            attrs["reason"] = self.reason
        return xr.Dataset(data, attrs=attrs)

    # --- the landscape plot ------------------------------------------------------------------
    def important(self) -> list:
        """The (up to) two free parameters that matter most at the optimum: largest
        |d objective / d unit coordinate| (ties keep the given order)."""
        free = list(self.problem.free)
        if self.gradient is None or len(free) <= 2:
            return free[:2]
        order = np.argsort(-np.abs(self.gradient), kind="stable")
        return [free[i] for i in sorted(order[:2])]

    def landscape(self, n: int = 61) -> dict:
        """Objective, labels and boundary margins on an n (x n) grid over `important()`, the
        other parameters at the optimum (one vectorized evaluation)."""
        prog = self.program
        names = self.important()
        idx = [prog.free.index(nm) for nm in names]
        axes = [np.linspace(0.0, 1.0, n) for _ in idx]
        mesh = np.meshgrid(*axes, indexing="ij")
        base = np.asarray(self.unit if self.unit is not None else np.full(len(prog.free), 0.5))
        us = np.repeat(base[None, :], mesh[0].size, axis=0)
        for i, m in zip(idx, mesh, strict=True):
            us[:, i] = m.ravel()

        def point(u):
            x = prog.params(u)
            a, d, _ = Q.normalized(x)
            cm = Q.case_margins(a, d)
            r, b, s, reg = label(a, d)
            return prog.objective_value(x), reg, cm["r1"], cm["r3"], cm["b1"], cm["subset"]

        out = jax.jit(jax.vmap(point))(jnp.asarray(us))
        shape = mesh[0].shape
        coords = []
        for i in idx:
            x = prog.lo[i] + np.linspace(0.0, 1.0, n) * (prog.hi[i] - prog.lo[i])
            coords.append(np.exp(x) if prog.log[i] else x)
        keys = ("objective", "region", "r12", "r23", "b12", "rsubb")
        return {"names": names, "coords": coords} | {
            k: np.asarray(v).reshape(shape) for k, v in zip(keys, out, strict=True)
        }

    def plot(self, path=None, n: int = 61):
        """The optimum on the objective landscape over the two most important free parameters,
        with the boundaries r12, r23, b12, rsubb (zero margins, physical coordinates) and the
        regions. Returns the matplotlib Figure (saved to `path` if given)."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        heavy = self.objective["name"] in ("worst_brake_time", "brake_time", "reach_time")
        n = min(n, 21) if heavy else n
        land = self.landscape(n if len(self.important()) == 2 else 10 * n)
        names = land["names"]
        name = self.objective["name"]
        unit = Q.OBJECTIVE_UNITS.get(name) or Q.UNITS.get(name, "1")
        fig, ax = plt.subplots(figsize=(7, 5.2), constrained_layout=True)
        styles = {"r12": "C0", "r23": "C1", "b12": "C2", "rsubb": "C3"}
        if len(names) == 2:
            x, y = land["coords"]
            obj = np.where(np.abs(land["objective"]) < 1e30, land["objective"], np.nan)
            im = ax.pcolormesh(x, y, obj.T, shading="auto", cmap="viridis")
            fig.colorbar(im, ax=ax, label=f"{name} [{unit}]")
            ax.contour(
                x,
                y,
                land["region"].T,
                levels=np.arange(0.5, 9),
                colors="w",
                linewidths=0.4,
                alpha=0.6,
            )
            for key, color in styles.items():
                z = land[key].T
                if np.nanmin(z) < 0 < np.nanmax(z):
                    ax.contour(x, y, z, levels=[0.0], colors=color, linewidths=1.5)
                    ax.plot([], [], color=color, label=key)
            for nm, scale in zip(names, ("xscale", "yscale"), strict=True):
                i = self.program.free.index(nm)
                if self.program.log[i]:
                    getattr(ax, f"set_{scale}")("log")
            if self.optimum:
                ax.plot(
                    self.optimum[names[0]],
                    self.optimum[names[1]],
                    "r*",
                    ms=14,
                    mec="k",
                    label="optimum",
                )
            ax.set_ylabel(f"{names[1]} [{Q.UNITS[names[1]]}]")
        else:
            (x,) = land["coords"]
            obj = np.where(np.abs(land["objective"]) < 1e30, land["objective"], np.nan)
            ax.plot(x, obj, "k-", lw=1.5)
            reg = land["region"]
            for r in np.unique(reg):
                ax.fill_between(
                    x,
                    0,
                    1,
                    where=reg == r,
                    alpha=0.15,
                    transform=ax.get_xaxis_transform(),
                    label=f"region {REGION_NAMES[int(r)]}",
                )
            for key, color in styles.items():
                z = land[key]
                for j in np.nonzero(np.diff(np.sign(z)) != 0)[0]:
                    ax.axvline(x[j], color=color, ls="--", lw=1, label=key)
            i = self.program.free.index(names[0])
            if self.program.log[i]:
                ax.set_xscale("log")
            if self.optimum:
                ax.plot(
                    self.optimum[names[0]],
                    self.objective["value"],
                    "r*",
                    ms=14,
                    mec="k",
                    label="optimum",
                )
            ax.set_ylabel(f"{name} [{unit}]")
        ax.set_xlabel(f"{names[0]} [{Q.UNITS[names[0]]}]")
        ax.legend(loc="best", fontsize=8)
        sense = self.objective["sense"]
        ax.set_title(f"{sense} {name}" + ("" if self.feasible else " (infeasible)"))
        if path is not None:
            fig.savefig(path, dpi=120)
        return fig
