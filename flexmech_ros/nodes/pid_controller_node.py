"""``pid_controller_node``: PID on the crank over topics, as on real hardware.

Subscribes ``/joint_states`` (the measured joint, ``crank_joint`` by default)
and ``/crank_setpoint`` (``std_msgs/Float64`` [rad]); publishes
``/effort_controller/commands`` (``std_msgs/Float64MultiArray``) and
``~/controller_state`` (``sensor_msgs/JointState`` stamped with the
measurement the command was computed from: position = set-point, velocity =
error, effort = command). The law is :class:`flexmech_ros.core.pid.Pid`.

``trigger: timer`` runs at ``rate`` on absolute deadlines in its own thread
(each update uses the newest measurement; no new measurement, no update, the
last command is repeated); ``trigger: measurement`` updates on every joint
state. A built-in profile steps the set-point by ``step_size`` at
``step_time`` seconds after the first measurement.
"""

import math
import threading
import time

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from ..core.errors import ConfigurationError
from ..core.pid import Pid
from ..core.plant import DeadlineClock
from .common import Worker, coerce, declare_parameters, from_stamp, run_node

PARAMETERS = {
    "kp": (10.0, "proportional gain [N m/rad]", False),
    "ki": (0.0, "integral gain [N m/(rad s)]", False),
    "kd": (0.1, "derivative gain (on the measurement) [N m s/rad]", False),
    "tau_ff": (0.0, "feed-forward torque, e.g. the static holding torque [N m]", False),
    "u_min": (-2.0, "lower output limit [N m]", False),
    "u_max": (2.0, "upper output limit [N m]", False),
    "derivative_filter_tc": (0.0, "first-order filter time constant of the derivative [s]", False),
    "rate": (1000.0, "update rate with trigger 'timer' [Hz]", True),
    "trigger": ("measurement", "'measurement' (every joint state, at the plant's rate) or 'timer' (own rate)", True),
    "feedback_joint": ("crank_erls", "joint of /joint_states that is measured: crank_erls (the paper's "
                       "y = q) or crank_joint (the shaft encoder, y = q + theta_1)", True),
    "setpoint": (float("nan"), "initial set-point [rad]; NaN: hold the first measurement", True),
    "step_size": (0.0, "built-in profile: set-point step [rad] (0: none)", True),
    "step_time": (1.0, "built-in profile: step time after the first measurement [s]", True),
    "qos_depth": (100, "history depth", True),
    "publish_state": (False, "publish ~/controller_state (the loop-latency benchmark needs it)", True),
}

GAINS = ("kp", "ki", "kd", "tau_ff", "u_min", "u_max", "derivative_filter_tc")


class PidControllerNode(Node):
    """Thin ROS wrapper of :class:`flexmech_ros.core.pid.Pid`."""

    def __init__(self, **kwargs):
        super().__init__("pid_controller_node", **kwargs)
        p = declare_parameters(self, PARAMETERS)
        if p["trigger"] not in ("timer", "measurement"):
            raise ConfigurationError(f"trigger must be 'timer' or 'measurement', got {p['trigger']!r}")
        if not (0 < p["rate"] <= 10000):
            raise ConfigurationError(f"rate must be in (0, 10000] Hz, got {p['rate']}")
        for key in ("step_size", "step_time"):
            if not math.isfinite(p[key]) or (key == "step_time" and p[key] < 0):
                raise ConfigurationError(f"{key} must be finite (step_time >= 0), got {p[key]}")
        self.pid = Pid(**self._gains(p))
        self.params = p
        qos = QoSProfile(depth=p["qos_depth"])
        self.pub_cmd = self.create_publisher(Float64MultiArray, "/effort_controller/commands", qos)
        self.pub_state = self.create_publisher(JointState, "~/controller_state", qos)
        self.create_subscription(JointState, "/joint_states", self._on_joint_state, qos)
        self.create_subscription(Float64, "/crank_setpoint", self._on_setpoint, 10)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._lock = threading.Lock()
        self._latest = None            # (stamp [s], measurement [rad], header stamp)
        self._used_stamp = None
        self._t_first = None
        self.base_setpoint = None if math.isnan(p["setpoint"]) else float(p["setpoint"])
        self.external_setpoint = None
        self.command = 0.0
        self.bad_measurements = 0
        self._worker = Worker(self, self._run, "pid") if p["trigger"] == "timer" else None

    @staticmethod
    def _gains(p):
        g = {k: p[k] for k in GAINS}
        g["tf"] = g.pop("derivative_filter_tc")
        return g

    def _on_set_parameters(self, params):
        new = dict(self.params)
        for prm in params:
            if prm.name in PARAMETERS and PARAMETERS[prm.name][2]:
                return SetParametersResult(successful=False, reason=f"{prm.name} is read-only")
            new[prm.name] = coerce(PARAMETERS[prm.name][0], prm.value) if prm.name in PARAMETERS else prm.value
        try:
            with self._lock:
                self.pid.set_gains(**self._gains(new))
        except (ConfigurationError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.params = new
        return SetParametersResult(successful=True)

    # -- inputs ------------------------------------------------------------------------------
    def _on_joint_state(self, msg):
        try:
            k = list(msg.name).index(self.params["feedback_joint"])
            y = float(msg.position[k])
        except (ValueError, IndexError):
            self.bad_measurements += 1
            self.get_logger().warning(
                f"joint state without a position for {self.params['feedback_joint']!r}",
                throttle_duration_sec=1.0)
            return
        if not math.isfinite(y):
            self.bad_measurements += 1
            self.get_logger().warning(f"non-finite measurement {y}", throttle_duration_sec=1.0)
            return
        stamp = from_stamp(msg.header.stamp)
        with self._lock:
            self._latest = (stamp, y, msg.header.stamp)
            if self._t_first is None:
                self._t_first = stamp
                if self.base_setpoint is None:
                    self.base_setpoint = y
                self.get_logger().info(f"first measurement {y:.6g} rad: controlling")
        if self.params["trigger"] == "measurement":
            self._update()

    def _on_setpoint(self, msg):
        if not math.isfinite(msg.data):
            self.get_logger().warning(f"set-point must be finite, got {msg.data}", throttle_duration_sec=1.0)
            return
        self.external_setpoint = float(msg.data)

    # -- control -----------------------------------------------------------------------------
    def setpoint(self, stamp):
        """Set-point [rad] at measurement time ``stamp``: external, or the built-in profile."""
        if self.external_setpoint is not None:
            return self.external_setpoint
        sp = self.base_setpoint
        if self.params["step_size"] and stamp - self._t_first >= self.params["step_time"] - 1e-9:
            sp += self.params["step_size"]
        return sp

    def _update(self):
        with self._lock:
            latest = self._latest
            if latest is None:
                return
            if latest[0] == self._used_stamp:
                if self.params["trigger"] == "timer":      # fixed rate: hold and repeat the command
                    self.pub_cmd.publish(Float64MultiArray(data=[self.command]))
                return
            stamp, y, header_stamp = latest
            dt = stamp - self._used_stamp if self._used_stamp is not None else 1.0 / self.params["rate"]
            self._used_stamp = stamp
            if dt <= 0:
                return
            sp = self.setpoint(stamp)
            self.command = self.pid.update(sp, y, dt)
        self.pub_cmd.publish(Float64MultiArray(data=[self.command]))
        if not self.params["publish_state"]:
            return
        st = JointState()
        st.header.stamp = header_stamp
        st.name = [self.params["feedback_joint"]]
        st.position, st.velocity, st.effort = [sp], [sp - y], [self.command]
        self.pub_state.publish(st)

    def _run(self, stopping):
        clock = DeadlineClock(1.0 / self.params["rate"])
        while not stopping.is_set():
            due = clock.due()
            if due == 0:
                time.sleep(max(0.0, min(clock.next_deadline() - clock.clock(), 0.01)))
                continue
            clock.advance(due)          # a controller does not catch up: it samples now
            self._update()

    def destroy_node(self):
        if self._worker is not None:
            self._worker.stop()
        return super().destroy_node()


def main(args=None):
    """Console script ``pid_controller_node``."""
    return run_node(PidControllerNode, "pid_controller_node", args)


if __name__ == "__main__":
    import sys

    sys.exit(main())
