"""Scenario files: the shipped ones load, bad ones are rejected by name, profiles by hand."""

import copy
import glob
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from flexmech_ros.bench import Setpoints, load_scenario, resolve_path
from flexmech_ros.bench import scenario as scenario_module
from flexmech_ros.core import ConfigurationError

HERE = os.path.dirname(os.path.abspath(__file__))
SCENARIOS = sorted(glob.glob(os.path.join(HERE, "..", "config", "scenarios", "*.yaml")))

BASE = {"scenario": {
    "name": "base",
    "duration": 8.0,
    "setpoints": {"crank_joint": {"initial": 0.1, "segments": [
        {"type": "step", "time": 0.5, "value": 0.3},
        {"type": "ramp", "start": 2.0, "end": 3.0, "value": 0.05},
        {"type": "sine_sweep", "start": 3.0, "end": 6.0, "amplitude": 0.05, "f0": 0.5, "f1": 5.0},
        {"type": "step", "time": 7.0, "value": -0.2},
    ]}},
    "disturbances": [
        {"type": "torque_pulse", "time": 2.0, "duration": 0.01, "torque": 0.5},
        {"type": "torque_pulse", "time": 2.005, "duration": 0.01, "torque": 0.25},
        {"type": "sensor_fault", "time": 1.0, "sensor": "crank_root", "mode": "offset",
         "value": 0.01},
    ],
    "criteria": {
        "overshoot": [{"max": 10.0}, {"step": 1, "max": 5.0}],
        "residual_vibration_rms": {"point": {"link": "coupler", "position": 0.264}, "max": 2e-4},
        "residual_vibration_peak": {"quantity": "strain", "sensor": "crank_root", "from": 7.5,
                                    "max": 1e-4},
    },
}}
SEG = ("scenario", "setpoints", "crank_joint", "segments")
DELETE = object()


def edited(path, value):
    """BASE with the item at ``path`` (keys and list indices) replaced; DELETE removes it."""
    doc = copy.deepcopy(BASE)
    node = doc
    for key in path[:-1]:
        node = node[key]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


@pytest.mark.parametrize("path", SCENARIOS, ids=os.path.basename)
def test_shipped_scenarios_load(path):
    scenario = load_scenario(path)
    assert scenario.name == os.path.splitext(os.path.basename(path))[0]
    assert scenario.criteria and scenario.joint_names == (
        ["shoulder_joint", "elbow_joint"] if scenario.name == "arm_step" else ["crank_joint"])
    assert scenario.path == path


def test_shipped_scenarios_are_the_four_of_the_bench_and_the_arms():
    assert [os.path.basename(p) for p in SCENARIOS] == ["arm_step.yaml", "disturbance.yaml", "payload.yaml",
                                                         "step.yaml", "tracking.yaml"]
    assert load_scenario(SCENARIOS[2]).payload == {"joint": "B", "mass": 0.05}


def test_parsed_values_and_defaults():
    s = load_scenario(BASE)
    assert (s.sensors, s.drive, s.plant, s.payload, s.description) == ("ideal", "ideal", {},
                                                                       None, "")
    sweep = s.setpoints["crank_joint"]["segments"][2]
    assert sweep["offset"] == 0.05, "a sweep's offset defaults to the value before it"
    assert [c.key for c in s.criteria] == ["overshoot[crank_joint,step0]",
                                           "overshoot[crank_joint,step1]",
                                           "residual_vibration_rms[coupler@0.264]",
                                           "residual_vibration_peak[strain:crank_root]"]
    # A vibration criterion judges from its 'from', else (None) after the last event: the
    # later of the last ramp's, sweep's or pulse's end (here the sweep's, at 6 s) and the
    # instant the joint reaches 98 % of its last step (bench.judge.vibration_start)
    assert [c.t_from for c in s.criteria[2:]] == [None, 7.5]
    assert s.events_end == 6.0
    no_sweep = edited(SEG, [BASE["scenario"]["setpoints"]["crank_joint"]["segments"][i]
                            for i in (0, 1, 3)])
    assert load_scenario(no_sweep).events_end == 3.0, "the ramp's end: the pulses end at 2.015 s"
    plant = {"damping_ratio": 0.02, "elements": [2, 2, 2], "mechanism_config": "", "gravity": True}
    assert load_scenario(edited(("scenario", "plant"), plant)).plant == plant


def test_setpoint_profile_by_hand():
    sp = Setpoints(load_scenario(BASE))
    assert sp.joint_names == ["crank_joint"]

    def value(t):
        return float(sp.value(t)[0])

    assert value(0.0) == 0.1 and value(0.4999) == 0.1, "initial before the first step"
    assert value(0.5) == 0.3 and value(1.9) == 0.3, "the step's value from its time on"
    np.testing.assert_allclose(value(2.5), 0.175, err_msg="ramp midpoint: (0.3 + 0.05) / 2")
    # Sweep at start + s: offset + A sin(2 pi (f0 s + (f1 - f0) s^2 / (2 (end - start)))),
    # offset 0.05 (the ramp's end value), A 0.05, f0 0.5 Hz, f1 5 Hz, end - start 3 s.
    for s in (0.0, 0.37, 1.5, 2.9):
        expected = 0.05 + 0.05 * math.sin(2 * math.pi * (0.5 * s + 4.5 * s**2 / 6.0))
        np.testing.assert_allclose(value(3.0 + s), expected, atol=1e-15, err_msg=f"sweep s={s}")
    assert value(6.0) == 0.05 and value(6.9) == 0.05, "the sweep's offset after it"
    assert value(7.0) == -0.2 and value(100.0) == -0.2
    t = np.array([0.0, 0.5, 2.5, 7.5])
    table = sp.value(t)
    assert table.shape == (4, 1) and sp.value(1.0).shape == (1,)
    np.testing.assert_allclose(table[:, 0], [0.1, 0.3, 0.175, -0.2], err_msg="vectorised")
    assert sp.steps("crank_joint") == [(0.5, 0.1, 0.3), (7.0, 0.05, -0.2)]
    assert sp.step_window("crank_joint", 0) == (0.5, 2.0)
    assert sp.step_window("crank_joint", 1) == (7.0, 8.0)


def test_two_joints_in_yaml_order():
    doc = edited(("scenario", "setpoints"), {
        "rocker_joint": {"initial": 1.0},
        "crank_joint": {"segments": [{"type": "step", "time": 1.0, "value": 0.5}]}})
    doc["scenario"]["criteria"] = {"rise_time": {"joint": "crank_joint", "max": 1.0}}
    sp = Setpoints(load_scenario(doc))
    assert sp.joint_names == ["rocker_joint", "crank_joint"]
    np.testing.assert_allclose(sp.value([0.0, 2.0]), [[1.0, 0.0], [1.0, 0.5]])
    del doc["scenario"]["criteria"]["rise_time"]["joint"]
    with pytest.raises(ConfigurationError, match="name the joint"):
        load_scenario(doc)


def test_disturbance_torque():
    s = load_scenario(BASE)
    # Pulses overlap on [2.005, 2.01): 0.5 + 0.25; each acts on [time, time + duration).
    tau = s.disturbance_torque([1.99, 2.0, 2.007, 2.01, 2.015], inputs=["tau"])
    np.testing.assert_allclose(tau[:, 0], [0.0, 0.5, 0.75, 0.25, 0.0], err_msg="pulse sum")
    assert s.disturbance_torque(2.0, inputs=["tau"]).shape == (1,)
    with pytest.raises(ConfigurationError, match=r"disturbances\[0\] names no input"):
        s.disturbance_torque(2.0, inputs=["tau", "tau2"])
    named = edited(("scenario", "disturbances"), [
        {"type": "torque_pulse", "time": 1.0, "duration": 0.1, "torque": 1.0, "input": "tau2"}])
    np.testing.assert_allclose(
        load_scenario(named).disturbance_torque(1.05, inputs=["tau", "tau2"]), [0.0, 1.0])
    with pytest.raises(ConfigurationError, match="'tau2' is not an input of the mechanism"):
        load_scenario(named).disturbance_torque(1.05, inputs=["tau"])


CRIT = ("scenario", "criteria")
DIST = ("scenario", "disturbances")
VIB = CRIT + ("residual_vibration_rms",)
TWO_STEPS = [{"type": "step", "time": 1.0, "value": 0.1},
             {"type": "step", "time": 1.0, "value": 0.2}]
#: (id, path of the edit, new value, text the error must contain)
BAD = [
    ("segment-key", SEG + (1, "vale"), 0.0,
     "scenario.setpoints.crank_joint.segments[1]: unknown key 'vale' "
     "(allowed: type, start, end, value)"),
    ("scenario-key", ("scenario", "extra"), 1, "scenario: unknown key 'extra' (allowed: name,"),
    ("plant-key", ("scenario", "plant"), {"dampin_ratio": 0.1},
     "scenario.plant: unknown key 'dampin_ratio' (allowed: physics_dt,"),
    ("plant-bench-key", ("scenario", "plant"), {"lockstep": True},
     "scenario.plant.lockstep: the bench sets it (its --lockstep option); remove it"),
    ("top-level-key", ("mechanism",), {}, "unknown top-level key 'mechanism' (allowed: scenario)"),
    ("name", ("scenario", "name"), "step 0.3", "scenario.name must be a string matching"),
    ("duration", ("scenario", "duration"), -4.0, "scenario.duration must be > 0 [s], got -4.0"),
    ("yaml-1e-3", ("scenario", "duration"), "1e-3", "got '1e-3' (YAML reads it as a string"),
    ("no-duration", ("scenario", "duration"), DELETE, "scenario: missing key 'duration'"),
    ("nan", SEG + (0, "value"), math.nan, "crank_joint.segments[0].value must be finite"),
    ("bool", SEG + (0, "value"), True, "segments[0].value must be a number [rad], got True"),
    ("ramp-before-step", SEG + (1, "start"), 0.4,
     "segments[1] (ramp) starts at 0.4 s, before segments[0] (step) ends at 0.5 s"),
    ("sweep-in-ramp", SEG + (2, "start"), 2.5,
     "segments[2] (sine_sweep) starts at 2.5 s, before segments[1] (ramp) ends at 3 s"),
    ("step-back", SEG + (3, "time"), 0.5,
     "segments[3] (step) starts at 0.5 s, before segments[2]"),
    ("same-instant", SEG, TWO_STEPS, "segments[1]: a second step at 1 s, the time of segments[0]"),
    ("ramp-backwards", SEG + (1, "end"), 1.5,
     "segments[1]: end (1.5 s) must be after start (2 s)"),
    ("after-duration", SEG + (3, "time"), 8.0,
     "segments[3].time must be < the scenario's duration 8 s, got 8 s"),
    ("segment-type", SEG + (0, "type"), "hold",
     "segments[0].type: unknown type 'hold' (allowed: step, ramp, sine_sweep)"),
    ("metric", CRIT + ("overshot",), {"max": 1},
     "scenario.criteria: unknown metric 'overshot' (allowed: rise_time,"),
    ("bound", CRIT + ("overshoot",), {"maximum": 1},
     "scenario.criteria.overshoot: unknown key 'maximum' (allowed: joint, step, max, min)"),
    ("no-bound", CRIT + ("overshoot",), {"joint": "crank_joint"},
     "scenario.criteria.overshoot: needs a bound"),
    ("min-above-max", CRIT + ("overshoot",), {"min": 2.0, "max": 1.0}, "min (2) is above max (1)"),
    ("step-index", CRIT + ("overshoot",), {"step": 2, "max": 1.0},
     "overshoot: judges step 2 of crank_joint, which has 2 step segment(s)"),
    ("duplicate", CRIT + ("overshoot",), [{"max": 1.0}, {"step": 0, "max": 2.0}],
     "scenario.criteria.overshoot[1]: a second criterion on overshoot[crank_joint,step0]"),
    ("joint", CRIT + ("rise_time",), {"joint": "rocker_joint", "max": 1.0},
     "scenario.criteria.rise_time.joint: 'rocker_joint' has no set-point"),
    ("joint-type", CRIT + ("rise_time",), {"joint": ["crank_joint"], "max": 1.0},
     "scenario.criteria.rise_time.joint: ['crank_joint'] has no set-point"),
    ("position", VIB + ("point", "position"), -0.1,
     "residual_vibration_rms.point.position must be >= 0 [m], got -0.1"),
    ("point-key", VIB + ("point", "lnk"), "crank",
     "residual_vibration_rms.point: unknown key 'lnk' (allowed: link, position)"),
    ("strain-at-point", CRIT + ("residual_vibration_peak", "point"), {},
     "residual_vibration_peak: a strain is measured by a 'sensor', not at a 'point'"),
    ("quantity", VIB + ("quantity",), "velocity",
     "unknown quantity 'velocity' (allowed: displacement, strain, acceleration)"),
    ("no-criteria", CRIT, {}, "scenario.criteria must be a non-empty mapping"),
    ("disturbance-type", DIST + (0, "type"), "kick",
     "scenario.disturbances[0].type: unknown type 'kick' (allowed: torque_pulse, sensor_fault)"),
    ("fault-mode", DIST + (2, "mode"), "broken",
     "disturbances[2].mode: unknown mode 'broken' (allowed: dead, stuck, offset, noisy)"),
    ("dead-with-value", DIST + (2, "mode"), "dead",
     "scenario.disturbances[2]: mode 'dead' takes no 'value'"),
    ("pulse-duration", DIST + (1, "duration"), 0.0,
     "scenario.disturbances[1].duration must be > 0 [s], got 0.0"),
    ("payload-mass", ("scenario", "payload"), {"joint": "B", "mass": -0.1},
     "scenario.payload.mass must be > 0 [kg], got -0.1"),
    ("plant-mapping", ("scenario", "plant"), {"damping_ratio": {"a": 1}},
     "scenario.plant.damping_ratio must be a scalar or a list of scalars"),
    ("plant-inf", ("scenario", "plant"), {"elements": [1, math.inf]},
     "scenario.plant.elements must be finite"),
    ("sensors", ("scenario", "sensors"), None, "scenario.sensors must be a string"),
]


@pytest.mark.parametrize("path, value, message", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_scenarios_are_rejected_by_name(path, value, message):
    with pytest.raises(ConfigurationError) as exc:
        load_scenario(edited(path, value))
    assert message in str(exc.value)


def test_every_unknown_key_of_a_mapping_is_named():
    doc = copy.deepcopy(BASE)
    doc["scenario"].update(durration=4.0, setpoint={})
    with pytest.raises(ConfigurationError, match=r"scenario: unknown keys 'durration', 'setpoint' "
                                                 r"\(allowed: name,"):
        load_scenario(doc)


def test_every_unknown_key_at_every_level_is_named_in_one_error():
    # one error for a file's typos at every level (they are ignored while it reads on), with
    # the error that stopped the reading last; a mechanism and the sensors alike
    from flexmech_ros.core.mechanism import Mechanism, load_mechanism
    from flexmech_ros.core.sensors import SensorSuite

    doc = copy.deepcopy(BASE)
    doc["scenario"]["durration"] = 4.0
    doc["scenario"]["criteria"] = {"overshoot": {"max": 20.0, "maximum": 20.0},
                                 "rise_time": {"max": 1.0, "mni": 0.0}}
    with pytest.raises(ConfigurationError) as exc:
        load_scenario(doc)
    assert str(exc.value).split("; ") == [
        "scenario: unknown key 'durration' (allowed: name, description, duration, plant, sensors, "
        "drive, setpoints, payload, disturbances, criteria) - did you mean 'duration'?",
        "scenario.criteria.overshoot: unknown key 'maximum' (allowed: joint, step, max, min) - did "
        "you mean 'max'?",
        "scenario.criteria.rise_time: unknown key 'mni' (allowed: joint, step, max, min) - did you "
        "mean 'min'?"]
    doc["scenario"]["duration"] = -1.0
    with pytest.raises(ConfigurationError) as exc:
        load_scenario(doc)
    assert str(exc.value).startswith("scenario: unknown key 'durration'") and "duration" in \
        str(exc.value).split("; ")[-1], "the error that stopped the reading, after the unknown keys"
    desc = copy.deepcopy(load_mechanism().description)
    desc["colour"] = "red"
    desc["material"]["E"] = 2e11
    with pytest.raises(ConfigurationError, match=r"mechanism: unknown key 'colour' .*; "
                                                 r"mechanism.material: unknown key 'E' "):
        Mechanism(desc)
    with pytest.raises(ConfigurationError, match=r"sensors: unknown key 'encoder' .*; "
                                                 r"sensors.strain_gauges\[0\]: unknown key 'pos' "):
        SensorSuite({"encoder": [], "strain_gauges": [{"name": "g", "link": "crank", "position": 0.01,
                                                       "pos": 0.02}]}, load_mechanism(), 1e-3)
    from flexmech_ros.core.drive import Drives

    with pytest.raises(ConfigurationError, match=r"drive.a: unknown key 'x' .*; drive.b: unknown key 'y' "):
        Drives({"a": {"x": 1.0}, "b": {"y": 2.0}}, ["a", "b"], 1e-3)


def test_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("scenario:\n  name: x\n  duration: 1.0\n  setpoint: {}\n")
    with pytest.raises(ConfigurationError, match=f"{bad}: scenario: unknown key 'setpoint'"):
        load_scenario(bad)
    broken = tmp_path / "broken.yaml"
    broken.write_text("scenario: [\n")
    with pytest.raises(ConfigurationError, match=f"scenario {broken} is not valid YAML"):
        load_scenario(broken)
    with pytest.raises(ConfigurationError, match="cannot read scenario .*missing.yaml"):
        load_scenario(tmp_path / "missing.yaml")


def test_resolve_path(tmp_path, monkeypatch):
    assert resolve_path("", "sensors") is None and resolve_path("ideal", "drive") is None
    (tmp_path / "rig.yaml").write_text("{}\n")
    monkeypatch.setattr(scenario_module, "config_dir", lambda: str(tmp_path))
    assert resolve_path("rig", "sensors") == str(tmp_path / "rig.yaml")
    assert resolve_path("rig.yaml", "drive", base=str(tmp_path)) == str(tmp_path / "rig.yaml")
    with pytest.raises(ConfigurationError, match="scenario.drive: 'other.yaml' names "
                                                 ".*other.yaml, which is not a file"):
        resolve_path("other.yaml", "drive", base=str(tmp_path))
    with pytest.raises(ConfigurationError, match="kind must be 'sensors' or 'drive'"):
        resolve_path("rig", "plant")


def test_bench_does_not_import_rclpy():
    code = "import sys, flexmech_ros.bench; assert 'rclpy' not in sys.modules, 'rclpy imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


#: A scenario on the rig's four-bar that fits it; FITS edit it into ones that do not.
ON_RIG = {"scenario": {
    "name": "on_rig", "duration": 2.0, "sensors": "rig",
    "setpoints": {"crank_joint": {"initial": 0.0, "segments": [
        {"type": "step", "time": 0.5, "value": 0.02}]}},
    "disturbances": [{"type": "torque_pulse", "time": 1.0, "duration": 0.01, "torque": 0.1},
                     {"type": "sensor_fault", "time": 1.5, "sensor": "coupler_mid_gauge",
                      "mode": "dead"}],
    "criteria": {"rise_time": {"max": 1.0},
                 "residual_vibration_rms": {"point": {"link": "rocker", "position": 0.15},
                                            "max": 1e-3},
                 "residual_vibration_peak": [{"quantity": "strain", "sensor": "crank_root_gauge",
                                              "max": 1e-3},
                                             {"quantity": "acceleration", "sensor": "coupler_imu",
                                              "max": 100.0}]}}}
VIBS = ("scenario", "criteria", "residual_vibration_peak")
#: (id, path of the edit in ON_RIG, new value, text the error must contain)
FITS = [
    ("link", ("scenario", "criteria", "residual_vibration_rms", "point", "link"), "rockr",
     "scenario 'on_rig': criterion residual_vibration_rms[rockr@0.15]: point on link 'rockr': no "
     "such link (links: crank, coupler, rocker)"),
    ("off-link", ("scenario", "criteria", "residual_vibration_rms", "point", "position"), 0.7,
     "criterion residual_vibration_rms[rocker@0.7]: point rocker@0.7: outside the link"),
    ("gauge", VIBS + (0, "sensor"), "coupler_imu",
     "criterion residual_vibration_peak[strain:coupler_imu]: 'coupler_imu' is not a strain gauge "
     "of the plant (strain gauges: crank_root_gauge, coupler_mid_gauge, rocker_mid_gauge)"),
    ("accelerometer", VIBS + (1, "sensor"), "tip_imu",
     "'tip_imu' is not an accelerometer of the plant (accelerometers: coupler_imu, rocker_imu)"),
    ("ideal", ("scenario", "sensors"), "ideal",
     "sensor fault on 'coupler_mid_gauge', which is not a sensor of the plant (ideal sensors: none)"),
    ("input", ("scenario", "disturbances", 0, "input"), "tau2",
     "'tau2' is not an input of the mechanism"),
    ("fault", ("scenario", "disturbances", 1, "sensor"), "dead_gauge",
     "sensor fault on 'dead_gauge', which is not a sensor of the plant"),
    ("rig-file", ("scenario", "sensors"), "rigg",
     "scenario 'on_rig': sensors 'rigg': no such file (give 'ideal', 'rig' for config/rig.yaml, or a "
     "rig file's path)"),
    ("motor", ("scenario", "setpoints"), {"rocker_joint": {"initial": 0.0, "segments": [
        {"type": "step", "time": 0.5, "value": 0.02}]}},
     "set-point for 'rocker_joint', which is not a motor joint"),
]


def _on_rig(path=(), value=None):
    doc = copy.deepcopy(ON_RIG)
    node = doc
    for key in path[:-1]:
        node = node[key]
    if path:
        node[path[-1]] = value
    return load_scenario(doc)


@pytest.mark.parametrize("path,value,message", [f[1:] for f in FITS], ids=[f[0] for f in FITS])
def test_a_scenario_that_does_not_fit_its_plant_is_rejected_before_any_run(path, value, message):
    # an outside trial's misspelt link was found after the whole run (12.9 s), its error naming
    # neither the scenario nor the criterion; a pulse on no input, when the plant started
    from flexmech_ros.bench import sweep
    from flexmech_ros.bench.offline import check_scenario, scenario_parameters

    s = _on_rig()
    assert check_scenario(s, scenario_parameters(s)).name == "gasparetto2001_fourbar"
    bad = _on_rig(path, value)
    with pytest.raises(ConfigurationError) as exc:
        check_scenario(bad, scenario_parameters(bad))
    assert message in str(exc.value)
    with pytest.raises(ConfigurationError) as exc:     # a sweep, before its first run
        sweep.plan(bad, grid={"kp": [2.0, 3.0]})
    assert message in str(exc.value)


def test_a_rig_on_a_mechanism_of_several_coordinates_is_refused_before_any_run():
    # an outside trial's --set drive=rig on the arm was refused by the plant node, started
    from flexmech_ros.bench.offline import check_scenario, scenario_parameters
    from flexmech_ros.core.mechanism import config_dir

    arm = load_scenario(os.path.join(config_dir(), "scenarios", "arm_step.yaml"))
    for key in ("drive", "sensors"):
        with pytest.raises(ConfigurationError, match="scenario 'arm_step': two_link_flexible_arm has 2 "
                                                     "free coordinates: its plant does not take a rig's"):
            check_scenario(arm, scenario_parameters(arm, {key: "rig"}))


@pytest.mark.parametrize("path", SCENARIOS, ids=os.path.basename)
def test_shipped_scenarios_fit_their_plants(path):
    from flexmech_ros.bench.offline import check_scenario, scenario_parameters

    s = load_scenario(path)
    check_scenario(s, scenario_parameters(s))


def test_a_criterion_on_a_faulted_sensor_is_warned_of():
    # an outside trial's dead gauge scored 0 V RMS and passed, silently
    from flexmech_ros.bench.judge import faulted_sensor_warnings

    assert faulted_sensor_warnings(_on_rig()) == []
    w = faulted_sensor_warnings(_on_rig(VIBS + (0, "sensor"), "coupler_mid_gauge"))
    assert w == ["criterion residual_vibration_peak[strain:coupler_mid_gauge] judges the readings of "
                 "coupler_mid_gauge, which the scenario faults (dead from t = 1.5 s): what it measured "
                 "from then on is the fault's"], w
