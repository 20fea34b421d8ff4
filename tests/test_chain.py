"""Two free coordinates in the fast path: the two-link flexible arm (config/two_link_arm.yaml)."""

import os

import numpy as np
import pytest

from flexmech_ros.core.chain import ChainIntegrator, ChainSystem, chain_reason
from flexmech_ros.core.dynamics import FlexibleModel
from flexmech_ros.core.integration import ExponentialIntegrator
from flexmech_ros.core.mechanism import Mechanism, config_dir, load_description, load_mechanism
from flexmech_ros.core.plant import Plant
from flexmech_ros.core.systems import NonlinearSystem

ARM = os.path.join(config_dir(), "two_link_arm.yaml")


def schedule(t):
    """Shoulder and elbow torques [N m]: pulses on both motors, then free."""
    if t < 0.15:
        return np.array([0.2, -0.05])
    if t < 0.3:
        return np.array([-0.05, 0.08])
    return np.zeros(2)


@pytest.fixture(scope="module")
def arm():
    model = FlexibleModel(load_mechanism(ARM))
    system = ChainSystem(model)
    integ = ChainIntegrator(system, 1e-3)
    system.table.build()
    integ.propagators.build()
    return model, system, integ


def test_chain_right_hand_side_and_nodal_state_equal_the_exact_model(arm):
    model, system, _ = arm
    rng = np.random.default_rng(0)
    n, nu = model.n, model.n_u
    for _ in range(5):
        q = rng.uniform(-3, 3, 2)
        x = model.rest_state(q, rng.normal(size=nu) * 1e-5)
        x[:nu], x[nu:n] = rng.normal(size=nu) * 1e-3, rng.normal(size=2) * 3
        v = rng.normal(size=2) * 0.1
        exact = model.rhs(x, v)
        assert np.abs(system.rhs(x, v) - exact).max() < 1e-7 * np.abs(exact).max()
        b, rate, r = system.nodal_state(x)
        st = model.kin.solve(q)
        wrapped = np.remainder(r - st.r + np.pi, 2 * np.pi) - np.pi      # angles modulo a turn
        assert np.abs(np.delete(r - st.r, np.s_[2::3])).max() < 1e-9 and np.abs(wrapped).max() < 1e-9
        assert np.abs(rate - (st.S @ x[nu:n] + model.P @ x[:nu])).max() < 1e-7


def test_undamped_arm_conserves_energy(arm):
    """After torque pulses on both motors (a tenth of :func:`schedule`'s, t < 0.3 s), undamped:
    the energy (the chain's, equal to the exact model's) constant to 0.5 % over 5 s."""
    model, system, integ = arm
    n, nu = model.n, model.n_u
    x = model.rest_state(model.mech.reference_q)
    energy = []
    for k in range(5000):
        x = integ.step(x, 0.1 * schedule(k * 1e-3 + 1e-9))
        if k >= 300 and k % 100 == 0:
            energy.append(sum(system.energy(x)))
            if k % 1000 == 0:
                assert abs(energy[-1] - sum(model.energy(model.terms(x[n + nu:]), x))) < 1e-7 * energy[-1]
    energy = np.array(energy)
    assert energy.min() > 1e-5
    assert (energy.max() - energy.min()) / energy.mean() < 0.005


def test_chain_step_is_the_exact_step_with_tabulated_propagators(arm):
    """Torque pulses on both motors through large angles (0.45 rad): the chain's step (one table
    over the elbow angle, the step's frame held over it) gives the angles of the table-free exact
    ETD2RK step at the arm's own configuration to 1e-6 rad, its elastic state to 5e-4 of its
    peak (the propagators' interpolation)."""
    model, _, integ = arm
    n, nu = model.n, model.n_u
    exact = ExponentialIntegrator(NonlinearSystem(model), 1e-3)
    xc = xe = model.rest_state(model.mech.reference_q)
    diff, peak = np.zeros(model.n_state), np.zeros(model.n_state)
    for k in range(500):
        v = schedule(k * 1e-3 + 1e-9)
        xc, xe = integ.step(xc, v), exact.step(xe, v)
        diff, peak = np.maximum(diff, np.abs(xc - xe)), np.maximum(peak, np.abs(xe))
    assert peak[n + nu:].max() > 0.4
    assert diff[n + nu:].max() < 1e-6
    for part in (np.s_[:nu], np.s_[n:n + nu]):
        assert diff[part].max() < 5e-4 * peak[part].max()


def test_the_plant_steps_the_arm_by_its_symmetry_and_names_why_not_otherwise():
    """The arm's plant takes the chain's step; the five-bar (two ground pins) and the arm with
    gravity on take the exact step, and the reason is the one :func:`chain_reason` names."""
    five = load_mechanism(os.path.join(config_dir(), "five_bar.yaml"))
    assert "4 links and 2 free coordinates" in chain_reason(five)
    assert isinstance(Plant(config=ARM).sim.integrator, ChainIntegrator)
    assert isinstance(Plant(config=os.path.join(config_dir(), "five_bar.yaml"), prebuild=False).sim.integrator,
                      ExponentialIntegrator)
    desc = load_description(ARM)
    desc["gravity"]["enabled"] = True
    assert "gravity" in chain_reason(Mechanism(desc))
    assert isinstance(Plant(config=ARM, gravity=True, prebuild=False).sim.integrator, ExponentialIntegrator)


def test_the_arm_under_a_delayed_pd_settles_as_the_exact_step_does():
    """A PD on both joints, sampled every 2 ms from measurements 3 ms old, steps the shoulder to
    0.5 rad at 5 s: a loop near its margin, which the table-free exact step settles (peak joint
    rate 9.3 rad/s over 12 s, no model-limit event). The plant's chain step does the same over
    7 s (a frame held at mid-step, 2.5x closer to the exact solution in open loop, blew up to
    65 rad/s by 6 s here)."""
    import collections

    plant = Plant(config=ARM, damping_ratio=0.01, command_timeout=10.0)
    measured = collections.deque(maxlen=4)
    torque, peak = [0.0, 0.0], 0.0
    for k in range(7000):
        m = plant.measurements()
        measured.append((m["joint_position"].copy(), m["joint_velocity"].copy()))
        if k % 2 == 0:
            (pos, vel), shoulder = measured[0], 0.5 if k >= 5000 else 0.0
            torque = [2.0 * (shoulder - pos[0]) - 0.15 * vel[0], -0.5 * pos[1] - 0.02 * vel[1]]
        plant.command(torque)
        plant.step()
        peak = max(peak, np.abs(m["joint_velocity"]).max())
    assert plant.model_limit_events == 0 and peak < 15.0, (plant.model_limit_events, peak)
    assert abs(plant.measurements()["joint_position"][0] - 0.5) < 0.3, "it rises toward the set-point"
