"""``flexmech urdf``: write the URDF of a mechanism (:mod:`flexmech_ros.urdf`)."""

from ..core.errors import ConfigurationError
from ..core.mechanism import default_config_path, load_mechanism
from ..urdf import mechanism_urdf
from .common import CliError


def add_parser(sub):
    """Add the ``urdf`` subcommand to an argparse ``sub`` (from ``add_subparsers``)."""
    p = sub.add_parser("urdf", help="write the URDF of a mechanism (its rigid links; movable joints: "
                                    "its joint states)")
    p.add_argument("--config", help="mechanism YAML (default: the paper's four-bar)")
    p.add_argument("--frame-prefix", default="", help="prefix of every frame name, e.g. plant1/")
    p.add_argument("--out", required=True, help="output .urdf")
    p.set_defaults(func=cmd_urdf)


def cmd_urdf(args):
    """Write the URDF to ``args.out`` and print its joint names."""
    path = args.config or default_config_path()
    try:
        mech = load_mechanism(path)
        text = mechanism_urdf(mech, frame_prefix=args.frame_prefix)
    except ConfigurationError as exc:
        message = str(exc)
        raise CliError(message if message.startswith(path) else f"{path}: {message}") from None
    try:
        with open(args.out, "w", encoding="utf-8") as fh:
            fh.write(text)
    except OSError as exc:
        raise CliError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    print(f"wrote {args.out} ({mech.name}), joints: {', '.join(j[0] for j in mech.joint_states)}")
    return 0
