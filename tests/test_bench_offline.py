"""The bench without ROS: judging a run (points along links), the offline loop, scenario events."""

import os

import numpy as np
import pytest
import yaml

from flexmech_ros.bench.judge import transverse_displacement
from flexmech_ros.bench.offline import PidController, controller_class, run_offline, scenario_plant
from flexmech_ros.bench.scenario import load_scenario
from flexmech_ros.core.errors import ConfigurationError
from flexmech_ros.core.kinematics import ErlsKinematics
from flexmech_ros.core.mechanism import config_dir, load_mechanism


def _scenario(duration=0.6, **extra):
    doc = {"scenario": {"name": "t", "duration": duration,
                        "setpoints": {"crank_joint": {"segments": [{"type": "step", "time": 0.1, "value": 0.05}]}},
                        "criteria": {"rise_time": {"max": 1.0}}}}
    doc["scenario"].update(extra)
    return load_scenario(doc)


def test_a_gauge_criterion_reports_its_gauges_unit(tmp_path):
    # a gauge on a bridge reads volts, one without strain (an outside trial saw "-|V")
    from flexmech_ros.bench import Report

    bare = tmp_path / "bare.yaml"
    bare.write_text(yaml.safe_dump({"sensors": {"strain_gauges": [
        {"name": "coupler_mid_gauge", "link": "coupler", "position": 0.264}]}}))
    crit = {"residual_vibration_rms": {"quantity": "strain", "sensor": "coupler_mid_gauge", "from": 0.3,
                                       "max": 1.0}}
    for sensors, unit in (("rig", "V"), (str(bare), "-")):
        s = _scenario(sensors=sensors, criteria=crit)
        results = run_offline(s, PidController())[2]
        assert results[0].unit == unit, results[0]
        report = Report("t", "ctl", "offline", results)
        assert report.as_dict()["criteria"][0]["unit"] == unit
        assert f" {unit} " in report.summary().splitlines()[1], report.summary()


@pytest.mark.parametrize("q", [0.0, 0.9])
def test_transverse_displacement_interpolates_a_cubic_exactly_in_the_link_frame(q):
    """A cubic w(x) along the coupler, given at its nodes (w, w') and rotated to the world frame."""
    mech = load_mechanism(elements=[1, 3, 2])
    link = mech.links[1]
    phi = ErlsKinematics(mech).solve(np.array([q])).r[3 * mech.link_nodes[1][0] + 2]
    w = lambda x: 1e-4 * (0.3 * x + 2 * x**2 - 3 * x**3)                   # noqa: E731
    dw = lambda x: 1e-4 * (0.3 + 4 * x - 9 * x**2)                         # noqa: E731
    u = np.zeros(mech.n_full)
    for node in mech.link_nodes[1]:
        x = mech.node_xi[node] * link.length
        u[3 * node:3 * node + 3] = [-np.sin(phi) * w(x), np.cos(phi) * w(x), dw(x)]
        u[3 * node] += np.cos(phi) * 7e-6                                  # an axial part: not transverse
        u[3 * node + 1] += np.sin(phi) * 7e-6
    for x in (0.0, 0.05, 0.176, 0.3, 0.528):
        got = transverse_displacement(mech, "coupler", x, np.array([[q]]), u[None, :])[0]
        assert got == pytest.approx(w(x), rel=1e-9, abs=1e-15), x
    with pytest.raises(ConfigurationError, match="outside the link"):
        transverse_displacement(mech, "coupler", 0.6, np.array([[q]]), u[None, :])
    with pytest.raises(ConfigurationError, match="no such link"):
        transverse_displacement(mech, "bar", 0.1, np.array([[q]]), u[None, :])


def test_offline_runs_are_deterministic_and_judge_ground_truth():
    s = _scenario(sensors="rig")
    a = run_offline(s, PidController())
    b = run_offline(s, PidController())
    assert a[1] == b[1] and np.array_equal(a[0].u, b[0].u)
    assert set(a[0].sensors) == {"crank_root_gauge", "coupler_mid_gauge", "rocker_mid_gauge", "coupler_imu",
                                 "rocker_imu"}
    c = run_offline(s, PidController(), plant_overrides={"sensor_seed": 7})
    assert c[1] == a[1], "the PID on the ERLS ground truth does not see the sensors' noise"
    ta, va = a[0].sensors["coupler_mid_gauge"]
    tc, vc = c[0].sensors["coupler_mid_gauge"]
    assert np.array_equal(ta, tc) and not np.array_equal(va, vc), "another seed, other noise"


def test_payload_disturbance_and_sensor_fault_act_at_their_times():
    base = _scenario(duration=0.8)
    heavy = _scenario(duration=0.8, payload={"joint": "B", "mass": 0.2})
    _, v0, _ = run_offline(base, PidController())
    _, v1, _ = run_offline(heavy, PidController())
    assert v1["rise_time[crank_joint,step0]"] > 1.05 * v0["rise_time[crank_joint,step0]"], "a payload slows it"
    pulse = _scenario(duration=0.8, disturbances=[{"type": "torque_pulse", "time": 0.5, "duration": 0.01,
                                                   "torque": 0.5}])
    r0, _, _ = run_offline(base, PidController())
    r1, _, _ = run_offline(pulse, PidController())
    before = r0.t < 0.5 - 1e-9
    assert np.array_equal(r0.joints["crank_joint"][before], r1.joints["crank_joint"][before])
    assert np.abs(r1.joints["crank_joint"] - r0.joints["crank_joint"]).max() > 1e-3, "the pulse moves the crank"
    dead = _scenario(duration=0.4, sensors="rig", disturbances=[{"type": "sensor_fault", "time": 0.2,
                                                                 "sensor": "coupler_mid_gauge", "mode": "dead"}])
    run, _, _ = run_offline(dead, PidController())
    t, v = run.sensors["coupler_mid_gauge"]
    # from the fault's instant on, the samples taken before it live (an outside trial: the gauge,
    # 2 ms of transport delay, read dead from its sample at 0.199 s)
    assert np.all(v[t >= 0.2 + 1e-9] == 0.0) and np.all(v[(t > 0.15) & (t <= 0.2 + 1e-9)] != 0.0)


def test_faults_fail_the_run_and_bad_controllers_are_named():
    class Wild:
        def reset(self):
            pass

        def update(self, t, m):
            return [2.0]                      # full torque, forever: the crank spins up to overspeed

    _, _, results = run_offline(_scenario(duration=3.0), Wild(), plant_overrides={"fault_max_rate": 20.0})
    assert results[-1].name == "plant_faults" and not results[-1].passed and "overspeed" in results[-1].bound

    class Nan(Wild):
        def update(self, t, m):
            return [float("nan")]

    with pytest.raises(ConfigurationError, match="controller at t = 0.0000 s: command must be finite"):
        run_offline(_scenario(), Nan())
    with pytest.raises(ConfigurationError, match="cannot import"):
        controller_class("no_such_module:Controller")
    assert controller_class("flexmech_ros.bench.offline:PidController") is PidController
    with pytest.raises(ConfigurationError, match="unknown parameter.*kp"):
        scenario_plant(_scenario(), {"kp": 3.0})


ARM = {"mechanism_config": os.path.join(config_dir(), "two_link_arm.yaml")}


def _arm_scenario(setpoints, duration=0.4):
    return load_scenario({"scenario": {"name": "arm", "duration": duration, "plant": dict(ARM, torque_limit=0.5),
                                       "setpoints": setpoints,
                                       "criteria": {"rise_time": {"joint": "shoulder_joint", "max": 1.0}}}})


def test_a_pid_on_each_motor_gets_the_set_points_in_the_motors_order():
    seen = []

    class Recording(PidController):
        def update(self, t, m):
            seen.append(list(m.setpoints.items()))
            return super().update(t, m)

    # listed elbow first: the controller (and the setpoints topic) get them in the YAML's input order
    s = _arm_scenario({"elbow_joint": {"segments": [{"type": "step", "time": 0.1, "value": -0.1}]},
                       "shoulder_joint": {"initial": 0.0, "segments": [{"type": "step", "time": 0.1, "value": 0.1}]}})
    run, values, results = run_offline(s, Recording(kp=[0.3, 0.3], kd=[0.1, 0.003], u_min=-0.5, u_max=0.5,
                                                    feedback_joint=["shoulder_joint", "elbow_joint"]))
    assert seen[0] == [("shoulder_joint", 0.0), ("elbow_joint", 0.0)]
    assert seen[-1] == [("shoulder_joint", 0.1), ("elbow_joint", -0.1)]
    assert run.joints["shoulder_joint"][-1] > 0.02 and run.joints["elbow_joint"][-1] < -0.02, "both move their way"
    assert results[-1].name == "plant_faults" and results[-1].passed
    with pytest.raises(ConfigurationError, match="got 2 set-points"):
        run_offline(s, PidController(feedback_joint="shoulder_joint"))


def test_a_scenario_of_a_mechanism_with_two_motors_sets_both():
    s = _arm_scenario({"shoulder_joint": {"segments": [{"type": "step", "time": 0.1, "value": 0.1}]}})
    with pytest.raises(ConfigurationError, match="no set-point for elbow_joint: two_link_flexible_arm has 2 motors"):
        run_offline(s, PidController(feedback_joint=["shoulder_joint", "elbow_joint"]))


def test_a_scenarios_mechanism_config_is_relative_to_its_file():
    from flexmech_ros.bench.offline import scenario_parameters

    p = scenario_parameters(load_scenario(os.path.join(config_dir(), "scenarios", "arm_step.yaml")))
    assert os.path.samefile(p["mechanism_config"], os.path.join(config_dir(), "two_link_arm.yaml"))
