"""The joint options shared by every 1-DOF subcommand (docs/cli.md, "Joint parameters"; the
normalization is docs/theory.md, "Normalization").

A joint is given either in normalized form (--sqrt-esl, --damping) or in physical form
(--stiffness, --inertia, --phi-max, --u-max and one of --damping / --joint-damping). Each value
is checked while click parses it (finite, in range). The derived quantities of the physical
form (omega, D, sqrt_esl) are then checked too: finite and in the supported range, with a
message that names the options the user gave and the derived value, e.g.

    --joint-damping: gives D = D_J/(2 sqrt(K_J M)) = 500 with --stiffness 1, --inertia 1; D must
    lie in [0, 0.999]
"""

import math
import re

import click

from reachset import Joint
from reachset import joint as _joint
from sweeps.cli.validate import BoundedFloat, BoundedInt, number

# The theory's supported ranges (reachset.joint, docs/guarantees.md), both ends included.
SQRT_ESL_RANGE = getattr(_joint, "SQRT_ESL_RANGE", (0.0, math.inf))
DAMPING_RANGE = getattr(_joint, "DAMPING_RANGE", (0.0, 1.0))

POSITIVE = BoundedFloat(0.0, math.inf, lo_open=True)
DAMPING_RATIO = BoundedFloat(*DAMPING_RANGE, hi_open=DAMPING_RANGE[1] >= 1.0)
SQRT_ESL = BoundedFloat(*SQRT_ESL_RANGE, lo_open=SQRT_ESL_RANGE[0] <= 0.0)
NONNEGATIVE = BoundedFloat(0.0, math.inf)

# the joint when none is given, and the value the normalized form takes for an option left out
DEFAULT_NORMALIZED = {"sqrt_esl": 1.5, "damping": 0.1}

JOINT_OPTIONS = [
    click.option("--stiffness", type=POSITIVE, help="K_J [Nm/rad] (physical form)."),
    click.option("--inertia", type=POSITIVE, help="M [kg m^2] (physical form)."),
    click.option(
        "--damping",
        type=DAMPING_RATIO,
        help=f"Damping ratio D in {DAMPING_RATIO.range_text()} (normalized form: default "
        f"{DEFAULT_NORMALIZED['damping']:g}).",
    ),
    click.option(
        "--joint-damping",
        type=NONNEGATIVE,
        help="D_J [Nms/rad] (physical form, instead of --damping).",
    ),
    click.option("--phi-max", type=POSITIVE, help="Maximum deflection [rad] (physical form)."),
    click.option("--u-max", type=POSITIVE, help="Maximum motor velocity [rad/s] (physical form)."),
    click.option(
        "--sqrt-esl",
        type=SQRT_ESL,
        help=f"sqrt(e_SL) in {SQRT_ESL.range_text()} (normalized form, with --damping; default "
        f"{DEFAULT_NORMALIZED['sqrt_esl']:g}).",
    ),
]

# The physical form's derived scales must keep every physical output finite: times are
# tau / omega, velocities v * u_max, deflections p * u_max / omega.
OMEGA_RANGE = (1e-150, 1e150)
SCALE_MAX = 1e300


def joint_options(fn):
    for opt in reversed(JOINT_OPTIONS):
        fn = opt(fn)
    return fn


def _given(**opts) -> str:
    """'--stiffness 1, --inertia 1' for the options given (CLI spelling, short numbers)."""
    return ", ".join(f"--{k.replace('_', '-')} {number(v)}" for k, v in opts.items())


def _derived(stiffness, inertia, phi_max, u_max, joint_damping) -> dict:
    """omega, D (if D_J given) and sqrt_esl. Each is computed directly (correctly rounded
    factors, no product K M); where that overflows or underflows, its magnitude comes from
    logs instead (inf beyond the float range, 0 below it), so the check sees the true value."""

    def exp(x):
        return math.inf if x > 709.78 else math.exp(x)

    def pick(direct, log_value):
        return direct if math.isfinite(direct) and direct > 0 else exp(log_value)

    sk, sm = math.sqrt(stiffness), math.sqrt(inertia)
    log_omega = 0.5 * (math.log(stiffness) - math.log(inertia))
    omega = pick(sk / sm, log_omega)
    out = {
        "omega": omega,
        "sqrt_esl": pick(omega * phi_max / u_max, log_omega + math.log(phi_max) - math.log(u_max)),
    }
    if joint_damping is not None:
        out["damping"] = (
            0.0
            if joint_damping == 0
            else pick(
                joint_damping / (2.0 * sk * sm),
                math.log(joint_damping)
                - math.log(2.0)
                - 0.5 * (math.log(stiffness) + math.log(inertia)),
            )
        )
    return out


def _numbers_in(message: str) -> str:
    """A library message with numpy reprs (np.float64(0.5), array([...])) made plain."""
    message = re.sub(r"np\.float\d+\(([^()]*)\)", lambda m: _plain(m.group(1)), message)
    message = re.sub(r"array\(([^()]*)\)", lambda m: _plain(m.group(1)), message)
    return message


def _plain(text: str) -> str:
    try:
        return number(float(text))
    except ValueError:
        return text


def joint_from_options(stiffness, inertia, damping, joint_damping, phi_max, u_max, sqrt_esl):
    """Build the joint; any inconsistency is a click.UsageError naming the option(s)."""
    physical = {
        "--stiffness": stiffness,
        "--inertia": inertia,
        "--phi-max": phi_max,
        "--u-max": u_max,
    }
    given = [k for k, v in physical.items() if v is not None]
    if sqrt_esl is not None or not given and joint_damping is None:
        if given or joint_damping is not None:
            raise click.UsageError(
                "--sqrt-esl (normalized form) cannot be combined with "
                + ", ".join(given + (["--joint-damping"] if joint_damping is not None else []))
            )
        a = DEFAULT_NORMALIZED["sqrt_esl"] if sqrt_esl is None else sqrt_esl
        d = DEFAULT_NORMALIZED["damping"] if damping is None else damping
        try:
            return Joint.normalized(a, d)
        except ValueError as err:
            raise click.UsageError(_cli_name(_numbers_in(str(err)))) from None
    missing = [k for k, v in physical.items() if v is None]
    if missing:
        raise click.UsageError(f"physical form needs {', '.join(missing)} as well")
    if (damping is None) == (joint_damping is None):
        raise click.UsageError("physical form needs exactly one of --damping or --joint-damping")
    return _physical_joint(stiffness, inertia, phi_max, u_max, damping, joint_damping)


def _physical_joint(stiffness, inertia, phi_max, u_max, damping, joint_damping) -> Joint:
    for name, value in [
        ("--stiffness", stiffness),
        ("--inertia", inertia),
        ("--phi-max", phi_max),
        ("--u-max", u_max),
    ]:
        if not (math.isfinite(value) and value > 0):  # (the click type checks this already)
            raise click.UsageError(f"{name} must be finite and positive, got {number(value)}")
    derived = _derived(stiffness, inertia, phi_max, u_max, joint_damping)
    omega, a = derived["omega"], derived["sqrt_esl"]
    lo, hi = OMEGA_RANGE
    if not lo <= omega <= hi:
        raise click.UsageError(
            f"--stiffness, --inertia: give omega = sqrt(K_J/M) = {number(omega)} with "
            f"{_given(stiffness=stiffness, inertia=inertia)}; omega must lie in "
            f"[{number(lo)}, {number(hi)}] rad/s"
        )
    if joint_damping is not None:
        d = derived["damping"]
        if not DAMPING_RATIO.contains(d):
            raise click.UsageError(
                f"--joint-damping: gives D = D_J/(2 sqrt(K_J M)) = {number(d)} with "
                f"{_given(stiffness=stiffness, inertia=inertia)}; D must lie in "
                f"{DAMPING_RATIO.range_text()}"
            )
        damping = d
    all_given = _given(stiffness=stiffness, inertia=inertia, phi_max=phi_max, u_max=u_max)
    if not SQRT_ESL.contains(a):
        raise click.UsageError(
            f"--phi-max, --u-max: give sqrt_esl = omega phi_max/u_max = {number(a)} with "
            f"{all_given}; sqrt_esl must lie in {SQRT_ESL.range_text()} (the supported range)"
        )
    if not u_max * (1.0 + a) <= SCALE_MAX:
        raise click.UsageError(
            f"--u-max: gives a maximum joint velocity u_max (1 + sqrt_esl) = "
            f"{number(u_max * (1.0 + a))} with {all_given}; it must be at most "
            f"{number(SCALE_MAX)}"
        )
    try:
        joint = Joint.physical(
            stiffness,
            inertia,
            phi_max,
            u_max,
            damping=None if joint_damping is not None else damping,
            joint_damping=joint_damping,
        )
    except ValueError as err:
        msg = _numbers_in(str(err))
        if msg.startswith("sqrt_esl"):  # the supported range of the theory (reachset.Joint)
            raise click.UsageError(
                f"--phi-max, --u-max: give sqrt_esl = omega phi_max/u_max = {number(a)} with "
                f"{all_given}; {msg}"
            ) from None
        raise click.UsageError(_cli_name(msg)) from None
    fields = {k: float(v) for k, v in joint._asdict().items()} | {"phi_max": float(joint.phi_max)}
    bad = [k for k, v in fields.items() if not math.isfinite(v)]
    if bad:  # the library's formulas overflowed where ours did not
        raise click.UsageError(
            f"{all_given}: give {', '.join(f'{k} = {number(fields[k])}' for k in bad)}; "
            f"every derived quantity must be finite"
        )
    return joint


def _cli_name(message: str) -> str:
    """Rename API parameter names to their CLI spelling in a validation message."""
    for api, cli in [
        ("joint_damping", "--joint-damping"),
        ("sqrt_esl", "--sqrt-esl"),
        ("phi_max", "--phi-max"),
        ("u_max", "--u-max"),
        ("damping", "--damping"),
        ("stiffness", "--stiffness"),
        ("inertia", "--inertia"),
    ]:
        if message.startswith(api + " "):
            return cli + message[len(api) :]
    return message


def joint_params(joint: Joint) -> dict:
    """Plain-float parameters of a single joint, for output attributes: the normalized ones
    and, for a physical joint, K_J, M and D_J as given."""
    out = {k: float(v) for k, v in joint._asdict().items()} | {"phi_max": float(joint.phi_max)}
    if not joint.is_normalized:
        out |= joint.physical_parameters()
    return out


MAX_INIT_TIMEOUT = 7 * 86400.0  # a week: longer waits are a typo, not a cluster queue


def distributed_options(writer: str):
    """The multi-process options of `map` and `sweep` (`sweeps.engine.distributed`); `writer`
    says in --process-id's help what process 0 does."""
    from sweeps.engine import distributed

    options = [
        click.option(
            "--coordinator",
            envvar="REACHSET_COORDINATOR",
            metavar="HOST:PORT",
            help="Multi-process run: address of process 0 (env REACHSET_COORDINATOR); "
            "under srun/mpirun the cluster's own variables are used.",
        ),
        click.option(
            "--num-processes",
            envvar="REACHSET_NUM_PROCESSES",
            type=BoundedInt(1, distributed.MAX_PROCESSES),
            default=1,
            show_default=True,
            help="Processes in the run (env REACHSET_NUM_PROCESSES).",
        ),
        click.option(
            "--process-id",
            envvar="REACHSET_PROCESS_ID",
            type=BoundedInt(0, distributed.MAX_PROCESSES - 1),
            default=0,
            show_default=True,
            help=f"This process, 0 to N-1; {writer} (env REACHSET_PROCESS_ID).",
        ),
        click.option(
            "--init-timeout",
            type=BoundedFloat(0, MAX_INIT_TIMEOUT, lo_open=True),
            default=distributed.DEFAULT_INIT_TIMEOUT,
            show_default=True,
            metavar="SECONDS",
            help="Multi-process run: exit (status 2) if not every process has joined by then.",
        ),
    ]

    def decorate(fn):
        for opt in reversed(options):
            fn = opt(fn)
        return fn

    return decorate
