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


def _reference_step(d, state, command, omega, inertia):
    """The drive's step as numpy arrays per input (the formulas of the module docstring)."""
    line, k, current = state["line"], state["k"], state["current"]
    line[k % len(line)] = np.array(command, dtype=float)
    state["k"] = k + 1
    out, tau_m, friction = (np.zeros(len(d.names)) for _ in range(3))
    for j in range(len(d.names)):
        delay = int(d._delay_each[j])
        delayed = line[(k - delay) % len(line)][j] if k >= delay else 0.0
        i_ref = min(max(delayed / d.k_t[j], -d.i_max[j]), d.i_max[j])
        i = current[j]
        current[j] = i_ref + (i - i_ref) * d._decay[j]
        tau_m[j] = d.k_t[j] * (i_ref + (i - i_ref) * d._mean[j])
        w = omega[j]
        stop = inertia[j] * w / H + tau_m[j] - d.viscous[j] * w
        friction[j] = d.viscous[j] * w + min(max(stop, -d.coulomb[j]), d.coulomb[j])
        out[j] = tau_m[j] - friction[j]
    return out, tau_m, friction


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "python floats"])
def test_drive_step_equals_the_array_formulas_bit_for_bit(compiled):
    config = {"a": {"torque_constant": 0.1, "current_limit": 3.0, "current_time_constant": 4e-4,
                    "coulomb_friction": 0.01, "viscous_friction": 2e-5, "command_delay": 2e-3},
              "b": {"torque_constant": 0.05, "coulomb_friction": 0.02}}
    d = Drives(config, ["a", "b"], H)
    if compiled and not d.compiled:
        pytest.skip("numba is not installed")
    d.compiled = compiled
    state = {"line": [np.zeros(2) for _ in range(d.delay_steps + 1)], "k": 0,
             "current": np.zeros(2)}
    rng = np.random.default_rng(5)
    for k in range(500):
        command = rng.normal(0.0, 0.4, 2) if k % 7 else np.zeros(2)
        omega = rng.normal(0.0, 2.0, 2) if k % 5 else np.array([0.0, -0.0])
        inertia = rng.uniform(1e-4, 1e-2, 2)
        if k % 3 == 0:                # the plant's call: the rate as a nodal entry
            nodal = np.concatenate([omega[::-1], [7.0]])
            got = d.step_nodal(command, nodal, np.array([1, 0]), inertia)
            omega = omega + 0.0
        else:
            got = d.step(command if k % 2 else command.tolist(), omega, inertia)
        ref = _reference_step(d, state, command, omega, inertia)
        for a, b, what in zip((got, d.motor_torque, d.friction, d.current),
                              (*ref, state["current"]), ("torque", "motor", "friction", "current")):
            np.testing.assert_array_equal(a, b, err_msg=f"{what} at step {k}")


def test_plant_reads_the_input_rate_as_b_transpose_times_the_nodal_rates():
    p = Plant(drive={"coulomb_friction": 0.01}, command_timeout=1e3)
    assert p._rate_dofs is not None, "the crank's input selects one nodal DOF"
    p.command([0.2])
    for _ in range(100):
        p.step()
        bd = p._kin[1]
        assert (p._B.T @ bd).tolist() == [bd[d] + 0.0 for d in p._rate_dofs]
