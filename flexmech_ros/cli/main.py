"""``flexmech``: the command line of flexmech_ros (model, experiments, ROS tools).

Like ros2cli: ``main(argv=None) -> int``, an argparse front end, the work in
plain functions; bad input becomes one ``flexmech: error: ...`` line and exit
code 2.
"""

import argparse
import signal
import sys
import threading

from ..core.errors import FlexmechError
from .common import EXIT_BAD_INPUT, CliError, RunFailed

def _float(name):
    def conv(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if v != v or v in (float("inf"), float("-inf")):
            raise argparse.ArgumentTypeError(f"{name} must be finite, got {text!r}")
        return v
    return conv


def _angles(name):
    """``A`` or ``A,B,...``: one angle per free coordinate [rad]."""
    one = _float(name)

    def conv(text):
        return [one(part) for part in text.split(",")]
    return conv


def _add_model_args(p, gravity=True):
    p.add_argument("--config", help="mechanism YAML (default: the paper's four-bar)")
    p.add_argument("--elements", help="elements per link, e.g. 1,2,2 (the paper's mesh)")
    if gravity:
        p.add_argument("--gravity", action="store_true", help="switch gravity on (-Y)")


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line and exit code 2."""

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def build_parser():
    from . import bench_command, commands, loop_commands, lqg_command, ros_commands, sweep_command, urdf_command

    parser = _Parser(
        prog="flexmech", description="Flexible four-bar (Gasparetto 2001): model, experiments E1-E6/R, ROS tools.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("modes", help="natural frequencies [Hz] at an operating point")
    p.add_argument("--q", type=_angles("--q"), default=None,
                   help="the free coordinates [rad], comma-separated (default: the YAML's reference_q)")
    p.add_argument("--clamp-crank", action="store_true", help="lock the crank shaft")
    p.add_argument("--shapes", action="store_true", help="include mode shapes")
    p.add_argument("--count", type=int, default=10, help="how many frequencies (>= 6)")
    p.add_argument("--branch", type=int, default=0,
                   help="assembly branch at q (0: the YAML's; 1: the other configuration of a four-bar)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    _add_model_args(p)
    p.set_defaults(func=commands.cmd_modes)

    p = sub.add_parser("linearize", help="linear state-space model about a static equilibrium")
    p.add_argument("--q", type=_angles("--q"), default=None,
                   help="operating point q_e [rad], comma-separated (default: the YAML's reference_q)")
    p.add_argument("--out", required=True, help="output .npz or .mat")
    p.add_argument("--branch", type=int, default=0, help="assembly branch at q (0: the YAML's)")
    _add_model_args(p)
    p.set_defaults(func=commands.cmd_linearize)

    p = sub.add_parser("simulate", help="run an experiment E1..E6, or any mechanism driven by a "
                                        "table of torques, and write a CSV")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--experiment", help="E1..E6 (the paper's four-bar)")
    src.add_argument("--inputs", help="CSV: column t [s] and one column per input [N m], held "
                                      "piecewise constant (needs --t-end)")
    p.add_argument("--energy", action="store_true", help="add kinetic, elastic, potential and total "
                                                          "energy columns [J]")
    p.add_argument("--model", default="nonlinear", choices=["nonlinear", "linear"])
    p.add_argument("--feedback", default="q", choices=["q", "shaft"],
                   help="what the PID measures: q (paper) or the crank shaft angle")
    p.add_argument("--dt", type=_float("--dt"), default=1e-3, help="integrator step [s]")
    p.add_argument("--t-end", type=_float("--t-end"), default=None, help="duration [s]")
    p.add_argument("--reference", action="store_true", help="use the accurate Radau reference solver")
    p.add_argument("--charts", action="store_true",
                   help="non-linear model over the chart atlas, as the plant: passes the ERLS "
                        "singularities and the toggles (an experiment's paper chart otherwise)")
    p.add_argument("--out", required=True, help="output CSV")
    _add_model_args(p, gravity=False)
    p.set_defaults(func=commands.cmd_simulate)

    p = sub.add_parser("bench", help="step time and real-time factor of the integrators")
    p.add_argument("--dt", type=_float("--dt"), default=1e-3, help="integrator step [s]")
    p.add_argument("--steps", type=int, default=3000, help="timed steps per case")
    p.add_argument("--max-elements", type=int, default=16, help="largest elements per link in the scaling")
    p.add_argument("--startup-meshes", default="1,2,2;4,4,4;8,8,8",
                   help="meshes of the start-up figures (cold and cached), ';'-separated ('' : none)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=commands.cmd_bench)

    p = sub.add_parser("reproduce", help="run E1-E6 and R with both models; figures and summary")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--quick", action="store_true", help="short runs and few R amplitudes (tests)")
    p.add_argument("--elements", help="elements per link (default 1,2,2)")
    p.set_defaults(func=commands.cmd_reproduce)

    ros_commands.add_parsers(sub)
    urdf_command.add_parser(sub)
    loop_commands.add_parser(sub)
    lqg_command.add_parser(sub)
    sweep_command.add_parser(sub)
    bench_command.add_parser(sub)
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised as an interrupt: the processes a command started are stopped
    on the way out (their ``with`` blocks), as for Ctrl-C."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def _terminated(signum, frame):
    for sig in TERMINATING:                   # once: the stopping is not cut short by another
        signal.signal(sig, signal.SIG_IGN)
    raise Terminated(signum)


#: Signals that end a command as Ctrl-C does (exit code 128 + the signal's number).
TERMINATING = (signal.SIGTERM, signal.SIGHUP)


def main(argv=None):
    """Entry point of the ``flexmech`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    before = {sig: signal.signal(sig, _terminated) for sig in TERMINATING} \
        if threading.current_thread() is threading.main_thread() else {}
    try:
        return int(args.func(args) or 0)
    except RunFailed as exc:
        print(f"flexmech: FAILED: {exc}", file=sys.stderr)
        return 1
    except (CliError, FlexmechError, ValueError, OSError) as exc:
        print(f"flexmech: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Terminated as exc:
        print(f"flexmech: terminated ({signal.Signals(exc.signum).name}): the processes it started "
              "are stopped", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print("flexmech: interrupted: the processes it started are stopped", file=sys.stderr)
        return 130
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


if __name__ == "__main__":
    sys.exit(main())
