"""rosbag2 bags (MCAP storage, metadata version 9) written and repaired without rosbag2 or rclpy.

:class:`BagWriter` writes a bag directory as Jazzy's ``ros2 bag record -s mcap`` does:
``<name>/<name>_0.mcap`` (then ``_1``, ``_2``... past the split size) and ``<name>/metadata.yaml``.
Messages are raw CDR, one ``ros2msg`` schema per message type, channel metadata
``offered_qos_profiles`` and ``topic_type_hash``, zstd chunks. A full disk closes the bag at its
last complete chunk (:class:`BagFullError`). :func:`recover` rewrites a bag cut short by SIGKILL
from its complete chunks; :func:`read_topics` reads a bag back with ``rosbags``.
"""

import errno
import json
import os
import re
import shutil
import struct
import sys
import tempfile
import zlib
from io import BytesIO

import yaml
import zstandard
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message, Metadata, MetadataIndex,
                          Schema, Statistics, SummaryOffset)
from mcap.stream_reader import breakup_chunk

PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
              "uint32", "int64", "uint64", "string", "wstring", "duration", "time"}
MAGIC = b"\x89MCAP0\r\n"
#: rmw enum value -> rosbag2 (metadata version 9) name, per QoS policy.
POLICY_NAMES = {
    "history": ("system_default", "keep_last", "keep_all", "unknown"),
    "reliability": ("system_default", "reliable", "best_effort", "unknown", "best_available"),
    "durability": ("system_default", "transient_local", "volatile", "unknown", "best_available"),
    "liveliness": ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown", "best_available"),
}
DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")
#: Keys of a QoS profile, in rosbag2's order.
QOS_KEYS = ("history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
            "liveliness_lease_duration", "avoid_ros_namespace_conventions")
_MESSAGE = struct.Struct("<BQHIQQ")      # message record: opcode, length, channel, sequence, log, publish time
_INDEX_ENTRY = struct.Struct("<QQ")      # message index entry: log time, offset in the chunk
_INDEX_HEAD = struct.Struct("<BQHI")     # message index record: opcode, length, channel, entries length
_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)
#: A file of this size is kept in the bag directory while recording and deleted when the disk
#: fills, so that the summary and ``metadata.yaml`` still fit.
RESERVE_NAME, RESERVE_BYTES = ".space_reserve", 128 * 1024


class BagError(Exception):
    """A bag cannot be written, read or recovered (bad input, or nothing usable)."""


class BagFullError(BagError):
    """The disk filled up; the bag was closed at its last complete chunk."""


def _open_file(path, mode):
    """Unbuffered binary file (``mode`` ``'xb'`` or ``'wb'``): every write reaches the OS at once.

    Tests replace this to simulate a full disk.
    """
    return open(path, mode, buffering=0)


def _write_all(fh, data):
    view = memoryview(data)
    while view:
        view = view[fh.write(view):]


def _share_file(pkg, name, ext):
    roots = [sys.prefix] + [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for root in roots:
        path = os.path.join(root, "share", pkg, "msg", f"{name}.{ext}")
        if os.path.isfile(path):
            return path
    raise FileNotFoundError(f"message file {pkg}/msg/{name}.{ext} not found under {roots}")


def message_definition(type_name):
    """rosbag2's ``ros2msg`` schema text of ``pkg/msg/Type``: the definition and its dependencies."""
    pkg, _, name = type_name.split("/")
    seen, order = set(), []

    def visit(pkg, name):
        with open(_share_file(pkg, name, "msg"), encoding="utf-8") as fh:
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
        with open(_share_file(dpkg, dname, "msg"), encoding="utf-8") as fh:
            parts.append("=" * 80 + f"\nMSG: {dpkg}/{dname}\n" + fh.read())
    return "\n".join(parts)


def type_hash(type_name):
    """``RIHS01_<hex>`` type hash of ``pkg/msg/Type``, read from ``share/<pkg>/msg/<Type>.json``."""
    match = re.fullmatch(r"(\w+)/msg/(\w+)", str(type_name))
    if not match:
        raise BagError(f"message type must be 'pkg/msg/Type', got {type_name!r}")
    path = _share_file(match[1], match[2], "json")
    with open(path, encoding="utf-8") as fh:
        entries = json.load(fh).get("type_hashes", [])
    for entry in entries:
        if entry.get("type_name") == type_name:
            return entry["hash_string"]
    raise BagError(f"{path} has no type hash for {type_name}")


def _policy(key, value):
    names = POLICY_NAMES[key]
    if isinstance(value, str) and value.lower() in names:
        return value.lower()
    if isinstance(value, int) and 0 <= value < len(names):
        return names[value]
    raise ValueError(f"{key} {value!r} is none of {names} (or their rmw enum values)")


def _qos_profiles(profiles):
    """Offered QoS profiles as rosbag2 (version 9) stores them: policies by name, durations as sec/nsec.

    Parameters
    ----------
    profiles : list of dict or None
        One dict per publisher with keys history, depth, reliability, durability, deadline, lifespan,
        liveliness, liveliness_lease_duration (``{"sec": .., "nsec": ..}``) and
        avoid_ros_namespace_conventions; policies as rmw enum values or rosbag2 names.

    Returns
    -------
    list of dict
    """
    out = []
    for p in profiles or ():
        try:
            out.append({key: _policy(key, p[key]) if key in POLICY_NAMES else
                        {"sec": int(p[key]["sec"]), "nsec": int(p[key]["nsec"])} if key in DURATIONS else
                        bool(p[key]) if key == "avoid_ros_namespace_conventions" else int(p[key])
                        for key in QOS_KEYS})
        except (KeyError, TypeError, ValueError) as exc:
            raise BagError(f"invalid QoS profile {p!r}: {exc}") from None
    return out


def _yaml_scalar(value):
    if value is None:
        return "~"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, dict):
        return "{}"
    if isinstance(value, list):
        return "[]"
    text = str(value)
    if re.fullmatch(r"[\w./-]+", text) and yaml.safe_load(text) == text:
        return text
    return json.dumps(text)


def _yaml_lines(value, indent):
    pad = " " * indent
    items = value.items() if isinstance(value, dict) else ((None, v) for v in value)
    for key, item in items:
        nested = isinstance(item, (dict, list)) and item
        if key is None and nested:
            lines = _yaml_lines(item, indent + 2)
            yield f"{pad}- {next(lines)[indent + 2:]}"
            yield from lines
        elif key is None:
            yield f"{pad}- {_yaml_scalar(item)}"
        elif nested:
            yield f"{pad}{key}:"
            yield from _yaml_lines(item, indent + 2)
        else:
            yield f"{pad}{key}: {_yaml_scalar(item)}"


def _yaml(value, indent=0):
    """Block YAML in yaml-cpp's layout (what rosbag2 writes); ``[]`` for an empty list."""
    return "\n".join(_yaml_lines(value, indent)) if value else _yaml_scalar(value)


def _record(rec):
    builder = RecordBuilder()
    rec.write(builder)
    return builder.end()


class _Topic:
    __slots__ = ("name", "type", "qos", "hash", "cid", "seq")

    def __init__(self, name, type_name, qos, hash_string, cid):
        self.name, self.type, self.qos, self.hash, self.cid, self.seq = name, type_name, qos, hash_string, cid, 0


class BagWriter:
    """rosbag2 bag directory (MCAP storage) of raw CDR messages, as Jazzy's recorder writes it.

    Each file gets the schemas and channels, zstd chunks each followed by its message indexes, a
    ``rosbag2`` metadata record and a summary (schemas, channels, statistics, chunk indexes).
    ``metadata.yaml`` is written at :meth:`close` and rewritten at each split, listing the finished
    files. Memory stays flat: the open chunk and its message index are bounded by ``chunk_size``; the
    only growing state is the chunk index of the current file, kept serialized: 77 bytes per chunk
    plus 10 per topic in it.

    Parameters
    ----------
    path : str or os.PathLike
        Bag directory ``<name>``: created, or an existing empty directory (data is never overwritten).
    split_size : int
        Start ``<name>_<n+1>.mcap`` once the current file exceeds this many bytes (0: never).
    chunk_size : int
        Uncompressed bytes per chunk: a SIGKILL loses at most the open chunk.

    Attributes
    ----------
    path : str
        The bag directory.
    files : list of str
        Paths of the ``.mcap`` files written so far.
    counts : dict
        Messages written per topic (after a full disk: those on disk).

    Raises
    ------
    BagError
        ``path`` exists and is not an empty directory, or bad sizes.
    BagFullError
        The disk filled (also from :meth:`write`, :meth:`flush`, :meth:`close`); the bag is then
        closed, readable up to its last complete chunk, and later writes raise it again.
    """

    def __init__(self, path, *, split_size=0, chunk_size=64 * 1024):
        if split_size < 0 or chunk_size < 1:
            raise BagError(f"split_size >= 0 and chunk_size >= 1 bytes are required, got {split_size}, {chunk_size}")
        self.path = os.fspath(path)
        if os.path.lexists(self.path) and not (os.path.isdir(self.path) and not os.listdir(self.path)):
            what = "a directory that is not empty" if os.path.isdir(self.path) else "not a directory"
            raise BagError(f"{self.path} exists and is {what}; not overwriting it")
        try:
            os.makedirs(self.path, exist_ok=True)
        except OSError as exc:
            raise BagError(f"cannot create the bag directory {self.path}: {exc.strerror or exc}") from None
        # Room for the summary and metadata.yaml when the disk fills: freed then (and at close).
        self._reserve = os.path.join(self.path, RESERVE_NAME)
        try:
            with open(self._reserve, "wb") as fh:
                fh.write(bytes(RESERVE_BYTES))
        except OSError:
            if os.path.exists(self._reserve):
                os.unlink(self._reserve)
        self._name = os.path.basename(os.path.normpath(os.path.abspath(self.path)))
        self.split_size, self.chunk_size = int(split_size), int(chunk_size)
        self.files, self.counts = [], {}
        self._topics, self._by_cid, self._schemas = {}, {}, {}   # name -> _Topic; cid -> _Topic; type -> Schema
        self._on_disk = {}           # topic -> messages in complete chunks
        self._finished = []          # metadata entries of the closed files
        self._fh = None
        self._full = None            # the BagFullError message once the disk filled
        self._closed = False
        self._zstd = zstandard.ZstdCompressor()
        self._safely(self._open_next)

    # -- public API ------------------------------------------------------------------------------------

    def add_topic(self, topic, type_name, offered_qos=None):
        """Declare ``topic`` of ``pkg/msg/Type`` before writing to it (again with the same type: no-op).

        Parameters
        ----------
        topic : str
        type_name : str
            ``pkg/msg/Type``; its ``.msg`` and ``.json`` files are looked up under ``share/``.
        offered_qos : list of dict, optional
            The publishers' offered QoS profiles (see :func:`_qos_profiles`); None: none recorded.
        """
        if topic in self._topics:
            if self._topics[topic].type != type_name:
                raise BagError(f"topic {topic} is already recorded as {self._topics[topic].type}, not {type_name}")
            return
        qos = _qos_profiles(offered_qos)
        try:
            hash_string = type_hash(type_name)
            definition = b"" if type_name in self._schemas else message_definition(type_name).encode()
        except FileNotFoundError as exc:
            raise BagError(f"cannot record {topic} ({type_name}): {exc}") from None
        self._register(topic, type_name, "ros2msg", definition, qos, hash_string)

    def write(self, topic, data, log_time_ns, publish_time_ns=None):
        """Append one serialized (CDR) message; channel sequence numbers count up from 0."""
        if self._full:
            raise BagFullError(self._full)
        if self._closed:
            raise BagError(f"bag {self.path} is closed")
        t = self._topics.get(topic)
        if t is None:
            raise BagError(f"topic {topic} was not added to bag {self.path}")
        log_time_ns = int(log_time_ns)
        self._put(t, data, log_time_ns, log_time_ns if publish_time_ns is None else int(publish_time_ns), t.seq)
        t.seq = (t.seq + 1) & 0xFFFFFFFF

    def flush(self):
        """Write the open chunk, so that a SIGKILL loses nothing written before (no-op once closed)."""
        if not self._closed and self._chunk_n and self._fh is not None:
            self._safely(self._end_chunk)

    def close(self):
        """Write the open chunk, the summary and footer, and ``metadata.yaml``; idempotent."""
        if self._closed:
            return
        self._safely(self._close)

    # -- writing ---------------------------------------------------------------------------------------

    def _register(self, topic, type_name, encoding, definition, qos, hash_string):
        if type_name not in self._schemas:
            schema = Schema(id=len(self._schemas) + 1, name=type_name, encoding=encoding, data=definition)
            self._schemas[type_name] = schema
            self._pending += _record(schema)
        t = _Topic(topic, type_name, qos, hash_string, len(self._topics) + 1)
        self._topics[topic] = self._by_cid[t.cid] = t
        self.counts[topic] = self._on_disk[topic] = 0
        self._pending += _record(self._channel(t))

    def _channel(self, t):
        return Channel(id=t.cid, topic=t.name, message_encoding="cdr", schema_id=self._schemas[t.type].id,
                       metadata={"offered_qos_profiles": _yaml(t.qos), "topic_type_hash": t.hash})

    def _put(self, t, data, log_time, publish_time, sequence):
        if self.split_size and not self._chunk_n and self._pos > self.split_size:
            self._safely(self._split)
        chunk = self._chunk
        if self._chunk_n:
            self._chunk_start, self._chunk_end = min(self._chunk_start, log_time), max(self._chunk_end, log_time)
        else:
            self._chunk_start = self._chunk_end = log_time
        index = self._index.get(t.cid)
        if index is None:
            index = self._index[t.cid] = bytearray()
        index += _INDEX_ENTRY.pack(log_time, len(chunk))
        chunk += _MESSAGE.pack(Opcode.MESSAGE, 22 + len(data), t.cid, sequence, log_time, publish_time)
        chunk += data
        self._chunk_n += 1
        self.counts[t.name] += 1
        if len(chunk) >= self.chunk_size:
            self._safely(self._end_chunk)

    def _emit(self, data):
        """Write ``data`` at the end of the file; ``_pos`` moves only once all of it is written."""
        _write_all(self._fh, data)
        self._pos += len(data)

    def _open_next(self):
        # The file becomes the bag's only once its magic and header are on disk and the writer
        # holds it: a SIGINT raised anywhere in here (rclpy's handler runs between any two
        # bytecodes) leaves either the previous state or the complete new one for close(), never
        # a file without its header nor one on disk that the metadata does not list.
        path = os.path.join(self.path, f"{self._name}_{len(self.files)}.mcap")
        head = MAGIC + _record(Header(profile="ros2", library="flexmech_ros"))
        fh = None
        try:
            fh = _open_file(path, "xb")
            _write_all(fh, head)
            pending = bytearray()              # schema/channel records not yet in the file
            for schema in self._schemas.values():
                pending += _record(schema)
            for t in self._topics.values():
                pending += _record(self._channel(t))
            self._pending = pending
            self._chunk, self._index, self._chunk_n = bytearray(), {}, 0
            self._chunk_start = self._chunk_end = 0
            self._chunk_indexes, self._n_chunks = bytearray(), 0
            self._file_counts, self._file_start, self._file_end = {}, None, 0
            self._fh, self._pos = fh, len(head)
            self.files.append(path)
        except FileExistsError:
            raise                              # not this writer's file: never touched
        except BaseException:
            if path not in self.files:         # created here and not joined: remove it
                self._fh = None
                if fh is not None:
                    fh.close()
                if os.path.exists(path):
                    os.unlink(path)
            raise

    def _end_chunk(self):
        raw = bytes(self._chunk)
        compressed = self._zstd.compress(raw)
        chunk = _record(Chunk(compression="zstd", data=compressed, message_start_time=self._chunk_start,
                              message_end_time=self._chunk_end, uncompressed_crc=zlib.crc32(raw),
                              uncompressed_size=len(raw)))
        chunk_start = self._pos + len(self._pending)
        parts, offsets, pos, counts = [self._pending, chunk], {}, chunk_start + len(chunk), {}
        for cid in sorted(self._index):
            entries = self._index[cid]
            offsets[cid], counts[cid] = pos, len(entries) // _INDEX_ENTRY.size
            parts.append(_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + len(entries), cid, len(entries)) + entries)
            pos += len(parts[-1])
        self._emit(b"".join(parts))
        self._chunk_indexes += _record(ChunkIndex(
            message_start_time=self._chunk_start, message_end_time=self._chunk_end, chunk_start_offset=chunk_start,
            chunk_length=len(chunk), message_index_offsets=offsets, message_index_length=pos - chunk_start - len(chunk),
            compression="zstd", compressed_size=len(compressed), uncompressed_size=len(raw)))
        self._n_chunks += 1
        for cid, n in counts.items():
            self._file_counts[cid] = self._file_counts.get(cid, 0) + n
            self._on_disk[self._by_cid[cid].name] += n
        self._file_start = self._chunk_start if self._file_start is None else min(self._file_start, self._chunk_start)
        self._file_end = max(self._file_end, self._chunk_end)
        self._pending = bytearray()
        self._chunk, self._index, self._chunk_n = bytearray(), {}, 0

    def _file_entry(self):
        start = self._file_start or 0          # None (no message yet): _file_end is 0 too
        return {"path": os.path.basename(self.files[-1]), "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": self._file_end - start}, "message_count": sum(self._file_counts.values())}

    def _info(self, files):
        """``rosbag2_bagfile_information`` (version 9) for ``files`` (metadata entries)."""
        used = [f for f in files if f["message_count"]]
        start = min((f["starting_time"]["nanoseconds_since_epoch"] for f in used), default=0)
        end = max((f["starting_time"]["nanoseconds_since_epoch"] + f["duration"]["nanoseconds"] for f in used),
                  default=0)
        return {
            "version": 9,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": end - start},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": sum(f["message_count"] for f in files),
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.type, "serialization_format": "cdr",
                                    "offered_qos_profiles": t.qos, "type_description_hash": t.hash},
                 "message_count": self._on_disk[t.name]} for t in self._topics.values()],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [f["path"] for f in files],
            "files": files,
            "custom_data": None,
            "ros_distro": "jazzy",
        }

    def _tail(self):
        """Bytes that complete the file after ``_pos``: metadata record, data end, summary, footer."""
        meta_start = self._pos + len(self._pending)
        meta = _record(Metadata(name="rosbag2", metadata={
            "serialized_metadata": _yaml(self._info(self._finished + [self._file_entry()]))}))
        data_end = _record(DataEnd(data_section_crc=0))
        summary_start = meta_start + len(meta) + len(data_end)
        groups = [
            (Opcode.SCHEMA, b"".join(_record(s) for s in self._schemas.values())),
            (Opcode.CHANNEL, b"".join(_record(self._channel(t)) for t in self._topics.values())),
            (Opcode.STATISTICS, _record(Statistics(
                message_count=sum(self._file_counts.values()), schema_count=len(self._schemas),
                channel_count=len(self._topics), attachment_count=0, metadata_count=1, chunk_count=self._n_chunks,
                message_start_time=self._file_start or 0, message_end_time=self._file_end,
                channel_message_counts=dict(sorted(self._file_counts.items()))))),
            (Opcode.CHUNK_INDEX, bytes(self._chunk_indexes)),
            (Opcode.METADATA_INDEX, _record(MetadataIndex(offset=meta_start, length=len(meta), name="rosbag2"))),
        ]
        summary, offsets, pos = [], [], summary_start
        for opcode, group in groups:
            if group:
                offsets.append(_record(SummaryOffset(group_opcode=opcode, group_start=pos, group_length=len(group))))
                summary.append(group)
                pos += len(group)
        summary = b"".join(summary + offsets)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, pos), zlib.crc32(summary))
        footer = _record(Footer(summary_start=summary_start, summary_offset_start=pos, summary_crc=crc))
        return b"".join([self._pending, meta, data_end, summary, footer, MAGIC])

    def _finish_file(self):
        self._emit(self._tail())
        self._fh.close()
        self._fh = None
        self._finished.append(self._file_entry())

    def _write_metadata(self):
        final = os.path.join(self.path, "metadata.yaml")
        tmp = final + ".tmp"
        text = "rosbag2_bagfile_information:\n" + _yaml(self._info(self._finished), 2) + "\n"
        try:
            with _open_file(tmp, "wb") as fh:
                _write_all(fh, text.encode())
            os.replace(tmp, final)
        except OSError:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    def _split(self):
        if self._chunk_n:
            self._end_chunk()
        self._finish_file()
        self._write_metadata()
        self._open_next()

    def _close(self):
        self._free_reserve()
        if self._fh is not None:           # None: a split was interrupted between two files
            if self._chunk_n:
                self._end_chunk()
            self._finish_file()
        self._closed = True
        self._write_metadata()

    def _free_reserve(self):
        if os.path.exists(self._reserve):
            os.unlink(self._reserve)

    # -- full disk -------------------------------------------------------------------------------------

    def _safely(self, action):
        if self._full:
            raise BagFullError(self._full)
        try:
            action()
        except OSError as exc:
            if exc.errno not in _FULL_ERRNOS:
                raise
            self._disk_full(exc)

    def _disk_full(self, exc):
        """Close the bag at its last complete chunk and raise :class:`BagFullError` (the only time)."""
        self._closed = True
        self._free_reserve()
        self.counts = dict(self._on_disk)
        where = self.files[-1] if self.files else self.path
        if self._fh is not None:
            if sum(self._file_counts.values()):
                self._seal()
            else:
                self._fh.close()
                os.unlink(self.files.pop())
            self._fh = None
        try:
            self._write_metadata()
            meta = "metadata.yaml written"
        except OSError as err:
            meta = f"metadata.yaml not written ({err.strerror})"
        self._full = (f"disk full while writing {where} ({exc.strerror}): bag {self.path} closed at its last "
                      f"complete chunk, {sum(self._on_disk.values())} messages kept, {meta}")
        raise BagFullError(self._full) from exc

    def _seal(self):
        """End the current file after its last complete chunk: full summary, else a bare footer."""
        self._chunk, self._index, self._chunk_n = bytearray(), {}, 0
        for tail in (self._tail, lambda: _record(DataEnd(data_section_crc=0)) + _record(Footer(0, 0, 0)) + MAGIC):
            try:
                self._fh.truncate(self._pos)
                self._fh.seek(self._pos)
                data = tail()
                _write_all(self._fh, data)
                break
            except OSError as err:
                if err.errno not in _FULL_ERRNOS:
                    raise
        else:
            self._fh.truncate(self._pos)
        self._fh.close()
        self._finished.append(self._file_entry())


# -- reading and recovery -------------------------------------------------------------------------------

def bag_directory_files(path):
    """The ``.mcap`` files of bag directory ``path`` in order (``<name>_0``, ``_1``...); ``[path]`` for a file."""
    path = os.fspath(path)
    if os.path.isfile(path):
        return [path]
    if not os.path.isdir(path):
        raise BagError(f"no such bag: {path}")

    def order(name):
        match = re.search(r"_(\d+)\.mcap$", name)
        return (int(match[1]) if match else -1, name)

    return [os.path.join(path, n) for n in sorted((n for n in os.listdir(path) if n.endswith(".mcap")), key=order)]


def _records(path):
    """Schema, channel and message records of one MCAP file up to its first incomplete or corrupt record."""
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        fh.seek(len(MAGIC))
        pos = len(MAGIC)
        while pos + 9 <= size:
            opcode, length = struct.unpack("<BQ", fh.read(9))
            if opcode in (Opcode.DATA_END, Opcode.FOOTER) or pos + 9 + length > size:
                return
            body = ReadDataStream(BytesIO(fh.read(length)))
            pos += 9 + length
            try:
                if opcode == Opcode.CHUNK:
                    records = breakup_chunk(Chunk.read(body), validate_crc=True)
                elif opcode == Opcode.SCHEMA:
                    records = [Schema.read(body)]
                elif opcode == Opcode.CHANNEL:
                    records = [Channel.read(body)]
                elif opcode == Opcode.MESSAGE:
                    records = [Message.read(body, length)]
                else:
                    continue
            except (McapError, ValueError, struct.error, zstandard.ZstdError):
                return
            yield from records


def _copy(files, writer):
    """Copy the complete records of ``files`` into ``writer``, one output file per input file."""
    n = 0
    for path in files:
        if writer._file_counts or writer._chunk_n:
            writer._safely(writer._split)
        schemas, channels = {}, {}
        for rec in _records(path):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel) and rec.schema_id in schemas and rec.id not in channels:
                schema = schemas[rec.schema_id]
                known = writer._topics.get(rec.topic)
                if known is None:
                    try:
                        qos = yaml.safe_load(rec.metadata.get("offered_qos_profiles") or "[]")
                    except yaml.YAMLError as exc:
                        raise BagError(f"{path}: bad offered_qos_profiles of {rec.topic}: {exc}") from None
                    writer._register(rec.topic, schema.name, schema.encoding, schema.data, _qos_profiles(qos),
                                     rec.metadata.get("topic_type_hash", ""))
                elif known.type != schema.name:
                    raise BagError(f"{path}: topic {rec.topic} is {schema.name} here and {known.type} before")
                channels[rec.id] = writer._topics[rec.topic]
            elif isinstance(rec, Message) and rec.channel_id in channels:
                writer._put(channels[rec.channel_id], rec.data, rec.log_time, rec.publish_time, rec.sequence)
                n += 1
    return n


def recover(src, dst):
    """Rewrite a bag cut short (e.g. SIGKILL: no footer) into a new bag from its complete chunks.

    Parameters
    ----------
    src : str or os.PathLike
        Bag directory or bare ``.mcap`` file; never modified.
    dst : str or os.PathLike
        New bag directory (absent or empty). Written in a temporary directory beside it, then renamed.

    Returns
    -------
    int
        Messages recovered.

    Raises
    ------
    BagError
        ``dst`` is ``src``, inside it or not empty; ``src`` is not MCAP; nothing could be recovered.
    """
    src, dst = os.path.abspath(os.fspath(src)), os.path.abspath(os.fspath(dst))
    if not os.path.exists(src):
        raise BagError(f"no such bag: {src}")
    real_src, real_dst = os.path.realpath(src), os.path.realpath(dst)
    if (real_dst == real_src or real_dst.startswith(real_src.rstrip(os.sep) + os.sep)
            or (os.path.exists(dst) and os.path.samefile(src, dst))):
        raise BagError(f"refusing to recover {src} into itself ({dst}): choose a new directory")
    if os.path.lexists(dst) and not (os.path.isdir(dst) and not os.listdir(dst)):
        raise BagError(f"{dst} exists and is not an empty directory; not overwriting it")
    files = bag_directory_files(src)
    if not files:
        raise BagError(f"{src} holds no .mcap file")
    for path in files:
        with open(path, "rb") as fh:
            if fh.read(len(MAGIC)) != MAGIC:
                raise BagError(f"{path} is not an MCAP file (bad magic)")
    os.makedirs(os.path.dirname(dst), exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(dst)}.recover-", dir=os.path.dirname(dst))
    try:
        writer = BagWriter(os.path.join(tmp, os.path.basename(dst)))
        n = _copy(files, writer)
        writer.close()
        if not n:
            raise BagError(f"no complete message in {src}: nothing to recover")
        os.rename(writer.path, dst)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return n


def iter_messages(path, topics=None):
    """``(topic, log_time_ns, msg)`` of a bag (directory, or a bare ``.mcap``), one at a time, in log
    order: memory stays flat however long the bag."""
    from pathlib import Path

    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, t, raw in reader.messages(connections=conns):
            yield conn.topic, t, reader.deserialize(raw, conn.msgtype)


def read_topics(path, topics=None):
    """Messages of a bag (directory, or a bare ``.mcap``) as ``{topic: [(log_time_ns, msg), ...]}``."""
    out = {}
    for topic, t, msg in iter_messages(path, topics):
        out.setdefault(topic, []).append((t, msg))
    return out
