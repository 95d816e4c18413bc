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
"""

import math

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


def velocity_limits() -> np.ndarray:
    """theta_dot_max of the LWR4 joints [rad/s], shape (7,)."""
    return np.asarray(VELOCITY_LIMITS)


# A few test and demo configurations [rad]: a bent "candle", the paper-like reach pose.
HOME = np.radians([0.0, 30.0, 0.0, -60.0, 0.0, 45.0, 0.0])


def random_configurations(rng: np.random.Generator, n: int) -> np.ndarray:
    """n configurations around HOME (uniform +-45 deg per joint, within the LWR4 joint ranges)."""
    return HOME + rng.uniform(-np.pi / 4, np.pi / 4, size=(n, N_JOINTS))
