"""`reachset info`: a summary of one joint (INTERFACE.md)."""

import json
import math

import click

import reachset as rs
from reachset import regions
from sweeps.cli.options import joint_from_options, joint_options


def _finite_or_none(x: float):
    return None if math.isinf(x) else x


def joint_summary(joint: rs.Joint) -> dict:
    """The `info --json` record of a single joint."""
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
    summary["boundaries"]["rsubb"] = fields.pop("rsubb")
    summary.update(fields)
    return summary


@click.command("info")
@joint_options
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def info(as_json, **joint_kw):
    """Summarize a joint: cases, region, maximum velocity and boundaries."""
    summary = joint_summary(joint_from_options(**joint_kw))
    if as_json:
        click.echo(json.dumps(summary, indent=2))
        return
    b = summary["boundaries"]
    fmt = lambda x: "inf" if x is None else f"{x:.6g}"  # noqa: E731
    lines = [
        f"sqrt(e_SL) = {summary['sqrt_esl']:.6g}   D = {summary['damping']:.6g}   "
        f"omega = {summary['omega']:.6g} rad/s",
        f"reach case {summary['reach_case']}, brake case {summary['brake_case']}",
    ]
    if "region" in summary:
        lines.append(f"design region {summary['region_name']} (R subset of B: "
                     f"{'yes' if summary['r_subset_b'] else 'no'})")
    lines += [
        f"qdot_max = {summary['qdot_max']:.6g} rad/s (eps_max = {summary['eps_max']:.6g})",
        f"boundaries at this D: r12 = {fmt(b['r12'])}, r23 = {fmt(b['r23'])}, "
        f"b12 = {fmt(b['b12'])}" + (f", rsubb = {fmt(b['rsubb'])}" if "rsubb" in b else ""),
    ]
    click.echo("\n".join(lines))
