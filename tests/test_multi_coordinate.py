"""Mechanisms with two free coordinates (config/two_link_arm.yaml, config/five_bar.yaml): the
model in the rigid-link limit against independent rigid models written here (Lagrange), with
the table-free exact step; the plant steps the five-bar with it and the arm with the chain's step
(test_chain.py)."""

import json
import os

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flexmech_ros.core.chain import ChainIntegrator, ChainSystem
from flexmech_ros.core.dynamics import FlexibleModel
from flexmech_ros.core.errors import ConfigurationError
from flexmech_ros.core.integration import ExponentialIntegrator
from flexmech_ros.core.mechanism import config_dir, load_mechanism
from flexmech_ros.core.plant import Plant
from flexmech_ros.core.systems import NonlinearSystem

ARM = os.path.join(config_dir(), "two_link_arm.yaml")
FIVE_BAR = os.path.join(config_dir(), "five_bar.yaml")
MU = 0.272
T_END, DT = 0.3, 2.5e-4


def rod_mass_matrix(jac_p, jac_q, m):
    """Generalized mass of a uniform rod from the Jacobians of its ends: T = m/6 (|P'|^2 + P'.Q' + |Q'|^2)."""
    return m / 6 * (2 * jac_p.T @ jac_p + jac_p.T @ jac_q + jac_q.T @ jac_p + 2 * jac_q.T @ jac_q)


class RigidMechanism:
    """Lagrange's equations of a planar rigid mechanism whose points are closed-form (analytic)
    functions of two angles ``phi``: ``M phi'' + M' phi' - dT/dphi = B tau``. The points'
    Jacobians are complex-step derivatives (exact to rounding), ``dM/dphi`` central differences
    of the exact ``M``."""

    def __init__(self, points, rods, masses, rotors, inputs):
        self.points, self.rods, self.masses = points, rods, masses
        self.rotors, self.inputs = np.diag(rotors), np.array(inputs, dtype=float)

    def jacobians(self, phi):
        h = 1e-30
        cols = [self.points(phi + 1j * h * np.eye(2)[k]).imag / h for k in range(2)]
        return np.stack(cols, axis=-1)                  # (n_points, 2, 2)

    def mass(self, phi):
        J = self.jacobians(phi)
        M = self.rotors.copy()
        for a, b, m in self.rods:
            M += rod_mass_matrix(J[a], J[b], m)
        for p, m in self.masses:
            M += m * J[p].T @ J[p]
        return M

    def rhs(self, t, y, tau):
        phi, w = y[:2], y[2:]
        h = 1e-5
        dM = [(self.mass(phi + h * e) - self.mass(phi - h * e)) / (2 * h) for e in np.eye(2)]
        dT = np.array([0.5 * w @ d @ w for d in dM])
        force = self.inputs @ tau - (dM[0] * w[0] + dM[1] * w[1]) @ w + dT
        return np.concatenate([w, np.linalg.solve(self.mass(phi), force)])

    def simulate(self, phi0, tau, t):
        sol = solve_ivp(self.rhs, (0, t[-1]), np.concatenate([phi0, [0.0, 0.0]]), args=(tau,),
                        t_eval=t, rtol=1e-10, atol=1e-12, method="DOP853")
        return sol.y[:2].T


def _unit(angle):
    return np.array([np.cos(angle), np.sin(angle)])


def arm():
    """The two-link arm: A at the origin, upper arm 0.40 m at phi1, forearm 0.30 m at phi2
    (absolute), 0.15 kg at the elbow, 0.05 kg at the tip, rotors 2e-3 (shoulder, turns with
    the upper arm) and 2e-4 kg m^2 (elbow, turns with the forearm). The elbow motor turns the
    forearm and reacts on the upper arm: Q = (tau_s - tau_e, tau_e)."""
    def points(phi):
        b = 0.40 * _unit(phi[0])
        return np.array([0 * b, b, b + 0.30 * _unit(phi[1])])

    return RigidMechanism(points, [(0, 1, MU * 0.40), (1, 2, MU * 0.30)], [(1, 0.15), (2, 0.05)],
                          [2e-3, 2e-4], [[1, -1], [0, 1]])


def five_bar():
    """The five-bar: cranks 0.2 m at A (0, 0) (angle phi1 of A->B) and E (0.2, 0) (angle phi2 of
    D->E), arms 0.2236 m meeting at C on the left of B->D, 0.05 kg at C, rotors 4e-4 kg m^2;
    each motor turns its crank."""
    L2 = L3 = 0.2236068
    E = np.array([0.2, 0.0])

    def points(phi):
        B = 0.2 * _unit(phi[0])
        D = E - 0.2 * _unit(phi[1])
        d = D - B
        dist = np.sqrt(d @ d)
        a = (L2 ** 2 - L3 ** 2 + dist ** 2) / (2 * dist)
        e = d / dist
        C = B + a * e + np.sqrt(L2 ** 2 - a ** 2) * np.array([-e[1], e[0]])
        return np.array([0 * B, B, C, D, E + 0 * B])

    return RigidMechanism(points, [(0, 1, MU * 0.2), (1, 2, MU * L2), (2, 3, MU * L3), (3, 4, MU * 0.2)],
                          [(2, 0.05)], [4e-4, 4e-4], np.eye(2))


@pytest.mark.parametrize("config, rigid, tau, chain", [
    (ARM, arm, [0.02, -0.01], False),
    (ARM, arm, [0.02, -0.01], True),
    (FIVE_BAR, five_bar, [0.01, 0.005], False),
], ids=["two-link-arm", "two-link-arm-chain", "five-bar"])
def test_rigid_link_limit_matches_an_independent_rigid_model(config, rigid, tau, chain):
    """EJ, EA x 1e4 (the deflection under these torques ~1e-8 rad): the free coordinates of the
    model, stepped exactly (table-free ETD2RK at 0.25 ms; for the arm also the plant's step, the
    chain's with its tables), equal the rigid mechanism's angles to 1e-5 rad over 0.3 s of a
    motion of ~0.1 rad."""
    mech = load_mechanism(config, stiffness_scale=1e4)
    model = FlexibleModel(mech)
    if chain:
        integ = ChainIntegrator(ChainSystem(model), DT)
        integ.prefill(-0.5, 0.5)
    else:
        integ = ExponentialIntegrator(NonlinearSystem(model), DT)
    x = model.rest_state(mech.reference_q)
    n = int(round(T_END / DT))
    every = int(round(0.01 / DT))
    got = [x[model.q_slice].copy()]
    v = np.array(tau)
    for k in range(1, n + 1):
        x = integ.step(x, v)
        if k % every == 0:
            got.append(x[model.q_slice].copy())
    t = np.arange(len(got)) * 0.01
    want = rigid().simulate(np.array(mech.reference_q, dtype=float), v, t)
    got = np.array(got)
    assert np.abs(got[-1] - got[0]).max() > 0.05, "a real motion"
    err = np.abs(got - want).max()
    assert err < 1e-5, f"max |q - phi_rigid| = {err:.2e} rad"


@pytest.mark.parametrize("config", [ARM, FIVE_BAR], ids=["two-link-arm", "five-bar"])
def test_the_plant_steps_two_free_coordinates_as_simulate_does(config, tmp_path):
    """The plant of a mechanism with two free coordinates (the exact step): its joints, inputs
    and ERLS coordinates by the YAML's names; driven by the torques of a CSV, the same joint
    angles as `simulate --inputs` (the same step) to 1e-12."""
    from flexmech_ros.core.driven import InputTable, simulate_inputs

    mech = load_mechanism(config)
    a, b = mech.input_names
    csv_path = tmp_path / "torques.csv"
    csv_path.write_text(f"t,{a},{b}\n0,0.02,-0.01\n0.05,0,0\n")
    columns, data = simulate_inputs(mech, InputTable.from_csv(str(csv_path), mech.input_names), t_end=0.1)
    plant = Plant(config=config, command_timeout=100)
    assert plant.mech.input_names == [a, b] and len(plant.erls_names) == 2
    got = []
    for k in range(100):
        plant.step(torque=[0.02, -0.01] if k < 50 else [0.0, 0.0])
        got.append(plant.measurements()["joint_position"])
    want = data[1:, [columns.index(name) for name in plant.joint_names]]
    assert np.abs(np.array(got) - want).max() < 1e-12
    assert np.abs(want[-1] - want[0]).max() > 1e-3                # it moved
    assert plant.status == "running" and plant.model_limit_events == 0
    pos, rate = plant.erls
    assert pos.shape == rate.shape == (2,)


def test_the_plant_of_two_coordinates_refuses_what_it_does_not_take():
    with pytest.raises(ConfigurationError, match="2 free coordinates: its plant does not take initial_q"):
        Plant(config=ARM, initial_q=0.3)
    with pytest.raises(ConfigurationError, match="does not take the linear model"):
        Plant(config=ARM, model_kind="linear")
    with pytest.raises(ConfigurationError, match="does not take a rig's sensors"):
        Plant(config=ARM, drive={"shoulder": {"torque_constant": 0.1}})


@pytest.mark.parametrize("config", [ARM, FIVE_BAR], ids=["two-link-arm", "five-bar"])
def test_modes_and_linear_model_of_two_coordinates(config):
    """Two rigid modes (zero frequency: no gravity) and the elastic ones, from the model."""
    from flexmech_ros.core.linearization import linearize

    mech = load_mechanism(config)
    lin = linearize(FlexibleModel(mech), mech.reference_q)
    eig = np.linalg.eigvals(lin.F)
    assert lin.G.shape[1] == 2
    assert np.sum(np.abs(eig) < 1e-6) == 4                  # two rigid coordinates: four zero eigenvalues
    assert np.abs(eig.real).max() < 1e-6 * np.abs(eig).max()


def test_simulate_inputs_runs_two_coordinates_offline_and_keeps_the_energy(tmp_path):
    """`simulate --inputs` on the arm (the exact step): the columns by name, and once the
    torques are off (t >= 0.1 s) the energy (kinetic + elastic) stays what the torques gave."""
    from flexmech_ros.core.driven import InputTable, simulate_inputs

    csv_path = tmp_path / "torques.csv"
    csv_path.write_text("t,shoulder,elbow\n0,0.02,-0.01\n0.1,0,0\n")
    mech = load_mechanism(ARM)
    columns, data = simulate_inputs(mech, InputTable.from_csv(str(csv_path), mech.input_names),
                                    t_end=0.3, energy=True)
    assert columns[:9] == ["t", "shoulder_joint", "shoulder_joint_rate", "elbow_joint", "elbow_joint_rate",
                           "shoulder", "elbow", "q_q1", "q_q2"]
    total = data[:, columns.index("total")]
    after = total[data[:, 0] >= 0.1]
    assert after[0] > 1e-4
    assert np.abs(after / after[0] - 1).max() < 1e-3


def test_modes_linearize_and_damping_take_two_coordinates(tmp_path, capsys):
    """`flexmech modes`/`linearize` take one angle per coordinate (default: the YAML's
    reference_q), drop the two rigid modes, and the plant's damping ratio fits Rayleigh damping at
    the first two elastic modes (before, mode 1 was a rigid one at 0 Hz and the plant refused)."""
    from flexmech_ros.cli.main import main

    assert main(["modes", "--config", ARM, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["q"] == [0.0, 0.0] and out["frequencies_hz"][0] > 1.0
    assert main(["modes", "--config", ARM, "--q", "0.3,-0.2", "--json"]) == 0
    assert main(["modes", "--config", ARM, "--q", "0.3"]) == 2
    assert "--q needs 2 angle(s) [rad], one per free coordinate (q1, q2)" in capsys.readouterr().err
    assert main(["linearize", "--config", FIVE_BAR, "--out", str(tmp_path / "lin.npz")]) == 0
    plant = Plant(config=FIVE_BAR, damping_ratio=0.01)
    assert plant.mech.alpha > 0 and plant.mech.beta > 0
