"""Elastic arms from MJCF files: any chain of hinge joints, for `reachset brake --model FILE.xml`.

A user's MJCF describes the links (bodies, inertias, hinge joints). The elastic joints' data
that MuJoCo has no attribute for is given as custom numerics, one value per hinge joint in the
order the joints appear in the file, or one value for all joints (docs/cli.md, "Your own arm"):

    <custom>
      <numeric name="reachset_stiffness" data="200 200"/>      K_J [Nm/rad], > 0
      <numeric name="reachset_velocity_limit" data="1.9 1.9"/> theta_dot_max [rad/s], > 0
      <numeric name="reachset_joint_damping" data="0"/>        D_J [Nms/rad], >= 0 (default 0)
      <numeric name="reachset_deflection_limit" data="0.1"/>   phi_max [rad], > 0 (default none)
      <text name="reachset_ee_body" data="link2"/>             the pushed body (default: the last)
    </custom>

A keyframe named "home" gives the home configuration (default: qpos0). Options of the command
(``overrides`` of ``load``) replace the file's values.

The file is normalized into the simulation model of ``nbody.lwr4`` (the built-in arm, shipped
as ``nbody/models/lwr4.xml`` and loaded by ``builtin()``): its actuators are replaced by one
torque motor per joint (the impedance law tau = K_J (theta_d - q) - D_J qdot is applied by the
controller), dt = ``lwr4.DT``, implicitfast, contacts off, and with gravity every moving body
carries gravcomp="1" (exact gravity compensation). MuJoCo's own joint springs and dampers must
be 0: the elastic joint is the impedance law, not a passive spring (a second spring would not
be seen by the controller). The model is edited with MuJoCo's ``MjSpec``.

Bad models raise ``ModelError`` with one line naming the attribute and its allowed range.
"""

import math
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from nbody import lwr4

PREFIX = "reachset_"
# attribute: (unit, required, default, lowest allowed, lowest is allowed)
ATTRIBUTES = {
    "stiffness": ("Nm/rad", True, None, 0.0, False),
    "velocity_limit": ("rad/s", True, None, 0.0, False),
    "joint_damping": ("Nms/rad", False, 0.0, 0.0, True),
    "deflection_limit": ("rad", False, math.inf, 0.0, False),
}
BUILTIN = "lwr4.xml"


class ModelError(ValueError):
    """A model file that cannot be used (one line: what is wrong and what is allowed)."""


@dataclass(frozen=True)
class Arm:
    """An elastic arm: its MJCF text (``xml``, normalized when compiled) and its joints' data.

    Per-joint tuples (length n, joint order): stiffness K_J [Nm/rad], joint_damping D_J
    [Nms/rad], velocity_limit theta_dot_max [rad/s], deflection_limit phi_max [rad] (inf: none).
    home: (n,) [rad]; ranges: ((lo, hi) or None per joint) [rad]; ee_body: the pushed body.
    """

    name: str
    source: str
    xml: str
    joints: tuple
    stiffness: tuple
    joint_damping: tuple
    velocity_limit: tuple
    deflection_limit: tuple
    home: tuple
    ranges: tuple
    ee_body: str
    file: str = ""  # the MJCF file it was read from ("": a text); relative paths start there

    @property
    def n(self) -> int:
        return len(self.joints)

    def model(self, gravity: bool = True) -> mujoco.MjModel:
        """The compiled native model (gravity compensated by gravcomp when on)."""
        return _compiled(self.xml, self.file, gravity)

    @property
    def ee_id(self) -> int:
        return mujoco.mj_name2id(self.model(False), mujoco.mjtObj.mjOBJ_BODY, self.ee_body)

    def random_configurations(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """count configurations around home (uniform +-45 deg per joint), clipped to the joint
        ranges of limited joints; for the built-in arm exactly ``lwr4.random_configurations``."""
        home = np.asarray(self.home)
        q = home + rng.uniform(-np.pi / 4, np.pi / 4, size=(count, self.n))
        lo = np.array([r[0] if r else -np.inf for r in self.ranges])
        hi = np.array([r[1] if r else np.inf for r in self.ranges])
        return np.clip(q, lo, hi)

    def describe(self) -> str:
        return f"{self.name}: {self.n} hinge joints ({', '.join(self.joints)}) from {self.source}"


def _fail(source, message):
    raise ModelError(f"model {source}: {message}")


def _joint_values(source, key, raw, n):
    unit, _, _, lowest, closed = ATTRIBUTES[key]
    values = np.asarray(raw, dtype=float).reshape(-1)
    if values.size not in (1, n):
        _fail(
            source, f"{PREFIX}{key} needs 1 or {n} values (one per hinge joint), got {values.size}"
        )
    ok = np.isfinite(values) | ((values == np.inf) & (key == "deflection_limit"))
    ok &= (values >= lowest) if closed else (values > lowest)
    if not ok.all():
        rng = f"[{lowest:g}, inf)" if closed else f"({lowest:g}, inf)"
        bad = values[~ok][0]
        _fail(source, f"{PREFIX}{key} must lie in {rng} {unit}, got {bad:g}")
    return tuple(float(x) for x in np.broadcast_to(values, (n,)))


def _spec(text: str, source: str, file: str = "") -> mujoco.MjSpec:
    try:
        return _parsed(text, file)
    except Exception as err:  # MuJoCo's parser raises ValueError with a multi-line message
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        _fail(source, f"not a valid MJCF file ({first})")


def from_string(text: str, source: str = "<string>", file: str = "", **overrides) -> Arm:
    """The Arm of an MJCF text; ``overrides`` (stiffness=, velocity_limit=, joint_damping=,
    deflection_limit=: one value or one per joint; ee_body=) replace the file's values.
    file: the MJCF file the text was read from (``load``), whose relative paths (meshes,
    textures, includes) start in its folder; "" for a text of its own."""
    unknown = set(overrides) - set(ATTRIBUTES) - {"ee_body"}
    if unknown:
        raise TypeError(f"unknown overrides {sorted(unknown)}")
    spec = _spec(text, source, file)
    joints = list(spec.joints)
    if not joints:
        _fail(source, "has no joints; a hinge joint per elastic joint is required")
    other = [j.name or "(unnamed)" for j in joints if j.type != mujoco.mjtJoint.mjJNT_HINGE]
    if other:
        _fail(source, f"joint {other[0]} is not a hinge; only hinge joints are supported")
    for j in joints:
        for attr in ("stiffness", "damping"):
            if np.any(np.asarray(getattr(j, attr)) != 0):
                _fail(
                    source,
                    f"joint {j.name or '(unnamed)'} has MuJoCo {attr} "
                    f"{np.asarray(getattr(j, attr)).reshape(-1)[0]:g}; it must be 0 (give "
                    f"{PREFIX}{'stiffness' if attr == 'stiffness' else 'joint_damping'} instead)",
                )
    n = len(joints)
    names = tuple(j.name or f"joint{i + 1}" for i, j in enumerate(joints))
    numerics = {x.name: list(x.data) for x in spec.numerics}
    texts = {x.name: x.data for x in spec.texts}
    values = {}
    for key, (unit, required, default, _, _) in ATTRIBUTES.items():
        raw = overrides.get(key)
        if raw is None:
            raw = numerics.get(PREFIX + key)
        if raw is None:
            if required:
                _fail(
                    source,
                    f'missing <custom><numeric name="{PREFIX}{key}" data="..."/> ({unit}, one '
                    f"value or one per hinge joint), or give it as an option",
                )
            raw = default
        values[key] = _joint_values(source, key, raw, n)
    ee_body = overrides.get("ee_body") or texts.get(PREFIX + "ee_body")
    bodies = [b.name for b in spec.bodies]
    if ee_body is None:
        ee_body = bodies[-1]
    elif ee_body not in bodies[1:]:
        _fail(source, f"{PREFIX}ee_body {ee_body!r} is not a body of the model")
    keys = {k.name: np.asarray(k.qpos, dtype=float) for k in spec.keys}
    ranges = tuple(
        (float(j.range[0]), float(j.range[1]))
        if j.limited == mujoco.mjtLimited.mjLIMITED_TRUE
        or (j.limited == mujoco.mjtLimited.mjLIMITED_AUTO and j.range[0] < j.range[1])
        else None
        for j in joints
    )
    _normalize(spec)
    model0 = _compile(spec, source)
    if model0.nv != n:
        _fail(source, f"has {model0.nv} degrees of freedom but {n} hinge joints")
    home = keys.get("home", None)
    if home is None or home.size != n:
        home = model0.qpos0.copy()
    return Arm(
        name=spec.modelname or Path(source).stem,
        source=source,
        xml=text,  # normalized when compiled: to_xml would round the file's numbers
        joints=names,
        home=tuple(float(x) for x in home),
        ranges=ranges,
        ee_body=ee_body,
        file=file,
        **values,
    )


def load(path, **overrides) -> Arm:
    """The Arm of an MJCF file (``from_string`` for the overrides)."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise ModelError(f"model {path}: cannot be read ({err.__class__.__name__})") from None
    return from_string(text, str(path), str(path.resolve()), **overrides)


def builtin_path() -> Path:
    """nbody/models/lwr4.xml, the built-in LWR4-like arm (package data)."""
    return Path(str(resources.files("nbody.models").joinpath(BUILTIN)))


@lru_cache(maxsize=4)
def builtin(**overrides) -> Arm:
    """The built-in LWR4-like arm, loaded from its file."""
    return load(builtin_path(), **overrides)


def _normalize(spec: mujoco.MjSpec) -> None:
    """Replace the actuators by one torque motor per joint; dt, integrator, no contacts; no
    keyframes (their ctrl no longer fits); gravity off (``_compiled`` sets it)."""
    for element in list(spec.actuators) + list(spec.keys):
        spec.delete(element)
    for j in spec.joints:
        motor = spec.add_actuator()
        motor.name = f"{PREFIX}motor_{j.name}" if j.name else ""
        motor.target = j.name
        motor.trntype = mujoco.mjtTrn.mjTRN_JOINT
        motor.gear[0] = 1.0
        motor.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    spec.option.timestep = lwr4.DT
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    spec.option.gravity = [0.0, 0.0, 0.0]
    for body in spec.bodies[1:]:
        body.gravcomp = 0.0


def _compile(spec, source) -> mujoco.MjModel:
    try:
        return spec.compile()
    except Exception as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        _fail(source, f"does not compile ({first})")


def _parsed(xml: str, file: str) -> mujoco.MjSpec:
    """The MjSpec of an MJCF text, or of the file it was read from (``file``): MuJoCo's parser
    then resolves the file's relative paths (meshdir, meshes, textures, includes) from its
    folder. Parsed from the text alone, they were looked for in the current folder: a model
    with meshdir="meshes" was refused unless run from its own folder."""
    return mujoco.MjSpec.from_file(file) if file else mujoco.MjSpec.from_string(xml)


@lru_cache(maxsize=16)
def _compiled(xml: str, file: str, gravity: bool) -> mujoco.MjModel:
    spec = _parsed(xml, file)
    _normalize(spec)
    if not gravity:
        return spec.compile()
    static = spec.compile().body_weldid == 0  # welded to the world: gravity does not act
    spec.option.gravity = [0.0, 0.0, -9.81]
    for i, body in enumerate(spec.bodies):
        body.gravcomp = 0.0 if static[i] else 1.0
    return spec.compile()
