"""``recorder_node``: records topics into an MCAP bag (rosbag2 layout) without rosbag2.

Subscribes raw (CDR bytes, no deserialization) to each topic of ``topics`` as
soon as it appears in the graph, and appends every message to a
:class:`flexmech_ros.bags.BagWriter`. Complete chunks are flushed to the OS
every ``flush_period``, so a SIGKILL loses at most the open chunk
(``flexmech bag-recover`` rewrites such a file); SIGINT/SIGTERM close the
file cleanly. At exit it logs and prints the message count per topic.
"""

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
import importlib

from ..bags import BagWriter
from ..core.errors import ConfigurationError
from .common import declare_parameters, run_node

#: Types of the project's topics: subscribed at start-up, before discovery sees them.
KNOWN_TYPES = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/elastic_displacements": "sensor_msgs/msg/JointState",
    "/effort_controller/commands": "std_msgs/msg/Float64MultiArray",
    "/pid_controller_node/controller_state": "sensor_msgs/msg/JointState",
    "/crank_setpoint": "std_msgs/msg/Float64",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/mechanism_markers": "visualization_msgs/msg/MarkerArray",
}
DEFAULT_TOPICS = ["/joint_states", "/elastic_displacements", "/effort_controller/commands",
                  "/pid_controller_node/controller_state", "/crank_setpoint", "/diagnostics"]

PARAMETERS = {
    "output": ("run.mcap", "bag file (.mcap); splits get _1, _2, ... suffixes", True),
    "topics": (DEFAULT_TOPICS, "topics to record", True),
    "split_size_mb": (0.0, "start a new file past this size [MB] (0: never)", True),
    "chunk_size_kb": (64, "zstd chunk size [kB]; smaller loses less on SIGKILL", True),
    "flush_period": (0.2, "how often complete chunks are flushed to the OS [s]", True),
    "qos_depth": (1000, "subscription history depth", True),
    "qos_reliability": ("reliable", "'reliable' or 'best_effort'", True),
}


def get_message(type_name):
    """Message class of ``pkg/msg/Type`` (what rosidl_runtime_py does; not on PyPI)."""
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


class RecorderNode(Node):
    """Raw subscriptions -> MCAP."""

    def __init__(self, **kwargs):
        super().__init__("recorder_node", **kwargs)
        p = declare_parameters(self, PARAMETERS)
        if not str(p["output"]).endswith(".mcap"):
            raise ConfigurationError(f"output must end in .mcap, got {p['output']!r}")
        if p["qos_reliability"] not in ("reliable", "best_effort"):
            raise ConfigurationError(f"qos_reliability must be 'reliable' or 'best_effort', got {p['qos_reliability']!r}")
        if p["split_size_mb"] < 0 or p["chunk_size_kb"] < 1 or p["flush_period"] <= 0 or p["qos_depth"] < 1:
            raise ConfigurationError("split_size_mb >= 0, chunk_size_kb >= 1, flush_period > 0 and qos_depth >= 1 "
                                     f"are required, got {p}")
        self.params = p
        self.qos = QoSProfile(depth=p["qos_depth"], reliability=(
            ReliabilityPolicy.RELIABLE if p["qos_reliability"] == "reliable" else ReliabilityPolicy.BEST_EFFORT))
        self.writer = BagWriter(p["output"], split_size=int(p["split_size_mb"] * 1e6),
                                chunk_size=int(p["chunk_size_kb"] * 1024))
        self.wanted = list(p["topics"])
        self.subs = {}
        self.create_timer(0.2, self._discover)
        self.create_timer(p["flush_period"], self.writer.flush)
        self._discover()
        self.get_logger().info(f"recording {self.wanted} to {p['output']}")

    def _discover(self):
        known = [(t, KNOWN_TYPES[t]) for t in self.wanted if t in KNOWN_TYPES]
        for topic, type_name in known + [(t, types[0]) for t, types in self.get_topic_names_and_types() if types]:
            if topic in self.wanted and topic not in self.subs:
                self._subscribe(topic, type_name)

    def _subscribe(self, topic, type_name):
        try:
            self.writer.add_topic(topic, type_name)
            msg_class = get_message(type_name)
        except (OSError, ImportError, AttributeError, ValueError) as exc:
            self.get_logger().error(f"cannot record {topic} ({type_name}): {exc}")
            self.subs[topic] = None
            return
        self.subs[topic] = self.create_subscription(
            msg_class, topic, lambda data, topic=topic: self._on_message(topic, data), self.qos, raw=True)

    def _on_message(self, topic, data):
        self.writer.write(topic, data, self.get_clock().now().nanoseconds)

    def destroy_node(self):
        self.writer.close()
        counts = ", ".join(f"{k}: {v}" for k, v in self.writer.counts.items()) or "nothing"
        msg = f"recorded to {', '.join(self.writer.files)}: {counts}"
        self.get_logger().info(msg)
        print(f"recorder_node: {msg}", flush=True)
        return super().destroy_node()


def main(args=None):
    """Console script ``recorder_node``."""
    return run_node(RecorderNode, "recorder_node", args)


if __name__ == "__main__":
    import sys

    sys.exit(main())
