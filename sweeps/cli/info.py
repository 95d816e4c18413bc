"""`reachset info`: a summary of one joint (docs/cli.md, "info")."""

import math

import click

import reachset as rs
from reachset import regions
from sweeps.cli.options import joint_from_options, joint_options
from sweeps.cli.validate import number, strict_json


def _finite_or_none(x: float):
    """A boundary that does not exist at this D (inf, or NaN) is null."""
    return x if math.isfinite(x) else None


def joint_summary(joint: rs.Joint) -> dict:
    """The `info --json` record of a single joint (None where a value does not exist)."""
    a, d = float(joint.sqrt_esl), float(joint.damping)
    eps = float(rs.eps_max(a, d))
    summary = {
        "omega": float(joint.omega),
        "damping": d,
        "sqrt_esl": a,
        "u_max": float(joint.u_max),
        "phi_max": float(joint.phi_max),
        "reach_case": f"r{int(rs.reach_case(a, d))}",
        "brake_case": f"b{int(rs.brake_case(a, d))}",
        "qdot_max": eps * float(joint.u_max),
        "eps_max": eps,
        "boundaries": {
            "r12": _finite_or_none(float(rs.sqrt_esl_r12(d))),
            "r23": _finite_or_none(float(rs.sqrt_esl_r23(d))),
            "b12": _finite_or_none(float(rs.sqrt_esl_b12(d))),
        },
    }
    fields = regions.region_summary(a, d)
    rsubb = fields.pop("rsubb")
    summary["boundaries"]["rsubb"] = None if rsubb is None else _finite_or_none(float(rsubb))
    summary.update(fields)
    return summary


def summary_text(summary: dict) -> str:
    """The human-readable form of `joint_summary` (6 significant digits)."""
    b = summary["boundaries"]
    fmt = lambda x: "inf" if x is None else number(x)  # noqa: E731
    lines = [
        f"sqrt(e_SL) = {number(summary['sqrt_esl'])}   D = {number(summary['damping'])}   "
        f"omega = {number(summary['omega'])} rad/s",
        f"phi_max = {number(summary['phi_max'])} rad   u_max = {number(summary['u_max'])} rad/s",
        f"reach case {summary['reach_case']}, brake case {summary['brake_case']}",
    ]
    if "region" in summary:
        lines.append(
            f"design region {summary['region_name']} (R subset of B: "
            f"{'yes' if summary['r_subset_b'] else 'no'})"
        )
    lines += [
        f"qdot_max = {fmt(summary['qdot_max'])} rad/s (eps_max = {fmt(summary['eps_max'])})",
        f"boundaries at this D: r12 = {fmt(b['r12'])}, r23 = {fmt(b['r23'])}, "
        f"b12 = {fmt(b['b12'])}" + (f", rsubb = {fmt(b['rsubb'])}" if "rsubb" in b else ""),
    ]
    return "\n".join(lines)


@click.command("info")
@joint_options
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def info(as_json, **joint_kw):
    """Summarize a joint: cases, region, maximum velocity and boundaries."""
    summary = joint_summary(joint_from_options(**joint_kw))
    click.echo(strict_json(summary, indent=2) if as_json else summary_text(summary))
