"""A test-side rclpy node in its own context and ROS_DOMAIN_ID, spun in a background thread."""

import os
import threading
import time

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile


def stamp_s(msg):
    """A message's header stamp [s]."""
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def diagnostic_status(msgs, name):
    """The newest status called ``name`` in DiagnosticArray messages, and its values as a dict."""
    for m in reversed(msgs):
        for st in m.status:
            if st.name == name:
                return st, {kv.key: kv.value for kv in st.values}
    return None, {}


def bag_bytes(bag):
    """Bytes of the .mcap files of a bag directory so far (0 before it exists)."""
    files = [os.path.join(bag, f) for f in os.listdir(bag)] if os.path.isdir(bag) else []
    return sum(os.path.getsize(f) for f in files if f.endswith(".mcap"))


def start_recorded_plant(group, bag, plant_params=None):
    """Recorder first (subscribed before the plant publishes), then the plant; both running."""
    from flexmech_ros.launch import wait_for

    rec = group.start("recorder_node", {"output": bag})
    assert wait_for(lambda: "subscribed to" in rec.output(), 60), rec.output()
    plant = group.start("plant_node", plant_params or {})
    assert wait_for(lambda: bag_bytes(bag) > 20_000, 60), f"no data recorded: {plant.output()[-2000:]}"
    return rec, plant


class RosProbe:
    """Subscribe, publish and call services from a test, isolated in one domain."""

    def __init__(self, domain_id, name="test_probe"):
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.messages = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def subscribe(self, msg_type, topic, depth=1000):
        self.messages[topic] = []
        self.node.create_subscription(msg_type, topic, self.messages[topic].append, QoSProfile(depth=depth))
        return self.messages[topic]

    def publisher(self, msg_type, topic):
        return self.node.create_publisher(msg_type, topic, QoSProfile(depth=100))

    def wait_for(self, predicate, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return True
            time.sleep(0.02)
        return predicate()

    def call(self, srv_type, name, request, timeout=10.0):
        client = self.node.create_client(srv_type, name)
        if not client.wait_for_service(timeout_sec=timeout):
            raise TimeoutError(f"service {name} not available")
        future = client.call_async(request)
        if not self.wait_for(future.done, timeout):
            raise TimeoutError(f"service {name} did not answer")
        return future.result()

    def set_parameters(self, node_name, **values):
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        return self.call(SetParameters, f"/{node_name}/set_parameters", req).results

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
