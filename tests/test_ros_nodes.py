"""The nodes as separate processes over real topics (DDS on loopback, one domain per test)."""

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from flexmech_ros.analysis import RecordedRun, loop_latency, missing_stamps
from flexmech_ros.bags import read_topics, recover
from flexmech_ros.core.pid import Pid
from flexmech_ros.core.plant import Plant
from flexmech_ros.launch import NodeGroup, ros_env, wait_for

pytestmark = pytest.mark.ros

from rosprobe import RosProbe, bag_bytes, diagnostic_status, stamp_s, start_recorded_plant  # noqa: E402


@pytest.fixture
def env(domain_id, tmp_path):
    e = ros_env(domain_id)
    assert e["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    return e


@pytest.fixture
def probe(domain_id):
    p = RosProbe(domain_id)
    yield p
    p.close()


def diagnostics_values(msgs, name="/plant_node: plant"):
    return diagnostic_status(msgs, name)


_t, _bag_bytes = stamp_s, bag_bytes


def test_closed_loop_three_processes_match_offline(env, tmp_path):
    """Plant, PID and recorder; a 0.02 rad set-point step from q = 0; judged from the bag."""
    bag = str(tmp_path / "run")
    with NodeGroup(env, log_dir=str(tmp_path)) as group:
        rec, _ = start_recorded_plant(group, bag)
        pid = group.start("pid_controller_node", {"setpoint": 0.0, "step_size": 0.02, "step_time": 1.0,
                                                  "publish_state": True})
        assert wait_for(lambda: "controlling" in pid.output(), 60), pid.output()
        time.sleep(7.0)                                # the step 1 s after the first measurement
        group.stop_all()
        assert rec.proc.returncode == 0, rec.output()
    run = RecordedRun(bag)
    assert missing_stamps(run.t) == 0, "gaps in /joint_states"
    assert missing_stamps(run.t_el) == 0, "gaps in /ground_truth/elastic_displacements"
    step_idx = np.flatnonzero(run.tau != 0.0)[0]
    t_step = run.t[step_idx]
    assert np.all(run.q[:step_idx] == 0.0), "the bag holds the rest before the step"
    live = run.while_controlled()
    t_live_end = run.t[live][-1]
    # (a loaded machine stretches simulated time: 3.96 s of the 6 s left were seen on CI)
    assert t_live_end - t_step > 3.5, "at least 3.5 s of closed loop after the step"
    tail = run.q[live & (run.t > t_live_end - 0.5)]
    assert abs(tail.mean() - 0.02) < 0.05 * 0.02, f"settles at {tail.mean():.5f} rad, set-point 0.02"
    # Offline: the same model and PID, sampled at the plant's 500 Hz publication, command applied
    # at the first physics step after the measurement (1 ms: the floor of the ROS loop latency).
    # The ROS loop runs at 1-3 ms (ros-bench); at the default gains (phase margin 24 deg) that
    # moves the response by a few % of the step: 15 % over the first 2 s after the step is the
    # tolerance. A process stalled by the OS for tens of ms during the transient moves it more;
    # then (measured from the stamps) only the settling above is judged.
    from flexmech_ros.nodes.pid_controller_node import PARAMETERS as PID

    plant, pid = Plant(damping_ratio=0.01), Pid(PID["kp"].default, 0.0, PID["kd"].default)
    q_off, tau_off = [], []
    for k in range(1, 5001):
        plant.step()                                   # state at t = k ms
        q_off.append(plant.q)
        tau_off.append(plant.tau)
        if k % 2 == 0:                                 # published at 500 Hz, answered within 1 ms
            plant.command([pid.update(0.02, plant.q, 2e-3)])
    q_off, t_off = np.array(q_off), np.arange(1, 5001) * 1e-3
    t_off_step = t_off[np.flatnonzero(np.array(tau_off) != 0.0)[0]]
    sel = (run.t >= t_step) & (run.t <= t_step + 2.0)
    q_interp = np.interp(run.t[sel] - t_step + t_off_step, t_off, q_off)
    err = np.abs(run.q[sel] - q_interp).max() / 0.02
    stamps, lat = loop_latency(run, 1e-3, with_stamps=True)
    lat = lat[(stamps >= t_step) & (stamps <= t_step + 2.0)]
    if lat.size and lat.max() > 0.02:
        pytest.skip(f"the OS stalled the loop by {lat.max() * 1e3:.0f} ms during the transient "
                    f"(difference from offline {err:.1%}); settling checked above")
    assert err < 0.15, f"ROS closed loop vs offline: max difference {err:.1%} of the step; plant {run.diagnostics}"


def test_plant_integrates_exactly_the_model(env, probe):
    """Torques sent at irregular times: the published state equals the core model replayed offline."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    js = probe.subscribe(JointState, "/joint_states", depth=5000)
    erls = probe.subscribe(JointState, "/ground_truth/erls", depth=5000)
    pub = probe.publisher(Float64MultiArray, "/effort_controller/commands")
    with NodeGroup(env) as group:
        group.start("plant_node", {"publish_rate": 1000.0, "command_timeout": 10.0, "damping_ratio": 0.0})
        assert probe.wait_for(lambda: len(js) > 50 and pub.get_subscription_count() > 0, 60)
        rng = np.random.default_rng(3)
        for _ in range(20):
            pub.publish(Float64MultiArray(data=[float(rng.uniform(-0.05, 0.05))]))
            time.sleep(float(rng.uniform(0.005, 0.03)))
        time.sleep(0.3)
    for msgs in (js, erls):
        stamps = np.array([_t(m) for m in msgs])
        assert np.all(np.diff(np.round(stamps / 1e-3)) == 1), "one message per physics step, no gaps"
    assert list(js[0].name) == ["crank_joint", "coupler_joint", "rocker_joint"] and list(erls[0].name) == ["crank_erls"]
    # The probe's two subscriptions match the plant one by one (either may hear the first
    # messages alone): pair them by stamp; every stamp both heard is one step of both topics.
    erls_q = {(m.header.stamp.sec, m.header.stamp.nanosec): m.position[0] for m in erls}
    pairs = [(m.effort[0], erls_q[(m.header.stamp.sec, m.header.stamp.nanosec)]) for m in js
             if (m.header.stamp.sec, m.header.stamp.nanosec) in erls_q]
    assert len(pairs) > 0.9 * min(len(js), len(erls)), "the two topics share their stamps"
    tau, q = (np.array(c) for c in zip(*pairs))
    assert tau[0] == 0.0 and q[0] == 0.0, "recording starts at rest, before the first command"
    replay = Plant()                      # at rest: the same state whatever the plant's sim time
    err = 0.0
    for k in range(1, len(tau)):
        replay.step(torque=tau[k])        # the torque the node applied over this step
        err = max(err, abs(replay.q - q[k]))
    assert err < 1e-12, f"replayed model differs from the node by {err:.2e} rad"


def test_bad_commands_rejected_and_plant_keeps_running(env, probe, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    js = probe.subscribe(JointState, "/joint_states")
    diag = probe.subscribe(DiagnosticArray, "/diagnostics")
    pub = probe.publisher(Float64MultiArray, "/effort_controller/commands")
    with NodeGroup(env, log_dir=str(tmp_path)) as group:
        plant = group.start("plant_node", {"diagnostics_rate": 5.0})
        assert probe.wait_for(lambda: len(js) > 10 and pub.get_subscription_count() > 0, 60)
        for data in ([math.nan], [math.inf]):
            pub.publish(Float64MultiArray(data=data))
        time.sleep(1.2)                                     # the warning is throttled to 1 per s
        for data in ([0.1, 0.2], []):
            pub.publish(Float64MultiArray(data=data))
        pub.publish(Float64MultiArray(data=[0.01]))
        assert probe.wait_for(lambda: int(diagnostics_values(diag)[1].get("commands_rejected", 0)) >= 4, 10)
        # the reason of the wrong-length ones: in /diagnostics (the log line is throttled to 1 per s,
        # which a loaded machine's delivery can make it share with the non-finite ones)
        assert probe.wait_for(lambda: any("must hold 1 value(s)" in st.message for m in diag for st in m.status),
                              10), [st.message for m in diag[-5:] for st in m.status]
        n = len(js)
        time.sleep(0.5)
        assert len(js) > n + 100, "plant keeps publishing"
        assert all(math.isfinite(v) for m in js for v in m.position)
        assert plant.alive()
        _, d = diagnostics_values(diag)
        assert int(d["commands_accepted"]) >= 1 and d["fault"] == ""
        assert "must hold 1 value(s)" in d["last_rejection"], d     # kept after its reports
        plant.stop()
        log = plant.output()
        assert "command rejected: command must be finite" in log, log


def test_controller_killed_watchdog_zeroes_torque(env, probe):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    js = probe.subscribe(JointState, "/joint_states")
    diag = probe.subscribe(DiagnosticArray, "/diagnostics")
    with NodeGroup(env) as group:
        group.start("plant_node", {"diagnostics_rate": 5.0, "command_timeout": 0.05})
        pid = group.start("pid_controller_node", {"step_size": 0.02, "step_time": 0.2})
        assert probe.wait_for(lambda: any(m.effort[0] != 0.0 for m in js[-50:]), 60), "controller drives"
        pid.signal(signal.SIGKILL)
        pid.proc.wait()
        n = len(js)
        assert probe.wait_for(lambda: len(js) > n + 200, 10)
        assert all(m.effort[0] == 0.0 for m in js[-100:]), "zero torque after the watchdog"
        assert probe.wait_for(lambda: int(diagnostics_values(diag)[1].get("watchdog_trips", 0)) >= 1, 5)
        st, _ = diagnostics_values(diag)
        assert st.level == st.WARN and "watchdog" in st.message


def test_parameters_validated_with_reason_and_reset(env, probe):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import Trigger

    js = probe.subscribe(JointState, "/joint_states")
    erls = probe.subscribe(JointState, "/ground_truth/erls")
    pub = probe.publisher(Float64MultiArray, "/effort_controller/commands")
    with NodeGroup(env) as group:
        group.start("plant_node", {"command_timeout": 5.0})
        assert probe.wait_for(lambda: len(js) > 10 and pub.get_subscription_count() > 0, 60)
        bad = probe.set_parameters("plant_node", torque_limit=-1.0)[0]
        assert not bad.successful and "torque_limit" in bad.reason, bad.reason
        ro = probe.set_parameters("plant_node", physics_dt=0.002)[0]
        assert not ro.successful and "read-only" in ro.reason, ro.reason
        ok = probe.set_parameters("plant_node", torque_limit=0.5)[0]
        assert ok.successful
        pub.publish(Float64MultiArray(data=[5.0]))          # saturates at the new 0.5 N m
        assert probe.wait_for(lambda: js[-1].effort[0] == 0.5, 5), "saturation at the torque limit"
        assert probe.wait_for(lambda: erls[-1].position[0] > 0.05, 10)
        pub.publish(Float64MultiArray(data=[0.0]))
        res = probe.call(Trigger, "/plant_node/reset", Trigger.Request())
        t_reply = time.time()
        assert res.success
        assert probe.wait_for(lambda: _t(erls[-1]) > t_reply + 0.1, 5)
        after = [m for m in erls if _t(m) > t_reply]      # the reply comes after the reset is done
        assert after and all(m.position[0] == 0.0 and m.velocity[0] == 0.0 for m in after)


def test_a_fault_latches_and_the_device_keeps_reporting(env, probe):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import Trigger

    js = probe.subscribe(JointState, "/joint_states", depth=5000)
    diag = probe.subscribe(DiagnosticArray, "/diagnostics")
    pub = probe.publisher(Float64MultiArray, "/effort_controller/commands")
    with NodeGroup(env) as group:
        plant = group.start("plant_node", {"torque_limit": 1e4, "command_timeout": 10.0, "diagnostics_rate": 5.0})
        assert probe.wait_for(lambda: len(js) > 10 and pub.get_subscription_count() > 0, 60)
        pub.publish(Float64MultiArray(data=[1e4]))           # a controller gone mad
        assert probe.wait_for(lambda: diagnostics_values(diag)[1].get("fault", ""), 10)
        st, d = diagnostics_values(diag)
        assert st.level == st.ERROR and "fault at t" in st.message and "~/reset" in st.message, st.message
        assert d["status"] == "faulted"
        n = len(js)
        time.sleep(1.0)
        held = js[n:]
        assert len(held) > 300, f"only {len(held)} joint states in 1 s while faulted"
        assert all(m.effort[0] == 0.0 and all(v == 0.0 for v in m.velocity) for m in held), "held, zero torque"
        assert all(math.isfinite(v) for m in js for v in m.position), "no garbage published"
        assert plant.alive()
        pub.publish(Float64MultiArray(data=[0.0]))
        assert probe.call(Trigger, "/plant_node/reset", Trigger.Request()).success
        n = len(js)
        assert probe.wait_for(lambda: len(js) > n + 50, 10), "running again after reset"
        assert probe.wait_for(lambda: diagnostics_values(diag)[1].get("status") in ("running", "watchdog"), 5)
    stamps = np.array([_t(m) for m in js])
    steps = np.round(np.diff(stamps) / 2e-3)
    assert np.all(steps >= 1), "stamps never stand still or go back (fault, reset)"
    assert np.abs(np.diff(stamps) - 2e-3 * steps).max() < 1e-6, "stamps are dt multiples apart"


def test_invalid_startup_parameter_is_one_line_exit_2(env):
    r = subprocess.run([sys.executable, "-m", "flexmech_ros.nodes.plant_node", "--ros-args", "-p",
                        "physics_dt:=-0.001"], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].startswith("plant_node: error: ")
    assert "physics_dt" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=["SIGINT", "SIGTERM", "SIGKILL"])
def test_recorder_keeps_what_it_has(env, tmp_path, sig):
    bag = str(tmp_path / "rec")
    with NodeGroup(env, log_dir=str(tmp_path)) as group:
        group.start("plant_node")
        rec = group.start("recorder_node", {"output": bag, "chunk_size_kb": 16})
        assert wait_for(lambda: _bag_bytes(bag) > 100_000, 60)
        time.sleep(1.0)
        rec.signal(sig)
        rec.proc.wait(timeout=20)
    if sig == signal.SIGKILL:
        fixed = str(tmp_path / "fixed")
        n = recover(bag, fixed)
        assert n > 1000, f"recovered only {n} messages"
        before = {f: (tmp_path / "rec" / f).read_bytes() for f in os.listdir(bag)}
        r = subprocess.run([sys.executable, "-m", "flexmech_ros.cli.main", "bag-recover", bag, "--out", bag],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and "error" in r.stderr, "recovering onto the input is refused"
        assert {f: (tmp_path / "rec" / f).read_bytes() for f in os.listdir(bag)} == before, "input unchanged"
        r = subprocess.run([sys.executable, "-m", "flexmech_ros.cli.main", "bag-recover", bag, "--out",
                            str(tmp_path / "cli")], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0 and f"recovered {n} messages" in r.stdout, r.stdout + r.stderr
        from rosbags.rosbag2 import Reader

        with Reader(tmp_path / "cli") as reader:          # a rosbag2 directory with its metadata
            assert reader.message_count == n
        data = read_topics(fixed)
        st = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for _, m in data["/joint_states"]])
        assert missing_stamps(st) == 0, "recovered messages are complete, without holes"
        return
    assert rec.proc.returncode == 0, rec.output()
    data = read_topics(bag)
    out = rec.output()
    for topic in ("/joint_states", "/ground_truth/elastic_displacements"):
        assert f"{topic}: {len(data[topic])}" in out, f"counts at exit match the bag ({topic}): {out}"
    st = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for _, m in data["/joint_states"]])
    assert missing_stamps(st) == 0, f"{missing_stamps(st)} missing of {len(st)}; {out}"


def test_demo_command_writes_bag_plot_and_summary(env, tmp_path):
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "flexmech_ros.cli.main", "demo", "--duration", "4", "--out", str(out),
                        "--json"], env=env, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert (out / "run" / "metadata.yaml").exists() and (out / "run.png").exists() and (out / "summary.json").exists()
    assert summary["messages"]["/joint_states"] > 1000 and summary["joint_states_missing"] == 0
    assert summary["failures"] == [] and summary["recorder_lost"] == {} and summary["plant_faults"] == 0
    assert 0 < summary["overshoot_pct"] < 200
    r = subprocess.run([sys.executable, "-m", "flexmech_ros.cli.main", "bag-plot", str(out / "run"), "--out",
                        str(tmp_path / "p.png")], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and (tmp_path / "p.png").stat().st_size > 10_000, r.stderr


def test_sim_clock_faster_than_real_time(env, probe, tmp_path):
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from diagnostic_msgs.msg import DiagnosticArray

    clock = probe.subscribe(Clock, "/clock")
    js = probe.subscribe(JointState, "/joint_states")
    diag = probe.subscribe(DiagnosticArray, "/diagnostics")
    with NodeGroup(env, log_dir=str(tmp_path)) as group:
        plant = group.start("plant_node", {"publish_clock": True, "real_time_factor": 3.0, "publish_rate": 100.0,
                                           "diagnostics_rate": 5.0})
        assert probe.wait_for(lambda: len(clock) > 20, 60), plant.output()
        c0, w0 = clock[-1].clock, time.monotonic()
        time.sleep(2.0)
        c1, w1 = clock[-1].clock, time.monotonic()
        time.sleep(0.5)
    sim = (c1.sec - c0.sec) + (c1.nanosec - c0.nanosec) * 1e-9
    ratio = sim / (w1 - w0)
    assert ratio < 3.3, f"simulated {sim:.2f} s in {w1 - w0:.2f} s of wall time"
    if ratio < 2.0:         # the machine could not give it 3x: then the plant says so
        assert float(diagnostics_values(diag)[1]["stretched_s"]) > 0, f"ratio {ratio:.2f}, nothing reported"
    assert js[-1].header.stamp.sec < 1e6, "stamps are simulation time from 0 with /clock"


def test_recorder_splits_files_and_each_is_readable(env, tmp_path):
    bag = str(tmp_path / "split")
    with NodeGroup(env, log_dir=str(tmp_path)) as group:
        group.start("plant_node")
        rec = group.start("recorder_node", {"output": bag, "split_size_mb": 0.1, "chunk_size_kb": 8})
        assert wait_for(lambda: os.path.exists(os.path.join(bag, "split_2.mcap")), 60), rec.output()
        group.stop_all()
    files = sorted((tmp_path / "split").glob("split_*.mcap"))
    stamps = [_t(m) for _, m in read_topics(bag)["/joint_states"]]
    assert len(files) >= 3 and missing_stamps(np.sort(stamps)) == 0, "splits hold the whole sequence"
    import yaml

    with open(os.path.join(bag, "metadata.yaml")) as fh:
        meta = yaml.safe_load(fh)["rosbag2_bagfile_information"]
    assert meta["relative_file_paths"] == [f.name for f in files], "metadata lists every split"


def test_linear_model_plant_over_ros(env, probe):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    js = probe.subscribe(JointState, "/joint_states")
    erls = probe.subscribe(JointState, "/ground_truth/erls")
    pub = probe.publisher(Float64MultiArray, "/effort_controller/commands")
    with NodeGroup(env) as group:
        group.start("plant_node", {"model": "linear", "initial_q": 0.78, "command_timeout": 5.0})
        assert probe.wait_for(lambda: len(erls) > 10 and pub.get_subscription_count() > 0, 60)
        assert all(m.position[0] == 0.78 for m in erls), "at rest at q_e without torque"
        pub.publish(Float64MultiArray(data=[0.02]))
        assert probe.wait_for(lambda: erls[-1].position[0] > 0.79, 10), "the linearized plant moves under torque"
        assert js[-1].effort[0] == 0.02


def test_pid_timer_trigger_publishes_at_its_rate(env, probe):
    from std_msgs.msg import Float64MultiArray

    cmds = probe.subscribe(Float64MultiArray, "/effort_controller/commands")
    with NodeGroup(env) as group:
        group.start("plant_node", {"publish_rate": 100.0, "elastic_rate": 50.0})
        group.start("pid_controller_node", {"trigger": "timer", "rate": 200.0, "step_size": 0.02,
                                            "step_time": 0.1})
        assert probe.wait_for(lambda: len(cmds) > 20, 60)
        n0, t0 = len(cmds), time.monotonic()
        time.sleep(2.0)
        rate = (len(cmds) - n0) / (time.monotonic() - t0)
    assert 150 < rate < 230, f"{rate:.0f} commands/s at rate 200 Hz (measurements at 100 Hz: held and repeated)"
    assert any(m.data[0] != 0.0 for m in cmds), "the step drives the crank"


def test_a_second_interrupt_does_not_cut_a_workers_shutdown_short():
    """A Ctrl-C that lands in the join of Worker.stop (the process was already shutting down)
    is absorbed: the thread is still asked to end and waited for."""
    import types

    from flexmech_ros.nodes.common import Worker

    node = types.SimpleNamespace(context=types.SimpleNamespace(ok=lambda: True, try_shutdown=lambda: None))
    worker = Worker(node, lambda stopping: stopping.wait(), "test_worker")
    join, calls = worker.thread.join, []

    def interrupted_join(timeout=None):
        calls.append(timeout)
        if len(calls) == 1:
            raise KeyboardInterrupt
        return join(timeout)

    worker.thread = types.SimpleNamespace(is_alive=worker.thread.is_alive, join=interrupted_join)
    worker.stop(timeout=5.0)
    assert len(calls) == 2 and not worker.thread.is_alive() and not worker.failed
