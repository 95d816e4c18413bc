"""The joint options shared by every 1-DOF subcommand (INTERFACE.md, "Joint parameters")."""

import click

from reachset import Joint

JOINT_OPTIONS = [
    click.option("--stiffness", type=float, help="K_J [Nm/rad] (physical form)."),
    click.option("--inertia", type=float, help="M [kg m^2] (physical form)."),
    click.option("--damping", type=float, help="Damping ratio D in [0, 1)."),
    click.option("--joint-damping", type=float, help="D_J [Nms/rad] (physical form, instead of --damping)."),
    click.option("--phi-max", type=float, help="Maximum deflection [rad] (physical form)."),
    click.option("--u-max", type=float, help="Maximum motor velocity [rad/s] (physical form)."),
    click.option("--sqrt-esl", type=float, help="sqrt(e_SL) (normalized form, with --damping)."),
]

DEFAULT_NORMALIZED = {"sqrt_esl": 1.5, "damping": 0.1}


def joint_options(fn):
    for opt in reversed(JOINT_OPTIONS):
        fn = opt(fn)
    return fn


def joint_from_options(stiffness, inertia, damping, joint_damping, phi_max, u_max, sqrt_esl):
    """Build the joint; any inconsistency is a click.UsageError naming the parameter."""
    physical = {"--stiffness": stiffness, "--inertia": inertia, "--phi-max": phi_max,
                "--u-max": u_max}
    given = [k for k, v in physical.items() if v is not None]
    try:
        if sqrt_esl is not None or not given and joint_damping is None:
            if given or joint_damping is not None:
                raise click.UsageError(
                    "--sqrt-esl (normalized form) cannot be combined with "
                    + ", ".join(given + (["--joint-damping"] if joint_damping is not None else [])))
            a = DEFAULT_NORMALIZED["sqrt_esl"] if sqrt_esl is None else sqrt_esl
            d = DEFAULT_NORMALIZED["damping"] if damping is None else damping
            return Joint.normalized(a, d)
        missing = [k for k, v in physical.items() if v is None]
        if missing:
            raise click.UsageError(f"physical form needs {', '.join(missing)} as well")
        if (damping is None) == (joint_damping is None):
            raise click.UsageError("physical form needs exactly one of --damping or --joint-damping")
        return Joint.physical(stiffness, inertia, phi_max, u_max, damping=damping,
                              joint_damping=joint_damping)
    except ValueError as err:
        raise click.UsageError(_cli_name(str(err))) from None


def _cli_name(message: str) -> str:
    """Rename API parameter names to their CLI spelling in a validation message."""
    for api, cli in [("joint_damping", "--joint-damping"), ("sqrt_esl", "--sqrt-esl"),
                     ("phi_max", "--phi-max"), ("u_max", "--u-max"), ("damping", "--damping"),
                     ("stiffness", "--stiffness"), ("inertia", "--inertia")]:
        if message.startswith(api + " "):
            return cli + message[len(api):]
    return message


def joint_params(joint: Joint) -> dict:
    """Plain-float parameters of a single joint, for output attributes."""
    return {k: float(v) for k, v in joint._asdict().items()} | {"phi_max": float(joint.phi_max)}
