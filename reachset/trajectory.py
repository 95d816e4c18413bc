"""Sampling a time-optimal arc sequence into a trajectory (for plots), in physical units."""

import numpy as np

from reachset.flow import flow


def sample_arcs(joint, x0, arcs, n_per_arc: int = 100):
    """(t, x, u) along normalized arcs [(kind, duration)] from the normalized state x0.

    kind +1/-1 is a bang arc, 0 a boundary arc (u = qdot holds p; v moves at rate p)."""
    d = float(joint.damping)
    ts, xs, us, t0, x = [0.0], [np.asarray(x0, float)], [], 0.0, np.asarray(x0, float)
    for kind, dur in arcs:
        tau = np.linspace(0.0, dur, n_per_arc)[1:]
        if kind == 0:
            pts = np.stack([x[0] + x[1] * tau, np.full_like(tau, x[1])], 1)
            u = pts[:, 0]
        else:
            pts = np.stack(np.asarray(flow(x[0], x[1], float(kind), tau, d)), 1)
            u = np.full_like(tau, float(kind))
        ts += list(t0 + tau)
        xs += list(pts)
        us += list(u)
        t0, x = t0 + dur, pts[-1] if len(pts) else x
    us.append(us[-1] if us else 0.0)
    q, phi = joint.to_physical_state(np.array(xs)[:, 0], np.array(xs)[:, 1])
    t = np.asarray(joint.to_physical_time(np.array(ts)))
    return t, np.stack([np.asarray(q), np.asarray(phi)], 1), np.asarray(us) * float(joint.u_max)


def sample_record(joint, problem: str, record: dict, n_per_arc: int = 100):
    """Trajectory of one `solve` record: from rest for reach, from the record's state for brake."""
    kinds = {"+max": 1, "-max": -1, "boundary": 0}
    arcs = [(kinds[a["u"]], float(joint.to_normalized_time(a["duration"]))) for a in record["arcs"]]
    if problem == "reach":
        x0 = (0.0, 0.0)
    else:
        v, p = joint.to_normalized_state(record["qdot"], record["phi"])
        x0 = (float(v), float(p))
    return sample_arcs(joint, x0, arcs, n_per_arc)
