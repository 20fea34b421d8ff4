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
