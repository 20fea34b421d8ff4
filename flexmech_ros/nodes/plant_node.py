"""``plant_node``: the flexible four-bar stepped in real time, over ros2_control-style topics.

Subscribes ``/effort_controller/commands`` (``std_msgs/Float64MultiArray``, one
torque [N m] per input of the mechanism, in YAML order); publishes ``/joint_states``
(the measured joints named in the YAML, then ``<link>_erls``; four-bar: crank shaft, coupler at B,
rocker at D), ``/elastic_displacements`` (``sensor_msgs/JointState``: every
node's ``s_x, s_y, theta`` and their rates, named ``node<i>_s_x`` ...),
``/mechanism_markers`` (``visualization_msgs/MarkerArray``, scaled deflection),
``/diagnostics``, and optionally ``/clock``. Service ``~/reset``
(``std_srvs/Trigger``). All stamps are simulation time.

The physics runs in a dedicated thread on absolute deadlines; after a stall
it integrates the missed steps at once (publishing each, so the message
sequence has no gaps) and reports the overrun. The executor in the main
thread serves commands, parameters and the service.
"""

import math
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from ..core.errors import FlexmechError
from ..core.plant import CommandRejected, DeadlineClock, Plant
from .common import Worker, coerce, declare_parameters, run_node, to_stamp


# name: (default, description, read_only)
PARAMETERS = {
    "physics_dt": (0.001, "physics step [s]", True),
    "publish_rate": (500.0, "/joint_states rate [Hz] (<= 1/physics_dt)", True),
    "elastic_rate": (0.0, "/elastic_displacements rate [Hz], a divisor of publish_rate (0: publish_rate)", True),
    "marker_rate": (30.0, "MarkerArray rate [Hz] (0: off)", False),
    "diagnostics_rate": (1.0, "diagnostics rate [Hz]", True),
    "model": ("nonlinear", "'nonlinear' or 'linear' (linearized about initial_q)", True),
    "mechanism_config": ("", "mechanism YAML; empty: the paper's four-bar", True),
    "elements": ([0], "beam elements per link, in YAML order ([0]: the mesh of the YAML)", True),
    "gravity": (False, "gravity along -Y", True),
    "rayleigh_alpha": (0.0, "Rayleigh damping alpha [1/s]", True),
    "rayleigh_beta": (0.0, "Rayleigh damping beta [s]", True),
    "initial_q": (0.0, "crank angle at start and after reset [rad]", True),
    "torque_limit": (2.0, "torque saturation of every input [N m]", False),
    "command_timeout": (0.1, "watchdog: zero torque after this long without a command [s]", False),
    "qos_depth": (1000, "history depth of publishers and the command subscription (a reliable writer "
                        "keeps this many samples for a slow reader such as the recorder)", True),
    "qos_reliability": ("reliable", "'reliable' or 'best_effort'", True),
    "publish_clock": (False, "publish /clock (run other nodes with use_sim_time)", True),
    "real_time_factor": (1.0, "simulated seconds per wall second (with publish_clock, may be > 1)", True),
    "deflection_scale": (100.0, "scale of the elastic deflection in the markers [-]", False),
    "frame_id": ("world", "frame of the markers", True),
}


class PlantNode(Node):
    """Thin ROS wrapper of :class:`flexmech_ros.core.plant.Plant`."""

    def __init__(self, **kwargs):
        super().__init__("plant_node", **kwargs)
        p = declare_parameters(self, PARAMETERS)
        self._check_rates(p)
        if p["qos_reliability"] not in ("reliable", "best_effort"):
            raise FlexmechError(f"qos_reliability must be 'reliable' or 'best_effort', got {p['qos_reliability']!r}")
        if p["qos_depth"] < 1:
            raise FlexmechError(f"qos_depth must be >= 1, got {p['qos_depth']}")
        rtf = p["real_time_factor"]
        if not (rtf > 0 and math.isfinite(rtf)) or (rtf != 1.0 and not p["publish_clock"]):
            raise FlexmechError(f"real_time_factor must be > 0, and != 1 only with publish_clock, got {rtf}")
        self.plant = Plant(model_kind=p["model"], config=p["mechanism_config"] or None,
                           elements=None if list(p["elements"]) == [0] else list(p["elements"]),
                           gravity=p["gravity"], alpha=p["rayleigh_alpha"],
                           beta=p["rayleigh_beta"], dt=p["physics_dt"], initial_q=p["initial_q"],
                           torque_limit=p["torque_limit"], command_timeout=p["command_timeout"])
        self.params = p
        self.sim_clock = p["publish_clock"]
        # Real-time mode: stamps are wall-aligned simulation time (epoch + t_sim).
        self.epoch = 0.0 if self.sim_clock else time.time()
        qos = QoSProfile(depth=p["qos_depth"], reliability=(
            ReliabilityPolicy.RELIABLE if p["qos_reliability"] == "reliable" else ReliabilityPolicy.BEST_EFFORT))
        self.pub_joints = self.create_publisher(JointState, "/joint_states", qos)
        self.pub_elastic = self.create_publisher(JointState, "/elastic_displacements", qos)
        self.pub_markers = self.create_publisher(MarkerArray, "/mechanism_markers", 10)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.pub_clock = self.create_publisher(Clock, "/clock", 10) if self.sim_clock else None
        self.create_subscription(Float64MultiArray, "/effort_controller/commands", self._on_command, qos)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._elastic_names = [f"node{i + 1}_{c}" for i in range(self.plant.mech.n_nodes)
                               for c in ("s_x", "s_y", "theta")]
        # The measured joints of the mechanism YAML (for the four-bar: crank_joint, coupler_joint,
        # rocker_joint), then the ERLS coordinates (crank_erls: a virtual sensor, the paper's y = q).
        self._joint_names = self.plant.joint_names + self.plant.erls_names
        self._zero_erls = [0.0] * len(self.plant.erls_names)
        self._lock = threading.Lock()
        self._reset_requested = False
        self.commands_rejected = 0
        self.overruns = 0
        self.catch_up_steps = 0
        self.max_lag = 0.0
        self._step_us = np.zeros(10000)
        self._pub_period_us = np.zeros(10000)
        self._n_pub = 0
        self._last_pub = None
        self._n_timed = 0
        self._last_error_logged = None
        self._t_start = time.perf_counter()
        self._diag_timer = self.create_timer(1.0 / p["diagnostics_rate"], self._publish_diagnostics)
        self._worker = Worker(self, self._run, "physics")
        mesh = [link.n_elements for link in self.plant.mech.links]
        tables = self.plant.tables
        if tables:
            self.get_logger().info(
                f"tables: {tables['nodes']} nodes over {len(self.plant.atlas)} charts in "
                f"{tables['seconds']:.1f} s ({tables['cached']} charts from the cache)")
        self.get_logger().info(
            f"plant running: {self.plant.mech.name}, {p['model']} model, elements {mesh}, "
            f"gravity {p['gravity']}, dt {p['physics_dt'] * 1e3:g} ms, publishing at "
            f"{p['publish_rate']:g} Hz")

    # -- parameters --------------------------------------------------------------------------
    @staticmethod
    def _check_rates(p):
        dt = p["physics_dt"]
        if not (dt > 0 and math.isfinite(dt)):
            raise FlexmechError(f"physics_dt must be a positive step [s], got {dt}")
        if not (0 < p["publish_rate"] <= 1.0 / dt + 1e-9):
            raise FlexmechError(f"publish_rate must be in (0, 1/physics_dt = {1 / dt:g}] Hz, got {p['publish_rate']}")
        if p["elastic_rate"] == 0.0:
            p["elastic_rate"] = p["publish_rate"]
        ratio = p["publish_rate"] / p["elastic_rate"] if p["elastic_rate"] > 0 else -1.0
        if not (ratio >= 1.0 - 1e-9 and abs(ratio - round(ratio)) < 1e-6):
            raise FlexmechError(f"elastic_rate must divide publish_rate ({p['publish_rate']:g} Hz), got {p['elastic_rate']}")
        if not (0 <= p["marker_rate"] <= 1000):
            raise FlexmechError(f"marker_rate must be in [0, 1000] Hz, got {p['marker_rate']}")
        if not (0 < p["diagnostics_rate"] <= 100):
            raise FlexmechError(f"diagnostics_rate must be in (0, 100] Hz, got {p['diagnostics_rate']}")
        if not (p["deflection_scale"] >= 0 and math.isfinite(p["deflection_scale"])):
            raise FlexmechError(f"deflection_scale must be >= 0, got {p['deflection_scale']}")

    def _on_set_parameters(self, params):
        new = dict(self.params)
        for prm in params:
            if prm.name in PARAMETERS and PARAMETERS[prm.name][2]:
                return SetParametersResult(successful=False,
                                           reason=f"{prm.name} is read-only: restart the plant to change it")
            new[prm.name] = coerce(PARAMETERS[prm.name][0], prm.value) if prm.name in PARAMETERS else prm.value
        try:
            self._check_rates(new)
            self.plant.set_limits(torque_limit=new["torque_limit"], command_timeout=new["command_timeout"])
        except (FlexmechError, TypeError) as exc:
            self.plant.set_limits(torque_limit=self.params["torque_limit"],
                                  command_timeout=self.params["command_timeout"])
            return SetParametersResult(successful=False, reason=str(exc))
        self.params = new
        return SetParametersResult(successful=True)

    # -- inputs ------------------------------------------------------------------------------
    def _on_command(self, msg):
        try:
            with self._lock:
                self.plant.command(msg.data)
        except CommandRejected as exc:
            self.commands_rejected += 1
            self.get_logger().warning(f"command rejected: {exc}", throttle_duration_sec=1.0)

    def _on_reset(self, request, response):
        with self._lock:
            self._reset_requested = True
        response.success = True
        response.message = f"plant reset to rest at q = {self.plant.initial_q} rad"
        return response

    # -- physics thread ----------------------------------------------------------------------
    def _run(self, stopping):
        plant = self.plant
        clock = DeadlineClock(plant.dt / self.params["real_time_factor"])
        pub_every = max(1, int(round(1.0 / (self.params["publish_rate"] * plant.dt))))
        el_every = max(1, int(round(1.0 / (self.params["elastic_rate"] * plant.dt))))
        last_marker = -1.0
        self._publish_state()
        while not stopping.is_set():
            due = clock.due()
            if due == 0:
                wait = clock.next_deadline() - clock.clock()
                if wait > 0:
                    time.sleep(min(wait, 0.01))
                continue
            if due > 1:
                self.overruns += 1
                self.catch_up_steps += due - 1
                self.max_lag = max(self.max_lag, clock.lag())
            for _ in range(due):
                t0 = time.perf_counter()
                with self._lock:
                    if self._reset_requested:
                        plant.reset()
                        self._reset_requested = False
                        self.get_logger().info("plant reset")
                    ok = plant.step()
                clock.advance()
                if not ok:
                    if self._last_error_logged != plant.error:
                        self.get_logger().error(plant.error)
                        self._last_error_logged = plant.error
                    continue
                self._last_error_logged = None
                self._step_us[self._n_timed % self._step_us.size] = (time.perf_counter() - t0) * 1e6
                self._n_timed += 1
                if plant.steps % pub_every == 0:
                    self._publish_state(elastic=plant.steps % el_every == 0)
                mr = self.params["marker_rate"]
                if mr > 0 and plant.t - last_marker >= 1.0 / mr - 1e-9:
                    last_marker = plant.t
                    self._publish_markers()

    def _publish_state(self, elastic=True):
        plant = self.plant
        m = plant.measurements()
        stamp = to_stamp(self.epoch + plant.t)
        js = JointState()
        js.header.stamp = stamp
        js.name = self._joint_names
        js.position = m["joint_position"].tolist() + m["erls_position"].tolist()
        js.velocity = m["joint_velocity"].tolist() + m["erls_velocity"].tolist()
        js.effort = (plant.joint_inputs @ plant.tau).tolist() + self._zero_erls
        if self.pub_clock is not None:
            self.pub_clock.publish(Clock(clock=stamp))
        self.pub_joints.publish(js)
        if elastic:
            el = JointState()
            el.header.stamp = stamp
            el.name = self._elastic_names
            el.position = m["u"].tolist()
            el.velocity = m["ud"].tolist()
            self.pub_elastic.publish(el)
        now = time.perf_counter()
        if self._last_pub is not None:
            self._pub_period_us[self._n_pub % self._pub_period_us.size] = (now - self._last_pub) * 1e6
            self._n_pub += 1
        self._last_pub = now

    def _publish_markers(self):
        plant = self.plant
        m = plant.measurements()
        scale = self.params["deflection_scale"]
        pos = m["r"] + scale * m["u"]
        arr = MarkerArray()
        stamp = to_stamp(self.epoch + plant.t)
        for k, (nodes, link) in enumerate(zip(plant.mech.link_nodes, plant.mech.links)):
            mk = Marker()
            mk.header.frame_id = self.params["frame_id"]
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

    # -- health ------------------------------------------------------------------------------
    def diagnostics(self):
        """Health figures as a dict (also published on /diagnostics)."""
        n = min(self._n_timed, self._step_us.size)
        steps = self._step_us[:n] if n else np.zeros(1)
        plant = self.plant
        wall = max(1e-9, time.perf_counter() - self._t_start)
        n_pub = min(self._n_pub, self._pub_period_us.size)
        nominal = 1e6 / self.params["publish_rate"]
        jitter = np.abs(self._pub_period_us[:n_pub] - nominal) if n_pub else np.zeros(1)
        return {
            "sim_time_s": plant.t,
            "real_time_factor": plant.t / wall,
            "step_us_p50": float(np.percentile(steps, 50)),
            "step_us_p99": float(np.percentile(steps, 99)),
            "publish_period_jitter_us_p99": float(np.percentile(jitter, 99)),
            "deadline_overruns": self.overruns,
            "catch_up_steps": self.catch_up_steps,
            "max_lag_ms": self.max_lag * 1e3,
            "commands_accepted": plant.commands_accepted,
            "commands_rejected": self.commands_rejected,
            "watchdog_trips": plant.watchdog_trips,
            "watchdog_active": plant.watchdog_active,
            "applied_torque_nm": float(np.abs(plant.tau).max()),
            "error": plant.error or "",
        }

    def _publish_diagnostics(self):
        d = self.diagnostics()
        st = DiagnosticStatus()
        st.name = "flexmech_ros: plant"
        st.hardware_id = "flexible_fourbar"
        if d["error"]:
            st.level, st.message = DiagnosticStatus.ERROR, d["error"]
        elif d["watchdog_active"]:
            st.level, st.message = DiagnosticStatus.WARN, "no torque command: watchdog holds zero torque"
        else:
            st.level, st.message = DiagnosticStatus.OK, "running"
        st.values = [KeyValue(key=k, value=f"{v:.6g}" if isinstance(v, float) else str(v)) for k, v in d.items()]
        arr = DiagnosticArray()
        arr.header.stamp = to_stamp(self.epoch + self.plant.t)
        arr.status = [st]
        self.pub_diag.publish(arr)

    def destroy_node(self):
        self._worker.stop()
        return super().destroy_node()


def main(args=None):
    """Console script ``plant_node`` (``ros2 run flexmech_ros plant_node``)."""
    return run_node(PlantNode, "plant_node", args)


if __name__ == "__main__":
    import sys

    sys.exit(main())
