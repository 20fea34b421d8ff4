"""``recorder_node``: records topics into a rosbag2 directory (MCAP storage) without rosbag2.

Subscribes raw (CDR bytes, no deserialization) to each topic of ``topics`` (names are
resolved in the recorder's namespace; give absolute names to record other namespaces),
the project's own topics at once (their types are known), others as soon as they appear
in the graph, with a QoS every publisher matches, and takes them in a thread of its own, every
waiting message at each wake-up (:class:`~flexmech_ros.nodes.common.DirectSubscriptions`; the
executor serves the timers). Each message goes to a
:class:`flexmech_ros.bags.BagWriter`: ``<output>/metadata.yaml`` and
``<output>/<output>_0.mcap`` (split files numbered), the channel's offered QoS profiles
and type hash, ``publish_time`` from the message's own stamp where it has one.

Nothing is lost silently: gaps in the publishers' sequence numbers (from the message
info) are counted per topic, logged, published on ``/diagnostics`` and printed in the
summary at exit. ``/diagnostics`` also gives, per topic, the publishers the recorder has matched
(at once when they change: a test bench starts its plant once the controller's are). Its UDP sockets get large receive buffers (:func:`enlarge_receive_buffers`). A full disk ends the recorder with one error line and exit code 1, the
bag closed and readable up to its last complete chunk, with its metadata.
"""

import importlib
import os
import struct
import threading

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock as RosClock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from .. import topics
from ..bags import BagError, BagFullError, BagWriter, message_definition
from ..core.errors import ConfigurationError, FlexmechError
from ..parameters import Param
from .common import DirectSubscriptions, Parameters, run_node

#: Types of the project's topics (relative names, in any namespace): subscribed at start-up,
#: before discovery.
KNOWN_TYPES = dict(topics.TYPES)
DEFAULT_TOPICS = [topics.JOINT_STATES, topics.GT_JOINTS, topics.GT_ERLS, topics.GT_ELASTIC, topics.ENCODERS,
                  topics.STRAIN, topics.COMMANDS, "pid_controller_node/controller_state", topics.SETPOINT,
                  topics.SETPOINTS, topics.ACCEL_PREFIX + "*", "robot_description", topics.DIAGNOSTICS]
LATCHED = {"robot_description"}


def known_type(topic):
    """The type of one of the project's topics under any namespace (None: not one of them)."""
    name = topic.lstrip("/")
    return next((t for rel, t in KNOWN_TYPES.items() if name == rel.lstrip("/") or (
        not rel.startswith("/") and name.endswith("/" + rel))), None)

PARAMETERS = {
    "output": Param("run", "bag directory (must not exist, or be empty)"),
    "topics": Param(DEFAULT_TOPICS, "topics to record (relative names resolve in the recorder's namespace; "
                                    "'<prefix>/*': every topic under it)"),
    "split_size_mb": Param(0.0, "start a new file of the bag past this size [MB] (0: never)", lo=0.0, hi=1e6),
    "chunk_size_kb": Param(64, "zstd chunk size [kB]; smaller loses less on SIGKILL", lo=1, hi=65536),
    "flush_period": Param(0.2, "how often complete chunks are flushed to the OS [s]", lo=0.0, hi=60.0,
                          lo_open=True),
    "qos_depth": Param(5000, "subscription history depth (a backlog after a stall must fit: 10 s at 500 Hz)",
                       lo=1, hi=100000),
}


#: Receive buffer asked for the recorder's UDP sockets [bytes] (the kernel caps it at
#: ``net.core.rmem_max``; Linux's default, 208 kB, holds ~85 datagrams: 10 ms of a lockstep run).
RECEIVE_BUFFER = 8 * 1024 * 1024


def enlarge_receive_buffers(size=RECEIVE_BUFFER):
    """Give this process's UDP sockets (the middleware's, opened when the node was created) a
    receive buffer of ``size`` bytes where the kernel allows; returns how many were changed.

    A recorder takes every message of every topic: while the machine does not schedule it
    for a few ms, the datagrams wait in its sockets, and those that do not fit are dropped
    (``/proc/net/udp`` drops). Fast DDS repairs a reliable topic late, or never (measured:
    lockstep runs whose ``ground_truth/erls`` or commands stopped being recorded mid-run after
    768-1659 drops on the recorder's port)."""
    import socket

    changed = 0
    for fd in os.listdir("/proc/self/fd") if os.path.isdir("/proc/self/fd") else []:
        try:
            if not os.readlink(f"/proc/self/fd/{fd}").startswith("socket:"):
                continue
            sock = socket.socket(fileno=int(fd))
        except (OSError, ValueError):
            continue
        try:
            if sock.type == socket.SOCK_DGRAM and sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) < size:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
                changed += 1
        except OSError:
            pass
        finally:
            sock.detach()              # the middleware's socket: left open
    return changed


class RecorderFull(FlexmechError):
    """The disk filled: the bag is closed, the recorder ends (exit code 1)."""

    exit_code = 1


def get_message(type_name):
    """Message class of ``pkg/msg/Type`` (what rosidl_runtime_py does; not on PyPI)."""
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def _starts_with_stamp(type_name):
    """Whether a message of this type starts with a stamp (std_msgs/Header or builtin Time)."""
    for line in message_definition(type_name).splitlines():
        line = line.split("#", 1)[0].strip()
        if line and "=" not in line:             # the first field (constants are not fields)
            return line.split()[0] in ("std_msgs/Header", "Header", "builtin_interfaces/Time")
    return False


def _cdr_stamp_ns(data):
    """The leading ``sec, nanosec`` of a CDR message [ns]."""
    fmt = "<iI" if data[1] == 1 else ">iI"
    sec, nsec = struct.unpack_from(fmt, data, 4)
    return sec * 1_000_000_000 + nsec


def _duration(d):
    return {"sec": int(d.nanoseconds // 1_000_000_000), "nsec": int(d.nanoseconds % 1_000_000_000)}


def qos_dict(q):
    """An ``rclpy`` QoS profile in rosbag2's ``offered_qos_profiles`` fields."""
    return {"history": int(q.history), "depth": int(q.depth), "reliability": int(q.reliability),
            "durability": int(q.durability), "deadline": _duration(q.deadline),
            "lifespan": _duration(q.lifespan), "liveliness": int(q.liveliness),
            "liveliness_lease_duration": _duration(q.liveliness_lease_duration),
            "avoid_ros_namespace_conventions": bool(q.avoid_ros_namespace_conventions)}


class Gaps:
    """Messages missing from a topic, from the publishers' sequence numbers.

    Sequence numbers count per publisher and the message info does not say which
    publisher sent a message: each message continues the stream whose last number is
    the nearest below it. That is exact with one publisher per topic (the plant's topics);
    a topic that has had several (``/diagnostics``) is not judged (:attr:`shared`): a
    publisher heard first at number 7 (its first messages went before the match) would
    continue another's stream and count false gaps.
    """

    def __init__(self):
        self.last = []
        self.missing = 0
        self.unavailable = False
        self.shared = False

    def see(self, seq):
        """Record sequence number ``seq``; returns how many messages it shows missing."""
        if self.shared:
            return 0
        if not seq:
            self.unavailable = True          # the middleware gives no sequence numbers
            return 0
        below = [k for k, s in enumerate(self.last) if s < seq]
        if not below:
            self.last.append(seq)
            return 0
        k = max(below, key=lambda k: self.last[k])
        gap = seq - self.last[k] - 1
        self.last[k] = seq
        self.missing += gap
        return gap


class RecorderNode(Node):
    """Raw subscriptions -> rosbag2 directory."""

    def __init__(self, **kwargs):
        super().__init__("recorder_node", **kwargs)
        p = Parameters(self, PARAMETERS)
        self.params = p
        out = str(p["output"])
        if not out or out.endswith(".mcap"):
            raise ConfigurationError(f"parameter output = {out!r} rejected: it must name a bag directory "
                                     f"(e.g. 'run'), not a file")
        try:
            self.writer = BagWriter(out, split_size=int(p["split_size_mb"] * 1e6),
                                    chunk_size=int(p["chunk_size_kb"] * 1024))
        except BagError as exc:
            raise ConfigurationError(f"parameter output = {out!r} rejected: {exc}") from None
        prefixes = [t[:-2] for t in p["topics"] if t.endswith("/*")]
        #: ``<ns>/sensors/accel/`` for ``sensors/accel/*``: every topic under it, as it appears
        self.prefixes = [self.resolve_topic_name(t) + "/" for t in prefixes]
        self.wanted = {self.resolve_topic_name(t): t for t in p["topics"] if not t.endswith("/*")}
        #: topic -> (entry of :attr:`direct`, QoS), or None (not recordable)
        self.subs = {}
        #: The subscriptions, taken by a thread of their own (every waiting message at each
        #: wake-up: the executor's path cost 70 % of the recorder's CPU at 2500 messages/s)
        self.direct = DirectSubscriptions(self, name="recorder")
        self._lock = threading.RLock()      # the writer and its counts: the taking thread, the timers
        self._fatal = None
        self.newest_source_ns = 0
        self.types = {}
        self.gaps = {}
        self._stamped = {}
        self.full = None
        #: topic -> publishers its subscription has matched (sent on ``/diagnostics`` as they change)
        self.matched = {}
        self.create_timer(0.2, self._discover)
        steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(p["flush_period"], self._flush, clock=steady)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._discover()
        enlarge_receive_buffers()
        self.get_logger().info(f"recording to {out}: subscribed to {sorted(self.subs)}")

    def _discover(self):
        known = [(full, known_type(full)) for full in self.wanted if known_type(full)]
        graph = [(t, types[0]) for t, types in self.get_topic_names_and_types() if types]
        for topic, type_name in known + graph:
            if topic not in self.wanted and any(topic.startswith(pre) for pre in self.prefixes):
                self.wanted[topic] = topic
            if topic in self.wanted and topic not in self.subs:
                self._subscribe(topic, type_name)
        for topic, sub in list(self.subs.items()):
            if sub is None:
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            if len(pubs) > 1 and not self.gaps[topic].shared:
                self.gaps[topic].shared = True
                self.gaps[topic].missing = 0          # what it counted was not judged exactly
            # A reliable subscription matches no best-effort publisher: subscribe again best effort.
            if sub[1].reliability == ReliabilityPolicy.RELIABLE and any(
                    i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in pubs):
                self.get_logger().info(f"{topic}: a best-effort publisher appeared; recording it best effort")
                self._unsubscribe(topic)
                self._subscribe(topic, self.types[topic])
        matched = {t: self._matched(t) for t, sub in self.subs.items() if sub is not None}
        if matched != self.matched:
            self.matched = matched
            self._publish_diagnostics()           # at once: a test bench waits for it to start a run

    def _matched(self, topic):
        handle = self.subs[topic][0][0]
        with handle:
            return handle.get_publisher_count()

    def _subscribe(self, topic, type_name):
        try:
            msg_class = get_message(type_name)
            self._stamped[topic] = _starts_with_stamp(type_name)
        except (OSError, ImportError, AttributeError, ValueError) as exc:
            self.get_logger().error(f"cannot record {topic} ({type_name}): {exc}")
            self.subs[topic] = None
            return
        pubs = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
        latched = self.wanted[topic].rsplit("/", 1)[-1] in LATCHED or (
            pubs and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in pubs))
        best_effort = any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in pubs)
        qos = QoSProfile(depth=self.params["qos_depth"],
                         reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        self.types[topic] = type_name
        self.gaps.setdefault(topic, Gaps())
        entry = self.direct.add(msg_class, topic, qos,
                                lambda data, info, topic=topic: self._on_message(topic, data, info), raw=True)
        self.subs[topic] = (entry, qos)

    def _unsubscribe(self, topic):
        sub, self.subs[topic] = self.subs[topic], None
        if sub is not None:
            self.direct.remove(sub[0])

    def _on_message(self, topic, data, info):
        with self._lock:
            self._record(topic, data, info)

    def _record(self, topic, data, info):
        if self.full is not None:
            return
        now = self.get_clock().now().nanoseconds          # follows use_sim_time, as rosbag2 does
        if topic not in self.writer.counts:
            # Registered at the first message, when the graph knows the publishers' QoS.
            try:
                self.writer.add_topic(topic, self.types[topic], offered_qos=[
                    qos_dict(i.qos_profile) for i in self.get_publishers_info_by_topic(topic)])
            except BagFullError as exc:
                self._stop_full(exc)
            except BagError as exc:
                self.get_logger().error(f"cannot record {topic}: {exc}")
                self._unsubscribe(topic)
                return
        self.newest_source_ns = max(self.newest_source_ns, info.get("source_timestamp") or 0)
        gap = self.gaps[topic].see(info.get("publication_sequence_number"))
        if gap:
            self.get_logger().warning(f"{topic}: {gap} message(s) lost before sequence number "
                                      f"{info['publication_sequence_number']} ({self.gaps[topic].missing} in all)")
        # publish time: the message's own stamp where it has one (simulated time with /clock)
        publish = _cdr_stamp_ns(data) if self._stamped[topic] and len(data) >= 12 else info.get("source_timestamp")
        try:
            self.writer.write(topic, data, now, publish)
        except BagFullError as exc:
            self._stop_full(exc)

    def _flush(self):
        with self._lock:
            if self.full is None:
                try:
                    self.writer.flush()
                except BagFullError as exc:
                    self._stop_full(exc)
        if self._fatal is not None:          # raised here, in the executor: the process ends
            raise self._fatal

    def _stop_full(self, exc):
        """Stop recording (the writer's lock held); the next :meth:`_flush` ends the process."""
        self.full = str(exc)
        self.get_logger().error(f"recording stopped: {exc}")
        self._fatal = RecorderFull(f"recording stopped, the disk is full: {exc}; {self.summary()}")

    def summary(self):
        with self._lock:
            counts = ", ".join(f"{k}: {v}" for k, v in self.writer.counts.items()) or "nothing"
            lost = {k: g.missing for k, g in self.gaps.items() if g.missing}
            blind = sorted(k for k, g in self.gaps.items() if g.unavailable or g.shared)
        text = f"recorded to {self.writer.path}: {counts}"
        text += f"; LOST (sequence gaps): {lost}" if lost else "; no gaps"
        return text + (f" (gap detection unavailable on {', '.join(blind)}: no sequence numbers, or "
                       "several publishers)" if blind else "")

    def _publish_diagnostics(self):
        st = DiagnosticStatus()
        st.name = f"{self.get_fully_qualified_name()}: recorder"
        st.hardware_id = os.path.abspath(self.writer.path)
        lost = sum(g.missing for g in self.gaps.values())
        if self.full:
            st.level, st.message = DiagnosticStatus.ERROR, f"recording stopped: {self.full}"
        elif lost:
            st.level, st.message = DiagnosticStatus.WARN, f"{lost} message(s) lost (sequence gaps)"
        else:
            st.level, st.message = DiagnosticStatus.OK, "recording"
        with self._lock:
            st.values = [KeyValue(key=f"count {k}", value=str(v)) for k, v in self.writer.counts.items()] + [
                KeyValue(key=f"lost {k}", value=str(g.missing)) for k, g in self.gaps.items()] + [
                KeyValue(key=f"publishers {k}", value=str(n)) for k, n in self.matched.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)

    def activity(self):
        """Messages taken so far (the drain at exit watches it)."""
        with self._lock:
            return sum(self.writer.counts.values())

    def drained(self, since_ns):
        """Whether a message published after ``since_ns`` (wall clock) was taken: what waited in
        the queues then is recorded (publishers still running: the drain ends there)."""
        return self.newest_source_ns > since_ns

    def destroy_node(self):
        self.direct.destroy()
        try:
            self.writer.close()
        except BagFullError as exc:
            self.full = str(exc)
        msg = self.summary()
        self.get_logger().info(msg)
        print(f"recorder_node: {msg}", flush=True)
        return super().destroy_node()


def main(args=None):
    """Console script ``recorder_node``."""
    return run_node(RecorderNode, "recorder_node", args, drain=True)


if __name__ == "__main__":
    import sys

    sys.exit(main())
