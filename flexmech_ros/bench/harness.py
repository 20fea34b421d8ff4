"""``flexmech test-controller``: a user's controller through a scenario, topic to topic.

The harness starts, each in its own process with DDS on loopback (:mod:`flexmech_ros.launch`):

1. the recorder (every plant and sensor topic, the commands, the set-points, diagnostics);
2. the controller, the user's command as given plus ``--ros-args -p use_sim_time:=true``
   (any rclpy or rclcpp node takes it); the harness waits until it has a publisher on
   ``effort_controller/commands`` (it failed to start otherwise: exit 2);
3. the plant, with the scenario's plant parameters, sensors, drive and payload, stamps in
   simulated time (``publish_clock``, ``/clock``), and the scenario itself (``scenario``
   parameter): the plant publishes the set-points (``crank_setpoint``, or ``setpoints`` for
   several motors) and applies the torque pulses and sensor faults on simulated time, so
   the events meet the same physics steps in every run. ``lockstep`` makes the run
   deterministic (simulated time waits for each answer).

It follows simulated time on ``/clock`` (a progress line), stops the processes once the
scenario's duration has passed, and judges the bag (:mod:`flexmech_ros.bench.judge`): the
report goes to ``report.json``, ``report.md``, ``report.png``, ``junit.xml`` in the output
folder, beside the bag (``run/``) and the processes' logs.
"""

import json
import os
import shlex
import shutil
import subprocess
import threading
import time

from ..core.errors import ConfigurationError
from .report import Report, plot_run, write_report

#: Wall time [s] the controller has to create its command publisher, the plant to publish
#: its first state, and the controller to send its first command after that.
START_TIMEOUT = 60.0
#: Wall time [s] for the plant to build (its tables; a first start compiles its kernels) before
#: ``start_timeout`` counts its start.
PLANT_BUILD_TIMEOUT = 300.0
FIRST_COMMAND_TIMEOUT = 10.0
#: How often the harness takes its messages [s].
PROBE_PERIOD = 0.02
#: A real-time run slower than this fraction of its real-time factor is reported as not tested
#: in real time.
SLOW_RUN = 0.95
#: The bag must hold the plant's state from at most this simulated time on [s] (its first
#: publication is at t = 0), or the run is not judged.
RECORDING_START = 0.05
#: What a controller answers in lockstep, one command each: the plant's parameter
#: ``lockstep_answers`` (the first: its default).
LOCKSTEP_ANSWERS = ("joint_states", "sensors/encoders")
#: A lockstep run stops after this many publications unanswered after the controller's first
#: command (each cost the plant a ``lockstep_timeout``): the run is no lockstep run already.
LOCKSTEP_STOP_MISSED = 3


class ControllerError(ConfigurationError):
    """The controller under test did not start, exited early, or never published a command."""


class RecordingError(ConfigurationError):
    """The bag misses the scenario's start: the run cannot be judged."""


def _controller_command(command):
    argv = shlex.split(command) if isinstance(command, str) else list(command)
    if not argv:
        raise ControllerError("the controller command is empty")
    if shutil.which(argv[0]) is None:
        raise ControllerError(f"controller command {argv[0]!r}: no such executable (on PATH or as a path)")
    return argv + ["--ros-args", "-p", "use_sim_time:=true"]


def _tail(path, n=1500):
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            return fh.read()[-n:] or "(empty)"
    except OSError:
        return "(none)"


def run_controller(scenario_path, controller, out_dir, *, lockstep=False, domain_id=None, progress=None,
                    plant_overrides=None, start_timeout=START_TIMEOUT, first_command_timeout=FIRST_COMMAND_TIMEOUT,
                    started=None):
    """Run ``controller`` (a command line) through the scenario at ``scenario_path``; the
    :class:`~flexmech_ros.bench.report.Report` (also written to ``out_dir``).

    ``lockstep``: False (real time), True or ``'joint_states'`` (the controller answers each
    ``joint_states`` message with one command), ``'sensors/encoders'`` (each encoders' reading).

    ``start_timeout`` [s]: wall time for the controller to create its command publisher and
    for the plant to start; ``first_command_timeout`` [s]: for the first command after the
    plant's first measurement. ``started``: the ``time.monotonic()`` the overhead counts from
    (``flexmech test-controller``: its process's start, :func:`process_start`; default now).

    Raises
    ------
    ConfigurationError
        A bad scenario or parameter; :class:`ControllerError` when the controller does not
        start, exits before the end, or never publishes a command.
    """
    from ..launch import NodeGroup, ros_env, wait_for
    from ..parameters import PLANT_PARAMETERS
    from .judge import faulted_sensor_warnings, judge, run_from_bag
    from .offline import check_scenario, parameters_gauge_units, scenario_parameters
    from .scenario import BENCH_PARAMETERS, load_scenario

    t_wall0 = time.monotonic() if started is None else started
    answers = lockstep if isinstance(lockstep, str) else LOCKSTEP_ANSWERS[0]
    if answers not in LOCKSTEP_ANSWERS:
        raise ConfigurationError(f"lockstep {lockstep!r}: the controller answers one of "
                                 f"{', '.join(LOCKSTEP_ANSWERS)}")
    scenario = load_scenario(scenario_path)
    for name in plant_overrides or {}:
        if name in BENCH_PARAMETERS:
            raise ConfigurationError(f"plant parameter {name} (--set): the test bench sets it "
                                     f"({BENCH_PARAMETERS[name]})")
    params = scenario_parameters(scenario, plant_overrides)
    mech = check_scenario(scenario, params)     # before any process starts
    argv = _controller_command(controller)
    if os.path.exists(out_dir) and os.listdir(out_dir):
        raise ConfigurationError(f"output folder {out_dir!r} is not empty: give a new one (nothing is overwritten)")
    os.makedirs(out_dir, exist_ok=True)
    say = progress or (lambda msg, end="\n": None)
    domain = domain_id if domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID", "0"))
    env = ros_env(domain)
    bag = os.path.join(out_dir, "run")
    named = set(scenario.plant) | set(plant_overrides or {})      # what the run set, and the rest
    plant_params = {k: v for k, v in params.items() if k in named or v != PLANT_PARAMETERS[k].default}
    plant_params.update(publish_clock=True, scenario=os.path.abspath(scenario_path), lockstep=bool(lockstep),
                        diagnostics_rate=max(params["diagnostics_rate"], 5.0), start_wait=start_timeout)
    if lockstep and answers != LOCKSTEP_ANSWERS[0]:
        plant_params["lockstep_answers"] = answers
    ctrl_log = os.path.join(out_dir, "controller.log")
    start_warnings = []
    with NodeGroup(env, log_dir=out_dir) as group, open(ctrl_log, "w") as log, _Probe(env) as probe:
        # the recorder and the controller start together, the plant once the controller has
        # its publisher (this probe then matches the plant's topics before its first step: the
        # plant waits for a subscriber on each, the recorder's may be the first, and a plant
        # started with the others ran a whole lockstep run before this probe heard it); the
        # plant's first step waits for the recorder's subscriptions (its start_wait). A plant
        # started with the others and held by a gate until the recorder reported every
        # publisher matched (session 16, 2 s less overhead) lost a run's first 30 commands: a
        # subscription matches a publisher before the publisher matches it, and what it
        # publishes meanwhile does not reach the recorder; the plant's build covers that here
        rec = group.start("recorder_node", {"output": os.path.abspath(bag)})
        ctrl = subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)
        group.procs.append(_Adopted(ctrl, "controller", ctrl_log))
        say(f"controller started: {shlex.join(argv)} (ROS_DOMAIN_ID={domain}, DDS on loopback)")
        if not wait_for(lambda: "subscribed to" in rec.output() or not rec.alive(), start_timeout) or not rec.alive():
            raise ConfigurationError(f"the recorder did not start:\n{rec.output()[-1500:]}")
        t_ctrl = time.monotonic()
        if not wait_for(lambda: probe.command_publishers() > 0 or ctrl.poll() is not None, start_timeout) \
                or ctrl.poll() is not None:
            what = (f"exited (code {ctrl.returncode}) {time.monotonic() - t_ctrl:.1f} s after its start, "
                    f"before it had a publisher on {probe.command_topic}" if ctrl.poll() is not None
                    else f"has no publisher on {probe.command_topic} within {start_timeout:g} s")
            raise ControllerError(f"the controller {what}; its log ({ctrl_log}):\n{_tail(ctrl_log)}")
        # the controller's topics recorded from its first message: a CI run under load lost a
        # lockstep run's first 36 controller states (the recorder matched their publisher late)
        if not wait_for(lambda: not probe.unrecorded_publishers(), start_timeout):
            start_warnings.append(f"the recorder had not matched the publishers on "
                                  f"{', '.join(probe.unrecorded_publishers())} "
                                  f"{start_timeout:g} s after the controller's start: the bag may miss their "
                                  f"first messages")
        say(f"the controller publishes ({time.monotonic() - t_ctrl:.1f} s after the recorder's "
            "subscriptions); starting the plant")
        plant = group.start("plant_node", plant_params)
        # the plant's build is not the start timeout's: a first start after an install compiles
        # its kernels (a minute; more on a loaded machine, where a CI run's plant took longer)
        wait_for(lambda: probe.sim_time is not None or not plant.alive()
                 or any(f"plant {s}" in plant.output() for s in ("running", "paused")), PLANT_BUILD_TIMEOUT)
        if not wait_for(lambda: probe.sim_time is not None or not plant.alive(), start_timeout) or not plant.alive():
            raise ConfigurationError(f"the plant did not start:\n{plant.output()[-1500:]}")
        t_start = time.monotonic()
        sim0 = probe.sim_time                  # the plant may have stepped before we heard it
        def silent():
            return ControllerError(f"the controller never published on {probe.command_topic} (within "
                                   f"{first_command_timeout:g} s of the plant's first measurement, or the run); "
                                   f"its log:\n{_tail(ctrl_log)}")

        say("plant running; scenario started")
        last, stopped = 0.0, None
        while probe.sim_time is None or probe.sim_time < scenario.duration + 0.01:
            if lockstep and probe.missed >= LOCKSTEP_STOP_MISSED:
                stopped = probe.sim_time or 0.0
                break
            for name, proc in (("controller", ctrl), ("plant", plant.proc), ("recorder", rec.proc)):
                if proc.poll() is not None:
                    log_path = ctrl_log if name == "controller" else os.path.join(out_dir, f"{name}_node.log")
                    raise (ControllerError if name == "controller" else ConfigurationError)(
                        f"the {name} exited early (code {proc.returncode}) at simulated t = {probe.sim_time:.3f} s; "
                        f"its log:\n{_tail(log_path)}")
            if probe.accepted == 0 and time.monotonic() - t_start > first_command_timeout:
                if probe.commands == 0:
                    raise silent()
                # (in lockstep a rejected command answers nothing: the plant would wait
                # lockstep_timeout for every publication)
                raise ControllerError(
                    f"the plant rejected every one of the controller's {probe.commands} commands within "
                    f"{first_command_timeout:g} s of its first measurement, the last one: "
                    f"{probe.last_rejection or '?'}; its log:\n{_tail(ctrl_log)}")
            now = time.monotonic()
            if now - last > 0.5:
                last = now
                t = probe.sim_time or 0.0
                say(f"t = {t:6.2f} / {scenario.duration:g} s simulated, {(t - sim0) / max(now - t_start, 1e-9):4.2f}x "
                    f"real time, {probe.commands} commands", end="\r")
            time.sleep(0.02)
        t_run = time.monotonic() - t_start
        # the plant's count of commands up to the end (its diagnostics: a few per second)
        if not wait_for(lambda: probe.commands > 0 or (probe.diag_sim_time or 0.0) >= scenario.duration, 2.0) \
                or probe.commands == 0:
            raise silent()
        sim_run = probe.sim_time - sim0
        say(f"t = {probe.sim_time:6.2f} / {scenario.duration:g} s simulated, done: {sim_run:.2f} s of it "
            f"in {t_run:.1f} s of wall time, {sim_run / t_run:.2f}x real time (from t = {sim0:.2f} s, when "
            "this harness first heard the plant)")
        # the plot's matplotlib imported (0.8 s) while the processes stop (1.5-2 s of waiting)
        threading.Thread(target=_import_plotting, daemon=True).start()
        _stop(ctrl)
        plant_code = plant.stop()
        time.sleep(0.3)
        rec_code = rec.stop(timeout=40.0)      # it first records what it still holds (drain)
        commands = probe.commands              # the plant's count (its diagnostics), near its end
    plant_log = _tail(os.path.join(out_dir, "plant_node.log"), 10**8).splitlines()
    faults = [line.split("]: ", 1)[-1] for line in plant_log if "ERROR" in line and "fault at t" in line]
    summary = next((json.loads(line.split("summary: ", 1)[1]) for line in plant_log
                    if line.startswith("plant_node summary: ")), {})
    # over what the harness saw of the run; when it first heard the plant near the end (a short
    # lockstep run while discovery was slow), the plant's own figure over its life
    rtf = sim_run / t_run if sim_run > 0.1 * scenario.duration else summary.get("real_time_factor_total")
    if "commands_accepted" in summary:         # its count at its end (the diagnostics' may be older)
        # every command the plant received: applied, rejected, and in lockstep those that
        # answered no publication
        commands = summary["commands_accepted"] + (summary.get("commands_rejected") or 0) \
            + (summary.get("lockstep_extra_commands") or 0)
    if summary.get("commands_accepted") == 0 and summary.get("commands_rejected"):
        # a run shorter than first_command_timeout: no command of it tested the controller
        raise ControllerError(
            f"the plant rejected every one of the controller's {summary['commands_rejected']} commands "
            f"over the run, the last one: {probe.last_rejection or '?'}; its log:\n{_tail(ctrl_log)}")
    run = recorded_from_start(run_from_bag(bag, torque_limit=params["torque_limit"]), bag)
    run.faults = faults
    run = _trim(run, scenario.duration)
    run.units = parameters_gauge_units(params, mech)
    values, results = judge(scenario, run, mech, measured=stopped is None)
    warnings = start_warnings + rejection_warnings(summary) + watchdog_warnings(summary, params["command_timeout"]) \
        + faulted_sensor_warnings(scenario)
    invalid = None
    if lockstep:
        invalid, more = lockstep_warnings(summary, answers)
        warnings += more
        if stopped is not None:
            invalid = (f"{invalid or 'publications went unanswered'}; the harness stopped the run at "
                       f"t = {stopped:.2f} s simulated, after {probe.missed} of them")
    else:
        warnings += slow_run_warnings(rtf, params["real_time_factor"], summary)
    report = Report(scenario=scenario.name, controller=shlex.join(argv), mode="lockstep" if lockstep else "real-time",
                    results=results, path=os.path.abspath(scenario_path), invalid=invalid,
                    info={"duration_s": scenario.duration, "run_wall_time_s": round(t_run, 2),
                          "real_time_factor": None if rtf is None else round(rtf, 3), "commands": commands,
                          "plant_parameters": plant_params,
                          "elements": {lk.name: lk.n_elements for lk in mech.links},
                          "plant_exit_code": plant_code, "recorder_exit_code": rec_code,
                          **{f"plant_{k}" if not k.startswith("lockstep") else k: v for k, v in summary.items()},
                          "ros_domain_id": domain, "out_dir": os.path.abspath(out_dir),
                          "bag": os.path.abspath(bag), "warnings": warnings})
    plot_run(run, scenario, mech, os.path.join(out_dir, "report.png"), title=report.summary().splitlines()[-1])
    wall = time.monotonic() - t_wall0          # start to verdict: the files' writing is all that is left
    report.info.update(wall_time_s=round(wall, 2), overhead_s=round(wall - t_run, 2))
    write_report(report, out_dir)
    return report


def process_start():
    """The ``time.monotonic()`` at which this process started (Linux ``/proc``; now elsewhere):
    the overhead of ``flexmech test-controller`` counts its imports too."""
    now = time.monotonic()
    try:
        with open("/proc/self/stat", encoding="ascii") as fh:
            ticks = int(fh.read().rsplit(")", 1)[1].split()[19])     # field 22: starttime
        with open("/proc/uptime", encoding="ascii") as fh:
            uptime = float(fh.read().split()[0])
        return now - max(0.0, uptime - ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return now


def lockstep_warnings(summary, answers):
    """A lockstep run's ``(invalid, warnings)``: ``invalid`` (a reason, or None) when
    publications went unanswered after the controller's first answer (``summary``: the plant's
    exit summary; those before it are the discovery still matching): time then advanced
    without the controller, one ``lockstep_timeout`` each, and the run is no lockstep run (an
    outside trial's controller on the encoders, with the plant waiting on ``joint_states``:
    390 timeouts in 8 s simulated, the loop unstable)."""
    missed, extra = summary.get("lockstep_missed") or 0, summary.get("lockstep_extra_commands") or 0
    early = (summary.get("lockstep_timeouts") or 0) - missed
    other = [a for a in LOCKSTEP_ANSWERS if a != answers][0]
    invalid = None if not missed else (
        f"{missed} of the plant's {answers} publications went unanswered after the controller's first "
        f"command (the plant waited lockstep_timeout for each, then stepped on without it): the "
        f"controller does not publish one command per {answers} message, so this was no lockstep run; "
        f"a controller that answers {other} runs with --lockstep {other}, one that publishes at its "
        f"own rate (a timer) in real time (no --lockstep)")
    warnings = [] if not extra else [
        f"{extra} commands answered no publication (each came after the plant had its answer and "
        f"before its next publication): the controller publishes more than one command per {answers} "
        "message, so which one answers depends on timing, and the run may not repeat exactly"]
    if early:
        warnings.append(f"{early} publications went unanswered before the controller's first command "
                        "(the plant stepped on after lockstep_timeout each: the discovery still matching "
                        "the controller, or its commands rejected)")
    return invalid, warnings


def rejection_warnings(summary):
    """The plant rejected commands (``summary``: its exit summary): how many, the last reason."""
    rejected, accepted = summary.get("commands_rejected") or 0, summary.get("commands_accepted") or 0
    if not rejected:
        return []
    return [f"the plant rejected {rejected} of the controller's {rejected + accepted} commands, the last "
            f"one: {summary.get('last_rejection') or '?'}"]


def watchdog_warnings(summary, timeout):
    """The plant's watchdog zeroed the torque during the scenario, after the controller's first
    command (``summary``: the plant's exit summary; the trips after the scenario's end come from
    the harness stopping the controller first, and are not the controller's)."""
    trips = summary.get("watchdog_trips_in_scenario") or 0
    if not trips:
        return []
    first = summary.get("watchdog_first_trip_s")
    return [f"the plant's watchdog zeroed the torque {trips} time(s) during the scenario"
            + ("" if first is None else f", first at t = {first:.3f} s")
            + f": the controller sent no command for command_timeout ({timeout:g} s)"]


def slow_run_warnings(rtf, requested, summary):
    """A real-time run's warnings: the plant slower than :data:`SLOW_RUN` of the ``requested``
    real-time factor (``rtf`` measured, ``summary`` the plant's exit summary) did not test the
    loop in real time (an outside trial's controller answered 63 % of its measurements at 0.81x)."""
    if rtf is None or rtf >= SLOW_RUN * requested:
        return []
    return [f"the plant ran at {rtf:.2f}x real time ({summary.get('stretched_s', 0.0):g} s of simulated time "
            "stretched): the loop was not tested in real time; run it on a quieter machine, or with --lockstep"]


def recorded_from_start(run, bag):
    """``run`` (:class:`~flexmech_ros.bench.judge.RunData`) if its bag holds the plant's state from
    the scenario's start (within :data:`RECORDING_START`); else :class:`RecordingError`: a run
    judged without its first seconds (the set-point step in them) would pass falsely."""
    if run.t[0] > RECORDING_START:
        raise RecordingError(
            f"the recording starts at t = {run.t[0]:.3f} s of the scenario: the recorder missed its "
            f"start (its subscriptions matched the plant's topics too late), so the run is not judged; "
            f"the bag is kept in {bag}")
    return run


def _trim(run, duration):
    """The run's samples up to the scenario's duration (the processes stop a little later)."""
    import dataclasses

    keep = run.t <= duration + 1e-9
    keep_el = run.t_el <= duration + 1e-9
    return dataclasses.replace(run, t=run.t[keep], joints={k: v[keep] for k, v in run.joints.items()},
                               effort={k: v[keep] for k, v in run.effort.items()}, t_el=run.t_el[keep_el],
                               q=run.q[keep_el], u=run.u[keep_el],
                               sensors={k: (t[t <= duration + 1e-9], v[t <= duration + 1e-9])
                                        for k, (t, v) in run.sensors.items()})


def _import_plotting():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot  # noqa: F401
    except ImportError:                   # no plot then (report.png is optional)
        pass


def _stop(proc, timeout=10.0):
    import signal

    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGINT)
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        except ProcessLookupError:
            pass
    return proc.returncode


class _Adopted:
    """A process started outside :class:`NodeGroup`, stopped with it (on errors)."""

    def __init__(self, proc, name, log_path):
        self.proc, self.name, self.log_path = proc, name, log_path

    def stop(self, timeout=10.0):
        return _stop(self.proc, timeout)


class _Probe:
    """An rclpy node in the harness: the graph (the controller's publisher), simulated time
    (``/clock``), the plant's count of commands and the publishers the recorder has matched
    (``/diagnostics``).

    It takes its messages every :data:`PROBE_PERIOD` only, from keep-last-1 queues: the run's
    1 kHz of clock ticks and commands must not cost the machine a callback each (the plant and
    the controller under test need the cores).
    """

    def __init__(self, env):
        self.env = env
        self.sim_time = None
        self.commands = self.accepted = 0
        self.last_rejection = ""
        self.diag_sim_time = None
        self.missed = 0                        # lockstep publications unanswered (the plant's)
        self.recorder_matched = None           # topic -> publishers the recorder has matched

    def __enter__(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        from .. import topics

        for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_DOMAIN_ID"):
            os.environ[key] = self.env[key]
        os.environ.pop("ROS_LOCALHOST_ONLY", None)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(self.env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node("flexmech_test_controller", context=self.context)
        self.command_topic = "/" + topics.COMMANDS
        self.node.create_subscription(Clock, topics.CLOCK, self._on_clock,
                                      QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics, 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        return self

    def _spin(self):
        while not self._stop.is_set() and self.context.ok():
            for _ in range(4):                  # what is there now (one per queue, a few ticks)
                self.executor.spin_once(timeout_sec=0.0)
            self._stop.wait(PROBE_PERIOD)

    def _on_clock(self, msg):
        self.sim_time = msg.clock.sec + msg.clock.nanosec * 1e-9

    def _on_diagnostics(self, msg):
        for st in msg.status:
            if st.name.endswith("plant_node: plant"):
                values = {kv.key: kv.value for kv in st.values}
                self.accepted = max(self.accepted, int(values.get("commands_accepted", 0)))
                self.commands = max(self.commands, self.accepted + int(values.get("commands_rejected", 0)))
                self.last_rejection = values.get("last_rejection", "") or self.last_rejection
                self.diag_sim_time = float(values.get("sim_time_s", "nan"))
                self.missed = max(self.missed, int(float(values.get("lockstep_missed") or 0)))
            elif st.name.endswith("recorder_node: recorder"):
                self.recorder_matched = {kv.key[len("publishers "):]: int(kv.value) for kv in st.values
                                         if kv.key.startswith("publishers ")}

    def unrecorded_publishers(self):
        """The topics the recorder records (its last ``/diagnostics``) with publishers in the
        graph it has not matched yet (all of them: it has sent none)."""
        if self.recorder_matched is None:
            return ["every topic"]
        return [t for t, n in sorted(self.recorder_matched.items())
                if len(self.node.get_publishers_info_by_topic(t)) > n]

    def command_publishers(self):
        return sum(1 for i in self.node.get_publishers_info_by_topic(self.command_topic)
                   if i.node_name != self.node.get_name())

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()
        return False
