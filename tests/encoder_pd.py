"""A plain rclpy PD on the crank's encoder (``sensors/encoders``), one command per reading: a
controller written as a user would, outside the package, for the lockstep tests. ``--nan``:
every torque NaN (a broken controller); ``--stop-at T``: no command from the reading stamped
``T`` [s] on (a controller that hangs)."""

import sys

import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

KP, KD = 0.5, 0.01
NAN = "--nan" in sys.argv
STOP_AT = float(sys.argv[sys.argv.index("--stop-at") + 1]) if "--stop-at" in sys.argv else float("inf")


class EncoderPd(Node):
    def __init__(self):
        super().__init__("encoder_pd")
        self.setpoint = 0.0
        self.pub = self.create_publisher(Float64MultiArray, "effort_controller/commands", 10)
        self.create_subscription(JointState, "sensors/encoders", self.on_reading, 10)
        self.create_subscription(Float64, "crank_setpoint", self.on_setpoint, 10)

    def on_setpoint(self, msg):
        self.setpoint = msg.data

    def on_reading(self, msg):
        if msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec >= STOP_AT:
            return
        i = msg.name.index("crank_joint")
        u = KP * (self.setpoint - msg.position[i]) - KD * msg.velocity[i]
        self.pub.publish(Float64MultiArray(data=[float("nan") if NAN else max(-2.0, min(2.0, u))]))


def main():
    rclpy.init(args=sys.argv)
    node = EncoderPd()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
