"""What the three nodes share: the Jazzy ``main`` pattern and time stamps."""

import math
import re
import sys
import threading
import time
import traceback

import rclpy
from builtin_interfaces.msg import Time
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException

from .. import topics
from ..core.errors import FlexmechError
from ..core.pid import per_motor


def to_stamp(t, epoch_ns=0):
    """``builtin_interfaces/Time`` of ``t`` seconds after ``epoch_ns`` nanoseconds
    (:func:`~flexmech_ros.topics.stamp_parts`)."""
    sec, nsec = topics.stamp_parts(t, epoch_ns)
    return Time(sec=sec, nanosec=nsec)


def from_stamp(stamp):
    """Seconds of a ``builtin_interfaces/Time``."""
    return stamp.sec + stamp.nanosec * 1e-9


#: Parameters every rclpy node has.
ROS_PARAMETERS = ("use_sim_time", "start_type_description_service")


class Parameters:
    """The node's parameters declared from ``{name: Param}``, checked at start-up and on every set.

    ``apply(new)`` (optional) is called with the full set of values a change would give; it
    raises :class:`FlexmechError` to refuse the change (cross-parameter rules) and otherwise
    puts it into effect. ``values`` holds the current, converted values.
    """

    def __init__(self, node, table, apply=None):
        self.table, self.apply, self.values = table, apply, {}
        self._declared = False
        node.add_on_set_parameters_callback(self._on_set)
        unknown = sorted(k for k in getattr(node, "_parameter_overrides", {})
                         if k not in table and k not in ROS_PARAMETERS and not k.startswith("qos_overrides."))
        if unknown:
            raise FlexmechError(f"unknown parameter(s) {', '.join(unknown)} for {node.get_name()}; "
                                f"its parameters: {', '.join(table)}")
        for name, spec in table.items():
            node.declare_parameter(name, spec.default, spec.descriptor(name))
            self.values[name] = spec.check(name, node.get_parameter(name).value)
        self._declared = True

    def _on_set(self, params):
        from rcl_interfaces.msg import SetParametersResult

        new = dict(self.values)
        try:
            for prm in params:
                spec = self.table.get(prm.name)           # rclpy itself refuses read-only sets
                if spec is not None:
                    new[prm.name] = spec.check(prm.name, prm.value)
            if self._declared and self.apply is not None:
                self.apply(new)
        except FlexmechError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if self._declared:
            self.values = new
        return SetParametersResult(successful=True)

    def __getitem__(self, name):
        return self.values[name]


class SetpointSource:
    """The set-points of a controller node on ``n`` motors [rad], one per motor in the
    command's order: the latest ``crank_setpoint`` (``std_msgs/Float64``; one motor) or
    ``setpoints`` (``std_msgs/Float64MultiArray``, one value per motor; several) if any, else
    the ``setpoint`` parameter (NaN: the first measurement) plus the built-in profile, a step
    of ``step_size`` at ``step_time`` after the first measurement (both per motor, or one for
    all: :func:`~flexmech_ros.core.pid.per_motor`)."""

    def __init__(self, node, params, n=1, subscribe=True):
        from std_msgs.msg import Float64, Float64MultiArray

        self.node, self.params, self.n = node, params, n
        self.base = [None if math.isnan(v) else float(v) for v in per_motor("setpoint", params["setpoint"], n)]
        self.step = per_motor("step_size", params["step_size"], n)
        self.external = None
        self.t_first = None
        #: ``(type, topic, qos, callback)`` of the set-point (``subscribe=False``: the node
        #: subscribes it itself, e.g. with :class:`DirectSubscriptions`)
        self.subscription = ((Float64, topics.SETPOINT, 10, self._on_message) if n == 1 else
                             (Float64MultiArray, topics.SETPOINTS, 10, self._on_message))
        if subscribe:
            msg_type, topic, qos, callback = self.subscription
            node.create_subscription(msg_type, topic, callback, qos)

    def _on_message(self, msg):
        values = [msg.data] if self.n == 1 else list(msg.data)
        if len(values) != self.n or not all(math.isfinite(v) for v in values):
            self.node.get_logger().warning(f"{self.subscription[1]}: need {self.n} finite set-point(s), one per "
                                           f"motor, got {values}: ignored", throttle_duration_sec=1.0)
            return
        self.external = [float(v) for v in values]

    def first_measurement(self, stamp, ys):
        """Note the first measurements (the profile's time origin); True the first time."""
        if self.t_first is not None:
            return False
        self.t_first = stamp
        self.base = [y if b is None else b for b, y in zip(self.base, ys)]
        return True

    def at(self, stamp):
        """The set-points for measurements stamped ``stamp`` [s], one per motor."""
        if self.external is not None:
            return self.external
        stepped = stamp - self.t_first >= self.params["step_time"] - 1e-9
        return [b + (d if stepped else 0.0) for b, d in zip(self.base, self.step)]


def joint_positions(node, msg, joints):
    """The finite positions of ``joints`` in a ``JointState``, or None (warned, throttled)."""
    names = list(msg.name)
    try:
        ys = [float(msg.position[names.index(j)]) for j in joints]
    except (ValueError, IndexError):
        missing = [j for j in joints if j not in names]
        node.get_logger().warning(f"joint state without a position for {', '.join(missing) or joints}",
                                  throttle_duration_sec=1.0)
        return None
    if not all(math.isfinite(y) for y in ys):
        node.get_logger().warning(f"non-finite measurement {ys}", throttle_duration_sec=1.0)
        return None
    return ys


def publish_status(publisher, status, values, stamp):
    """Publish one ``DiagnosticStatus`` with ``values`` (dict; floats to 6 digits) at ``stamp``."""
    from diagnostic_msgs.msg import DiagnosticArray, KeyValue

    status.values = [KeyValue(key=k, value=f"{v:.6g}" if isinstance(v, float) else str(v))
                     for k, v in values.items()]
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    arr.status = [status]
    publisher.publish(arr)


class Worker:
    """``target`` in a daemon thread, until :meth:`stop` or until rclpy shuts the context down.

    ``target(stopping)`` loops while ``not stopping.is_set()``. rclpy invalidates
    the context from its SIGINT/SIGTERM handler while the worker may be
    publishing; that publish raises, and the worker ends quietly.
    """

    def __init__(self, node, target, name):
        self.stopping = threading.Event()

        self.failed = False

        def run():
            try:
                target(self.stopping)
            except Exception:  # noqa: BLE001
                if node.context.ok():
                    # A dead worker in a live process would be a silent device: end the process.
                    traceback.print_exc()
                    self.failed = True
                    node.context.try_shutdown()

        self.thread = threading.Thread(target=run, name=name, daemon=True)
        self.thread.start()

    def stop(self, timeout=2.0):
        """Ask the thread to end and wait for it up to ``timeout`` [s]. A second Ctrl-C while
        waiting (a KeyboardInterrupt in the join) does not cut the shutdown short: the node
        still ends its thread and prints its exit summary."""
        self.stopping.set()
        end = time.monotonic() + timeout
        while self.thread.is_alive() and time.monotonic() < end:
            try:
                self.thread.join(timeout=max(0.0, end - time.monotonic()))
            except KeyboardInterrupt:
                continue


class DirectSubscriptions:
    """Subscriptions of ``node`` taken by a thread of their own, outside the executor.

    ``subscriptions``: ``(msg_type, topic, qos, callback)``, in priority order: after each
    wake-up every waiting message of the first is handed to its callback, then of the second...
    (a set-point sent before a measurement is applied before it). The executor's path for one
    message (a wait set rebuilt from every entity of the node, a task, two guard-condition
    triggers, so a second wake-up) costs more than a fast controller's whole answer; here a
    message costs one wait and one take. The subscriptions are the node's own in the graph
    (same names, types and QoS); ``node.subscriptions`` does not list them. :meth:`add` and
    :meth:`remove` change them while the thread runs (a recorder discovering topics);
    :meth:`destroy` (in the node's ``destroy_node``) stops the thread and destroys them.
    """

    #: The thread looks at ``stopping`` (and at added subscriptions) this often at least [s].
    POLL = 0.1

    def __init__(self, node, subscriptions=(), name="subscriptions"):
        self.node = node
        self.entries = []
        self._lock = threading.Lock()
        self._changed = True
        for spec in subscriptions:
            self.add(*spec)
        self.worker = Worker(node, self._run, name)

    def add(self, msg_type, topic, qos, callback, raw=False):
        """Subscribe ``topic``; ``callback(msg)``, or ``callback(data, info)`` with ``raw`` (the
        serialized message and its message info, as rclpy's ``raw`` subscriptions). Returns
        the entry (for :meth:`remove`)."""
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from rclpy.qos import QoSProfile
        from rclpy.type_support import check_is_valid_msg_type

        if not isinstance(qos, QoSProfile):
            qos = QoSProfile(depth=qos)
        check_is_valid_msg_type(msg_type)                # imports its type support
        with self.node.handle:
            handle = _rclpy.Subscription(self.node.handle, msg_type, topic, qos.get_c_qos_profile())
        entry = (handle, msg_type, callback, raw)
        with self._lock:
            self.entries.append(entry)
            self._changed = True
        return entry

    def remove(self, entry):
        """Unsubscribe ``entry`` (of :meth:`add`)."""
        with self._lock:
            self.entries.remove(entry)
            self._changed = True
        entry[0].destroy_when_not_in_use()

    def _run(self, stopping):
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from rclpy.exceptions import InvalidHandle

        context, entries, wait_set = self.node.context, [], None
        while not stopping.is_set():
            with self._lock:
                if self._changed:
                    entries, self._changed = list(self.entries), False
                    wait_set = _rclpy.WaitSet(len(entries), 0, 0, 0, 0, 0, context.handle) if entries else None
            try:
                for handle, msg_type, callback, raw in entries:
                    while True:
                        with handle:
                            taken = handle.take_message(msg_type, raw)
                        if taken is None:
                            break
                        if raw:
                            callback(*taken)
                        else:
                            callback(taken[0])
                if wait_set is None:
                    stopping.wait(self.POLL)
                    continue
                with context.handle:
                    wait_set.clear_entities()
                    for handle, *_ in entries:
                        with handle:
                            wait_set.add_subscription(handle)
                    wait_set.wait(int(self.POLL * 1e9))
            except InvalidHandle:                          # removed meanwhile: rebuilt above
                with self._lock:
                    self._changed = True

    def destroy(self):
        self.worker.stop()
        with self._lock:
            entries, self.entries = self.entries, []
        for handle, *_ in entries:
            handle.destroy_when_not_in_use()


#: A draining node ends once no message arrived for this long after SIGINT/SIGTERM [s] ...
DRAIN_IDLE = 0.5
#: ... or after this long at most [s].
DRAIN_MAX = 30.0


def _spin_then_drain(node):
    """Spin until SIGINT/SIGTERM, then on until the node's ``activity()`` (a count of messages
    taken) stays the same for :data:`DRAIN_IDLE` or ``drained(t_signal_ns)`` says the queues of
    the signal's time are taken: what the publishers sent before they stopped, or before the
    signal, and still waits in the subscriptions' queues is recorded, not lost."""
    import signal

    from rclpy.executors import SingleThreadedExecutor

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    while not stop.is_set() and node.context.ok():
        executor.spin_once(timeout_sec=0.1)
    t_stop = last_change = time.monotonic()
    t_signal_ns = time.time_ns()
    seen = node.activity()
    while (time.monotonic() - last_change < DRAIN_IDLE and time.monotonic() - t_stop < DRAIN_MAX
           and not node.drained(t_signal_ns)):
        executor.spin_once(timeout_sec=0.05)
        if node.activity() != seen:
            seen, last_change = node.activity(), time.monotonic()


def _params_files(argv):
    """The files of ``--params-file`` in the ROS arguments (``--ros-args ... [--]``) of ``argv``."""
    files, ros, it = [], False, iter(argv)
    for arg in it:
        if arg == "--ros-args":
            ros = True
        elif arg == "--":
            ros = False
        elif ros and arg == "--params-file":
            files.append(next(it, None))
    return [f for f in files if f]


def _applies(section, fqn):
    """Whether a parameter file's ``section`` (a node name) applies to the node ``fqn``, as rcl
    matches them: a name without a leading ``/`` is from the root, ``*`` stands for one name
    and ``/**`` for any number of them (none included)."""
    if not section.startswith("/"):
        section = "/" + section
    pattern = re.escape(section).replace("/\\*\\*", "(/[^/]+)*").replace("\\*", "[^/]+")
    return re.fullmatch(pattern, fqn) is not None


def params_files_without_section(argv, fqn):
    """``[(file, sections)]``: the ``--params-file`` files of ``argv`` none of whose sections
    applies to the node ``fqn`` (rclpy then sets none of their parameters, silently: a mistyped
    node name or namespace)."""
    import yaml

    out = []
    for path in _params_files(argv):
        try:
            with open(path, encoding="utf-8") as fh:
                sections = [str(k) for k in (yaml.safe_load(fh) or {})]
        except (OSError, yaml.YAMLError, TypeError):
            continue                         # rcl read it; what it could not, it rejected
        if not any(_applies(k, fqn) for k in sections):
            out.append((path, sections))
    return out


def run_node(factory, name, args=None, drain=False):
    """``rclpy.init``, spin the node made by ``factory()``, clean up; returns the exit code.

    Bad parameters (the node's own validation or rclpy's type checks) end the
    process with one ``<name>: error: ...`` line and exit code 2; a fatal fault of the
    node's own (an error with an ``exit_code``) with that code. ``drain``: at SIGINT/SIGTERM
    the node first takes what its subscriptions still hold (:func:`_spin_then_drain`; the
    node has ``activity()``).
    """
    try:
        if drain:
            from rclpy.signals import SignalHandlerOptions

            rclpy.init(args=args if args is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
        else:
            rclpy.init(args=args if args is not None else sys.argv)
    except RuntimeError as exc:           # rcl's RCLError: bad --ros-args
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    node = None
    code = 0
    try:
        node = factory()
        fqn = node.get_fully_qualified_name()
        for path, sections in params_files_without_section(args if args is not None else sys.argv, fqn):
            node.get_logger().warning(
                f"parameter file {path}: no section applies to this node, {fqn} (its sections: "
                f"{', '.join(sections) or 'none'}): none of its parameters is set here. A section "
                f"is the node's full name, its name alone at the root namespace, or a pattern "
                f"with * (one name) and /** (any)")
        if drain:
            _spin_then_drain(node)
        else:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # SIGINT/SIGTERM invalidate the context while a callback may be using it (rcl raises
        # RCLError there): that is the shutdown, not a failure.
        if node is None or node.context.ok():
            raise
    except (FlexmechError, ParameterException) as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        code = getattr(exc, "exit_code", 2)
    finally:
        if node is not None:
            workers = [getattr(w, "worker", w) for w in vars(node).values()
                       if isinstance(w, (Worker, DirectSubscriptions))]
            if any(w.failed for w in workers):
                code = 1
            node.destroy_node()
        rclpy.try_shutdown()
    return code
