"""``lqg_controller_node``: gain-scheduled LQG vibration control of the crank, over topics.

Subscribes ``joint_states`` (``sensor_msgs/JointState``: the shaft encoder
``feedback_joint``, by default ``crank_joint``) and ``crank_setpoint``
(``std_msgs/Float64``, the shaft angle [rad]); publishes ``effort_controller/commands``
(``std_msgs/Float64MultiArray``) and ``/diagnostics``. The law is
:class:`flexmech_ros.core.lqg.LqgController` on a :class:`~flexmech_ros.core.lqg.Schedule`
of designs over the shaft angle: from ``design_file`` (``flexmech design-lqg``), or designed
at start-up from the parameters below (the paper's four-bar, its mesh, the plant's default
damping). It updates on every measurement (the design's rate is the plant's publication
rate; a sample whose measurement was lost is coasted through with the command held, as the
plant held it; a measurement off the sample grid is counted in ``/diagnostics``).

When the measurements stop for ``measurement_timeout`` the torque is ramped from its last
value to zero over ``ramp_time`` (both defaults: within 50 ms of the last measurement) and
``/diagnostics`` says so (WARN); when they come back within ``resume_horizon`` (a stall) the
estimate is coasted through the gap with the commands the ramp sent and control goes on;
after a longer loss (or a restarted plant) the controller restarts from rest at the measured
angle.
"""

import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ..core import lqg
from ..core.errors import ConfigurationError
from ..core.plant import DeadlineClock
from ..parameters import Param
from .common import (Parameters, SetpointSource, Worker, from_stamp, joint_positions,
                     publish_status, run_node)

_W = lqg.LqgWeights()

PARAMETERS = {
    "design_file": Param("", "LQG design (.npz of 'flexmech design-lqg'); empty: design at start-up "
                             "from the parameters below"),
    "mechanism_config": Param("", "design model: mechanism YAML (empty: the paper's four-bar)"),
    "design_elements": Param([0], "design model: beam elements per link ([0]: the YAML's mesh)"),
    "damping_ratio": Param(0.01, "design model: modal damping ratio of the first two elastic modes "
                                 "(the plant's default)", lo=0.0, hi=1.0, lo_open=True, hi_open=True),
    "q_min": Param(-1.5, "schedule: first operating point [rad]", lo=-10.0, hi=10.0),
    "q_max": Param(1.5, "schedule: last operating point [rad]", lo=-10.0, hi=10.0),
    "q_step": Param(0.25, "schedule: spacing of the operating points [rad]", lo=0.01, hi=10.0),
    "modes": Param(4, "elastic modes of the reduced design model", lo=1, hi=50),
    "reduction": Param("balanced", "model reduction", choices=("balanced", "modal")),
    "rate": Param(500.0, "design rate [Hz]: the rate of the measurements (the plant's publish_rate)",
                  lo=1.0, hi=10000.0),
    "delay": Param(0.002, "loop delay of the design [s]: measurement sampled -> its torque applied "
                          "(over ROS 2-3 ms)", lo=0.0, hi=1.0),
    **{f"weight_{k}": Param(float(getattr(_W, k)), lqg.WEIGHT_DOCS[k], lo=0.0, hi=1e6, lo_open=True)
       for k in lqg.LqgWeights.__dataclass_fields__},
    "u_min": Param(-2.0, "lower torque limit [N m]", lo=-1e6, hi=1e6),
    "u_max": Param(2.0, "upper torque limit [N m]", lo=-1e6, hi=1e6),
    "feedback_joint": Param("crank_joint", "the encoder: a joint of joint_states (the shaft angle)"),
    "setpoint": Param(float("nan"), "set-point [rad]; NaN: hold the first measurement", allow_nan=True),
    "step_size": Param(0.0, "built-in profile: set-point step [rad] (0: none)", lo=-1e3, hi=1e3),
    "step_time": Param(1.0, "built-in profile: step time after the first measurement [s]", lo=0.0, hi=1e6),
    "measurement_timeout": Param(0.04, "no measurement for this long: ramp the torque to zero [s] (a "
                                       "loaded 2-core machine stalls 25-40 ms at times)",
                                 lo=0.0, hi=10.0, lo_open=True),
    "ramp_time": Param(0.01, "duration of that ramp [s]", lo=0.0, hi=10.0, lo_open=True),
    "resume_horizon": Param(0.5, "measurements back after a loss shorter than this [s]: the estimate is "
                                 "coasted through and control goes on; longer: restart from rest",
                            lo=0.0, hi=60.0),
    "qos_depth": Param(3000, "history depth of the command publisher (a recorder stalled 6 s at 500 Hz "
                             "loses nothing, as of the plant's topics)", lo=1, hi=100000),
}


def build_schedule(p):
    """The controller's :class:`~flexmech_ros.core.lqg.Schedule` from the node parameters."""
    if p["design_file"]:
        return lqg.load_design(p["design_file"])
    from ..core.dynamics import FlexibleModel
    from ..core.mechanism import load_mechanism
    from ..core.modal import rayleigh_for_damping

    els = None if list(p["design_elements"]) == [0] else list(p["design_elements"])
    config = p["mechanism_config"] or None
    if p["q_max"] < p["q_min"]:
        raise ConfigurationError(f"q_max ({p['q_max']}) must be >= q_min ({p['q_min']})")
    q_points = np.arange(p["q_min"], p["q_max"] + 1e-9, p["q_step"])
    mech = load_mechanism(config, elements=els)
    alpha, beta = rayleigh_for_damping(mech, float(np.median(q_points)), p["damping_ratio"])
    model = FlexibleModel(load_mechanism(config, elements=els, alpha=alpha, beta=beta))
    weights = lqg.LqgWeights(**{k: p[f"weight_{k}"] for k in lqg.LqgWeights.__dataclass_fields__})
    return lqg.design_schedule(model, q_points, modes=p["modes"], method=p["reduction"],
                               rate=p["rate"], delay=p["delay"], weights=weights)


class LqgControllerNode(Node):
    """ROS wrapper of :class:`flexmech_ros.core.lqg.LqgController`."""

    def __init__(self, **kwargs):
        super().__init__("lqg_controller_node", **kwargs)
        self._lock = threading.Lock()
        self.params = Parameters(self, PARAMETERS)
        p = self.params
        t0 = time.perf_counter()
        self.schedule = build_schedule(p.values)
        if self.schedule.meas_names != ["shaft_angle"]:
            raise ConfigurationError(f"this node measures the shaft angle only; the design measures "
                                     f"{self.schedule.meas_names}")
        self.controller = lqg.LqgController(self.schedule, p["u_min"], p["u_max"])
        self.period = 1.0 / self.schedule.rate
        self.p_watch = p["ramp_time"] / 5            # the ramp in >= 5 steps; at most every 5 ms
        self.get_logger().info(
            f"{len(self.schedule.designs)} LQG design(s) at q = {self.schedule.q.min():.3g} .. "
            f"{self.schedule.q.max():.3g} rad, order {self.schedule.designs[0].order}, "
            f"{self.schedule.rate:g} Hz ({time.perf_counter() - t0:.2f} s)")
        qos = QoSProfile(depth=p["qos_depth"])
        self.pub_cmd = self.create_publisher(Float64MultiArray, "effort_controller/commands", qos)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # Sensor QoS, but every measurement of a short backlog is used in order: the estimator
        # is a model of every sample (a lost one is coasted through, see _on_joint_state).
        self.create_subscription(JointState, "joint_states", self._on_joint_state,
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.setpoints = SetpointSource(self, p)
        self._last_stamp = None
        self._last_arrival = None
        self.command = 0.0
        self.updates = 0
        self.saturated_updates = 0
        self.fallbacks = 0
        self.bad_measurements = 0
        self.off_rate = 0
        self.missed = 0
        self._fallback = None             # (monotonic start, torque at start) while measurements are lost
        self._cpu_us = np.zeros(4096)
        self.create_timer(1.0, self._publish_diagnostics, clock=RosClock(clock_type=ClockType.STEADY_TIME))
        self._worker = Worker(self, self._watch, "lqg-fallback")

    # -- inputs ------------------------------------------------------------------------------
    def _on_joint_state(self, msg):
        ys = joint_positions(self, msg, [self.params["feedback_joint"]])
        if ys is None:
            self.bad_measurements += 1
            return
        y = ys[0]
        stamp = from_stamp(msg.header.stamp)
        with self._lock:
            if self._last_stamp is not None and stamp <= self._last_stamp:
                return                                   # old or repeated
            if self.setpoints.first_measurement(stamp, ys):
                self.get_logger().info(f"first measurement {y:.6g} rad: controlling")
            resumed = self._fallback is not None
            if self._last_stamp is not None:
                periods = (stamp - self._last_stamp) / self.period
                missed = int(round(periods)) - 1
                on_grid = abs(periods - round(periods)) <= 0.1 and missed >= 0
                if not on_grid:
                    self.off_rate += 1                   # not on the design's sample grid
                if resumed:
                    self._resume(missed if on_grid else None)
                elif missed > 0 and on_grid:
                    self.missed += missed                # samples lost on the way (best effort)
                    self.controller.coast(missed)
            self._last_stamp = stamp
            self._last_arrival = time.monotonic()
            c0 = time.thread_time_ns()
            u = self.controller.update(self.setpoints.at(stamp)[0], ys)
            self._cpu_us[self.updates % self._cpu_us.size] = (time.thread_time_ns() - c0) * 1e-3
            self.updates += 1
            self.saturated_updates += self.controller.saturated
            self.command = u
        self.pub_cmd.publish(Float64MultiArray(data=[u]))
        if resumed:
            self.get_logger().info(f"measurements back at {y:.6g} rad: control resumed")
            self._publish_diagnostics()

    # -- measurement loss --------------------------------------------------------------------
    def _resume(self, missed):
        """Measurements are back after ``missed`` samples (None: off the sample grid, e.g. a
        restarted plant). A short loss (a stall of the machine) is coasted through with the
        commands the ramp sent, so the estimate and the integral survive; after a long one, or
        off the grid, the controller restarts from rest at the measured angle."""
        u0 = self._fallback[1]
        self._fallback = None
        p = self.params
        if missed is None or missed * self.period > p["resume_horizon"]:
            self.controller.reset()
            return
        t = (np.arange(1, missed + 1)) * self.period
        ramp = np.clip(1.0 - (t - p["measurement_timeout"]) / p["ramp_time"], 0.0, 1.0)
        self.controller.coast(missed, u0 * ramp)

    def _watch(self, stopping):
        clock = DeadlineClock(min(0.005, self.p_watch))
        p = self.params
        while not stopping.is_set():
            if clock.due() == 0:
                time.sleep(max(0.0, min(clock.next_deadline() - clock.clock(), 0.01)))
                continue
            clock.advance(clock.due())
            now = time.monotonic()
            entered = False
            with self._lock:
                if self._last_arrival is None or now - self._last_arrival < p["measurement_timeout"]:
                    continue
                if self._fallback is None:
                    self._fallback = (now, self.command)
                    self.fallbacks += 1
                    entered = True
                t0, u0 = self._fallback
                u = u0 * max(0.0, 1.0 - (now - t0) / p["ramp_time"])
                self.command = u
            self.pub_cmd.publish(Float64MultiArray(data=[u]))
            if entered:                                   # say so now, not at the next tick
                self.get_logger().warning(
                    f"no measurement for {p['measurement_timeout'] * 1e3:.0f} ms: torque ramped to zero")
                self._publish_diagnostics()

    # -- diagnostics -------------------------------------------------------------------------
    def diagnostics(self):
        n = min(self.updates, self._cpu_us.size)
        cpu = self._cpu_us[:n]
        c = self.controller
        return {
            "updates": self.updates,
            "design_q": c.design.q if c.index is not None else float("nan"),
            "designs": len(self.schedule.designs),
            "design_switches": c.switches,
            "saturated_fraction": self.saturated_updates / max(1, self.updates),
            "cpu_us_mean": float(cpu.mean()) if n else float("nan"),
            "cpu_us_p99": float(np.percentile(cpu, 99)) if n else float("nan"),
            "measurement_lost": self._fallback is not None,
            "fallbacks": self.fallbacks,
            "off_rate_measurements": self.off_rate,
            "missed_measurements": self.missed,
            "bad_measurements": self.bad_measurements,
            "command": self.command,
        }

    def _publish_diagnostics(self):
        with self._lock:
            d = self.diagnostics()
        st = DiagnosticStatus()
        st.name = f"{self.get_fully_qualified_name()}: controller"
        st.hardware_id = "lqg"
        warn = []
        if d["measurement_lost"]:
            warn.append(f"measurement lost ({self.params['feedback_joint']} on joint_states): "
                        "torque ramped to zero")
        if d["off_rate_measurements"]:
            warn.append(f"{d['off_rate_measurements']} measurement period(s) off the design's "
                        f"{self.period * 1e3:g} ms")
        if self.setpoints.t_first is None:
            st.level, st.message = DiagnosticStatus.WARN, "waiting for the first measurement"
        elif warn:
            st.level, st.message = DiagnosticStatus.WARN, "; ".join(warn)
        else:
            st.level, st.message = DiagnosticStatus.OK, "controlling"
        publish_status(self.pub_diag, st, d, self.get_clock().now().to_msg())

    def destroy_node(self):
        self._worker.stop()
        return super().destroy_node()


def main(args=None):
    """Console script ``lqg_controller_node``."""
    return run_node(LqgControllerNode, "lqg_controller_node", args)


if __name__ == "__main__":
    import sys

    sys.exit(main())
