"""The plant as a ROS 2 device, tried from outside with plain rclpy (one domain per test)."""

import io
import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from flexmech_ros.analysis import missing_stamps
from flexmech_ros.bags import read_topics
from flexmech_ros.launch import NodeGroup, ros_env, wait_for

pytestmark = pytest.mark.ros

from rosprobe import RosProbe, diagnostic_status, stamp_s, start_recorded_plant  # noqa: E402  (after the conftest)

JOINTS = ["crank_joint", "coupler_joint", "rocker_joint"]


@pytest.fixture
def env(domain_id):
    return ros_env(domain_id)


@pytest.fixture
def probe(domain_id):
    p = RosProbe(domain_id)
    yield p
    p.close()


_t, _status = stamp_s, diagnostic_status


def test_ros_time_stamps_any_qos_and_a_wrong_type_publisher_named(env, probe, domain_id, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64, Float64MultiArray

    lag = []
    js = []

    def on_js(msg):
        lag.append(time.time() - _t(msg))
        js.append(msg)

    probe.node.create_subscription(JointState, "/joint_states", on_js, qos_profile_sensor_data)
    diag = probe.subscribe(DiagnosticArray, "/diagnostics")
    best_effort = probe.node.create_publisher(Float64MultiArray, "/effort_controller/commands",
                                              QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    with NodeGroup(env, log_dir=str(tmp_path)) as group:
        plant = group.start("plant_node", {"diagnostics_rate": 5.0, "command_timeout": 5.0})
        assert probe.wait_for(lambda: len(js) > 500, 60), "a sensor-data (best effort) subscriber is served"
        assert list(js[-1].name) == JOINTS, "joint_states holds the physical joints only"
        assert probe.wait_for(lambda: best_effort.get_subscription_count() > 0, 10)
        for _ in range(5):
            best_effort.publish(Float64MultiArray(data=[0.01]))
            time.sleep(0.05)
        assert probe.wait_for(lambda: int(_status(diag, "/plant_node: plant")[1].get("commands_accepted", 0)) >= 1, 10), \
            "a best-effort controller is heard"
        other = RosProbe(domain_id, name="wrong_typed")  # one participant holds one type per topic
        try:
            wrong = other.node.create_publisher(Float64, "/effort_controller/commands", 10)
            wrong.publish(Float64(data=1.0))
            assert probe.wait_for(lambda: "/wrong_typed (std_msgs/msg/Float64)" in _status(
                diag, "/plant_node: plant")[1].get("wrong_type_publishers", ""), 10), "the wrong-type publisher is named"
            st, d = _status(diag, "/plant_node: plant")
            assert st.level == st.WARN and "/wrong_typed" in st.message and "std_msgs/msg/Float64" in st.message
            time.sleep(1.0)
        finally:
            other.close()
    assert "ignored publishers of another type" in plant.output()
    # the exit summary is strict JSON: what was not measured (no lockstep here) is null, not NaN
    line = next(x for x in plant.output().splitlines() if x.startswith("plant_node summary: "))
    summary = json.loads(line.split(": ", 1)[1], parse_constant=lambda c: pytest.fail(f"{c} in {line}"))
    assert summary["lockstep_answer_us_p50"] is None and summary["sim_time_s"] > 1.0, summary
    assert math.isfinite(float(d["real_time_factor"]))
    # publication - stamp (the plant's own figure) and receipt - stamp: ROS time close to now()
    # (not simulated time from 0); generous: a slow machine lags ms, and an overloaded one (the
    # tests run in parallel) stretches time: the stamps then lag now() by the time it dropped
    stretched = float(d["stretched_s"])
    assert float(d["stamp_lag_us_p99"]) < 50_000 + 1e6 * stretched, d
    # (a semantic check: simulated time from 0 would be off by decades; the speed itself is
    # `flexmech ros-bench`'s. 10 ms here failed once on a loaded CI machine: 12.2 ms p50.)
    lag = np.array(lag[100:])
    assert np.percentile(lag, 50) < 0.1 + stretched, \
        f"stamps track now(): p50 {np.percentile(lag, 50) * 1e3:.2f} ms, time stretched {stretched} s"


def test_typed_parameters_with_ranges_at_runtime_and_startup(env, probe):
    from diagnostic_msgs.msg import DiagnosticArray

    diag = probe.subscribe(DiagnosticArray, "/diagnostics")
    with NodeGroup(env) as group:
        group.start("plant_node", {"diagnostics_rate": 5.0})
        assert probe.wait_for(lambda: _status(diag, "/plant_node: plant")[0] is not None, 60)
        for value, words in ((True, "must be a number"), ("abc", "must be a number"), (-1.0, "-1.0"),
                             (0, "> 0"), (0.0, "> 0")):
            res = probe.set_parameters("plant_node", torque_limit=value)[0]
            assert not res.successful and "torque_limit" in res.reason and words in res.reason, (value, res.reason)
        assert probe.set_parameters("plant_node", torque_limit=3)[0].successful, "an integer sets a float"
        res = probe.set_parameters("plant_node", marker_rate=5000.0)[0]
        assert not res.successful and "marker_rate" in res.reason
        res = probe.set_parameters("plant_node", physics_dt=0.002)[0]
        assert not res.successful and "read-only" in res.reason.lower()
        # a watchdog no command could satisfy (an outside trial's 1e-9 s tripped it 129 times in 4 s)
        res = probe.set_parameters("plant_node", command_timeout=1e-9)[0]
        assert not res.successful and "at least one physics step" in res.reason, res.reason
        assert probe.set_parameters("plant_node", use_sim_time=True)[0].successful
        n = len(diag)
        assert probe.wait_for(lambda: len(diag) > n + 5, 5), "diagnostics go on with use_sim_time"
    for arg, words in (("torque_limit:=true", "torque_limit = True rejected"),
                       ("overload_policy:=fast", "overload_policy = 'fast' rejected"),
                       ("physics_dt:=0", "physics_dt")):
        r = subprocess.run([sys.executable, "-m", "flexmech_ros.nodes.plant_node", "--ros-args", "-p", arg],
                           env=env, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr, (arg, r.stderr)


# which sections of a parameter file rclpy gave a node, measured (Jazzy): node 'nodex' at the
# root, in /ns, in /a/b, and renamed 'other'
SECTIONS = {"nodex": {"/nodex"}, "/nodex": {"/nodex"}, "/**": {"/nodex", "/ns/nodex", "/a/b/nodex", "/other"},
            "/ns/nodex": {"/ns/nodex"}, "/ns/*": {"/ns/nodex"}, "ns/nodex": {"/ns/nodex"},
            "/**/nodex": {"/nodex", "/ns/nodex", "/a/b/nodex"}, "/*/nodex": {"/ns/nodex"}}


def test_a_parameter_file_without_a_section_for_the_node_is_named(tmp_path):
    from flexmech_ros.nodes.common import _applies, params_files_without_section

    for section, nodes in SECTIONS.items():
        for fqn in ("/nodex", "/ns/nodex", "/a/b/nodex", "/other"):
            assert _applies(section, fqn) == (fqn in nodes), (section, fqn)
    typo, good = tmp_path / "typo.yaml", tmp_path / "good.yaml"
    typo.write_text("plant_nodee:\n  ros__parameters: {torque_limit: 1.0}\n")
    good.write_text("/**:\n  ros__parameters: {use_sim_time: false}\n")
    argv = ["plant_node", "--params-file", str(good), "--ros-args", "--params-file", str(typo),
            "-p", "gravity:=true", "--params-file", str(good), "--", "--params-file", str(typo)]
    assert params_files_without_section(argv, "/plant_node") == [(str(typo), ["plant_nodee"])]
    assert params_files_without_section(argv[:4], "/plant_node") == []


def test_parameter_descriptors_carry_the_ranges():
    from flexmech_ros.nodes.plant_node import PARAMETERS

    d = PARAMETERS["torque_limit"].descriptor("torque_limit")
    assert d.floating_point_range[0].from_value == 0.0 and "> 0" in d.additional_constraints
    d = PARAMETERS["state_history"].descriptor("state_history")
    assert d.integer_range[0].from_value == 1


def test_start_paused_robot_description_and_urdf_joints(env, probe):
    import yourdfpy
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, String
    from std_srvs.srv import Trigger

    js = probe.subscribe(JointState, "/joint_states")
    erls = probe.subscribe(JointState, "/ground_truth/erls")
    pub = probe.publisher(Float64MultiArray, "/effort_controller/commands")
    with NodeGroup(env) as group:
        group.start("plant_node", {"start_paused": True, "command_timeout": 5.0})
        assert probe.wait_for(lambda: len(js) > 50 and pub.get_subscription_count() > 0, 60)
        desc = []                        # subscribed late: transient local delivers the URDF anyway
        probe.node.create_subscription(String, "/robot_description", desc.append,
                                       QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        pub.publish(Float64MultiArray(data=[0.5]))
        time.sleep(0.3)
        assert all(m.position[0] == 0.0 for m in erls), "paused: held at rest"
        res = probe.call(Trigger, "/plant_node/start", Trigger.Request())
        assert res.success and res.message == "started"
        pub.publish(Float64MultiArray(data=[0.5]))
        assert probe.wait_for(lambda: erls[-1].position[0] > 0.01, 5), "moves once started"
        assert probe.wait_for(lambda: desc, 10), "robot_description received"
    urdf = yourdfpy.URDF.load(io.StringIO(desc[0].data), build_scene_graph=True, load_meshes=False)
    movable = [j.name for j in urdf.robot.joints if j.type != "fixed"]
    assert movable == list(js[0].name) == JOINTS


def test_the_two_link_arm_as_a_device(env, probe, tmp_path):
    """The arm's plant node (two inputs, the exact step): its joints and ERLS coordinates by the
    YAML's names, a command of two torques moves it, its URDF."""
    import yourdfpy
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, String

    from flexmech_ros.core.mechanism import config_dir

    js = probe.subscribe(JointState, "/joint_states")
    erls = probe.subscribe(JointState, "/ground_truth/erls")
    pub = probe.publisher(Float64MultiArray, "/effort_controller/commands")
    desc = []
    probe.node.create_subscription(String, "/robot_description", desc.append,
                                   QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    with NodeGroup(env, log_dir=str(tmp_path)) as group:
        plant = group.start("plant_node", {"mechanism_config": os.path.join(config_dir(), "two_link_arm.yaml"),
                                           "command_timeout": 5.0})
        assert probe.wait_for(lambda: len(js) > 50 and pub.get_subscription_count() > 0, 60), plant.output()
        pub.publish(Float64MultiArray(data=[0.05, 0.0]))
        assert probe.wait_for(lambda: erls[-1].position[0] > 0.005, 10), "the shoulder torque turns the arm"
        assert probe.wait_for(lambda: desc, 10), "robot_description received"
    assert list(js[-1].name) == ["shoulder_joint", "elbow_joint"]
    assert list(erls[-1].name) == ["upper_arm_erls", "forearm_erls"]
    urdf = yourdfpy.URDF.load(io.StringIO(desc[0].data), build_scene_graph=True, load_meshes=False)
    assert [j.name for j in urdf.robot.joints if j.type != "fixed"] == ["shoulder_joint", "elbow_joint"]


def test_two_namespaced_plants_and_one_recorder(env, probe, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from std_msgs.msg import String

    diag = probe.subscribe(DiagnosticArray, "/diagnostics")
    desc = {}
    for ns in ("r1", "r2"):
        probe.node.create_subscription(String, f"/{ns}/robot_description", lambda m, ns=ns: desc.setdefault(ns, m.data),
                                       QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    bag = str(tmp_path / "both")
    topics = [f"/{ns}/{t}" for ns in ("r1", "r2") for t in ("joint_states", "ground_truth/erls",
                                                           "effort_controller/commands")]
    with NodeGroup(env, log_dir=str(tmp_path)) as group:
        rec = group.start("recorder_node", {"output": bag, "topics": topics})
        assert wait_for(lambda: "subscribed to" in rec.output(), 60), rec.output()
        for ns, step in (("r1", 0.02), ("r2", -0.03)):
            group.start("plant_node", {"publish_rate": 100.0}, ns=ns)     # light enough for 2 cores
            group.start("pid_controller_node", {"setpoint": 0.0, "step_size": step, "step_time": 0.5}, ns=ns)
        assert probe.wait_for(lambda: all(_status(diag, f"/{ns}/plant_node: plant")[0] for ns in ("r1", "r2")), 90)
        time.sleep(5.0)
        t_stop = time.time()
        group.stop_all()
    data = read_topics(bag)
    for ns, step in (("r1", 0.02), ("r2", -0.03)):
        erls = data[f"/{ns}/ground_truth/erls"]
        q = np.array([m.position[0] for _, m in erls if t_stop - 1.5 < _t(m) < t_stop - 0.5])
        assert q.size > 50 and abs(q.mean() - step) < 0.1 * abs(step), f"{ns} holds its own set-point: {q.mean()}"
        assert missing_stamps(np.array([_t(m) for _, m in data[f"/{ns}/joint_states"]])) == 0
        assert f'link name="{ns}/crank"' in desc[ns] and f'link name="{ns}/world"' in desc[ns], "frames apart"


def test_a_stalled_recorder_loses_none_of_the_plants_messages(env, probe, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray

    diag = probe.subscribe(DiagnosticArray, "/diagnostics")
    bag = str(tmp_path / "stall")
    with NodeGroup(env, log_dir=str(tmp_path)) as group:
        rec, _ = start_recorded_plant(group, bag)
        pid = group.start("pid_controller_node", {"step_size": 0.02})
        assert wait_for(lambda: "controlling" in pid.output(), 60), pid.output()
        # the recorder takes the PID's commands before it stalls (in a loaded CI run it had not
        # matched their publisher yet: the commands of the stall were never its to lose)
        assert probe.wait_for(lambda: int(_status(diag, "/recorder_node: recorder")[1].get(
            "count /effort_controller/commands", 0)) > 0, 30), rec.output()
        time.sleep(1.0)
        rec.signal(signal.SIGSTOP)
        time.sleep(5.0)
        rec.signal(signal.SIGCONT)
        time.sleep(3.0)
        group.stop_all()
        assert rec.proc.returncode == 0, rec.output()
    assert "no gaps" in rec.output(), rec.output()[-1500:]
    data = read_topics(bag)
    for topic in ("/joint_states", "/ground_truth/erls", "/ground_truth/elastic_displacements"):
        st = np.array([_t(m) for _, m in data[topic]])
        received = np.array([t for t, _ in data[topic]]) * 1e-9
        assert np.diff(received).max() > 4.0, f"{topic}: the stall is inside the recording"
        assert missing_stamps(st) == 0, f"{topic}: {missing_stamps(st)} lost in the stall"
    ns = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in data["/joint_states"]])
    assert set(np.diff(ns).tolist()) == {2_000_000}, "stamps exactly 2 ms apart, in integer nanoseconds"
    assert len(data["/effort_controller/commands"]) > 2000, "the PID's commands, through the stall too"


def test_a_stalled_plant_reports_the_stretch_once_and_then_is_ok_again(env, probe, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    diag = probe.subscribe(DiagnosticArray, "/diagnostics")
    with NodeGroup(env, log_dir=str(tmp_path)) as group:
        plant = group.start("plant_node", {"diagnostics_rate": 4.0, "command_timeout": 1e3})
        assert probe.wait_for(lambda: len(diag) > 2, 60), plant.output()
        plant.signal(signal.SIGSTOP)
        time.sleep(1.5)
        plant.signal(signal.SIGCONT)
        time.sleep(3.0)
    statuses = [(st.level, st.message, float({kv.key: kv.value for kv in st.values}["stretched_s"]))
                for m in diag for st in m.status if st.name == "/plant_node: plant"]
    stall = [i for i, (_, msg, _) in enumerate(statuses) if "behind now()" in msg]
    assert stall and statuses[stall[0]][2] > 1.0, statuses
    after = statuses[stall[-1] + 1:]
    assert len(after) >= 6 and all(level == DiagnosticStatus.OK for level, _, _ in after[-6:]), \
        "the stretch is reported when it grows, not forever: the stamps keep it, they never jump"
    assert all(st == statuses[-1][2] for _, _, st in after), "no stretching after the stall"


@pytest.mark.parametrize("node", ["plant_node", "pid_controller_node", "lqg_controller_node", "recorder_node"])
def test_parameter_files_list_every_parameter_with_its_default(node):
    import importlib

    import yaml

    table = importlib.import_module(f"flexmech_ros.nodes.{node}").PARAMETERS
    with open(os.path.join(os.path.dirname(__file__), "..", "config", f"{node}.yaml")) as fh:
        values = yaml.safe_load(fh)[node]["ros__parameters"]
    assert list(values) == list(table)
    for name, spec in table.items():
        value, default = spec.check(name, values[name]), spec.default
        same = value == default or (isinstance(default, float) and math.isnan(default) and math.isnan(value))
        assert same, f"{node}.yaml: {name} = {value!r}, the node's default {default!r}"


@pytest.mark.parametrize("args, message", [
    (["feedback_joint:=[shoulder_joint, elbow_erls]"], "all ERLS coordinates (ground_truth/erls) or all joints"),
    (["feedback_joint:=[shoulder_joint, elbow_joint]", "kp:=[1.0, 2.0, 3.0]"],
     "parameter kp has 3 values for 2 motor(s) (feedback_joint: shoulder_joint, elbow_joint): give one or 2"),
])
def test_the_pid_node_refuses_per_motor_parameters_that_do_not_fit(env, args, message):
    cmd = [sys.executable, "-m", "flexmech_ros.nodes.pid_controller_node", "--ros-args"]
    for a in args:
        cmd += ["-p", a]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and message in r.stderr, r.stderr


def test_unknown_parameter_is_refused_by_name(env):
    r = subprocess.run([sys.executable, "-m", "flexmech_ros.nodes.pid_controller_node", "--ros-args", "-p",
                        "kpp:=3.0"], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unknown parameter(s) kpp" in r.stderr and "kp, ki" in r.stderr, r.stderr


def test_a_full_disk_ends_the_recorder_with_one_error_and_a_readable_bag(env, tmp_path):
    mnt = tmp_path / "small"
    mnt.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=400k", "tmpfs", str(mnt)],
                                           capture_output=True).returncode != 0:
        pytest.skip("mounting a small tmpfs is not permitted here (the ENOSPC writer is tested in test_bags)")
    try:
        bag = str(mnt / "full")
        with NodeGroup(env, log_dir=str(tmp_path)) as group:
            group.start("plant_node")
            rec = group.start("recorder_node", {"output": bag, "chunk_size_kb": 32})
            assert wait_for(lambda: not rec.alive(), 90), "the recorder ends when the disk is full"
        out = rec.output()
        assert rec.proc.returncode == 1, out[-2000:]
        errors = [ln for ln in out.splitlines() if ln.startswith("recorder_node: error:")]
        assert len(errors) == 1 and "disk is full" in errors[0] and "Traceback" not in out, out[-2000:]
        from rosbags.rosbag2 import Reader

        with Reader(bag) as reader:                  # metadata written, every counted message readable
            n = sum(1 for _ in reader.messages())
            assert n > 100 and reader.message_count == n
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_lockstep_takes_no_malformed_command_as_the_answer(env, probe, tmp_path):
    """Lockstep: a controller answers every joint_states message with a one-value command too
    long (rejected and reported) and then the valid one; every tenth message it sends only the
    malformed one. The malformed commands answer nothing: the plant waits for a valid one, or for
    the timeout (counted), and reports every rejection."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    seen = []
    pub = probe.node.create_publisher(Float64MultiArray, "/effort_controller/commands",
                                      QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))

    def answer(msg):
        seen.append(stamp_s(msg))
        pub.publish(Float64MultiArray(data=[0.0, 0.0]))            # two values: one input
        if len(seen) % 10:
            pub.publish(Float64MultiArray(data=[0.01]))

    probe.node.create_subscription(JointState, "/joint_states", answer, 100)
    diag = probe.subscribe(DiagnosticArray, "/diagnostics")
    with NodeGroup(env, log_dir=str(tmp_path)) as group:
        group.start("plant_node", {"lockstep": True, "lockstep_timeout": 0.2, "diagnostics_rate": 5.0})
        assert probe.wait_for(lambda: len(seen) >= 60, 90), "lockstep runs on"
        assert probe.wait_for(lambda: int(_status(diag, "/plant_node: plant")[1].get("commands_rejected", 0)) >= 30, 20)
        st, d = _status(diag, "/plant_node: plant")
    assert int(d["lockstep_timeouts"]) >= 3                 # the messages answered by a malformed one only
    assert "command must hold 1 value(s)" in st.message
    assert np.all(np.diff(seen) > 0)
