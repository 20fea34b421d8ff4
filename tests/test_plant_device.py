"""The core plant as a device: faults latch and hold, time goes on, pause, damping as a ratio."""

import re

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


def test_overdeflection_is_a_fault_on_translations():
    plant = Plant(fault_max_deflection=1e-6, command_timeout=10.0)
    plant.command([0.5])
    for _ in range(300):
        if not plant.step():
            break
    assert plant.status == "faulted" and "overdeflection" in plant.error, plant.error
    assert np.all(np.isfinite(plant.x))


class _FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


@pytest.mark.parametrize("policy", ["stretch", "catch_up"])
def test_pacer_bounds_the_burst_and_stretches_time_only_beyond_max_lag(policy):
    from flexmech_ros.core.plant import Pacer

    clock = _FakeClock()
    pacer = Pacer(1e-3, policy, max_burst=3, max_lag=0.02, clock=clock)
    done = 0

    def run_for(seconds):
        nonlocal done
        bursts = []
        end = clock.now + seconds
        while clock.now < end:
            n = pacer.take()
            if n:
                pacer.done(n)
                done += n
                bursts.append(n)
            clock.now = round(clock.now + 1e-4, 9)          # wake every 0.1 ms
        return bursts

    def caught_up():
        return pacer.deadlines.lag(clock.now) < 2e-3

    assert max(run_for(0.1)) == 1 and caught_up(), "on time: one step per deadline"
    clock.now += 0.010                                     # a 10 ms stall
    bursts = run_for(0.1)
    assert caught_up() and pacer.stretched_steps == 0, "a stall shorter than max_lag is caught up"
    assert max(bursts) == 3 if policy == "stretch" else max(bursts) >= 10, bursts[:5]
    before = done
    clock.now += 0.200                                     # a 200 ms stall: ~200 steps due at once
    bursts = run_for(0.1)
    assert caught_up()
    if policy == "stretch":                                # all but max_lag (20 steps) dropped
        assert max(bursts) == 3 and abs(pacer.stretched_steps - 180) <= 1, pacer.stretched_steps
    else:
        assert max(bursts) >= 200 and pacer.stretched_steps == 0
    assert done - before == 300 - pacer.stretched_steps, "every step not dropped is integrated"


def test_pacer_refuses_a_max_lag_below_the_burst():
    from flexmech_ros.core.plant import Pacer

    with pytest.raises(ConfigurationError, match="max_lag"):
        Pacer(1e-3, "stretch", max_burst=3, max_lag=0.002)


@pytest.mark.parametrize("torque, words", [([1.0, 2.0], "must hold 1 value(s)"), ([float("nan")], "must be finite"),
                                           (float("nan"), "must be finite"), (["a"], "a sequence of numbers"),
                                           ("a", "a sequence of numbers")])
def test_a_bad_torque_override_is_rejected_before_anything_changes(plant, torque, words):
    """``step(torque=...)`` is checked as a command: a wrong count, a NaN or a non-number raises
    with the reason, and the plant neither steps nor faults."""
    from flexmech_ros.core.plant import CommandRejected

    plant.reset()
    t, x = plant.t, plant.x.copy()
    with pytest.raises(CommandRejected, match=re.escape(words)):
        plant.step(torque=torque)
    assert plant.t == t and plant.error is None and np.array_equal(plant.x, x)
