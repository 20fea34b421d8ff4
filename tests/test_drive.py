"""Motor drives: current loop, current limit, delay and friction against their ODEs."""

import math

import numpy as np
import pytest

from flexmech_ros.core.drive import Drives
from flexmech_ros.core.errors import ConfigurationError
from flexmech_ros.core.plant import Plant

H = 1e-3


def test_ideal_drive_passes_the_command():
    d = Drives(None, ["tau"], H)
    assert d.ideal
    assert d.step([0.3], [5.0], [1e-3]).tolist() == [0.3]


def test_current_loop_torque_integral_is_the_odes():
    """di/dt = (i_ref - i)/T: the torque's integral over each step equals the exact solution's."""
    T, kt = 2.5e-3, 0.05
    d = Drives({"current_time_constant": T, "torque_constant": kt}, ["tau"], H)
    cmd = 0.2
    mean = np.array([d.step([cmd], [0.0], [1.0])[0] for _ in range(20)])
    t = np.arange(21) * H
    exact_integral = cmd * (t - T * (1 - np.exp(-t / T)))          # int_0^t cmd (1 - e^{-s/T}) ds
    np.testing.assert_allclose(mean * H, np.diff(exact_integral), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(d.current, cmd / kt * (1 - math.exp(-20 * H / T)), rtol=1e-12)


def test_current_limit_and_delay():
    d = Drives({"torque_constant": 0.1, "current_limit": 5.0, "command_delay": 2.5e-3}, ["tau"], H)
    assert d.delay_steps == 3                                       # rounded up to whole steps
    out = [d.step([c], [0.0], [1.0])[0] for c in (1.0, 0.2, -0.3, 0.0, 0.0, 0.0)]
    np.testing.assert_allclose(out, [0.0, 0.0, 0.0, 0.5, 0.2, -0.3])   # 1 N m is 10 A: limited to 5 A


def _spin(d, J, omega, steps, cmd=0.0):
    """A rigid inertia J driven through ``d`` (explicit step of the joint's rate)."""
    out = []
    for _ in range(steps):
        tau = d.step([cmd], [omega], [J])[0]
        omega += H * tau / J
        out.append(omega)
    return np.array(out)


def test_coulomb_friction_stops_without_chattering_and_sticks():
    J, Fc, w0 = 2e-3, 0.01, 1.0
    d = Drives({"coulomb_friction": Fc}, ["tau"], H)
    w = _spin(d, J, w0, 400)
    t_stop = J * w0 / Fc                                            # 0.2 s of deceleration at Fc / J
    k = int(round(t_stop / H))
    np.testing.assert_allclose(w[:k - 1], w0 - Fc / J * H * np.arange(1, k), atol=1e-12)
    assert np.all(w[k:] == 0.0), "at rest after stopping: no reversal, no chattering"
    # a motor torque below the Coulomb level holds it at rest; above it, it slides
    assert np.all(_spin(Drives({"coulomb_friction": Fc}, ["tau"], H), J, 0.0, 100, cmd=0.9 * Fc) == 0.0)
    w = _spin(Drives({"coulomb_friction": Fc}, ["tau"], H), J, 0.0, 100, cmd=1.5 * Fc)
    np.testing.assert_allclose(w[-1], 100 * H * 0.5 * Fc / J, rtol=1e-12)


def test_viscous_friction_decay():
    J, b, w0 = 2e-3, 1e-3, 2.0
    w = _spin(Drives({"viscous_friction": b}, ["tau"], H), J, w0, 1000)
    np.testing.assert_allclose(w[-1], w0 * (1 - H * b / J) ** 1000, rtol=1e-12)   # explicit Euler of the ODE
    assert abs(w[-1] / (w0 * math.exp(-b / J * 1.0)) - 1) < 1e-3


@pytest.mark.parametrize("config, match", [
    ({"coulomb": 0.1}, "drive: unknown key 'coulomb'"),
    ({"coulomb_friction": -1.0}, "coulomb_friction .* must be a number >= 0"),
    ({"torque_constant": 0.0}, "torque_constant .* must be > 0"),
    ({"tau": {"viscous_frictio": 1.0}}, r"drive.tau: unknown key 'viscous_frictio'"),
    ({"command_delay": "1 ms"}, "command_delay .* got '1 ms'"),
    ([1, 2], "drive must be a mapping"),
])
def test_bad_drive_config(config, match):
    with pytest.raises(ConfigurationError, match=match):
        Drives(config, ["tau"], H)


def test_plant_with_friction_holds_below_coulomb_and_reports_motor_torque():
    p = Plant(drive={"coulomb_friction": 0.05, "viscous_friction": 1e-3}, prebuild=False)
    for _ in range(200):
        p.command([0.04])
        p.step()
    assert p.qd == 0.0 and p.q == 0.0, "a motor torque below the Coulomb friction leaves it at rest"
    assert p.motor_torque[0] == pytest.approx(0.04) and p.tau[0] == pytest.approx(0.0, abs=1e-15)
    free = Plant(prebuild=False)
    for plant in (p, free):
        for _ in range(300):
            plant.command([0.2])
            plant.step()
    assert 0.3 * free.q < p.q < 0.9 * free.q, "friction slows it down"
