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


def test_chain_step_is_more_accurate_than_the_exact_step(arm):
    """Torque pulses on both motors through large angles (0.45 rad), 0.5 s, against the table-free
    exact step at 0.25 ms (second order: its own error is a sixteenth of the 1 ms step's): the
    chain's 1 ms step (one table over the elbow angle, frames held at mid-step) is within
    1.2e-3 rad, under half the exact 1 ms step's error, and its elastic state within 7 % of
    its peak."""
    model, _, integ = arm
    n, nu = model.n, model.n_u
    fine, coarse = (ExponentialIntegrator(NonlinearSystem(model), dt) for dt in (2.5e-4, 1e-3))
    x = model.rest_state(model.mech.reference_q)
    ref = []
    for k in range(2000):
        x = fine.step(x, schedule(k * 2.5e-4 + 1e-9))
        if k % 4 == 3:
            ref.append(x)
    ref = np.array(ref)
    runs = {}
    for name, step in (("chain", integ), ("exact", coarse)):
        x, out = model.rest_state(model.mech.reference_q), []
        for k in range(500):
            x = step.step(x, schedule(k * 1e-3 + 1e-9))
            out.append(x)
        runs[name] = np.abs(np.array(out) - ref)
    q, u = np.s_[:, n + nu:], np.s_[:, n:n + nu]
    assert np.abs(ref[q]).max() > 0.4
    assert runs["chain"][q].max() < min(1.2e-3, 0.5 * runs["exact"][q].max()), \
        (runs["chain"][q].max(), runs["exact"][q].max())
    assert runs["chain"][u].max() < 0.07 * np.abs(ref[u]).max()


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
