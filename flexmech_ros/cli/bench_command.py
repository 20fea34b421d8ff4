"""``flexmech test-controller``: a controller through a scenario over ROS, with a verdict.

Exit codes: 0 every criterion met, 1 one or more failed, 2 bad input (unknown scenario key, a
scenario that does not fit its plant, a controller that does not start, never publishes or has
every command rejected) or an invalid run; a run that began leaves its error in ``report.json``
and ``junit.xml``.
"""

import os
import sys

from .common import CliError, RunFailed


def add_parser(sub):
    p = sub.add_parser("test-controller", help="run a controller (any ROS 2 node) through a scenario; "
                                               "report, junit.xml and a verdict (exit 0 passed, 1 failed, 2 bad input or an invalid run)")
    p.add_argument("--scenario", required=True, help="scenario YAML (e.g. config/scenarios/step.yaml)")
    p.add_argument("--controller", required=True,
                   help="the controller's command line, e.g. \"ros2 run my_pkg my_controller\"; the harness "
                        "appends --ros-args -p use_sim_time:=true")
    p.add_argument("--out", required=True, help="output folder (new or empty): bag, logs, report.*, junit.xml")
    p.add_argument("--lockstep", nargs="?", const="joint_states", default=None,
                   choices=("joint_states", "sensors/encoders"), metavar="ANSWERS",
                   help="deterministic lockstep: simulated time waits for the controller's command answering "
                        "each measurement, one per joint_states message (the default) or, with "
                        "'--lockstep sensors/encoders', per encoders' reading (a controller on the rig's encoders)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID of the run (default: the environment's, else 0)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="a plant parameter over the scenario's (repeatable), e.g. --set damping_ratio=0.02")
    p.add_argument("--start-timeout", type=float, default=60.0,
                   help="wall time [s] for the controller to create its command publisher (and the plant to start)")
    p.add_argument("--first-command-timeout", type=float, default=10.0,
                   help="wall time [s] for the controller's first command after the plant's first measurement")
    p.set_defaults(func=cmd_test_controller)


def parse_assignments(items, table):
    """``name=value`` strings as typed parameter values of ``table`` (YAML syntax for the value)."""
    import yaml

    from ..core.errors import ConfigurationError

    out = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise ConfigurationError(f"--set {item!r}: expected NAME=VALUE")
        if name not in table:
            raise ConfigurationError(f"--set {name}: not a plant parameter (parameters: {', '.join(table)})")
        out[name] = table[name].check(name, yaml.safe_load(text) if text else "")
    return out


def cmd_test_controller(args):
    from ..bench.harness import process_start, run_controller
    from ..bench.report import write_error_report
    from ..bench.scenario import load_scenario
    from ..core.errors import FlexmechError
    from ..parameters import PLANT_PARAMETERS

    tty = sys.stderr.isatty()

    def say(msg, end="\n"):
        if end == "\r" and not tty:           # a progress line: in place on a terminal only
            return
        print(msg, end=end, file=sys.stderr, flush=True)

    started = process_start()
    overrides = parse_assignments(args.set, PLANT_PARAMETERS)
    fresh = not os.path.exists(args.out) or not os.listdir(args.out)
    try:
        report = run_controller(args.scenario, args.controller, args.out, lockstep=args.lockstep or False,
                                started=started, domain_id=args.domain_id, progress=say,
                                plant_overrides=overrides, start_timeout=args.start_timeout,
                                first_command_timeout=args.first_command_timeout)
    except FlexmechError as exc:          # a run this command began: its error in report.json, junit.xml
        if fresh and os.path.isdir(args.out) and os.listdir(args.out):     # its processes started
            write_error_report(args.out, load_scenario(args.scenario).name, args.controller, exc)
        raise
    print(report.summary())
    print(f"overhead {report.info['overhead_s']:.1f} s beyond the run's "
          f"{report.info['run_wall_time_s']:.1f} s")
    if report.invalid:
        raise CliError(f"the run is invalid: {report.invalid}")
    if not report.passed:
        n = len(report.failed)
        raise RunFailed(f"{n} {'criterion' if n == 1 else 'criteria'} failed: "
                        f"{', '.join(r.name for r in report.failed)}")
    return 0
