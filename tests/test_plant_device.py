"""The core plant as a device: faults latch and hold, time goes on, pause, damping as a ratio."""

import numpy as np
import pytest

from flexmech_ros.core.errors import ConfigurationError
from flexmech_ros.core.linearization import linearize
from flexmech_ros.core.plant import Plant


@pytest.fixture(scope="module")
def plant():
    return Plant(damping_ratio=0.01, command_timeout=10.0)


def test_a_fault_holds_the_state_at_rest_and_time_goes_on(plant):
    plant.reset()
    plant.set_limits(torque_limit=1e4, command_timeout=10.0)
    plant.command([1e4])                       # a controller gone mad: overspeed within ms
    t0 = plant.t
    for _ in range(200):
        plant.step()
        if plant.error:
            break
    assert plant.status == "faulted" and ("overspeed" in plant.error or "diverged" in plant.error), plant.error
    held = plant.measurements()
    t_fault = plant.t
    for _ in range(50):
        assert plant.step() is False
    m = plant.measurements()
    assert plant.t == pytest.approx(t_fault + 50 * plant.dt), "simulated time goes on while faulted"
    np.testing.assert_array_equal(m["joint_position"], held["joint_position"])
    assert np.all(m["joint_velocity"] == 0.0) and np.all(plant.tau == 0.0), "held at rest, zero torque"
    assert all(np.all(np.isfinite(v)) for v in m.values())
    plant.command([0.0])
    assert plant.status == "faulted", "latched: a command does not clear it"
    plant.reset()
    assert plant.status == "running" and plant.error is None and plant.faults >= 1
    assert plant.t > t0 and plant.q == plant.initial_q
    plant.set_limits(torque_limit=2.0, command_timeout=10.0)


def test_pause_holds_and_resume_lets_the_command_act(plant):
    plant.reset()
    plant.pause()
    plant.command([0.5])
    for _ in range(20):
        assert plant.step() is False
    assert plant.status == "paused" and plant.q == plant.initial_q and np.all(plant.tau == 0.0)
    plant.resume()
    plant.command([0.5])
    for _ in range(20):
        assert plant.step()
    assert plant.q > plant.initial_q and plant.status == "running"


def test_damping_ratio_gives_that_ratio_at_the_first_two_modes(plant):
    lam = np.linalg.eigvals(linearize(plant.model, np.array([0.0])).F)
    lam = lam[lam.imag > 1.0]
    lam = lam[np.argsort(np.abs(lam))][:2]
    np.testing.assert_allclose(-lam.real / np.abs(lam), 0.01, rtol=1e-6)


def test_bad_fault_and_damping_settings_are_rejected():
    with pytest.raises(ConfigurationError, match="damping_ratio"):
        Plant(damping_ratio=1.5, prebuild=False)
    with pytest.raises(ConfigurationError, match="not both"):
        Plant(damping_ratio=0.01, beta=1e-5, prebuild=False)
    with pytest.raises(ConfigurationError, match="fault_max_rate"):
        Plant(fault_max_rate=0.0, prebuild=False)
