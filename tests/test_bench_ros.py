"""The controller test bench over ROS: lockstep determinism, verdicts, controllers that fail."""

import os
import subprocess
import sys

import numpy as np
import pytest
import yaml

from flexmech_ros.launch import ros_env, wait_for

pytest.importorskip("rclpy")
pytestmark = pytest.mark.ros

PID = f"{sys.executable} -m flexmech_ros.nodes.pid_controller_node"
SHORT = {"scenario": {
    "name": "short_step", "duration": 1.0,
    "setpoints": {"crank_joint": {"segments": [{"type": "step", "time": 0.2, "value": 0.1}]}},
    "disturbances": [{"type": "torque_pulse", "time": 0.7, "duration": 0.01, "torque": 0.3}],
    "criteria": {"rise_time": {"max": 0.2}, "overshoot": {"max": 60.0}, "peak_torque": {"max": 2.0},
                 "residual_vibration_rms": {"point": {"link": "coupler", "position": 0.264}, "max": 1e-4}}}}


@pytest.fixture
def short(tmp_path):
    path = tmp_path / "short_step.yaml"
    path.write_text(yaml.safe_dump(SHORT))
    return str(path)


def _plant_topics(bag, duration):
    """Payloads and stamps of the plant's state topics and the commands (the PID's controller
    state: each command with its measurement's stamp; the recorder may miss a controller's
    first unstamped commands while discovery matches it) over the scenario's duration (the
    processes stop a little later, at a wall time); not diagnostics or logs."""
    from flexmech_ros.bags import iter_messages

    keep = {"/joint_states", "/ground_truth/joint_states", "/ground_truth/erls",
            "/ground_truth/elastic_displacements", "/pid_controller_node/controller_state", "/crank_setpoint",
            "/sensors/encoders", "/sensors/strain"}
    out = {}
    for topic, _, m in iter_messages(bag):
        if topic in keep and (not hasattr(m, "header") or m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
                              <= duration + 1e-9):
            out.setdefault(topic, []).append(repr(m))
    return out


def test_lockstep_is_bit_identical_twice_and_equals_the_offline_run(flexmech_scenario, short):
    from flexmech_ros.bench.offline import PidController, run_offline
    from flexmech_ros.bench.scenario import load_scenario

    pid = PID + " --ros-args -p publish_state:=true"
    a = flexmech_scenario(short, pid)
    b = flexmech_scenario(short, pid)
    assert a.info["real_time_factor"] > 0 and a.info["commands"] >= 500

    log = open(os.path.join(os.path.dirname(a.info["bag"]), "recorder_node.log")).read()
    assert "no gaps" in log and "LOST" not in log, "no false gaps on /diagnostics (plant and recorder publish it)"
    ta, tb = _plant_topics(a.info["bag"], 1.0), _plant_topics(b.info["bag"], 1.0)
    assert sorted(ta) == sorted(tb) and len(ta["/joint_states"]) == 501
    assert [m.split("data=")[1].split(",")[0] for m in ta["/crank_setpoint"]] == ["0.0", "0.1"], \
        "the set-point when it changes (and once a second unchanged)"
    # a timeout or two while discovery matches the controller to the plant's first messages (at
    # rest, zero torque either way); none after it: the topics below are identical
    assert a.info["lockstep_timeouts"] <= 3 and b.info["lockstep_timeouts"] <= 3
    # the harness starts the plant once the recorder has matched the controller's publishers (a CI
    # run under load lost 36 controller states before it did)
    state = "/pid_controller_node/controller_state"
    ca, cb = ta.pop(state), tb.pop(state)
    assert min(len(ca), len(cb)) >= 499
    common, other = [m for m in ca if m in set(cb)], [m for m in cb if m in set(ca)]
    first = next((i for i, (m, n) in enumerate(zip(common, other)) if m != n), None)
    assert len(common) >= 499 and common == other, (
        f"commands differ: {len(common)} common of {len(ca)} and {len(cb)}, lockstep timeouts "
        f"{a.info['lockstep_timeouts']} and {b.info['lockstep_timeouts']}, first difference at "
        f"{first}: {None if first is None else (common[first], other[first])}")
    for topic in ta:
        assert ta[topic] == tb[topic], f"{topic} differs between two lockstep runs"
    # the offline loop is the lockstep loop: the same physics steps, the same commands
    run, values, _ = run_offline(load_scenario(short), PidController())
    for r in a.results[:-1]:
        assert r.value == pytest.approx(values[r.name], rel=1e-9, abs=1e-12), r.name
    assert a.results[-1].name == "plant_faults" and a.results[-1].passed


ENCODER_PD = f"{sys.executable} {os.path.join(os.path.dirname(__file__), 'encoder_pd.py')}"


def test_lockstep_on_the_encoders_answers_a_controller_of_the_encoders(flexmech_scenario, tmp_path):
    """A controller on ``sensors/encoders`` (one command per reading, 1 kHz) in lockstep on its
    readings: no publication unanswered, the same commands and states twice. Waiting on
    ``joint_states`` instead (an outside trial) it answers nothing the plant waits for: the run
    is invalid, and says why."""
    path = tmp_path / "rig_step.yaml"
    path.write_text(yaml.safe_dump({"scenario": {**SHORT["scenario"], "duration": 0.5, "sensors": "rig",
                                                 "disturbances": []}}))
    a = flexmech_scenario(str(path), ENCODER_PD, lockstep="sensors/encoders")
    b = flexmech_scenario(str(path), ENCODER_PD, lockstep="sensors/encoders")
    for run in (a, b):
        assert run.invalid is None and run.info["lockstep_missed"] == 0, run.invalid
        assert run.info["lockstep_answers"] == "sensors/encoders"
    assert a.info["commands"] >= 490, "one command per reading"
    ta, tb = _plant_topics(a.info["bag"], 0.5), _plant_topics(b.info["bag"], 0.5)
    assert len(ta["/sensors/encoders"]) >= 499
    counts = {key: (a.info.get(key), b.info.get(key)) for key in (
        "lockstep_timeouts", "lockstep_extra_commands", "commands")}
    for topic in ta:
        assert ta[topic] == tb[topic], f"{topic} differs between two lockstep runs ({counts}; warnings {a.info['warnings']}, {b.info['warnings']})"
    wrong = flexmech_scenario(str(path), ENCODER_PD, plant={"lockstep_timeout": 0.02})
    # which command answers which publication then depends on timing: invalid (publications
    # unanswered), or at least the warning that commands answered none (a CI run under a heavy
    # load had no publication unanswered)
    extra = [w for w in wrong.info["warnings"] if "answered no publication" in w]
    assert (wrong.invalid and wrong.info["lockstep_missed"] > 0) or extra, wrong.summary()
    if wrong.invalid:
        assert "--lockstep sensors/encoders" in wrong.invalid and "INVALID" in wrong.summary()
    # a controller that stops answering, with the plant's default timeout (1 s per publication):
    # the harness stops the run after 3 (an outside trial's wrong-lockstep run had reached 3.3 s
    # of its 7 s scenario in 150 s)
    hung = flexmech_scenario(str(path), f"{ENCODER_PD} --stop-at 0.2", lockstep="sensors/encoders")
    assert "the harness stopped the run at" in hung.invalid and hung.info["lockstep_missed"] >= 3, hung.invalid
    assert hung.info["run_wall_time_s"] < 30 and not hung.passed, hung.info["run_wall_time_s"]
    assert "INVALID" in hung.summary() and "no verdict" in hung.summary()


@pytest.mark.parametrize("mode, within", [
    (["--lockstep", "sensors/encoders", "--first-command-timeout", "3"], "within 3 s"),
    ([], "over the run"),
], ids=["lockstep", "real-time-run-shorter-than-the-timeout"])
def test_a_controller_whose_every_command_is_rejected_is_bad_input(tmp_path, domain_id, mode, within):
    """NaN torques (outside trials): in lockstep a rejected command answers nothing, so the
    plant would wait lockstep_timeout for every publication; the harness stops with exit 2 and
    the plant's reason after --first-command-timeout. A real-time run shorter than that timeout
    (the default 10 s) is bad input too (it was judged, exit 1): its error in report.json and
    junit.xml."""
    path = tmp_path / "rig_step.yaml"
    path.write_text(yaml.safe_dump({"scenario": {**SHORT["scenario"], "sensors": "rig"}}))
    out = tmp_path / "o"
    r = subprocess.run([sys.executable, "-m", "flexmech_ros.cli.main", "test-controller", "--scenario", str(path),
                        "--controller", f"{ENCODER_PD} --nan", "--out", str(out), *mode,
                        "--domain-id", str(domain_id)],
                       env=ros_env(domain_id), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "rejected every one" in r.stderr and "finite" in r.stderr, r.stderr
    assert within in r.stderr, r.stderr
    assert not subprocess.run(["pgrep", "-f", "encoder_pd.py --nan"], capture_output=True).stdout, \
        "controller left running"
    report = yaml.safe_load((out / "report.json").read_text())
    assert report["passed"] is False and "rejected every one" in report["error"], report
    junit = (out / "junit.xml").read_text()
    assert 'errors="1"' in junit and junit.count("<testcase") == 1 and "rejected every one" in junit


def test_a_real_time_run_is_recorded_from_its_first_step(flexmech_scenario, short):
    """In real time (no lockstep) the plant of a scenario waits for its topics' subscribers
    before its first step: an outside trial's run had started stepping 2.4 s before the
    recorder's subscriptions matched, and passed falsely without its set-point step."""
    from flexmech_ros.bags import iter_messages

    report = flexmech_scenario(short, PID, lockstep=False)
    assert report.mode == "real-time"
    stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for topic, _, m in iter_messages(report.info["bag"])
              if topic == "/ground_truth/joint_states"]
    assert stamps[0] == 0.0 and len(stamps) >= 450, (stamps[:3], len(stamps))
    rise = next(r for r in report.results if r.name.startswith("rise_time"))
    assert 0.0 < rise.value < 0.2, rise                     # the step at 0.2 s was seen
    # the watchdog trips once the harness stops the controller, after the scenario: not its
    assert report.info["plant_watchdog_trips_in_scenario"] == 0, report.info
    assert not any("watchdog" in w for w in report.info["warnings"]), report.info["warnings"]


def test_a_controller_that_stops_commanding_is_named_in_the_verdict(flexmech_scenario, tmp_path):
    """A controller that hangs mid-run: the plant's watchdog zeroes the torque after
    command_timeout, and the verdict warns of it (an outside trial's verdict had only a count,
    which also held the trip after the scenario's end)."""
    path = tmp_path / "rig_step.yaml"
    path.write_text(yaml.safe_dump({"scenario": {**SHORT["scenario"], "sensors": "rig"}}))
    report = flexmech_scenario(str(path), f"{ENCODER_PD} --stop-at 0.4", lockstep=False)
    assert report.info["plant_watchdog_trips_in_scenario"] >= 1, report.info
    assert any("watchdog zeroed the torque" in w and "during the scenario, first at t = " in w
               for w in report.info["warnings"]), report.info["warnings"]
    assert 0.0 < report.info["plant_watchdog_first_trip_s"] <= 0.6, "0.1 s after its last command"
    assert "WARNING: the plant's watchdog" in open(os.path.join(os.path.dirname(report.info["bag"]),
                                                                "junit.xml")).read()


def test_the_pid_node_on_each_motor_of_the_arm_equals_the_offline_run(flexmech_scenario, tmp_path):
    """Two motors over topics: the set-points on ``setpoints`` (in the YAML's input order,
    labelled), one PID per motor on ``joint_states``, the lockstep run equal to the offline one."""
    import os

    from flexmech_ros.bags import iter_messages
    from flexmech_ros.bench.offline import PidController, run_offline
    from flexmech_ros.bench.scenario import load_scenario
    from flexmech_ros.core.mechanism import config_dir

    doc = {"scenario": {
        "name": "arm_short", "duration": 0.6,
        "plant": {"mechanism_config": os.path.join(config_dir(), "two_link_arm.yaml"), "torque_limit": 0.5},
        "setpoints": {"elbow_joint": {"segments": [{"type": "step", "time": 0.1, "value": -0.1}]},
                      "shoulder_joint": {"segments": [{"type": "step", "time": 0.1, "value": 0.1}]}},
        "criteria": {"iae": {"joint": "shoulder_joint", "max": 1.0},
                     "peak_torque": {"joint": "elbow_joint", "max": 0.5}}}}
    path = tmp_path / "arm_short.yaml"
    path.write_text(yaml.safe_dump(doc))
    gains = {"kp": [0.3, 0.3], "kd": [0.1, 0.003], "u_min": -0.5, "u_max": 0.5}
    pid = (PID + " --ros-args -p 'feedback_joint:=[shoulder_joint, elbow_joint]' -p 'kp:=[0.3, 0.3]'"
           " -p 'kd:=[0.1, 0.003]' -p u_min:=-0.5 -p u_max:=0.5")
    report = flexmech_scenario(str(path), pid)
    setpoints = [m for topic, _, m in iter_messages(report.info["bag"]) if topic == "/setpoints"]
    assert [d.label for d in setpoints[0].layout.dim] == ["shoulder_joint,elbow_joint"]
    assert [list(m.data) for m in setpoints[:2]] == [[0.0, 0.0], [0.1, -0.1]]
    _, values, _ = run_offline(load_scenario(str(path)), PidController(
        feedback_joint=["shoulder_joint", "elbow_joint"], **gains))
    assert values["peak_torque[elbow_joint]"] > 0.01
    for r in report.results[:-1]:
        assert r.value == pytest.approx(values[r.name], rel=1e-9, abs=1e-12), r.name


def test_a_scenario_that_leaves_a_motor_without_set_point_is_bad_input_before_anything_starts(tmp_path, domain_id):
    import os

    from flexmech_ros.core.mechanism import config_dir

    doc = {"scenario": {"name": "arm_one", "duration": 0.5,
                        "plant": {"mechanism_config": os.path.join(config_dir(), "two_link_arm.yaml")},
                        "setpoints": {"shoulder_joint": {"segments": [{"type": "step", "time": 0.1, "value": 0.1}]}},
                        "criteria": {"iae": {"joint": "shoulder_joint", "max": 1.0}}}}
    path = tmp_path / "arm_one.yaml"
    path.write_text(yaml.safe_dump(doc))
    r = subprocess.run([sys.executable, "-m", "flexmech_ros.cli.main", "test-controller", "--scenario", str(path),
                        "--controller", PID, "--out", str(tmp_path / "o"), "--domain-id", str(domain_id)],
                       env=ros_env(domain_id), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "no set-point for elbow_joint: two_link_flexible_arm has 2 motors" in r.stderr, r.stderr
    assert not (tmp_path / "o").exists(), "refused before any process started"


def test_a_bad_controller_fails_with_exit_1_and_the_failing_criteria_named(short, tmp_path, domain_id):
    out = tmp_path / "bad"
    r = subprocess.run([sys.executable, "-m", "flexmech_ros.cli.main", "test-controller", "--scenario", short,
                        "--controller", PID + " --ros-args -p kp:=0.3", "--out", str(out), "--lockstep",
                        "--set", "torque_limit=2.0", "--domain-id", str(domain_id)], env=ros_env(domain_id),
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "FAIL  rise_time[crank_joint,step0]" in r.stdout and "FAILED:" in r.stdout, r.stdout
    failed = r.stderr.split("failed: ", 1)[1].split("\n")[0].split(", ")
    assert "rise_time[crank_joint,step0]" in failed, r.stderr
    # so slow it never reaches 98 % of the step: its residual vibration is not judged, and fails
    assert "residual_vibration_rms[coupler@0.264]" in failed
    report = yaml.safe_load((out / "report.json").read_text())
    vib = next(c for c in report["criteria"] if c["name"].startswith("residual"))
    assert vib["value"] is None and vib["t_from"] is None, vib
    assert report["passed"] is False and [c["passed"] for c in report["criteria"]].count(False) >= 1
    # what the run set, its default value too (an outside trial's --set torque_limit=2.0 over a
    # scenario's 0.2 was left out)
    assert report["plant_parameters"]["torque_limit"] == 2.0 and report["plant_parameters"]["lockstep"]
    junit = (out / "junit.xml").read_text()
    assert junit.count("<testcase") == len(report["criteria"]) and "<failure" in junit
    assert (out / "report.png").stat().st_size > 10_000 and (out / "run" / "metadata.yaml").exists()


def test_a_terminated_harness_stops_every_process_it_started(tmp_path, domain_id):
    # SIGTERM (a CI job cancelled, a batch killed) ends test-controller as Ctrl-C does: the
    # plant, the recorder and the controller are stopped on the way out, exit 128 + 15
    import threading

    import psutil

    path = tmp_path / "long.yaml"
    path.write_text(yaml.safe_dump({"scenario": {**SHORT["scenario"], "duration": 60.0}}))
    harness = subprocess.Popen([sys.executable, "-m", "flexmech_ros.cli.main", "test-controller",
                                "--scenario", str(path), "--controller", PID, "--out", str(tmp_path / "o"),
                                "--domain-id", str(domain_id)], env=ros_env(domain_id),
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out, started = [], []
    threading.Thread(target=lambda: out.extend(harness.stdout), daemon=True).start()
    try:
        assert wait_for(lambda: any("plant running" in line for line in out), 120), "".join(out)
        started = psutil.Process(harness.pid).children(recursive=True)
        assert len(started) >= 3, started                   # plant, recorder, controller
        harness.terminate()
        assert harness.wait(60) == 128 + 15, "".join(out)
        _, alive = psutil.wait_procs(started, timeout=5)
        assert not alive, f"left running: {alive}"
        assert any("terminated (SIGTERM)" in line for line in out), "".join(out)
    finally:
        for p in [harness, *started]:              # what the harness did not stop
            try:
                p.kill()
            except (OSError, psutil.Error):
                pass
        harness.wait(10)


@pytest.mark.parametrize("controller, message", [
    ("no-such-controller-executable --x", "no such executable"),
    (f"{sys.executable} -c 'import sys; sys.exit(3)'", "the controller exited (code 3)"),
    (f"{sys.executable} -c 'import time; time.sleep(60)'", "has no publisher on /effort_controller/commands"),
])
def test_a_controller_that_does_not_start_is_bad_input(short, tmp_path, domain_id, controller, message):
    r = subprocess.run([sys.executable, "-m", "flexmech_ros.cli.main", "test-controller", "--scenario", short,
                        "--controller", controller, "--out", str(tmp_path / "o"), "--start-timeout", "4",
                        "--domain-id", str(domain_id)], env=ros_env(domain_id), capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and message in r.stderr, r.stderr


SILENT = """
import rclpy, time
from std_msgs.msg import Float64MultiArray
rclpy.init()
node = rclpy.create_node("silent_controller")
node.create_publisher(Float64MultiArray, "effort_controller/commands", 10)
time.sleep(60)
"""


def test_a_controller_that_never_publishes_is_bad_input(short, tmp_path, domain_id):
    script = tmp_path / "silent.py"
    script.write_text(SILENT)
    r = subprocess.run([sys.executable, "-m", "flexmech_ros.cli.main", "test-controller", "--scenario", short,
                        "--controller", f"{sys.executable} {script}", "--out", str(tmp_path / "o"),
                        "--first-command-timeout", "2", "--domain-id", str(domain_id)],
                       env=ros_env(domain_id), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "never published on /effort_controller/commands" in r.stderr, r.stderr
    assert not subprocess.run(["pgrep", "-f", str(script)], capture_output=True).stdout, "controller left running"
    assert "never published" in (tmp_path / "o" / "junit.xml").read_text()


def test_the_rig_sensors_over_topics(tmp_path, domain_id):
    """Encoders, gauges, accelerometers at their rates and sampling stamps; joint_states from the encoder."""
    from sensor_msgs.msg import Imu, JointState

    from flexmech_ros.launch import NodeGroup
    from rosprobe import RosProbe, stamp_s

    probe = RosProbe(domain_id)
    try:
        got = {t: probe.subscribe(JointState, t, depth=5000) for t in
               ("/joint_states", "/ground_truth/joint_states", "/sensors/encoders", "/sensors/strain")}
        imu = probe.subscribe(Imu, "/sensors/accel/coupler_imu", depth=5000)
        with NodeGroup(ros_env(domain_id), log_dir=str(tmp_path)) as group:
            plant = group.start("plant_node", {"sensors": "rig", "drive": "rig", "publish_clock": True})
            assert probe.wait_for(lambda: len(imu) > 300 and len(got["/sensors/strain"]) > 300, 60), plant.output()
    finally:
        probe.close()
    enc, strain, js = got["/sensors/encoders"], got["/sensors/strain"], got["/joint_states"]
    t_enc = np.array([stamp_s(m) for m in enc])
    assert np.allclose(np.diff(t_enc), 1e-3, atol=1e-9), "1 kHz, stamped at the sampling instants"
    assert list(strain[0].name) == ["crank_root_gauge", "coupler_mid_gauge", "rocker_mid_gauge"]
    assert list(js[0].name) == ["crank_joint"], "joint_states: the joints with an encoder"
    assert list(got["/ground_truth/joint_states"][0].name) == ["crank_joint", "coupler_joint", "rocker_joint"]
    counts = np.array([m.position[0] for m in enc]) / (2 * np.pi / 4096)
    assert np.allclose(counts, np.round(counts), atol=1e-6), "encoder positions are whole counts"
    assert imu[0].header.frame_id == "coupler_imu" and imu[0].orientation_covariance[0] == -1.0
    assert all(np.isfinite(m.linear_acceleration.x) for m in imu)
