"""A 7-DOF KUKA/DLR LWR4-like arm for the braking experiment of Sec. IV-C, written for this project.

Kinematics (zero pose: arm straight up, body frames aligned with the world frame). The axes
alternate z, y, z, y, z, y, z as in the LWR4's standard DH table (all a_i = 0, alpha_i = +-pi/2):

    A2 (shoulder pitch) 0.31 m above the mounting flange, A4 (elbow) 0.40 m above A2,
    A6 (wrist pitch) 0.39 m above A4, tool flange 0.078 m beyond A6.

Joint velocity limits (deg/s) 110, 110, 128, 128, 204, 184, 184: the LWR 4+ data sheet values,
as also carried by the CentroEPiaggio/kuka-lwr URDF (``lwr_description``, ``<limit velocity>``).

Link masses and inertias: APPROXIMATE. The identified LWR4 parameters that are published
(Jubien, Gautier, Janot, "Dynamic identification of the Kuka LWR robot using motor torques and
joint torque sensors data", IFAC 2014; Gaz, Flacco, De Luca, "Identifying the dynamic model used
by the KUKA LWR: a reverse engineering approach", ICRA 2014) are base (regrouped) parameters;
the per-link values below could not be checked against those papers here. They are physically
consistent estimates that match the LWR4's published total arm mass (about 16 kg with the base;
14.4 kg moving) and its segment geometry: links 1-4 about 2.7 kg each, link 5 1.7 kg, the wrist
link 6 1.6 kg, the flange link 7 0.3 kg, with centres of mass on the segments and inertias of
solid cylinders (radius 0.06 m) of the segment lengths. Results that depend on exact LWR4
inertias (eigenfrequencies, hence braking times) are therefore LWR4-like, not LWR4-exact.

Physics: no contacts, implicitfast integrator, dt = 1 ms, no joint damping or friction in the
model: the joint impedance law tau = K_J (theta_d - q) - D_J qdot is applied as actuator torque
by the controller (controller.impedance_torque), and gravity, when enabled, is compensated
exactly by body gravcomp (the LWR's model-based gravity compensation), so M(q) qdd + C qdot =
tau + tau_ext holds as in Sec. IV.

Also here: ``mass_matrix(q)`` (the one host-side M(q)), and the simulation's valid range, which
the CLI, the braking study and the run status (``nbody.braking_metrics``) share:
``MAX_OMEGA_DT`` (the step-stability limit, with ``step_number`` for stiffness and damping),
``PHI_MAX`` and ``QDOT_MAX`` (``valid_state``), ``max_push`` (the push certain to leave the range)
and ``MAX_STEPS`` (the longest run).
"""

import math
from functools import cache

import mujoco
import numpy as np

N_JOINTS = 7
DT = 1e-3  # s, the 1 kHz control and simulation rate
VELOCITY_LIMITS_DEG = (110.0, 110.0, 128.0, 128.0, 204.0, 184.0, 184.0)
VELOCITY_LIMITS = tuple(math.radians(x) for x in VELOCITY_LIMITS_DEG)  # rad/s
STIFFNESS = 200.0  # Nm/rad, K_J of the experiment, all joints
EE_BODY = "link7"

# (name, axis, body offset from parent [m], mass [kg], com [m], segment length for inertia [m])
_LINKS = (
    ("link1", "0 0 1", (0.0, 0.0, 0.11), 2.7, (0.0, -0.03, 0.12), 0.26),
    ("link2", "0 1 0", (0.0, 0.0, 0.20), 2.7, (0.0, 0.03, 0.08), 0.26),
    ("link3", "0 0 1", (0.0, 0.0, 0.20), 2.7, (0.0, 0.03, 0.12), 0.26),
    ("link4", "0 1 0", (0.0, 0.0, 0.20), 2.7, (0.0, -0.03, 0.08), 0.26),
    ("link5", "0 0 1", (0.0, 0.0, 0.20), 1.7, (0.0, 0.0, 0.10), 0.20),
    ("link6", "0 1 0", (0.0, 0.0, 0.19), 1.6, (0.0, 0.0, 0.0), 0.12),
    ("link7", "0 0 1", (0.0, 0.0, 0.078), 0.3, (0.0, 0.0, -0.015), 0.03),
)
_RADIUS = 0.06
_FLANGE_RADIUS = 0.04


def whole_steps(seconds: float) -> int | None:
    """seconds / DT as an int where it is a whole number of steps (to 1e-9 relative: 0.3 s is
    300 steps, although 0.3 / 1e-3 = 299.99999999999994), else None."""
    steps = seconds / DT
    k = round(steps)
    return k if abs(steps - k) <= 1e-9 * max(1.0, abs(steps)) else None


def _cylinder_inertia(mass, length, radius):
    """Principal inertias (Ixx, Iyy, Izz) of a solid cylinder along z [kg m^2]."""
    side = mass * (3.0 * radius**2 + length**2) / 12.0
    return side, side, 0.5 * mass * radius**2


def mjcf(gravity: bool = True) -> str:
    """The MJCF text of the arm; with ``gravity`` every link carries gravcomp="1"."""
    grav = "0 0 -9.81" if gravity else "0 0 0"
    comp = ' gravcomp="1"' if gravity else ""
    bodies, closing = [], []
    for i, (name, axis, pos, mass, com, length) in enumerate(_LINKS):
        radius = _FLANGE_RADIUS if name == "link7" else _RADIUS
        inertia = _cylinder_inertia(mass, length, radius)
        indent = "  " * (i + 2)
        bodies.append(
            f'{indent}<body name="{name}" pos="{pos[0]} {pos[1]} {pos[2]}"{comp}>\n'
            f'{indent}  <joint name="j{i + 1}" axis="{axis}"/>\n'
            f'{indent}  <inertial pos="{com[0]} {com[1]} {com[2]}" mass="{mass}" '
            f'diaginertia="{inertia[0]:.6g} {inertia[1]:.6g} {inertia[2]:.6g}"/>\n'
            f'{indent}  <geom type="capsule" fromto="0 0 0 0 0 {length * 0.8:.3f}" '
            f'size="{radius * 0.9:.3f}"/>'
        )
        closing.append(f"{indent}</body>")
    chain = "\n".join(bodies) + "\n" + "\n".join(reversed(closing))
    motors = "\n".join(f'    <motor joint="j{i + 1}" gear="1"/>' for i in range(N_JOINTS))
    return f"""<mujoco model="lwr4_like">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{DT}" integrator="implicitfast" gravity="{grav}">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" rgba="1 0.5 0.1 1"/>
    <motor ctrllimited="false"/>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0">
      <geom type="cylinder" size="0.07 0.055" pos="0 0 0.055"/>
{chain}
    </body>
  </worldbody>
  <actuator>
{motors}
  </actuator>
</mujoco>
"""


def model(gravity: bool = True) -> mujoco.MjModel:
    """The compiled native model (dt = 1 ms, implicitfast, no contacts)."""
    return mujoco.MjModel.from_xml_string(mjcf(gravity))


@cache
def _shared_model() -> mujoco.MjModel:
    # the mass matrix does not depend on gravity or gravcomp
    return model(False)


def mass_matrix(q, m: mujoco.MjModel | None = None) -> np.ndarray:
    """M(q) [kg m^2], (7, 7) dense and symmetric, from MuJoCo (``mj_forward`` + ``mj_fullM``).

    q: (7,) or (batch, 7) configurations [rad] -> (7, 7) or (batch, 7, 7). The one place the
    project builds the arm's mass matrix on the host (the MJX simulation uses ``mjx.full_m``).
    """
    m = _shared_model() if m is None else m
    q = np.asarray(q, dtype=float)
    qs = q.reshape(-1, m.nv)
    d = mujoco.MjData(m)
    out = np.zeros((qs.shape[0], m.nv, m.nv))
    for i, qi in enumerate(qs):
        d.qpos[:] = qi
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, out[i])
    return out.reshape(q.shape[:-1] + (m.nv, m.nv))


# --- the valid range of the simulation ---------------------------------------------------------

MAX_STEPS = 20_000
"""Longest run [steps of DT] (20 s): the per-step envelopes of a run are held in memory."""

MAX_OMEGA_DT = 1.5
"""Step-stability limit: the largest omega_max * DT accepted, omega_max the arm's fastest
undamped mode sqrt(max eig(M(q)^-1 K)) at the initial configuration.

Where it comes from: MuJoCo's implicitfast integrator steps an undamped joint spring (the
impedance torque K (theta_d - q) is an explicit actuator force) as semi-implicit Euler, whose
one-step map [[1, h], [-h, 1 - h^2]] (h = omega dt) has eigenvalues on the unit circle only for
h < 2; beyond 2 every run diverges geometrically. The margin to 2 covers the change of M(q) along
the motion (omega_max is evaluated at q0 only) and the closed loop with the 1 kHz braking law
(its sampled-data layer and deadbeat inputs use the same h). Checked against native MuJoCo
(tests/test_nbody_validity.py): every controller stays bounded just below the limit, and the arm
diverges with omega_max DT just above 2.
"""

PHI_MAX = math.pi / 2
"""Largest joint deflection |theta_d,i - q_i| [rad] of the valid range. The joint is modelled
as a linear torsion spring between motor and link; a deflection of a quarter turn or more has
no physical counterpart (the LWR4's elastic joints deflect by well under 0.1 rad at their torque
limits), and in practice a run beyond it has left the integrator's stable region (measured: legit
pushes up to 20 N s deflect by at most 1.1 rad)."""

QDOT_MAX = 0.5 / DT
"""Largest link velocity |qdot_i| [rad/s] of the valid range: 0.5 rad per 1 ms step. The
implicitfast step treats the velocity-dependent (Coriolis, centrifugal) forces explicitly and
samples M(q) once a step, so it resolves the motion only while a joint turns by a small fraction
of a radian per step (measured: pushes up to 20 N s stay below 90 rad/s; diverging runs pass
1e3 rad/s within a few steps)."""


def valid_state(qdot_peak, phi_peak, xp=np):
    """Whether a step is inside the valid range: finite, max_i |qdot_i| <= QDOT_MAX and
    max_i |phi_i| <= PHI_MAX (NaN compares False, so a non-finite state is invalid).
    Works on the full-rate envelopes of ``simulate.Trajectory``; ``xp``: numpy or jax.numpy."""
    return (
        (qdot_peak <= QDOT_MAX)
        & (phi_peak <= PHI_MAX)
        & xp.isfinite(qdot_peak)
        & xp.isfinite(phi_peak)
    )


def fastest_mode(q, stiffness, m: mujoco.MjModel | None = None) -> np.ndarray:
    """omega_max(q) = sqrt(max eig(M(q)^-1 K)) [rad/s] for configurations q (..., n) and joint
    stiffnesses (..., n) or a scalar (K = diag(stiffness)); m: the arm (default this one)."""
    import scipy.linalg

    M = mass_matrix(q, m)
    n = M.shape[-1]
    Ms = M.reshape(-1, n, n)
    k = np.broadcast_to(np.asarray(stiffness, dtype=float), M.shape[:-1]).reshape(-1, n)
    w = [
        np.sqrt(scipy.linalg.eigh(np.diag(ki), Mi, eigvals_only=True).max())
        for ki, Mi in zip(k, Ms, strict=True)
    ]
    return np.asarray(w).reshape(M.shape[:-2])


def step_number(q, stiffness, joint_damping=0.0, m: mujoco.MjModel | None = None) -> np.ndarray:
    """h = omega_max DT sqrt(1 + 2 r / DT), r = max_i D_i / K_i: the number MAX_OMEGA_DT bounds.

    The impedance law's damping -D qdot is an explicit actuator force too. Semi-implicit Euler of
    a mode m x'' + c x' + x = 0 (h = omega dt, c / m = r omega^2 for D = r K) has the
    characteristic polynomial z^2 - (2 - c dt / m - h^2) z + 1 - c dt / m, stable (Jury) iff
    c dt / m < 2 and h^2 + 2 c dt / m < 4, i.e. iff h^2 (1 + 2 r / dt) < 4: damping lowers the
    step limit. For D = 0 this is omega_max DT. q (..., 7); stiffness, joint_damping scalars or
    (..., 7) (r is exact for D proportional to K, conservative otherwise)."""
    k = np.asarray(stiffness, dtype=float)
    r = np.max(np.broadcast_to(np.asarray(joint_damping, dtype=float) / k, np.shape(q)), axis=-1)
    return fastest_mode(q, stiffness, m) * DT * np.sqrt(1.0 + 2.0 * r / DT)


def max_stable_stiffness(
    q, joint_damping_ratio=0.0, m: mujoco.MjModel | None = None, shape=1.0
) -> np.ndarray:
    """The largest uniform stiffness [Nm/rad] with ``step_number`` <= MAX_OMEGA_DT at q (..., n),
    for joint damping D = joint_damping_ratio * K (0: undamped). With a per-joint ``shape``
    (stiffnesses K = k * shape), the largest factor k."""
    scale = 1.0 + 2.0 * joint_damping_ratio / DT
    return (MAX_OMEGA_DT / DT / fastest_mode(q, shape, m)) ** 2 / scale


def max_stable_damping(q, stiffness, m: mujoco.MjModel | None = None) -> np.ndarray:
    """The largest uniform joint damping D [Nms/rad] with ``step_number`` <= MAX_OMEGA_DT at q for
    the uniform stiffness (negative: the stiffness alone is beyond the limit)."""
    h = fastest_mode(q, stiffness, m) * DT
    return stiffness * DT / 2.0 * ((MAX_OMEGA_DT / h) ** 2 - 1.0)


def push_energy(q, direction, stiffness, push_duration, m: mujoco.MjModel | None = None, ee=None):
    """Energy [J] a unit end-effector push (1 N s along ``direction``, a constant force over
    ``push_duration``) gives the arm at rest at q, in the linearized model (M frozen at q,
    D = 0): mode j of (32) receives the modal impulse I_j = Q_j^T J^T d and keeps
    I_j^2 / (2 m_q,j) * sinc^2(omega_j T / 2), the energy a rectangular pulse leaves in an
    undamped oscillator. It scales with the push squared. q (..., n); direction (..., 3); m, ee:
    the arm and its pushed body id (default this arm, its last body)."""
    import scipy.linalg

    m = _shared_model() if m is None else m
    q = np.asarray(q, dtype=float)
    qs = q.reshape(-1, m.nv)
    ds = np.broadcast_to(np.asarray(direction, dtype=float), qs.shape[:-1] + (3,))
    ks = np.broadcast_to(np.asarray(stiffness, dtype=float), qs.shape)
    d = mujoco.MjData(m)
    jac = np.zeros((3, m.nv))
    ee = m.nbody - 1 if ee is None else ee
    out = np.zeros(qs.shape[0])
    for i, (qi, di, ki) in enumerate(zip(qs, ds, ks, strict=True)):
        d.qpos[:] = qi
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        mujoco.mj_jacBodyCom(m, d, jac, None, ee)  # xfrc_applied acts at the body's com
        m_q, Q = scipy.linalg.eigh(M, np.diag(ki))  # M Q = K Q diag(m_q), Q^T K Q = I (31)
        omega = 1.0 / np.sqrt(m_q)
        impulse = Q.T @ (jac.T @ (di / np.linalg.norm(di)))
        out[i] = np.sum(impulse**2 / (2.0 * m_q) * np.sinc(omega * push_duration / 2 / np.pi) ** 2)
    return out.reshape(q.shape[:-1])


def max_push(q, direction, stiffness, push_duration, m: mujoco.MjModel | None = None, ee=None):
    """The push [N s] beyond which a run is certain to leave the valid range (per run).

    A push of P N s leaves the arm with the energy E = P^2 push_energy (linearized, D = 0 until
    activation). An undamped oscillation holds half its energy elastic on time average, so the
    deflections then reach sqrt(phi^T K phi / sum_i K_i) >= sqrt(E / sum_i K_i) at some time;
    above PHI_MAX the run leaves the range. Hence P_max = PHI_MAX sqrt(sum_i K_i / push_energy).
    """
    ks = np.broadcast_to(np.asarray(stiffness, dtype=float), np.shape(q))
    e = push_energy(q, direction, stiffness, push_duration, m, ee)
    return PHI_MAX * np.sqrt(ks.sum(axis=-1) / e)


def velocity_limits() -> np.ndarray:
    """theta_dot_max of the LWR4 joints [rad/s], shape (7,)."""
    return np.asarray(VELOCITY_LIMITS)


# A few test and demo configurations [rad]: a bent "candle", the paper-like reach pose.
HOME = np.radians([0.0, 30.0, 0.0, -60.0, 0.0, 45.0, 0.0])


def random_configurations(rng: np.random.Generator, n: int) -> np.ndarray:
    """n configurations around HOME (uniform +-45 deg per joint, within the LWR4 joint ranges)."""
    return HOME + rng.uniform(-np.pi / 4, np.pi / 4, size=(n, N_JOINTS))
