"""``plant_node``: a flexible mechanism stepped in real time, as a ROS 2 device.

Topics and services are relative (``-r __ns:=/r1`` moves them all); the contract is
:mod:`flexmech_ros.topics`:

- subscribes ``effort_controller/commands`` (``std_msgs/Float64MultiArray``, one torque
  [N m] per input of the mechanism, in YAML order; best effort, keep last: reliable and
  best-effort publishers both match). The physics thread takes the commands itself at
  each step boundary (the executor never sees that subscription): a command applies from
  the step after the boundary it was taken at, as a drive latches its current-loop input;
- publishes, as a rig's drives and sensors would: ``joint_states`` (the measured joints:
  with the ideal sensors every joint named in the YAML, exactly; with a rig's sensors the
  joints with an encoder, from its latest reading; effort = the motor torque),
  ``sensors/encoders``, ``sensors/strain`` (``sensor_msgs/JointState``: name = gauge,
  position = reading) and ``sensors/accel/<name>`` (``sensor_msgs/Imu``), each at its rate,
  stamped at the sampling instant, after its transport delay;
- publishes the exact state, which no rig measures: ``ground_truth/joint_states``,
  ``ground_truth/erls`` (the ERLS coordinate q), ``ground_truth/elastic_displacements``
  (``node<i>_s_x/_s_y/_theta`` and rates); and ``mechanism_markers``,
  ``robot_description`` (``std_msgs/String``, transient local: the URDF of
  :mod:`flexmech_ros.urdf`), the global ``/diagnostics``, optional ``/clock`` and, where
  ``tf2_msgs`` is importable, ``/tf`` with the deformed node frames;
- with a ``scenario``: its set-points on ``crank_setpoint`` (``std_msgs/Float64``; one
  motor) or ``setpoints`` (``Float64MultiArray``; several), its torque pulses and sensor
  faults, on simulated time;
- services ``~/reset`` and ``~/start`` (``std_srvs/Trigger``).

``lockstep``: simulated time advances only when the controller has answered the last
publication (the first command after it; one command per ``joint_states`` message, or with
``lockstep_answers:=sensors/encoders`` per encoders' reading: a controller on the rig's
encoders), or after ``lockstep_timeout`` (counted in the diagnostics: ``lockstep_missed``
those after the controller's first answer, when the discovery has matched); stamps are
simulated time, ``/clock`` is published. A run is then deterministic: the same stamps and
payloads every time. In lockstep the physics thread waits for the answer, and publishes
``joint_states`` and ``ground_truth/erls`` first, ``/clock`` last; a command that arrives
before a publication
answers nothing (``lockstep_extra_commands``, counted when the next publication is armed,
and checked: a malformed one is rejected and reported as any); a malformed command is no
answer (the plant waits on for a valid one, up to the timeout). In lockstep, and with a
``scenario``, the first step waits (at most ``start_wait``, 3 s) until every published topic
has a subscriber and the commands a publisher: a scenario is recorded from its first step.

The device never falls silent: running, watchdog, paused or faulted, the physics thread
keeps simulated time going and publishes at the configured rates; a fault holds the
state at rest with zero torque until ``~/reset``. Stamps are ROS time: epoch (wall time
when stepping starts) + simulated time in real-time mode, simulated time with
``publish_clock``. Under CPU starvation the ``overload_policy`` decides: ``stretch``
(default) never integrates more than ``max_burst`` steps per wake-up (a controller meets
no batch of stale steps; a short stall is caught up at up to ``max_burst`` times real
time) and drops what lags beyond ``max_lag``: simulated time stretches, stamps stay
``dt`` apart and fall behind ``now()`` (reported); ``catch_up`` integrates every missed
step at once.
"""

import array
import collections
import json
import math
import sys
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Point
from rclpy.clock import Clock as RosClock, ClockType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.type_support import check_is_valid_msg_type
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from .. import topics
from ..core.errors import ConfigurationError
from ..core.plant import CommandRejected, Pacer
from ..parameters import PLANT_PARAMETERS as PARAMETERS, check_plant_parameters, plant_from_parameters
from .common import Parameters, Worker, publish_status, run_node, to_stamp

COMMAND_TYPE = "std_msgs/msg/Float64MultiArray"
#: Lockstep: wall time [s] between a changed set-point and the next joint states (two topics
#: are delivered in no fixed order; the controller, idle, takes the set-point first).
LOCKSTEP_SETPOINT_LEAD = 2e-3
#: A scenario's set-point is published when it changes, and unchanged once per this much
#: simulated time [s] (for a controller that joins late).
SETPOINT_REFRESH = 1.0
#: Diagnostics printed at exit (``plant_node summary: {...}`` on stderr).
SUMMARY_KEYS = ("sim_time_s", "real_time_factor_total", "faults", "fault", "model_limit_events", "commands_accepted",
                "commands_rejected", "last_rejection", "watchdog_trips", "watchdog_trips_in_scenario",
                "watchdog_first_trip_s", "stretched_s", "lockstep_timeouts",
                "lockstep_answers", "lockstep_missed", "lockstep_extra_commands", "lockstep_answer_us_p50",
                "lockstep_answer_us_p99", "step_us_p50")

def _doubles(values):
    """``array('d')`` of ``values``: a message's float64 sequence takes it as is (a list is
    checked element by element in Python: most of a publication's cost)."""
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=float).tobytes())
    return out


def _frame_prefix(value, namespace):
    if value != "<namespace>":
        return value
    ns = namespace.strip("/")
    return f"{ns}/" if ns else ""


class PlantNode(Node):
    """Thin ROS wrapper of :class:`flexmech_ros.core.plant.Plant`."""

    def __init__(self, **kwargs):
        super().__init__("plant_node", **kwargs)
        self.params = Parameters(self, PARAMETERS, apply=self._apply)
        p = dict(self.params.values)
        # (a first start after the install compiles the model's kernels, silently otherwise: an
        # outside trial's two-link arm printed nothing for 39 s and was nearly killed)
        self.get_logger().info(
            f"building the plant of {p['mechanism_config'] or 'the paper four-bar'}: the first start "
            "after an install compiles its kernels (up to a minute), later starts load them")
        self.plant = plant_from_parameters(p)
        self.player = None
        if p["scenario"]:
            from ..bench.player import ScenarioPlayer
            from ..bench.scenario import load_scenario

            self.player = ScenarioPlayer(load_scenario(p["scenario"]), self.plant)
        if p["start_paused"]:
            self.plant.pause()
        self.lockstep = p["lockstep"]
        #: Lockstep: the controller answers the encoders' readings (else the joint states).
        self._answer_encoders = self.lockstep and p["lockstep_answers"] == topics.ENCODERS
        self.sim_clock = p["publish_clock"] or self.lockstep
        self.frame_prefix = _frame_prefix(p["frame_prefix"], self.get_namespace())
        state_qos = QoSProfile(depth=p["state_history"], reliability=ReliabilityPolicy.RELIABLE)
        self.pub_joints = self.create_publisher(JointState, topics.JOINT_STATES, state_qos)
        self.pub_gt_joints = self.create_publisher(JointState, topics.GT_JOINTS, state_qos)
        self.pub_erls = self.create_publisher(JointState, topics.GT_ERLS, state_qos)
        self.pub_elastic = self.create_publisher(JointState, topics.GT_ELASTIC, state_qos)
        self._sensor_publishers(state_qos)
        if self._answer_encoders and self.pub_encoders is None:
            raise ConfigurationError(f"parameter lockstep_answers = {topics.ENCODERS!r} rejected: the plant "
                                     "has no encoders (configure sensors, e.g. sensors:=rig)")
        self._state_msgs = None                   # made at the first publication, then reused
        self.pub_setpoint = None
        self._last_setpoint = self._setpoint_changed = None
        self._setpoint_sent = 0.0
        if self.player is not None:
            one = len(self.player.joint_names) == 1
            # transient local: a subscriber matched late (a recorder while discovery still
            # matches it; the first step waits for one subscriber, the controller may be it)
            # still gets the last set-points, as a latched topic
            qos = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self.pub_setpoint = (self.create_publisher(Float64, topics.SETPOINT, qos) if one else
                                 self.create_publisher(Float64MultiArray, topics.SETPOINTS, qos))
            #: One dimension: the motors, in the command's order, named in its label.
            self._setpoint_layout = topics.setpoint_layout(self.player.joint_names)
        self.pub_markers = self.create_publisher(MarkerArray, "mechanism_markers", 10)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.pub_clock = self.create_publisher(Clock, "/clock", 10) if self.sim_clock else None
        self._publish_robot_description()
        self._tf = self._tf_publisher()
        command_qos = QoSProfile(depth=p["command_depth"], reliability=ReliabilityPolicy.BEST_EFFORT)
        # The physics thread takes the commands itself, at each step boundary (:meth:`_step`; in
        # lockstep :meth:`_await_answer`): the same subscription of this node, outside the
        # executor. The executor's path (a wake-up, a wait set rebuilt from every entity of the
        # node, a task, the lock) cost more than the step, and its thread held the GIL the
        # physics thread waited for: with the rig's sensors and a 1 kHz controller the step took
        # 490 us in the node against 90 us offline.
        check_is_valid_msg_type(Float64MultiArray)            # imports its type support
        with self.handle:
            self._command_handle = _rclpy.Subscription(self.handle, Float64MultiArray, topics.COMMANDS,
                                                       command_qos.get_c_qos_profile())
        self._wait_set = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, self.context.handle) if self.lockstep else None
        self.command_topic = self.resolve_topic_name(topics.COMMANDS)
        self.lockstep_timeouts = 0
        #: Timeouts after the controller's first answer (those before it: discovery still matching).
        self.lockstep_missed = 0
        self._answered = False
        self.lockstep_extra_commands = 0
        #: Watchdog trips within a scenario after the controller's first command (those after
        #: its end come from the harness stopping the controller first).
        self.watchdog_trips_in_scenario = 0
        self._trips_seen, self._first_trip_t = 0, None
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_service(Trigger, "~/start", self._on_start)
        self._elastic_names = [f"node{i + 1}_{c}" for i in range(self.plant.mech.n_nodes)
                               for c in ("s_x", "s_y", "theta")]
        self._lock = threading.Lock()
        self._requests = collections.deque()      # (action, threading.Event) for the physics thread
        self.commands_rejected = 0
        self.pacer = None
        self.wrong_type = []
        self._last_rejection = ""
        self._model_limit_seen = self._rejected_seen = 0
        self._stretch_seen = 0.0  # stretched_s at the last diagnostics
        self._step_us = np.zeros(10000)
        self._answer_us = np.zeros(10000)      # lockstep: wait for the controller's answer
        self._n_answers = 0
        self._stamp_lag_us = np.zeros(10000)
        self._pub_period_us = np.zeros(10000)
        self._n_pub = 0           # stamp-lag samples (real-time mode)
        self._n_periods = 0
        self._last_pub = None
        self._n_timed = 0
        self._window = collections.deque(maxlen=1000)   # (wall [s], simulated [s]) per diagnostics tick
        self._logged_error = None
        self._t_start = math.inf                  # when stepping starts (set by the physics thread)
        self.epoch = 0.0
        self._epoch_ns = 0
        if self.get_parameter("use_sim_time").value and not self.sim_clock:
            self.get_logger().warning("use_sim_time has no effect on the plant: it is the time source "
                                      "(publish_clock:=true publishes simulated time on /clock)")
        # Diagnostics on a steady clock: they go on whatever use_sim_time says.
        self.create_timer(1.0 / p["diagnostics_rate"], self._publish_diagnostics,
                          clock=RosClock(clock_type=ClockType.STEADY_TIME))
        self._worker = Worker(self, self._run, "physics")
        mesh = [link.n_elements for link in self.plant.mech.links]
        tables = self.plant.tables
        if tables:
            self.get_logger().info(
                f"tables: {tables['nodes']} nodes over {tables['charts']} chart(s) in "
                f"{tables['seconds']:.1f} s ({tables['cached']} charts from the cache"
                + (f", built there by {tables['workers']} processes" if tables.get("workers") else "") + ")")
        self.get_logger().info(
            f"plant {'paused (call ~/start)' if p['start_paused'] else 'running'}: {self.plant.mech.name}, "
            f"{p['model']} model, elements {mesh}, damping alpha {self.plant.mech.alpha:.4g} 1/s beta "
            f"{self.plant.mech.beta:.4g} s, gravity {p['gravity']}, dt {p['physics_dt'] * 1e3:g} ms, "
            f"publishing at {p['publish_rate']:g} Hz on {self.resolve_topic_name(topics.JOINT_STATES)}"
            + (", lockstep" if self.lockstep else "")
            + (f", sensors {', '.join(self.plant.sensors.names)}" if self.plant.sensors else "")
            + (", drive model" if not self.plant.drives.ideal else "")
            + (f", scenario {self.player.scenario.name}" if self.player else ""))

    # -- parameters --------------------------------------------------------------------------
    def _sensor_publishers(self, qos):
        sensors = self.plant.sensors
        self.pub_encoders = self.pub_strain = None
        self.pub_accel = {}
        self._reading_msgs = {}
        if sensors is None:
            return
        if sensors.encoders:
            self.pub_encoders = self.create_publisher(JointState, topics.ENCODERS, qos)
        if sensors.gauges:
            self.pub_strain = self.create_publisher(JointState, topics.STRAIN, qos)
        for a in sensors.accelerometers:
            self.pub_accel[a.name] = self.create_publisher(Imu, topics.ACCEL_PREFIX + a.name, qos)
        #: The encoders' latest released readings (joint_states carries them): the true angles
        #: until the first one.
        m = self.plant.measurements()
        self._encoder_joints = [self.plant.joint_names.index(e.joint_name) for e in sensors.encoders]
        self._encoder_latest = {self.plant.joint_names[i]: (m["joint_position"][i], 0.0)
                                for i in self._encoder_joints}

    def _apply(self, new):
        check_plant_parameters(new)
        self.plant.set_limits(torque_limit=new["torque_limit"], command_timeout=new["command_timeout"])

    # -- inputs ------------------------------------------------------------------------------
    def _on_command(self, msg, apply=True):
        """Take a command (``apply``: else only check it); returns whether it was valid."""
        try:
            with self._lock:
                if apply:
                    self.plant.command(msg.data)
                else:
                    self.plant.check_command(msg.data)
            return True
        except CommandRejected as exc:
            self.commands_rejected += 1
            self._last_rejection = str(exc)
            self.get_logger().warning(f"command rejected: {exc}", throttle_duration_sec=1.0)
            return False

    def _request(self, action):
        """Have the physics thread do ``action`` between two steps; wait until it is done."""
        done = threading.Event()
        request = (action, done)
        self._requests.append(request)
        if done.wait(timeout=5.0):
            return True
        try:
            self._requests.remove(request)        # not done: it must not happen later
        except ValueError:
            return done.wait(timeout=1.0)         # taken just now
        return False

    def _on_reset(self, request, response):
        response.success = self._request(self.plant.reset)
        q = self.plant.erls[0]
        where = f"q = {q[0]:g} rad" if q.size == 1 else f"q = {np.round(q, 6).tolist()} rad"
        response.message = (f"plant reset to rest at {where}, t = {self.plant.t:.3f} s"
                            if response.success else "reset not done within 5 s")
        if response.success:
            self.get_logger().info(response.message)
        return response

    def _on_start(self, request, response):
        was_paused = self.plant.paused
        response.success = self._request(self.plant.resume)
        if not response.success:
            response.message = "start not done within 5 s"
        elif self.plant.error:
            response.success, response.message = False, f"faulted, call ~/reset: {self.plant.error}"
        else:
            response.message = "started" if was_paused else "already running"
        return response

    # -- physics thread ----------------------------------------------------------------------
    def _run(self, stopping):
        plant, p = self.plant, self.params
        if self.lockstep or self.player is not None:
            self._await_subscribers(stopping)     # before the clock starts: nothing to catch up
        pacer = Pacer(plant.dt / p["real_time_factor"], p["overload_policy"], p["max_burst"],
                      p["max_lag"] / p["real_time_factor"])
        self.pacer = pacer
        self._t_start = time.perf_counter()
        self.epoch = 0.0 if self.sim_clock else time.time() - pacer.deadlines.lag()
        self._epoch_ns = round(self.epoch * 1e9)   # stamps in integers: exactly dt apart
        pub_every = int(round(1.0 / (p["publish_rate"] * plant.dt)))
        el_every = pub_every * int(round(p["publish_rate"] / (p["elastic_rate"] or p["publish_rate"])))
        self._last_marker = -1.0
        self._publish_setpoint(plant.t)
        answer_state = self.lockstep and not self._answer_encoders
        enc_every = min((e.every for e in plant.sensors.encoders), default=1) if self._answer_encoders else 1
        if answer_state:
            self._arm_answer()
        self._publish_state()
        if answer_state:
            self._await_answer(stopping, pub_every)
        while not stopping.is_set():
            if self.lockstep:
                due = pub_every                     # to the next publication, as fast as it goes
            else:
                due = pacer.take()
                if due == 0:
                    wait = pacer.next_wake() - pacer.deadlines.clock()
                    if wait > 0:
                        time.sleep(min(wait, 0.01))
                    continue
            for _ in range(due):
                encoders_out = self._step()
                if not self.lockstep:
                    pacer.done(1)
                if plant.steps % pub_every == 0:
                    if not self.lockstep:
                        self._publish_setpoint(plant.t)
                    if answer_state:
                        self._arm_answer()
                    self._publish_state(elastic=plant.steps % el_every == 0)
                    if answer_state:
                        self._await_answer(stopping, pub_every)
                if encoders_out and self._answer_encoders:
                    self._await_answer(stopping, enc_every)

    def _step(self):
        """One physics step with the requests, the scenario's events and the sensors' readings;
        returns whether it published encoder readings (in lockstep on the encoders their answer
        is armed before, the set-point's lead kept)."""
        plant = self.plant
        if not self.lockstep:                # the commands that arrived since the last step
            while (msg := self._take_command()) is not None:
                self._on_command(msg)
        t0 = time.perf_counter()
        with self._lock:
            while self._requests:
                action, done = self._requests.popleft()
                action()
                done.set()
            if self.player is not None:
                self.player.before_step()
            integrated = plant.step()
            readings = plant.take_released()
        if plant.watchdog_trips != self._trips_seen:
            if self.player is not None and plant.commands_accepted > 0 and self._in_scenario():
                self.watchdog_trips_in_scenario += plant.watchdog_trips - self._trips_seen
                if self._first_trip_t is None:
                    self._first_trip_t = plant.t
            self._trips_seen = plant.watchdog_trips
        if integrated:                       # a held step (faulted, paused) costs nothing to time
            self._step_us[self._n_timed % self._step_us.size] = (time.perf_counter() - t0) * 1e6
            self._n_timed += 1
        encoders_out = False
        for r in readings:
            if r[0] == "encoders":
                if self._answer_encoders and not encoders_out:
                    self._setpoint_lead()
                    self._arm_answer()
                encoders_out = True
            self._publish_reading(r)
        if plant.error != self._logged_error:
            if plant.error:
                self.get_logger().error(f"{plant.error}; state held, torque zero until ~/reset")
            self._logged_error = plant.error
        mr = self.params["marker_rate"]
        if mr > 0 and plant.t - self._last_marker >= 1.0 / mr - 1e-9:
            self._last_marker = plant.t
            self._publish_markers()
        return encoders_out

    def _in_scenario(self):
        """Whether the plant's time is within its scenario (after its end the harness stops the
        controller first: what then goes unanswered is not the controller's)."""
        return self.plant.t <= self.player.scenario.duration + 1e-9

    def _await_subscribers(self, stopping):
        """Lockstep, or a scenario: the first step waits (at most ``start_wait``) until every
        state, sensor, set-point and clock topic has a subscriber and the commands a publisher.
        A recorder started before the plant matches its publishers a moment after they appear
        (2.4 s later on a loaded machine, in an outside trial: a real-time scenario run then
        lost its step), and a scenario must be recorded from its first step."""
        pubs = [self.pub_joints, self.pub_gt_joints, self.pub_erls, self.pub_elastic, self.pub_setpoint,
                self.pub_encoders, self.pub_strain, *self.pub_accel.values(), self.pub_clock]
        end = time.perf_counter() + self.params["start_wait"]
        while not stopping.is_set() and time.perf_counter() < end:
            if all(p.get_subscription_count() > 0 for p in pubs if p is not None) \
                    and self.count_publishers(self.command_topic) > 0:
                return
            time.sleep(0.01)

    def _take_command(self):
        """The next command waiting in the subscription's queue, or None."""
        with self._command_handle:
            taken = self._command_handle.take_message(Float64MultiArray, False)
        return None if taken is None else taken[0]

    def _arm_answer(self):
        """Lockstep: from now on (before the publication: a fast controller may answer its first
        topic while the others are still being published) the first command is the answer; the
        commands received before it answer nothing (one command per publication)."""
        if self.lockstep:
            while (msg := self._take_command()) is not None:
                self.lockstep_extra_commands += 1
                self._on_command(msg, apply=False)            # a malformed one is reported too

    def _await_answer(self, stopping, lead):
        """Lockstep: wait for the controller's command answering the publication just made
        (taken and applied here, in the physics thread); the next one is ``lead`` steps on."""
        t0 = time.perf_counter()
        deadline = t0 + self.params["lockstep_timeout"]
        handle, wait_set = self._command_handle, self._wait_set
        while True:
            msg = self._take_command()
            if msg is not None:
                if self._on_command(msg):
                    self._answered = True
                    break
                continue                                       # a malformed one answers nothing
            if stopping.is_set():
                return
            left = deadline - time.perf_counter()
            if left <= 0:
                self.lockstep_timeouts += 1
                # (after a scenario's end the harness stops the controller first)
                self.lockstep_missed += self._answered and (self.player is None or self._in_scenario())
                break
            with handle, self.context.handle:
                wait_set.clear_entities()
                wait_set.add_subscription(handle)
                wait_set.wait(int(min(left, 0.05) * 1e9))
        self._answer_us[self._n_answers % self._answer_us.size] = (time.perf_counter() - t0) * 1e6
        self._n_answers += 1
        # the next publication's set-point now, well before its measurement
        self._publish_setpoint(self.plant.t + lead * self.plant.dt)

    def _stamp(self, t=None):
        return to_stamp(self.plant.t if t is None else t, self._epoch_ns)

    def _publish_setpoint(self, t):
        if self.pub_setpoint is None or t > self.player.scenario.duration + 1e-9:
            return                               # none, or the scenario is over (it stops there)
        value = self.player.setpoint(t)
        if self._last_setpoint is not None and np.array_equal(value, self._last_setpoint) \
                and t - self._setpoint_sent < SETPOINT_REFRESH - 1e-9:
            return                               # unchanged: again once per SETPOINT_REFRESH only
        if self._last_setpoint is None or not np.array_equal(value, self._last_setpoint):
            self._setpoint_changed = time.perf_counter()
        self._last_setpoint, self._setpoint_sent = value, t
        if self.pub_setpoint.msg_type is Float64:
            self.pub_setpoint.publish(Float64(data=float(value[0])))
        else:
            self.pub_setpoint.publish(Float64MultiArray(layout=self._setpoint_layout, data=value.tolist()))

    def _reading_message(self, kind, names, gyro):
        """The message for readings of ``kind`` from sensors ``names``: made once, then reused
        (a publication serializes it at once; building a ``JointState`` or an ``Imu`` cost as
        much as publishing it: 8-12 us each, measured)."""
        key = (kind, tuple(names))
        msg = self._reading_msgs.get(key)
        if msg is None:
            if kind == "accel":
                msg = Imu()
                msg.header.frame_id = self.frame_prefix + names[0]
                msg.orientation_covariance[0] = -1.0             # no orientation estimate
                if not gyro:
                    msg.angular_velocity_covariance[0] = -1.0     # no gyro
            else:
                msg = JointState()
                msg.name = list(names)
            self._reading_msgs[key] = msg
        return msg

    def _publish_reading(self, item):
        """Publish one of :meth:`Plant.take_released <flexmech_ros.core.plant.Plant.take_released>`'s
        ``(kind, stamp, names, values)``."""
        kind, stamp, names, v = item
        msg = self._reading_message(kind, names, len(v) > 2)
        msg.header.stamp.sec, msg.header.stamp.nanosec = topics.stamp_parts(stamp, self._epoch_ns)
        if kind == "accel":
            msg.linear_acceleration.x, msg.linear_acceleration.y = v[0], v[1]
            if len(v) > 2:
                msg.angular_velocity.z = v[2]
            self.pub_accel[names[0]].publish(msg)
        elif kind == "encoders":
            position, velocity = v[0::2], v[1::2]
            msg.position, msg.velocity = array.array("d", position), array.array("d", velocity)
            self._encoder_latest.update(zip(names, zip(position, velocity)))
            self.pub_encoders.publish(msg)
        else:
            msg.position = array.array("d", v)
            self.pub_strain.publish(msg)

    def _setpoint_lead(self):
        """Lockstep: a new set-point reaches the controller before the measurement it applies
        to (topics are not ordered with one another; the controller is idle meanwhile)."""
        if self.lockstep and self._setpoint_changed is not None:
            wait = self._setpoint_changed + LOCKSTEP_SETPOINT_LEAD - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            self._setpoint_changed = None

    def _publish_state(self, elastic=True):
        plant = self.plant
        if not self._answer_encoders:
            self._setpoint_lead()
        m = plant.measurements()
        if self._state_msgs is None:
            self._state_msgs = self._make_state_messages()
        js, gt, erls, el, clock = self._state_msgs
        sec, nsec = topics.stamp_parts(plant.t, self._epoch_ns)
        for msg in (js, gt, erls, el):
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
        clock.clock.sec, clock.clock.nanosec = sec, nsec
        gt.position = _doubles(m["joint_position"])
        gt.velocity = _doubles(m["joint_velocity"])
        gt.effort = _doubles(plant.joint_inputs @ (plant.tau + plant.disturbance))
        effort = plant.joint_inputs @ plant.motor_torque
        if self.pub_encoders is not None:
            js.position = _doubles([pos for pos, _ in self._encoder_latest.values()])
            js.velocity = _doubles([vel for _, vel in self._encoder_latest.values()])
            js.effort = _doubles(effort[self._encoder_joints])
        else:
            js.position, js.velocity, js.effort = gt.position, gt.velocity, _doubles(effort)
        erls.position = _doubles(m["erls_position"])
        erls.velocity = _doubles(m["erls_velocity"])
        # what controllers answer first (the sensors' readings of the step are out already):
        # a controller computes while the plant publishes the ground truth; in lockstep /clock
        # too comes after the measurements (a controller with use_sim_time would otherwise take
        # the tick, in Python, before the measurement it answers: measured 0.1-0.7 ms a cycle)
        clock_first = self.pub_clock is not None and not self.lockstep
        if clock_first:
            self.pub_clock.publish(clock)
        self.pub_joints.publish(js)
        self.pub_erls.publish(erls)
        self.pub_gt_joints.publish(gt)
        if elastic:
            el.position = _doubles(m["u"])
            el.velocity = _doubles(m["ud"])
            self.pub_elastic.publish(el)
        if self.pub_clock is not None and not clock_first:
            self.pub_clock.publish(clock)
        now = time.perf_counter()
        if not self.sim_clock:
            self._stamp_lag_us[self._n_pub % self._stamp_lag_us.size] = (
                time.time() - self.epoch - plant.t) * 1e6
            self._n_pub += 1
        if self._last_pub is not None:
            self._pub_period_us[self._n_periods % self._pub_period_us.size] = (now - self._last_pub) * 1e6
            self._n_periods += 1
        self._last_pub = now

    def _make_state_messages(self):
        """``joint_states``, ``ground_truth/joint_states``, ``ground_truth/erls``,
        ``ground_truth/elastic_displacements`` and ``/clock`` messages, their names set once
        and reused at every publication (a publication serializes at once; the names of the
        elastic state, three per node, are checked string by string when set)."""
        plant = self.plant
        js, gt, erls, el = JointState(), JointState(), JointState(), JointState()
        gt.name = plant.joint_names
        js.name = list(self._encoder_latest) if self.pub_encoders is not None else gt.name
        erls.name = plant.erls_names
        el.name = self._elastic_names
        return js, gt, erls, el, Clock()

    def _publish_markers(self):
        plant = self.plant
        m = plant.measurements()
        scale = self.params["deflection_scale"]
        pos = m["r"] + scale * m["u"]
        arr = MarkerArray()
        stamp = self._stamp()
        for k, (nodes, link) in enumerate(zip(plant.mech.link_nodes, plant.mech.links)):
            mk = Marker()
            mk.header.frame_id = self.frame_prefix + "world"
            mk.header.stamp = stamp
            mk.ns = "deformed_links"
            mk.id = k
            mk.type = Marker.LINE_STRIP
            mk.action = Marker.ADD
            mk.scale.x = 0.006
            mk.color.r, mk.color.g, mk.color.b, mk.color.a = 0.2, 0.4 + 0.2 * k, 0.9, 1.0
            mk.pose.orientation.w = 1.0
            mk.points = [Point(x=float(pos[3 * n]), y=float(pos[3 * n + 1]), z=0.0) for n in nodes]
            mk.text = link.name
            arr.markers.append(mk)
        self.pub_markers.publish(arr)
        if self._tf is not None:
            self._tf(m, stamp)

    # -- description and frames --------------------------------------------------------------
    def _publish_robot_description(self):
        from ..urdf import mechanism_urdf

        try:
            urdf = mechanism_urdf(self.plant.mech, frame_prefix=self.frame_prefix)
        except ConfigurationError as exc:
            self.get_logger().warning(f"no robot_description: {exc}")
            return
        qos = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         reliability=ReliabilityPolicy.RELIABLE)
        self._pub_description = self.create_publisher(String, "robot_description", qos)
        self._pub_description.publish(String(data=urdf))

    def _tf_publisher(self):
        """``/tf`` with the deformed node frames, where tf2_msgs exists (a full ROS install)."""
        try:
            from geometry_msgs.msg import TransformStamped
            from tf2_msgs.msg import TFMessage
        except ImportError:
            return None
        from ..urdf import node_transforms

        mech, prefix = self.plant.mech, self.frame_prefix
        m = self.plant.measurements()
        try:
            node_transforms(mech, m["b"], m["joint_position"], frame_prefix=prefix)
        except ConfigurationError as exc:
            self.get_logger().warning(f"no node frames on /tf: {exc}")
            return None
        pub = self.create_publisher(TFMessage, "/tf", 100)

        def publish(m, stamp):
            msg = TFMessage()
            for parent, child, x, y, yaw in node_transforms(mech, m["b"], m["joint_position"],
                                                            frame_prefix=prefix):
                tf = TransformStamped()
                tf.header.stamp, tf.header.frame_id, tf.child_frame_id = stamp, parent, child
                tf.transform.translation.x, tf.transform.translation.y = float(x), float(y)
                tf.transform.rotation.z, tf.transform.rotation.w = math.sin(yaw / 2), math.cos(yaw / 2)
                msg.transforms.append(tf)
            pub.publish(msg)
        return publish

    # -- health ------------------------------------------------------------------------------
    def _check_graph(self):
        """Publishers of another type on the command topic (they match nothing: name them)."""
        def who(i):
            if i.node_name.startswith("_NODE_NAME_UNKNOWN"):     # discovery has not named it yet
                return f"a node not yet named ({i.topic_type})"
            return f"{i.node_namespace.rstrip('/')}/{i.node_name} ({i.topic_type})"

        wrong = [who(i) for i in self.get_publishers_info_by_topic(self.command_topic)
                 if i.topic_type != COMMAND_TYPE]
        if wrong and wrong != self.wrong_type:
            self.get_logger().error(f"{self.command_topic} expects {COMMAND_TYPE}; ignored publishers of "
                                    f"another type: {', '.join(wrong)}")
        self.wrong_type = wrong

    def diagnostics(self):
        """Health figures as a dict (also published on /diagnostics)."""
        plant = self.plant
        now = time.perf_counter()
        self._window.append((now, plant.t))
        # the sample nearest to 1 s ago (at least 0.5 s: the timer may tick late or early), taken
        # since stepping started (a scenario's plant waits for its subscribers first)
        old = [w for w in self._window if now - w[0] >= 0.5 and w[0] >= self._t_start]
        w0 = min(old, key=lambda w: abs(now - w[0] - 1.0)) if old else None
        window_rtf = (plant.t - w0[1]) / (now - w0[0]) if w0 else float("nan")
        pacer = self.pacer

        def pct(buf, count, q):
            n = min(count, buf.size)
            return float(np.percentile(buf[:n], q)) if n else float("nan")

        nominal = 1e6 / self.params["publish_rate"]
        n_per = min(self._n_periods, self._pub_period_us.size)
        jitter = np.abs(self._pub_period_us[:n_per] - nominal) if n_per else np.zeros(1)
        return {
            "status": plant.status,
            "sim_time_s": plant.t,
            "real_time_factor": window_rtf,
            "real_time_factor_total": plant.t / max(1e-9, now - self._t_start),
            "stamp_lag_ms": (time.time() - self.epoch - plant.t) * 1e3 if not self.sim_clock else float("nan"),
            "stamp_lag_us_p50": pct(self._stamp_lag_us, self._n_pub, 50),
            "stamp_lag_us_p99": pct(self._stamp_lag_us, self._n_pub, 99),
            "step_us_p50": pct(self._step_us, self._n_timed, 50),
            "step_us_p99": pct(self._step_us, self._n_timed, 99),
            "publish_period_jitter_us_p99": float(np.percentile(jitter, 99)),
            "overload_policy": self.params["overload_policy"],
            "deadline_overruns": pacer.late_wakeups if pacer else 0,
            "catch_up_steps": pacer.caught_up_steps if pacer else 0,
            "stretched_s": pacer.stretched_steps * plant.dt if pacer else 0.0,
            "max_lag_ms": pacer.max_lag * 1e3 if pacer else 0.0,
            "lockstep": self.lockstep,
            "lockstep_answers": self.params["lockstep_answers"] if self.lockstep else None,
            "lockstep_timeouts": self.lockstep_timeouts,
            "lockstep_missed": self.lockstep_missed,
            "lockstep_answer_us_p50": pct(self._answer_us, self._n_answers, 50),
            "lockstep_answer_us_p99": pct(self._answer_us, self._n_answers, 99),
            "lockstep_extra_commands": self.lockstep_extra_commands,
            "commands_accepted": plant.commands_accepted,
            "commands_rejected": self.commands_rejected,
            "last_rejection": self._last_rejection,
            "wrong_type_publishers": ", ".join(self.wrong_type),
            "watchdog_trips": plant.watchdog_trips,
            "watchdog_trips_in_scenario": self.watchdog_trips_in_scenario if self.player else None,
            "watchdog_first_trip_s": self._first_trip_t,
            "watchdog_active": plant.watchdog_active,
            "applied_torque_nm": float(np.abs(plant.tau).max()),
            "faults": plant.faults,
            "fault": plant.error or "",
            "model_limit_events": plant.model_limit_events,
            "model_limit": plant.model_limit,
        }

    def _publish_diagnostics(self):
        self._check_graph()
        d = self.diagnostics()
        st = DiagnosticStatus()
        st.name = f"{self.get_fully_qualified_name()}: plant"
        st.hardware_id = self.plant.mech.name
        warn = []
        if d["watchdog_active"]:
            warn.append("no torque command: watchdog holds zero torque")
        if d["real_time_factor"] < 0.95 and self.params["real_time_factor"] == 1.0 and not self.lockstep:
            warn.append(f"overloaded: real-time factor {d['real_time_factor']:.2f} over the last second "
                        f"({self.params['overload_policy']})")
        if d["stamp_lag_ms"] > 10.0 and d["stretched_s"] > self._stretch_seen:
            # reported when it grows: a stall's stretch stays in the stamps (they never jump)
            warn.append(f"stamps {d['stamp_lag_ms']:.0f} ms behind now() (simulated time stretched by "
                        f"{d['stretched_s']:.3f} s, {d['stretched_s'] - self._stretch_seen:.3f} s since the "
                        "last report)")
        self._stretch_seen = d["stretched_s"]
        if self.wrong_type:
            warn.append(f"publishers of the wrong type on {self.command_topic}: {d['wrong_type_publishers']}")
        if self.commands_rejected > self._rejected_seen:       # the last one stays in the values
            warn.append(f"{self.commands_rejected - self._rejected_seen} command(s) rejected since the "
                        f"last report ({self.commands_rejected} in all), last: {self._last_rejection}")
            self._rejected_seen = self.commands_rejected
        if d["model_limit_events"] > self._model_limit_seen:
            warn.append(f"beyond the model's range {d['model_limit_events'] - self._model_limit_seen} "
                        f"time(s) since the last report, last at {d['model_limit']}")
            self.get_logger().warning(warn[-1])        # in the log too, once per report at most
            self._model_limit_seen = d["model_limit_events"]
        if d["fault"]:
            st.level, st.message = DiagnosticStatus.ERROR, d["fault"] + " (call ~/reset)"
        elif warn:
            st.level, st.message = DiagnosticStatus.WARN, "; ".join(warn)
        else:
            st.level, st.message = DiagnosticStatus.OK, "paused (call ~/start)" if d["status"] == "paused" \
                else "running"
        publish_status(self.pub_diag, st, d, self._stamp())

    def destroy_node(self):
        self._worker.stop()
        if self._command_handle is not None:
            self._command_handle.destroy_when_not_in_use()
        d = self.diagnostics()
        # the counters at exit, one line (the last /diagnostics may be up to a period old)
        # strict JSON: a figure not measured (no lockstep answer, no timed step) is null, not NaN
        summary = {k: None if isinstance(d[k], float) and not math.isfinite(d[k]) else d[k] for k in SUMMARY_KEYS}
        print("plant_node summary: " + json.dumps(summary, allow_nan=False), file=sys.stderr, flush=True)
        return super().destroy_node()


def main(args=None):
    """Console script ``plant_node`` (``ros2 run flexmech_ros plant_node``)."""
    return run_node(PlantNode, "plant_node", args)


if __name__ == "__main__":
    sys.exit(main())
