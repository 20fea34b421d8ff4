"""``pid_controller_node``: a PID on each motor over topics, as on real hardware.

Subscribes the measured joints (``feedback_joint``: one per motor, in the
command's order, the YAML's inputs): ``ground_truth/erls`` for ERLS coordinates
(``crank_erls``, the paper's y = q: the default) or ``joint_states`` for
physical joints (``crank_joint``, the shaft encoder), and the set-points:
``crank_setpoint`` (``std_msgs/Float64`` [rad]) for one motor, ``setpoints``
(``std_msgs/Float64MultiArray``, one per motor) for several; publishes
``effort_controller/commands`` (``std_msgs/Float64MultiArray``, one torque per
motor) and ``~/controller_state`` (``sensor_msgs/JointState`` stamped with the
measurement the command was computed from: position = set-point, velocity =
error, effort = command, per motor). Every gain is one number for every motor
or a list with one per motor. The law is :class:`flexmech_ros.core.pid.Pid`.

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

from .. import topics
from ..core.errors import ConfigurationError
from ..core.pid import DEFAULT_GAINS, MotorPids
from ..core.plant import DeadlineClock
from ..parameters import Param
from .common import DirectSubscriptions, Parameters, SetpointSource, Worker, from_stamp, joint_positions, run_node

PARAMETERS = {
    "kp": Param(DEFAULT_GAINS["kp"], "proportional gain [N m/rad] (the paper: 10)", read_only=False,
                lo=0.0, hi=1e6, per_motor=True),
    "ki": Param(0.0, "integral gain [N m/(rad s)]", read_only=False, lo=0.0, hi=1e6, per_motor=True),
    "kd": Param(DEFAULT_GAINS["kd"], "derivative gain (on the measurement) [N m s/rad] (the paper: 0.1)", read_only=False,
                lo=0.0, hi=1e6, per_motor=True),
    "tau_ff": Param(0.0, "feed-forward torque, e.g. the static holding torque [N m]", read_only=False,
                    lo=-1e6, hi=1e6, per_motor=True),
    "u_min": Param(-2.0, "lower output limit [N m]", read_only=False, lo=-1e6, hi=1e6, per_motor=True),
    "u_max": Param(2.0, "upper output limit [N m]", read_only=False, lo=-1e6, hi=1e6, per_motor=True),
    "derivative_filter_tc": Param(0.0, "first-order filter time constant of the derivative [s]",
                                  read_only=False, lo=0.0, hi=10.0, per_motor=True),
    "rate": Param(1000.0, "update rate with trigger 'timer' [Hz]", lo=0.0, hi=10000.0, lo_open=True),
    "trigger": Param("measurement", "'measurement' (every measurement, at the plant's rate) or 'timer' "
                                    "(own rate)", choices=("measurement", "timer")),
    "feedback_joint": Param("crank_erls", "measured joint of each motor, in the command's order: an ERLS "
                                          "coordinate '<link>_erls' from ground_truth/erls (crank_erls: the paper's "
                                          "y = q), or a joint of joint_states (crank_joint: the shaft encoder, "
                                          "y = q + theta_1); not both kinds", per_motor=True),
    "setpoint": Param(float("nan"), "set-point [rad] (a restarted controller goes back to it); NaN: hold "
                                    "the first measurement", allow_nan=True, per_motor=True),
    "step_size": Param(0.0, "built-in profile: set-point step [rad] (0: none)", lo=-1e3, hi=1e3, per_motor=True),
    "step_time": Param(1.0, "built-in profile: step time after the first measurement [s]", lo=0.0, hi=1e6),
    "qos_depth": Param(3000, "history depth of the command publisher (a recorder stalled 6 s at 500 Hz "
                             "loses nothing, as of the plant's topics)", lo=1, hi=100000),
    "publish_state": Param(False, "publish ~/controller_state (the loop-latency benchmark needs it)"),
}

#: The node's gain parameters and :class:`~flexmech_ros.core.pid.Pid`'s name for each.
GAINS = {"kp": "kp", "ki": "ki", "kd": "kd", "tau_ff": "tau_ff", "u_min": "u_min", "u_max": "u_max",
         "derivative_filter_tc": "tf"}


def feedback_joints(p):
    """``(joints, topic)`` of the ``feedback_joint`` parameter's value ``p``."""
    joints = [p] if isinstance(p, str) else list(p)
    erls = [j.endswith("_erls") for j in joints]
    if any(erls) and not all(erls):
        raise ConfigurationError(f"feedback_joint {joints}: all ERLS coordinates (ground_truth/erls) or all "
                                 "joints of joint_states, not both")
    return joints, topics.GT_ERLS if erls[0] else topics.JOINT_STATES


class PidControllerNode(Node):
    """Thin ROS wrapper of :class:`flexmech_ros.core.pid.MotorPids`: a PID on each motor."""

    def __init__(self, **kwargs):
        super().__init__("pid_controller_node", **kwargs)
        self._lock = threading.Lock()
        self.params = Parameters(self, PARAMETERS, apply=self._apply)
        p = self.params
        self.joints, topic = feedback_joints(p["feedback_joint"])
        self.pid = MotorPids(len(self.joints), **self._gains(p.values))
        qos = QoSProfile(depth=p["qos_depth"])
        self.pub_cmd = self.create_publisher(Float64MultiArray, topics.COMMANDS, qos)
        self.pub_state = self.create_publisher(JointState, "~/controller_state", qos)
        # Sensor QoS: only the newest measurement matters; a backlog after a stall is not answered.
        sensor_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        self._latest = None            # (stamp [s], measurements [rad], header stamp)
        self._used_stamp = None
        self.command = [0.0] * len(self.joints)
        self.bad_measurements = 0
        self._direct = None
        n = len(self.joints)
        if p["trigger"] == "measurement":
            # the answer to each measurement on a thread of its own, outside the executor
            # (DirectSubscriptions): the set-point first, then the measurement
            self.setpoints = SetpointSource(self, p, n, subscribe=False)
            self._direct = DirectSubscriptions(self, [
                self.setpoints.subscription, (JointState, topic, sensor_qos, self._on_joint_state)], "pid")
        else:
            self.create_subscription(JointState, topic, self._on_joint_state, sensor_qos)
            self.setpoints = SetpointSource(self, p, n)
        self._worker = Worker(self, self._run, "pid") if p["trigger"] == "timer" else None

    def _gains(self, p):
        """The gains of parameter values ``p``, checked: one or one per motor each."""
        n = len(self.joints)
        for name in list(GAINS) + ["setpoint", "step_size"]:
            if isinstance(p[name], list) and len(p[name]) not in (1, n):
                raise ConfigurationError(f"parameter {name} has {len(p[name])} values for {n} motor(s) "
                                         f"(feedback_joint: {', '.join(self.joints)}): give one or {n}")
        return {pid_name: p[name] for name, pid_name in GAINS.items()}

    def _apply(self, new):
        with self._lock:
            self.pid.set_gains(**self._gains(new))

    # -- inputs ------------------------------------------------------------------------------
    def _on_joint_state(self, msg):
        ys = joint_positions(self, msg, self.joints)
        if ys is None:
            self.bad_measurements += 1
            return
        stamp = from_stamp(msg.header.stamp)
        with self._lock:
            self._latest = (stamp, ys, msg.header.stamp)
            if self.setpoints.first_measurement(stamp, ys):
                self.get_logger().info(f"first measurement {', '.join(f'{y:.6g}' for y in ys)} rad: controlling")
        if self.params["trigger"] == "measurement":
            self._update()

    def setpoint(self, stamp):
        """Set-points [rad] at measurement time ``stamp``, one per motor: external, or the built-in profile."""
        return self.setpoints.at(stamp)

    def _update(self):
        with self._lock:
            latest = self._latest
            if latest is None:
                return
            if latest[0] == self._used_stamp:
                if self.params["trigger"] == "timer":      # fixed rate: hold and repeat the command
                    self.pub_cmd.publish(Float64MultiArray(data=self.command))
                return
            stamp, ys, header_stamp = latest
            dt = stamp - self._used_stamp if self._used_stamp is not None else 1.0 / self.params["rate"]
            self._used_stamp = stamp
            if dt <= 0:
                return
            sp = self.setpoint(stamp)
            self.command = self.pid.update(sp, ys, dt)
        self.pub_cmd.publish(Float64MultiArray(data=self.command))
        if not self.params["publish_state"]:
            return
        st = JointState()
        st.header.stamp = header_stamp
        st.name = list(self.joints)
        st.position, st.velocity, st.effort = sp, [r - y for r, y in zip(sp, ys)], self.command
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
