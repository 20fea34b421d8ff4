"""rosbag2 bag directories (MCAP, metadata version 9): layout, full disk, recovery, memory."""

import errno
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Chunk, DataEnd, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from flexmech_ros import bags
from flexmech_ros.bags import BagError, BagFullError, BagWriter, bag_directory_files, read_topics, recover, type_hash

TS = get_typestore(Stores.ROS2_JAZZY)
JS, FA = "sensor_msgs/msg/JointState", "std_msgs/msg/Float64MultiArray"
INF = {"sec": 9223372036, "nsec": 854775807}
QOS = {"history": 1, "depth": 10, "reliability": 1, "durability": 2, "deadline": INF, "lifespan": INF,
       "liveliness": 1, "liveliness_lease_duration": INF, "avoid_ros_namespace_conventions": False}
QOS_BE = dict(QOS, history=2, depth=0, reliability=2, durability=1, deadline={"sec": 0, "nsec": 5000})


def joint_state(i):
    T = TS.types
    msg = T[JS](header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=i, nanosec=7), frame_id="w"),
                name=["crank", "rocker"], position=np.array([0.1 * i, -0.2]), velocity=np.array([1.0, 2.0]),
                effort=np.array([], dtype=np.float64))
    return bytes(TS.serialize_cdr(msg, JS))


def float_array(values):
    T = TS.types
    msg = T[FA](layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=np.asarray(values, float))
    return bytes(TS.serialize_cdr(msg, FA))


def json_hash(type_name):
    pkg, _, name = type_name.split("/")
    with open(os.path.join(sys.prefix, "share", pkg, "msg", f"{name}.json"), encoding="utf-8") as fh:
        return next(e["hash_string"] for e in json.load(fh)["type_hashes"] if e["type_name"] == type_name)


def metadata(path):
    with open(os.path.join(path, "metadata.yaml"), encoding="utf-8") as fh:
        return yaml.safe_load(fh)["rosbag2_bagfile_information"]


def digest(path):
    """sha256 of a file, or of every file below a directory (names included)."""
    h = hashlib.sha256()
    paths = [str(path)] if os.path.isfile(path) else sorted(str(p) for p in Path(path).rglob("*"))
    for p in paths:
        h.update(p.encode())
        if os.path.isfile(p):
            with open(p, "rb") as fh:
                h.update(fh.read())
    return h.hexdigest()


def read_raw(path):
    """``{topic: [raw CDR, ...]}`` read with rosbags' Reader (directory or bare .mcap)."""
    out = {}
    with Reader(path) as reader:
        for conn, _, raw in reader.messages():
            out.setdefault(conn.topic, []).append(bytes(raw))
    return out


def write_mixed(writer, n, t0=1_700_000_000_000_000_000):
    """Interleaved /joint_states, /elastic (same type) and /cmd; returns what was written per topic."""
    sent = {"/joint_states": [], "/elastic": [], "/cmd": []}
    for i in range(n):
        for topic, data in (("/joint_states", joint_state(i)), ("/elastic", joint_state(-i)),
                            ("/cmd", float_array([i, 2.0 * i])))[: 3 if i % 2 else 2]:
            writer.write(topic, data, t0 + 1000 * i)
            sent[topic].append(data)
    return sent


def mixed_writer(path, **kwargs):
    w = BagWriter(path, **kwargs)
    w.add_topic("/joint_states", JS, [QOS])
    w.add_topic("/elastic", JS, [QOS, QOS_BE])
    w.add_topic("/cmd", FA)
    return w


def chunk_groups(path):
    """``[(end offset of the chunk and its message indexes, messages in it, chunk index), ...]`` of a closed file."""
    with open(path, "rb") as fh:
        index = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    ends = [c.chunk_start_offset + c.chunk_length + c.message_index_length for c in index]
    with open(path, "rb") as fh:
        counts = [sum(isinstance(r, Message) for r in breakup_chunk(rec))
                  for rec in StreamReader(fh, emit_chunks=True).records if isinstance(rec, Chunk)]
    assert len(ends) == len(counts)
    return list(zip(ends, counts, index))


def test_bag_directory_layout_and_round_trip(tmp_path):
    bag = tmp_path / "run"
    w = mixed_writer(bag, split_size=30_000, chunk_size=16 * 1024)
    sent = write_mixed(w, 3000)
    w.close()
    w.close()                                                   # idempotent

    names = [f"run_{i}.mcap" for i in range(len(w.files))]
    assert len(names) >= 3
    assert [os.path.basename(f) for f in w.files] == names
    assert sorted(os.listdir(bag)) == sorted(names + ["metadata.yaml"])
    assert bag_directory_files(bag) == [str(bag / n) for n in names]
    assert w.counts == {k: len(v) for k, v in sent.items()}

    meta = metadata(bag)
    assert list(meta) == ["version", "storage_identifier", "duration", "starting_time", "message_count",
                          "topics_with_message_count", "compression_format", "compression_mode",
                          "relative_file_paths", "files", "custom_data", "ros_distro"]
    assert (meta["version"], meta["storage_identifier"], meta["ros_distro"]) == (9, "mcap", "jazzy")
    assert (meta["compression_format"], meta["compression_mode"], meta["custom_data"]) == ("", "", None)
    assert meta["message_count"] == sum(w.counts.values())
    assert meta["starting_time"] == {"nanoseconds_since_epoch": 1_700_000_000_000_000_000}
    assert meta["duration"] == {"nanoseconds": 1000 * 2999}
    assert meta["relative_file_paths"] == [f["path"] for f in meta["files"]] == names
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert {k: t["message_count"] for k, t in topics.items()} == w.counts
    for t in topics.values():
        tm = t["topic_metadata"]
        assert list(tm) == ["name", "type", "serialization_format", "offered_qos_profiles", "type_description_hash"]
        assert tm["serialization_format"] == "cdr"
        assert tm["type_description_hash"] == json_hash(tm["type"]) == TS.hash_rihs01(tm["type"])
    assert topics["/cmd"]["topic_metadata"]["offered_qos_profiles"] == []
    assert topics["/elastic"]["topic_metadata"]["offered_qos_profiles"][1] == {
        "history": "keep_all", "depth": 0, "reliability": "best_effort", "durability": "transient_local",
        "deadline": {"sec": 0, "nsec": 5000}, "lifespan": INF, "liveliness": "automatic",
        "liveliness_lease_duration": INF, "avoid_ros_namespace_conventions": False}

    per_file, seqs = [], {}
    for path in w.files:
        with open(path, "rb") as fh:
            reader = make_reader(fh, validate_crcs=True)
            summary = reader.get_summary()
            assert reader.get_header().profile == "ros2"
            assert sorted(s.name for s in summary.schemas.values()) == [JS, FA]
            channels = {c.topic: c for c in summary.channels.values()}
            assert channels["/joint_states"].schema_id == channels["/elastic"].schema_id
            for topic, c in channels.items():
                assert c.message_encoding == "cdr"
                assert c.metadata["topic_type_hash"] == json_hash(topics[topic]["topic_metadata"]["type"])
                assert yaml.safe_load(c.metadata["offered_qos_profiles"]) == \
                    topics[topic]["topic_metadata"]["offered_qos_profiles"]
            for _, channel, message in reader.iter_messages(log_time_order=False):
                seqs.setdefault(channel.topic, []).append(message.sequence)
            per_file.append(summary.statistics.message_count)
            assert [m.name for m in reader.iter_metadata()] == ["rosbag2"]
        with open(path, "rb") as fh:                          # schemas once per type in the data section
            data_records = []
            for rec in StreamReader(fh, validate_crcs=True).records:
                if isinstance(rec, DataEnd):
                    break
                data_records.append(rec)
        assert sorted(r.name for r in data_records if isinstance(r, Schema)) == sorted([FA, JS])
    assert per_file == [f["message_count"] for f in meta["files"]]
    assert seqs == {t: list(range(n)) for t, n in w.counts.items()}     # per channel, across files

    expected_qos = {
        "/joint_states": [Qos(QosHistory.KEEP_LAST, 10, QosReliability.RELIABLE, QosDurability.VOLATILE,
                              QosTime(**INF), QosTime(**INF), QosLiveliness.AUTOMATIC, QosTime(**INF), False)],
        "/cmd": []}
    with Reader(bag) as reader:
        assert reader.message_count == sum(w.counts.values())
        conns = {c.topic: c for c in reader.connections}
        assert {t: c.msgcount for t, c in conns.items()} == w.counts
        assert {t: c.digest for t, c in conns.items()} == {t: json_hash(c.msgtype) for t, c in conns.items()}
        assert conns["/joint_states"].ext.offered_qos_profiles == expected_qos["/joint_states"]
        assert conns["/cmd"].ext.offered_qos_profiles == expected_qos["/cmd"]
        assert len(conns["/elastic"].ext.offered_qos_profiles) == 2
    assert read_raw(bag) == sent
    got = {}
    with AnyReader([bag], default_typestore=TS) as reader:
        for conn, _, raw in reader.messages():
            got.setdefault(conn.topic, []).append(bytes(raw))
    assert got == sent
    decoded = read_topics(bag, topics=["/joint_states"])
    assert list(decoded) == ["/joint_states"]
    assert [m.header.stamp.sec for _, m in decoded["/joint_states"]] == list(range(3000))


def test_metadata_rewritten_at_each_split(tmp_path):
    w = mixed_writer(tmp_path / "b", split_size=10_000, chunk_size=8 * 1024)
    write_mixed(w, 1200)
    assert len(w.files) >= 3
    meta = metadata(tmp_path / "b")                            # not closed: lists the finished files
    assert meta["relative_file_paths"] == [os.path.basename(f) for f in w.files[:-1]]
    with Reader(tmp_path / "b") as reader:
        assert reader.message_count == meta["message_count"] == sum(f["message_count"] for f in meta["files"])
        assert sum(1 for _ in reader.messages()) == meta["message_count"]
    w.close()
    assert metadata(tmp_path / "b")["relative_file_paths"] == [os.path.basename(f) for f in w.files]


@pytest.mark.parametrize("when", ["open", "header", "after-header"])
def test_a_signal_inside_a_split_leaves_a_readable_bag(tmp_path, monkeypatch, when):
    """rclpy's SIGINT handler may raise between any two bytecodes: here while the next split file is
    created (CI once caught the recorder there and left a file without its header, and once after
    its header, which left a file the metadata did not list)."""
    real = bags._open_file

    class Interrupted:
        def __init__(self, fh):
            self.fh = fh

        def write(self, data):
            raise KeyboardInterrupt

        def close(self):
            self.fh.close()

    def open_file(path, mode):
        if not path.endswith("_1.mcap"):
            return real(path, mode)
        if when == "open":
            raise KeyboardInterrupt
        return Interrupted(real(path, mode))

    if when != "after-header":
        monkeypatch.setattr(bags, "_open_file", open_file)
    w = mixed_writer(tmp_path / "b", split_size=10_000, chunk_size=8 * 1024)
    if when == "after-header":                   # the header is on disk, the channels not yet
        channel = w._channel

        def interrupted_channel(topic):
            if os.path.exists(tmp_path / "b" / "b_1.mcap"):
                raise KeyboardInterrupt
            return channel(topic)

        monkeypatch.setattr(w, "_channel", interrupted_channel)
    with pytest.raises(KeyboardInterrupt):
        write_mixed(w, 1200)
    w.close()                                                     # the node's shutdown path
    assert sorted(os.listdir(tmp_path / "b")) == ["b_0.mcap", "metadata.yaml"]
    meta = metadata(tmp_path / "b")
    with Reader(tmp_path / "b") as reader:
        assert reader.message_count == meta["message_count"] > 0
        assert sum(1 for _ in reader.messages()) == meta["message_count"]


def test_refuses_existing_data_and_bad_input(tmp_path):
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("data")
    with pytest.raises(BagError, match="exists and is a directory that is not empty; not overwriting it"):
        BagWriter(full)
    assert os.listdir(full) == ["keep.txt"] and (full / "keep.txt").read_text() == "data"
    with pytest.raises(BagError, match="exists and is not a directory; not overwriting it"):
        BagWriter(full / "keep.txt")
    with pytest.raises(BagError, match="cannot create the bag directory .*: Not a directory"):
        BagWriter(full / "keep.txt" / "run")
    (tmp_path / "empty").mkdir()
    w = BagWriter(tmp_path / "empty")
    with pytest.raises(BagError, match="not added"):
        w.write("/x", b"", 0)
    with pytest.raises(BagError, match="pkg/msg/Type"):
        w.add_topic("/x", "sensor_msgs/JointState")
    with pytest.raises(BagError, match="invalid QoS"):
        w.add_topic("/x", JS, [dict(QOS, reliability=9)])
    w.add_topic("/x", JS)
    with pytest.raises(BagError, match="already recorded"):
        w.add_topic("/x", FA)
    w.close()
    assert os.listdir(tmp_path / "empty") == ["empty_0.mcap", "metadata.yaml"]
    with pytest.raises(BagError):
        BagWriter(tmp_path / "b", chunk_size=0)


def test_type_hash():
    assert type_hash(JS) == json_hash(JS) == TS.hash_rihs01(JS)
    assert type_hash(FA).startswith("RIHS01_") and len(type_hash(FA)) == 7 + 64
    with pytest.raises(BagError):
        type_hash("JointState")


class QuotaFile:
    """A file on a disk with room for ``limit`` bytes: a write past it is partial, the next one fails."""

    def __init__(self, fh, limit):
        self.fh, self.limit = fh, limit

    def write(self, data):
        room = self.limit - self.fh.tell()
        if room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self.fh.write(data[:room])

    def truncate(self, size):
        return self.fh.truncate(size)

    def seek(self, pos):
        return self.fh.seek(pos)

    def close(self):
        self.fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def full_disk(monkeypatch, target, limit, metadata_fails=False):
    """Files named ``target`` get ``limit`` bytes of room; metadata.yaml gets none if ``metadata_fails``."""
    real = bags._open_file

    def open_file(path, mode):
        fh = real(path, mode)
        if os.path.basename(path) == target:
            return QuotaFile(fh, limit)
        if metadata_fails and os.path.basename(path).startswith("metadata.yaml"):
            return QuotaFile(fh, 0)
        return fh

    monkeypatch.setattr(bags, "_open_file", open_file)


def big_messages(n):
    rng = np.random.default_rng(1)                                # incompressible: chunks outweigh the summary
    return [("/cmd" if i % 3 else "/joint_states", float_array(rng.random(700)) if i % 3 else joint_state(i))
            for i in range(n)]


def fill(writer, messages):
    """Write until the disk is full; returns the index of the message that raised BagFullError."""
    for i, (topic, data) in enumerate(messages):
        try:
            writer.write(topic, data, 1000 + i)
        except BagFullError as exc:
            assert "disk full" in str(exc) and writer.path in str(exc)
            return i
    raise AssertionError("the disk never filled")


def full_writer(path):
    w = BagWriter(path, split_size=200_000, chunk_size=32 * 1024)
    w.add_topic("/joint_states", JS, [QOS])
    w.add_topic("/cmd", FA, [QOS_BE])
    return w


@pytest.mark.parametrize("room, summary", [(20_000, True), (60, False)])
def test_disk_full_closes_the_bag_at_its_last_complete_chunk(tmp_path, monkeypatch, room, summary):
    messages = big_messages(600)
    ref = full_writer(tmp_path / "ref")                           # same bytes, no quota: where chunks end
    for i, (topic, data) in enumerate(messages):
        ref.write(topic, data, 1000 + i)
    ref.close()
    groups = chunk_groups(ref.files[1])
    end = groups[2][0]
    assert groups[3][0] - end > room
    kept = metadata(tmp_path / "ref")["files"][0]["message_count"] + sum(g[1] for g in groups[:3])

    full_disk(monkeypatch, "bag_1.mcap", end + room)
    w = full_writer(tmp_path / "bag")
    failed_at = fill(w, messages)
    assert failed_at >= kept
    assert sum(w.counts.values()) == kept
    assert [os.path.basename(f) for f in w.files] == ["bag_0.mcap", "bag_1.mcap"]
    before = digest(tmp_path / "bag")
    for topic, data in messages[failed_at:failed_at + 3]:        # later writes fail again, touching nothing
        with pytest.raises(BagFullError):
            w.write(topic, data, 0)
    w.flush()
    w.close()
    assert digest(tmp_path / "bag") == before

    meta = metadata(tmp_path / "bag")
    assert meta["message_count"] == kept == sum(f["message_count"] for f in meta["files"])
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]} == w.counts
    got = read_raw(tmp_path / "bag")
    assert sum(map(len, got.values())) == kept
    for topic, raws in got.items():
        assert raws == [d for t, d in messages[:kept] if t == topic]
    with open(w.files[1], "rb") as fh:
        has_summary = make_reader(fh).get_summary() is not None
    assert has_summary is summary


def test_disk_full_without_room_for_a_footer_nor_metadata(tmp_path, monkeypatch):
    messages = big_messages(400)
    ref = full_writer(tmp_path / "ref")
    for i, (topic, data) in enumerate(messages):
        ref.write(topic, data, 1000 + i)
    ref.close()
    groups = chunk_groups(ref.files[0])
    kept = sum(g[1] for g in groups[:2])

    full_disk(monkeypatch, "bag_0.mcap", groups[1][0] + 10, metadata_fails=True)
    w = full_writer(tmp_path / "bag")
    with pytest.raises(BagFullError, match="metadata.yaml not written"):
        for i, (topic, data) in enumerate(messages):
            w.write(topic, data, 1000 + i)
    assert sorted(os.listdir(tmp_path / "bag")) == ["bag_0.mcap"]
    assert os.path.getsize(w.files[0]) == groups[1][0]            # cut at the last complete chunk
    monkeypatch.undo()
    assert recover(tmp_path / "bag", tmp_path / "fixed") == kept
    got = read_raw(tmp_path / "fixed")
    for topic, raws in got.items():
        assert raws == [d for t, d in messages[:kept] if t == topic]


def test_recover_a_file_truncated_mid_chunk(tmp_path):
    w = mixed_writer(tmp_path / "run", chunk_size=8 * 1024)
    sent = write_mixed(w, 1500)
    w.close()
    groups = chunk_groups(w.files[0])
    assert len(groups) > 5
    cut = shutil.copy(w.files[0], tmp_path / "killed.mcap")
    with open(cut, "r+b") as fh:
        fh.truncate(groups[4][0] + 500)                           # inside the 6th chunk
    before = digest(cut)
    kept = sum(g[1] for g in groups[:5])

    assert recover(cut, tmp_path / "fixed") == kept
    assert digest(cut) == before
    assert sorted(os.listdir(tmp_path)) == ["fixed", "killed.mcap", "run"]   # no temporary left
    meta = metadata(tmp_path / "fixed")
    assert meta["message_count"] == kept and meta["relative_file_paths"] == ["fixed_0.mcap"]
    original = {t["topic_metadata"]["name"]: t["topic_metadata"]
                for t in metadata(tmp_path / "run")["topics_with_message_count"]}
    assert {t["topic_metadata"]["name"]: t["topic_metadata"] for t in meta["topics_with_message_count"]} == original
    got = read_raw(tmp_path / "fixed")
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]} == \
        {t: len(got.get(t, [])) for t in original}
    assert sum(map(len, got.values())) == kept
    for topic, raws in got.items():
        assert raws == sent[topic][:len(raws)]
    with AnyReader([tmp_path / "fixed"], default_typestore=TS) as reader:
        assert reader.message_count == kept

    bad = shutil.copy(w.files[0], tmp_path / "bad.mcap")          # a corrupt chunk ends the recovery too
    third = groups[2][2]
    with open(bad, "r+b") as fh:
        fh.seek(third.chunk_start_offset + third.chunk_length - third.compressed_size + 98)  # zstd misses this one
        byte = fh.read(1)
        fh.seek(-1, 1)
        fh.write(bytes([byte[0] ^ 0x5A]))
    assert recover(bad, tmp_path / "fixed_bad") == sum(g[1] for g in groups[:2])


KILLED = """
import os, signal, sys
sys.path.insert(0, sys.argv[1])
from test_bags import mixed_writer, write_mixed
w = mixed_writer(sys.argv[2], split_size=30_000, chunk_size=8 * 1024)
write_mixed(w, 1000)
w.flush()                                   # the open chunk reaches the file
print(len(w.files), flush=True)
os.kill(os.getpid(), signal.SIGKILL)        # no summary, no footer, no close
"""


class Sink:
    def write(self, *args):
        pass


def test_recover_a_killed_recording(tmp_path):
    run = subprocess.run([sys.executable, "-c", KILLED, os.path.dirname(__file__), str(tmp_path / "run")],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == -signal.SIGKILL, run.stderr
    n_files = int(run.stdout)
    sent = write_mixed(Sink(), 1000)
    finished = metadata(tmp_path / "run")["message_count"]         # metadata.yaml of the finished files
    assert 0 < finished < sum(map(len, sent.values()))
    with Reader(tmp_path / "run") as reader:
        assert reader.message_count == finished
    before = digest(tmp_path / "run")

    assert recover(tmp_path / "run", tmp_path / "fixed") == sum(map(len, sent.values()))
    assert digest(tmp_path / "run") == before
    assert read_raw(tmp_path / "fixed") == sent
    assert len(metadata(tmp_path / "fixed")["files"]) == n_files >= 3     # one output file per input file


def test_recover_refuses_unsafe_or_useless_requests(tmp_path):
    w = mixed_writer(tmp_path / "run")
    write_mixed(w, 50)
    w.close()
    bare = shutil.copy(w.files[0], tmp_path / "bare.mcap")
    before = {p: digest(p) for p in (tmp_path / "run", bare)}

    for src, dst in [(tmp_path / "run", tmp_path / "run"), (tmp_path / "run", tmp_path / "run" / "fixed"),
                     (bare, bare), (tmp_path / "run", tmp_path)]:
        with pytest.raises(BagError):
            recover(src, dst)
    assert {p: digest(p) for p in before} == before
    assert sorted(os.listdir(tmp_path)) == ["bare.mcap", "run"]

    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "x").write_text("x")
    with pytest.raises(BagError, match="not an empty directory"):
        recover(bare, tmp_path / "busy")
    (tmp_path / "busy" / "x").unlink()
    assert recover(bare, tmp_path / "busy") == 125                 # an empty directory is fine

    (tmp_path / "notes.yaml").write_text("rosbag2_bagfile_information: {}\n")
    with pytest.raises(BagError, match="not an MCAP file"):
        recover(tmp_path / "notes.yaml", tmp_path / "out")
    (tmp_path / "magic.mcap").write_bytes(bags.MAGIC)
    with pytest.raises(BagError, match="nothing to recover"):
        recover(tmp_path / "magic.mcap", tmp_path / "out")
    empty = BagWriter(tmp_path / "silent")
    empty.add_topic("/x", JS)
    empty.close()
    with pytest.raises(BagError, match="nothing to recover"):
        recover(tmp_path / "silent", tmp_path / "out")
    (tmp_path / "nofiles").mkdir()
    with pytest.raises(BagError, match="no .mcap"):
        recover(tmp_path / "nofiles", tmp_path / "out")
    assert not (tmp_path / "out").exists()
    assert not [n for n in os.listdir(tmp_path) if n.startswith(".")]    # temporaries removed


def test_memory_stays_flat(tmp_path):
    """Only the serialized chunk index grows: a bounded number of bytes per chunk."""
    w = BagWriter(tmp_path / "mem", chunk_size=4096)
    w.add_topic("/crank_setpoint", "std_msgs/msg/Float64")
    w.add_topic("/cmd", FA)
    data = {"/crank_setpoint": bytes(TS.serialize_cdr(TS.types["std_msgs/msg/Float64"](data=1.5),
                                                       "std_msgs/msg/Float64")), "/cmd": float_array([1.0, 2.0])}
    topics = list(data)

    def run(start, stop):
        for i in range(start, stop):
            topic = topics[i % 2]
            w.write(topic, data[topic], i)

    tracemalloc.start()
    try:
        run(0, 20_000)
        base, chunks0 = tracemalloc.get_traced_memory()[0], w._n_chunks
        run(20_000, 200_000)
        grown, chunks = tracemalloc.get_traced_memory()[0] - base, w._n_chunks - chunks0
    finally:
        tracemalloc.stop()
    w.close()
    assert chunks > 1000
    assert grown / chunks < 150, f"{grown} B for {chunks} chunks"
    with Reader(tmp_path / "mem") as reader:
        assert reader.message_count == 200_000
