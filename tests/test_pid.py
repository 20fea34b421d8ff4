"""The pure PID law on hand-computed steps."""

import math

import pytest

from flexmech_ros.core.errors import ConfigurationError
from flexmech_ros.core.pid import Pid


def test_proportional_integral_and_derivative_on_measurement():
    pid = Pid(10.0, 1.0, 0.1)
    # first update: e = 0.02, integral = 0.02 * 0.001, no derivative history
    u = pid.update(0.02, 0.0, 0.001)
    assert u == pytest.approx(10 * 0.02 + 1 * 0.02e-3)
    # measurement moves 0.001 rad in 1 ms: dy = 1 rad/s, derivative term -0.1
    u = pid.update(0.02, 0.001, 0.001)
    assert u == pytest.approx(10 * 0.019 + 1 * (0.02e-3 + 0.019e-3) - 0.1 * 1.0)


def test_setpoint_step_causes_no_derivative_kick():
    pid = Pid(0.0, 0.0, 1.0)
    pid.update(0.0, 0.0, 0.001)
    assert pid.update(1.0, 0.0, 0.001) == 0.0


def test_feed_forward_and_filter():
    pid = Pid(0.0, 0.0, 1.0, tau_ff=0.6, tf=0.009)
    pid.update(0.0, 0.0, 0.001)
    # raw rate 1 rad/s through a first-order filter: a = dt / (tf + dt) = 0.1
    assert pid.update(0.0, 0.001, 0.001) == pytest.approx(0.6 - 0.1)


def test_saturation_with_anti_windup():
    pid = Pid(100.0, 10.0, 0.0, u_min=-1.0, u_max=1.0)
    for _ in range(100):
        assert pid.update(1.0, 0.0, 0.01) == 1.0
    assert pid.integral == 0.0, "no windup while saturated"
    assert pid.update(0.0, 0.0, 0.01) == pytest.approx(0.0)


@pytest.mark.parametrize("kwargs, msg", [
    (dict(kp=-1.0), "kp must be >= 0"), (dict(kp=math.nan), "kp must be finite"),
    (dict(kp=1.0, u_min=1.0, u_max=-1.0), "u_min < u_max"), (dict(kp="a"), "kp must be a number")],
    ids=["negative", "nan", "limits", "text"])
def test_bad_gains_rejected(kwargs, msg):
    with pytest.raises(ConfigurationError, match=msg):
        Pid(**kwargs)


def test_motor_pids_are_one_pid_per_motor_with_shared_or_own_gains():
    from flexmech_ros.core.pid import MotorPids

    pids = MotorPids(2, [10.0, 2.0], 1.0, [0.1, 0.0], u_min=-1.0, u_max=[1.0, 0.5])
    alone = [Pid(10.0, 1.0, 0.1, u_min=-1.0, u_max=1.0), Pid(2.0, 1.0, 0.0, u_min=-1.0, u_max=0.5)]
    for k, (r, y) in enumerate([((0.02, 0.5), (0.0, 0.0)), ((0.02, 0.5), (0.001, 0.01)),
                                ((0.03, -0.4), (0.004, 0.02))]):
        assert pids.update(r, y, 0.002) == [p.update(ri, yi, 0.002) for p, ri, yi in zip(alone, r, y)], k
    assert pids.update((0.0, 5.0), (0.0, 0.0), 0.002)[1] == 0.5, "the second motor's own limit"
    pids.reset()
    assert [p.integral for p in pids.pids] == [0.0, 0.0]


def test_motor_pids_reject_a_bad_gain_naming_its_motor_and_change_nothing():
    from flexmech_ros.core.pid import MotorPids

    pids = MotorPids(2, 1.0, kd=0.1)
    with pytest.raises(ConfigurationError, match="motor 1: kd must be >= 0"):
        pids.set_gains(kp=[2.0, 3.0], ki=0.0, kd=[0.1, -1.0])
    assert [p.kp for p in pids.pids] == [1.0, 1.0]
    with pytest.raises(ConfigurationError, match="kp has 3 values for 2 motor"):
        MotorPids(2, [1.0, 2.0, 3.0])


def test_a_per_motor_parameter_takes_one_value_or_a_list_each_checked():
    import array

    from flexmech_ros.nodes.pid_controller_node import PARAMETERS

    kp, joint = PARAMETERS["kp"], PARAMETERS["feedback_joint"]
    assert kp.check("kp", 2) == 2.0 and kp.check("kp", [1, 0.5]) == [1.0, 0.5]
    assert kp.check("kp", array.array("d", [0.3, 0.1])) == [0.3, 0.1], "a ROS double array"
    assert joint.check("feedback_joint", ["shoulder_joint", "elbow_joint"]) == ["shoulder_joint", "elbow_joint"]
    for bad in ([1.0, -1.0], [1.0, "x"], [], "5"):
        with pytest.raises(ConfigurationError, match=r"parameter kp = .* rejected: it must be a number or a list "
                                                     r"of numbers \(one per motor\), >= 0"):
            kp.check("kp", bad)
    with pytest.raises(ConfigurationError, match="rejected: it must be a number, >= 0"):
        PARAMETERS["step_time"].check("step_time", [1.0, 2.0])
    with pytest.raises(ConfigurationError, match=r"parameter feedback_joint has no value \(an empty list\?\): it must "
                                                 r"be a string or a list of strings"):
        joint.check("feedback_joint", None)        # rclpy's value of -p feedback_joint:=[]
