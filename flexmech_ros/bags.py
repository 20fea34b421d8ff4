"""MCAP bags in rosbag2's layout, without rosbag2 (no rclpy needed here).

:class:`BagWriter` writes CDR messages with ``ros2msg`` schemas (profile
``ros2``, zstd chunks), readable by ``ros2 bag``, Foxglove and ``rosbags``; it
can split files by size. :func:`recover` rewrites a file cut short by SIGKILL
(no footer) from its complete chunks. :func:`read_topics` reads a bag back
with ``rosbags``.
"""

import os
import re
import sys

from mcap.writer import CompressionType, Writer

PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
              "uint32", "int64", "uint64", "string", "wstring", "duration", "time"}


def _msg_file(pkg, name):
    roots = [sys.prefix] + [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for root in roots:
        path = os.path.join(root, "share", pkg, "msg", f"{name}.msg")
        if os.path.isfile(path):
            return path
    raise FileNotFoundError(f"message definition {pkg}/msg/{name}.msg not found under {roots}")


def message_definition(type_name):
    """rosbag2's ``ros2msg`` schema text of ``pkg/msg/Type``: the definition and its dependencies."""
    pkg, _, name = type_name.split("/")
    seen, order = set(), []

    def visit(pkg, name):
        with open(_msg_file(pkg, name), encoding="utf-8") as fh:
            text = fh.read()
        for line in text.splitlines():
            line = line.split("#", 1)[0].strip()
            if not line or "=" in line.split()[0]:
                continue
            ftype = re.sub(r"\[.*\]", "", line.split()[0])
            ftype = re.sub(r"<=\d+$", "", ftype)
            if ftype in PRIMITIVES or ftype.startswith("string<="):
                continue
            parts = ftype.split("/")
            dep = ("std_msgs", "Header") if ftype == "Header" else (
                (parts[0], parts[-1]) if len(parts) > 1 else (pkg, ftype))
            if dep not in seen:
                seen.add(dep)
                order.append(dep)
                visit(*dep)
        return text

    main = visit(pkg, name)
    parts = [main]
    for dpkg, dname in order:
        with open(_msg_file(dpkg, dname), encoding="utf-8") as fh:
            parts.append("=" * 80 + f"\nMSG: {dpkg}/{dname}\n" + fh.read())
    return "\n".join(parts)


class BagWriter:
    """Append-only MCAP writer for raw CDR messages, splitting by size.

    Parameters
    ----------
    path : str
        First file, ending in ``.mcap``; splits are ``<stem>_1.mcap``, ``<stem>_2.mcap``...
    split_size : int
        Start a new file past this many bytes (0: never).
    chunk_size : int
        Bytes per zstd chunk: smaller chunks lose less on SIGKILL.
    """

    def __init__(self, path, split_size=0, chunk_size=64 * 1024):
        if not str(path).endswith(".mcap"):
            raise ValueError(f"bag path must end in .mcap, got {path!r}")
        if split_size < 0:
            raise ValueError(f"split size must be >= 0 bytes, got {split_size}")
        self.path = str(path)
        self.split_size = int(split_size)
        self.chunk_size = int(chunk_size)
        self.files = []
        self.counts = {}
        self._channels = {}          # topic -> (type, definition)
        self._ids = {}
        self._seq = {}
        self._open(self.path)

    def _open(self, path):
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        self._fh = open(path, "wb")
        self._writer = Writer(self._fh, chunk_size=self.chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="flexmech_ros")
        self.files.append(path)
        self._ids = {}
        for topic, (type_name, definition) in self._channels.items():
            self._register(topic, type_name, definition)

    def _register(self, topic, type_name, definition):
        sid = self._writer.register_schema(name=type_name, encoding="ros2msg", data=definition.encode())
        self._ids[topic] = self._writer.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)

    def add_topic(self, topic, type_name):
        """Declare a topic of ``pkg/msg/Type`` before writing to it."""
        if topic not in self._channels:
            definition = message_definition(type_name)
            self._channels[topic] = (type_name, definition)
            self.counts[topic] = 0
            self._seq[topic] = 0
            self._register(topic, type_name, definition)

    def write(self, topic, data, log_time_ns, publish_time_ns=None):
        """Append one serialized (CDR) message."""
        self._writer.add_message(channel_id=self._ids[topic], log_time=int(log_time_ns), data=bytes(data),
                                 publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                                 sequence=self._seq[topic])
        self._seq[topic] += 1
        self.counts[topic] += 1
        if self.split_size and self._fh.tell() > self.split_size:
            self._finish()
            stem = self.path[:-len(".mcap")]
            self._open(f"{stem}_{len(self.files)}.mcap")

    def flush(self):
        """Push complete chunks to the OS, so that they survive a SIGKILL."""
        self._fh.flush()

    def _finish(self):
        self._writer.add_metadata("flexmech_ros.counts", {k: str(v) for k, v in self.counts.items()})
        self._writer.finish()
        self._fh.close()

    def close(self):
        """Write the summary and footer; the file is complete after this."""
        if not self._fh.closed:
            self._finish()


def recover(src, dst):
    """Rewrite a truncated MCAP (no footer, e.g. after SIGKILL) from its complete records.

    Returns
    -------
    int
        Messages recovered.
    """
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    n = 0
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        w = Writer(fout, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="flexmech_ros recover")
        schemas, channels = {}, {}
        try:
            for rec in StreamReader(fin, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel):
                    channels[rec.id] = w.register_channel(rec.topic, rec.message_encoding,
                                                          schemas.get(rec.schema_id, 0), rec.metadata)
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    w.add_message(channels[rec.channel_id], rec.log_time, rec.data, rec.publish_time,
                                  rec.sequence)
                    n += 1
        except Exception:  # noqa: BLE001 - a truncated tail ends the stream; keep what was complete
            pass
        w.finish()
    return n


def read_topics(path, topics=None):
    """Messages of a bag as ``{topic: [(log_time_ns, msg), ...]}`` (deserialized with rosbags)."""
    from pathlib import Path

    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out = {}
    with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, t, raw in reader.messages(connections=conns):
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out
