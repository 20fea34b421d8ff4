"""``pid_controller_node``: PID on the crank over topics, as on real hardware.

Subscribes the measured joint: ``ground_truth/erls`` for an ERLS coordinate
(``crank_erls``, the paper's y = q: the default) or ``joint_states`` for a
physical joint (``crank_joint``, the shaft encoder), and ``crank_setpoint``
(``std_msgs/Float64`` [rad]); publishes ``effort_controller/commands``
(``std_msgs/Float64MultiArray``) and
``~/controller_state`` (``sensor_msgs/JointState`` stamped with the
measurement the command was computed from: position = set-point, velocity =
error, effort = command). The law is :class:`flexmech_ros.core.pid.Pid`.

``trigger: timer`` runs at ``rate`` on absolute deadlines in its own thread
(each update uses the newest measurement; no new measurement, no update, the
last command is repeated); ``trigger: measurement`` updates on every joint
state, in a thread that takes the set-point and the measurement itself
(:class:`~flexmech_ros.nodes.common.DirectSubscriptions`; the executor serves the rest). A built-in profile steps the set-point by ``step_size`` at
``step_time`` seconds after the first measurement.
"""

import threading
import time

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ..core.pid import DEFAULT_GAINS, Pid
from ..core.plant import DeadlineClock
from ..parameters import Param
from .common import DirectSubscriptions, Parameters, SetpointSource, Worker, from_stamp, joint_position, run_node

PARAMETERS = {
    "kp": Param(DEFAULT_GAINS["kp"], "proportional gain [N m/rad] (the paper: 10)", read_only=False,
                lo=0.0, hi=1e6),
    "ki": Param(0.0, "integral gain [N m/(rad s)]", read_only=False, lo=0.0, hi=1e6),
    "kd": Param(DEFAULT_GAINS["kd"], "derivative gain (on the measurement) [N m s/rad] (the paper: 0.1)", read_only=False,
                lo=0.0, hi=1e6),
    "tau_ff": Param(0.0, "feed-forward torque, e.g. the static holding torque [N m]", read_only=False,
                    lo=-1e6, hi=1e6),
    "u_min": Param(-2.0, "lower output limit [N m]", read_only=False, lo=-1e6, hi=1e6),
    "u_max": Param(2.0, "upper output limit [N m]", read_only=False, lo=-1e6, hi=1e6),
    "derivative_filter_tc": Param(0.0, "first-order filter time constant of the derivative [s]",
                                  read_only=False, lo=0.0, hi=10.0),
    "rate": Param(1000.0, "update rate with trigger 'timer' [Hz]", lo=0.0, hi=10000.0, lo_open=True),
    "trigger": Param("measurement", "'measurement' (every measurement, at the plant's rate) or 'timer' "
                                    "(own rate)", choices=("measurement", "timer")),
    "feedback_joint": Param("crank_erls", "measured joint: an ERLS coordinate '<link>_erls' from "
                                          "ground_truth/erls (crank_erls: the paper's y = q), or a joint of "
                                          "joint_states (crank_joint: the shaft encoder, y = q + theta_1)"),
    "setpoint": Param(float("nan"), "set-point [rad] (a restarted controller goes back to it); NaN: hold "
                                    "the first measurement", allow_nan=True),
    "step_size": Param(0.0, "built-in profile: set-point step [rad] (0: none)", lo=-1e3, hi=1e3),
    "step_time": Param(1.0, "built-in profile: step time after the first measurement [s]", lo=0.0, hi=1e6),
    "qos_depth": Param(1000, "history depth of the command publisher (a recorder stalled 2 s at 500 Hz "
                             "loses nothing)", lo=1, hi=100000),
    "publish_state": Param(False, "publish ~/controller_state (the loop-latency benchmark needs it)"),
}

GAINS = ("kp", "ki", "kd", "tau_ff", "u_min", "u_max", "derivative_filter_tc")


class PidControllerNode(Node):
    """Thin ROS wrapper of :class:`flexmech_ros.core.pid.Pid`."""

    def __init__(self, **kwargs):
        super().__init__("pid_controller_node", **kwargs)
        self._lock = threading.Lock()
        self.params = Parameters(self, PARAMETERS, apply=self._apply)
        p = self.params
        self.pid = Pid(**self._gains(p.values))
        qos = QoSProfile(depth=p["qos_depth"])
        self.pub_cmd = self.create_publisher(Float64MultiArray, "effort_controller/commands", qos)
        self.pub_state = self.create_publisher(JointState, "~/controller_state", qos)
        topic = "ground_truth/erls" if p["feedback_joint"].endswith("_erls") else "joint_states"
        # Sensor QoS: only the newest measurement matters; a backlog after a stall is not answered.
        sensor_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        self._latest = None            # (stamp [s], measurement [rad], header stamp)
        self._used_stamp = None
        self.command = 0.0
        self.bad_measurements = 0
        self._direct = None
        if p["trigger"] == "measurement":
            # the answer to each measurement on a thread of its own, outside the executor
            # (DirectSubscriptions): the set-point first, then the measurement
            self.setpoints = SetpointSource(self, p, subscribe=False)
            self._direct = DirectSubscriptions(self, [
                self.setpoints.subscription, (JointState, topic, sensor_qos, self._on_joint_state)], "pid")
        else:
            self.create_subscription(JointState, topic, self._on_joint_state, sensor_qos)
            self.setpoints = SetpointSource(self, p)
        self._worker = Worker(self, self._run, "pid") if p["trigger"] == "timer" else None

    @staticmethod
    def _gains(p):
        g = {k: p[k] for k in GAINS}
        g["tf"] = g.pop("derivative_filter_tc")
        return g

    def _apply(self, new):
        with self._lock:
            self.pid.set_gains(**self._gains(new))

    # -- inputs ------------------------------------------------------------------------------
    def _on_joint_state(self, msg):
        y = joint_position(self, msg, self.params["feedback_joint"])
        if y is None:
            self.bad_measurements += 1
            return
        stamp = from_stamp(msg.header.stamp)
        with self._lock:
            self._latest = (stamp, y, msg.header.stamp)
            if self.setpoints.first_measurement(stamp, y):
                self.get_logger().info(f"first measurement {y:.6g} rad: controlling")
        if self.params["trigger"] == "measurement":
            self._update()

    def setpoint(self, stamp):
        """Set-point [rad] at measurement time ``stamp``: external, or the built-in profile."""
        return self.setpoints.at(stamp)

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
        if self._direct is not None:
            self._direct.destroy()
        return super().destroy_node()


def main(args=None):
    """Console script ``pid_controller_node``."""
    return run_node(PidControllerNode, "pid_controller_node", args)


if __name__ == "__main__":
    import sys

    sys.exit(main())
