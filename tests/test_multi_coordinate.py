"""Mechanisms with two free coordinates (config/two_link_arm.yaml, config/five_bar.yaml): the
model in the rigid-link limit against independent rigid models written here (Lagrange), with
the table-free exact step the plant steps them with; the step's modes against the rest
Jacobian's phi functions; energy and a delayed closed loop."""

import json
import os

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flexmech_ros.core.dynamics import FlexibleModel
from flexmech_ros.core.errors import ConfigurationError
from flexmech_ros.core.integration import ExponentialIntegrator, Modes
from flexmech_ros.core.linearization import exponential_phis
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


@pytest.mark.parametrize("config, rigid, tau", [
    (ARM, arm, [0.02, -0.01]),
    (FIVE_BAR, five_bar, [0.01, 0.005]),
], ids=["two-link-arm", "five-bar"])
def test_rigid_link_limit_matches_an_independent_rigid_model(config, rigid, tau):
    """EJ, EA x 1e4 (the deflection under these torques ~1e-8 rad): the free coordinates of the
    model, stepped exactly (ETD2RK at 0.25 ms through the modes at each step, as the plant
    steps them), equal the rigid mechanism's angles to 1e-5 rad over 0.3 s of a motion of
    ~0.1 rad."""
    mech = load_mechanism(config, stiffness_scale=1e4)
    model = FlexibleModel(mech)
    integ = ExponentialIntegrator(NonlinearSystem(model), DT)
    x = model.rest_state(mech.reference_q)
    n = int(round(T_END / DT))
    every = int(round(0.01 / DT))
    got = [x[model.q_slice].copy()]
    v = np.pad(tau, (0, model.n_in - len(tau)))          # the five-bar's end stops: not in contact
    for k in range(1, n + 1):
        x = integ.step(x, v)
        if k % every == 0:
            got.append(x[model.q_slice].copy())
    t = np.arange(len(got)) * 0.01
    want = rigid().simulate(np.array(mech.reference_q, dtype=float), np.array(tau), t)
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


def schedule(t):
    """Torques on both motors [N m]: two pulses, then free."""
    if t < 0.15:
        return np.array([0.2, -0.05])
    if t < 0.3:
        return np.array([-0.05, 0.08])
    return np.zeros(2)


@pytest.mark.parametrize("config, damping", [(FIVE_BAR, {}), (FIVE_BAR, {"beta": 2e-5}), (ARM, {})],
                         ids=["five-bar", "five-bar-beta", "two-link-arm"])
def test_the_modes_give_the_phi_functions_of_the_rest_jacobian(config, damping):
    """Undamped, or with stiffness-proportional damping, and without gravity, ``e^{hJ}``,
    ``h phi_1(hJ)``, ``h phi_2(hJ)`` through the modes (:class:`Modes`) are those of the rest
    Jacobian of size 2 n (:func:`exponential_phis`) to 1e-10 of their largest entry, at
    configurations away from the reference."""
    mech = load_mechanism(config, **damping)
    model = FlexibleModel(mech)
    for dq in ([0.0, 0.0], [0.4, -0.3], [-0.7, 0.2]):
        q = mech.reference_q + np.array(dq)
        J, _ = model.jacobian_at_rest(q)
        modes = Modes(model.terms(q), model.n_u, 1e-3)
        for want, got in zip(exponential_phis(J, 1e-3), modes.matrices()):
            assert np.abs(got - want).max() < 1e-10 * np.abs(want).max()


def test_the_step_with_mass_proportional_damping_and_gravity_is_as_accurate_as_the_jacobians():
    """Rayleigh damping with a mass-proportional part (its off-diagonal modal coupling left to
    the second stage) and gravity on (its configuration stiffness too), 0.5 s of torque pulses
    on the arm: at 1 ms the step through the modes is as close to the 0.1 ms solution as the
    ETD2RK step with the phi functions of the whole rest Jacobian (angles 5e-3 rad off, both),
    and the two steps differ by less than a tenth of that."""
    mech = load_mechanism(ARM, alpha=5.0, beta=2e-5, gravity=True)
    model = FlexibleModel(mech)
    n, nu = model.n, model.n_u

    def run(h, whole_jacobian=False):
        integ = ExponentialIntegrator(NonlinearSystem(model), h)
        y, out, every = model.rest_state(mech.reference_q), [], int(round(1e-3 / h))
        for k in range(int(round(0.5 / h))):
            v = schedule(k * h + 1e-9)
            if whole_jacobian:
                E, P, Q = exponential_phis(model.jacobian_at_rest(y[model.q_slice])[0], h)
                f = model.rhs(y, v)
                a = y + P @ f
                y = a + Q @ (model.rhs(a, v) - E @ f)
            else:
                y = integ._exact_part(y, v, h)        # one part: the modes against the Jacobian
            if (k + 1) % every == 0:
                out.append(y.copy())
        return np.array(out)

    ref, modal, whole = run(1e-4), run(1e-3), run(1e-3, whole_jacobian=True)
    assert np.abs(ref[:, n + nu:] - ref[0, n + nu:]).max() > 0.3
    for part in (np.s_[:, n + nu:], np.s_[:, n:n + nu]):
        err_modal, err_whole = np.abs(modal - ref)[part].max(), np.abs(whole - ref)[part].max()
        assert err_modal < 1.05 * err_whole, (err_modal, err_whole)
        assert np.abs(modal - whole)[part].max() < 0.1 * err_whole


@pytest.mark.parametrize("config", [ARM, FIVE_BAR], ids=["two-link-arm", "five-bar"])
def test_undamped_two_coordinates_conserve_energy(config):
    """After torque pulses on both motors (a tenth of :func:`schedule`'s, t < 0.3 s), undamped:
    the energy constant to 0.5 % over 5 s of the plant's step."""
    model = FlexibleModel(load_mechanism(config))
    system = NonlinearSystem(model)
    integ = ExponentialIntegrator(system, 1e-3)
    x = model.rest_state(model.mech.reference_q)
    energy = []
    for k in range(5000):
        x = integ.step(x, np.pad(0.1 * schedule(k * 1e-3 + 1e-9), (0, model.n_in - 2)))
        if k >= 300 and k % 100 == 0:
            energy.append(sum(system.energy(x)))
    energy = np.array(energy)
    assert energy.min() > 1e-5
    assert (energy.max() - energy.min()) / energy.mean() < 0.005


def test_the_arm_under_a_delayed_pd_settles():
    """A PD on both joints, sampled every 2 ms from measurements 3 ms old, steps the shoulder to
    0.5 rad at 5 s: a loop near its margin, which the plant's step settles (peak joint rate
    9.3 rad/s, no model-limit event). A step whose frame was held at mid-step, 2.5x closer to
    the exact solution in open loop, blew up to 65 rad/s by 6 s here."""
    import collections

    plant = Plant(config=ARM, damping_ratio=0.01, command_timeout=10.0)
    assert isinstance(plant.sim.integrator, ExponentialIntegrator) and plant.model.compiled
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


def test_fast_turns_are_split_into_parts_and_stay_stable():
    """The undamped arm spinning freely at 45 rad/s: in whole 1 ms steps the world-frame step
    diverged within 0.02 s (its stiff axial directions turn 0.045 rad in a step, left to the
    explicit second stage); split so that no link turns by more than 0.01 rad in a part, its
    energy holds to 1e-3 over 1 s."""
    mech = load_mechanism(ARM)
    model = FlexibleModel(mech)
    system = NonlinearSystem(model)
    integ = ExponentialIntegrator(system, 1e-3)
    x = model.rest_state(mech.reference_q)
    x[model.n_u:model.n] = 45.0
    e0 = sum(system.energy(x))
    for _ in range(1000):
        x = integ.step(x, np.zeros(2))
    assert abs(sum(system.energy(x)) / e0 - 1) < 1e-3
    assert integ.sub_steps >= 4 * 1000


def bang_bang(plant, amplitude, steps, on_fault=None):
    """Random bang-bang torques on both motors, switching every 50-300 steps (seeded)."""
    rng = np.random.default_rng(0)
    tau, switch = np.zeros(2), 0
    for k in range(steps):
        if k >= switch:
            tau, switch = rng.choice([-amplitude, amplitude], 2), k + rng.integers(50, 300)
        plant.command(tau)
        plant.step()
        if plant.status != "running":
            on_fault(plant)


def test_the_five_bar_keeps_off_its_singular_configurations():
    """0.1 N m bang-bang on both motors for 3 s (1 % damping): the stops at the effector joint
    (0.2 rad from the arms' collinear configurations) are hit and the plant runs without a
    fault (without the stops it faulted 12 times in 10 s)."""
    plant = Plant(config=FIVE_BAR, damping_ratio=0.01, command_timeout=100)

    def fail(p):
        raise AssertionError(p.error)

    bang_bang(plant, 0.1, 3000, fail)
    assert plant.sim.stops.contact_steps > 0


def test_the_five_bar_halts_at_the_end_of_its_range_and_moves_on():
    """A controller on the wrong joints (a PD of the left crank and elbow, at the default torque
    limit) drives the arms past collinear, where the loop cannot close: before, a fault at 1.42 s
    ("the mechanism cannot be assembled"). The linkage halts there instead, held while the
    motors push on, and swings away once they let go."""
    plant = Plant(config=FIVE_BAR, damping_ratio=0.01, command_timeout=100)
    idx = [plant.joint_names.index(j) for j in ("left_joint", "left_elbow_joint")]
    effector = plant.joint_names.index("effector_joint")
    sp, held = [plant._pos[i] + 0.1 for i in idx], [0.0, 0.0]
    for k in range(2000):
        if k % 2 == 0:
            held = [0.5 * ((s - 0.1 if k < 1000 else s) - plant._pos[i]) - 0.01 * plant._vel[i]
                    for s, i in zip(sp, idx)]
        plant.command(held)
        plant.step()
        assert plant.status == "running", plant.error
    assert "end of the linkage's range" in plant.model_limit and "cannot be assembled" in plant.model_limit
    assert plant._pos[effector] > -0.2, "at the stretched boundary, past the stop"
    events = plant.model_limit_events
    for _ in range(500):
        plant.command([0.0, 0.0])
        plant.step()
        assert plant.status == "running", plant.error
    assert plant._pos[effector] < -1.0 and plant.model_limit_events - events <= 2
    assert all(np.all(np.isfinite(v)) for v in plant.measurements().values())


def test_a_step_diverging_on_its_way_out_of_the_range_halts_too():
    """The same wrong controller 0.5 rad off (an outside trial): the arms close on their stop at
    90 rad/s and the step diverges from the rigid state too (the ERLS velocities grow without
    bound towards the stretched configuration), a fault at 0.235 s before. Its rigid motion
    leaves the range within the step: it halts."""
    plant = Plant(config=FIVE_BAR, damping_ratio=0.01, command_timeout=100)
    idx = [plant.joint_names.index(j) for j in ("left_joint", "left_elbow_joint")]
    sp, held, messages = [plant._pos[i] + 0.5 for i in idx], [0.0, 0.0], set()
    for k in range(600):
        if k % 2 == 0:
            held = [0.5 * (s - plant._pos[i]) - 0.01 * plant._vel[i] for s, i in zip(sp, idx)]
        plant.command(held)
        plant.step()
        assert plant.status == "running", plant.error
        messages.add(plant.model_limit.split(" s: ", 1)[-1])
    assert any("end of the linkage's range (its rigid motion leaves the range within the step" in m
               for m in messages), sorted(messages)[:3]


def test_the_five_bar_resets_from_wherever_a_fault_left_it():
    """0.5 N m bang-bang drives the light five-bar into steps that diverge near its singular
    configurations (faults, latched and reported: 4 in 6 s; where the step would leave its
    range it halts instead); ``reset`` after each brings it back to its reference configuration (the
    kinematics start again from the reference branch: before, walking back from q = (-8.0,
    -7.7) left the workspace and ``reset`` raised)."""
    plant = Plant(config=FIVE_BAR, damping_ratio=0.01, command_timeout=100, torque_limit=0.5)
    resets = []

    def reset(p):
        p.reset()
        resets.append(p.erls[0])

    bang_bang(plant, 0.5, 6000, reset)
    assert len(resets) >= 2
    np.testing.assert_allclose(resets, [plant.mech.reference_q] * len(resets), atol=1e-12)


def test_a_divergence_names_every_coordinate_and_the_time():
    """The error of a diverged step names both free coordinates, and a run names its time."""
    from flexmech_ros.core.errors import IntegrationError
    from flexmech_ros.core.simulator import Simulator

    model = FlexibleModel(load_mechanism(ARM))
    system = NonlinearSystem(model)
    x = model.rest_state(model.mech.reference_q)
    x[:model.n_u] = 2e3                                   # the step leaves |x| <= 1000
    sim = Simulator(system, x, 1e-3)
    with pytest.raises(IntegrationError, match=r"at t = 0\.0000 s: integration diverged.*\(q = 0, 0 rad before"):
        sim.advance_to(0.01, lambda t: (np.zeros(2), np.inf))
