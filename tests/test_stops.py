"""Mechanical end stops (core/stops.py): the law, its implicit application, the YAML."""

import copy

import yaml

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flexmech_ros.core.errors import ConfigurationError
from flexmech_ros.core.experiments import simulate
from flexmech_ros.core.linearization import linearize
from flexmech_ros.core.dynamics import FlexibleModel
from flexmech_ros.core.mechanism import Mechanism, config_dir, load_mechanism
from flexmech_ros.core.plant import Plant

LINK = load_mechanism(f"{config_dir()}/single_link.yaml").description
FOURBAR = load_mechanism().description
#: The single link's rigid inertia about its hub: rotor, beam (mu L^3 / 3), tip mass (m L^2).
J_RIGID = 2.0e-3 + 0.272 * 0.6 ** 3 / 3 + 0.05 * 0.6 ** 2


def with_stop(desc, joint, **stop):
    d = copy.deepcopy(desc)
    d["joints"][joint]["stop"] = stop
    return d


def run(plant, torque, steps, switch_off=None):
    """Joint angles, rates and stop torques over ``steps`` steps under a constant command."""
    plant.command([torque])
    out = []
    for i in range(steps):
        if i == switch_off:
            plant.command([0.0])
        plant.step()
        out.append([*plant._pos, *plant._vel, *plant.stop_torque])
    return np.array(out)


@pytest.mark.parametrize("stop, message", [
    ({"lower": -1, "upper": 1, "stifness": 5}, "mechanism.joints.A.stop: unknown key 'stifness'"),
    ({"lower": 1, "upper": -1}, "needs lower < upper"),
    ({"lower": -1, "upper": 1, "stiffness": -5}, "stiffness"),
    ({"lower": -1, "upper": "x"}, "upper"),
])
def test_a_bad_stop_is_refused_naming_it(stop, message):
    with pytest.raises(ConfigurationError, match=message.replace("(", r"\(")):
        Mechanism(with_stop(LINK, "A", **stop))


def test_a_stop_needs_a_measured_joint():
    d = copy.deepcopy(FOURBAR)
    d["joints"]["C"]["stop"] = {"lower": -1, "upper": 1}
    with pytest.raises(ConfigurationError, match="joints.C.stop: an end stop needs a measured joint"):
        Mechanism(d)


def test_a_held_torque_rests_on_the_stop_at_torque_over_stiffness():
    k, tau = 500.0, 0.2
    plant = Plant(mechanism=with_stop(LINK, "A", lower=-0.5, upper=0.5, stiffness=k, damping=3.0),
                  elements=[4], command_timeout=100, damping_ratio=0.02)
    out = run(plant, tau, 8000)
    assert plant.status == "running"
    assert out[-1, 0] - 0.5 == pytest.approx(tau / k, rel=1e-6)
    assert out[-1, 2] == pytest.approx(-tau, rel=1e-6)          # the stop holds the motor


def test_rebound_follows_the_law_of_a_rigid_hub():
    """A soft stop (contact ~0.14 s long) on a link made nearly rigid: the rebound's speed ratio
    equals that of the one-body law integrated accurately, with the same held torques."""
    k, c, up = 20.0, 0.3, 0.3
    plant = Plant(mechanism=with_stop(LINK, "A", lower=-3.0, upper=up, stiffness=k, damping=c),
                  elements=[4], command_timeout=100, stiffness_scale=1e3)
    torques = []
    plant.command([0.1])
    th, om = [], []
    for i in range(1500):
        if i == 600:
            plant.command([0.0])
        plant.step()
        torques.append(plant.tau[0])
        th.append(plant._pos[0])
        om.append(plant._vel[0])
    th, om = np.array(th), np.array(om)

    def law(t, y):
        pen = y[0] - up
        lam = max(0.0, k * pen + c * y[1]) if pen > 0 else 0.0
        return [y[1], (torques[min(int(t / 1e-3), len(torques) - 1)] - lam) / J_RIGID]

    ref = solve_ivp(law, [0, 1.5], [0, 0], max_step=1e-4, rtol=1e-10, atol=1e-12,
                    dense_output=True).sol(np.arange(1, 1501) * 1e-3)

    def restitution(angle, rate):
        hit = np.argmax(angle > up)
        leave = hit + np.argmax(angle[hit:] < up)
        assert hit > 0 and leave > hit
        return -rate[leave] / rate[hit - 1]

    e, e_ref = restitution(th, om), restitution(*ref)
    assert 0.55 < e_ref < 0.7                       # a real rebound, not a stick or a pass
    assert e == pytest.approx(e_ref, rel=0.01)


def test_a_very_stiff_stop_holds_its_limit_and_never_adds_energy():
    """k = 1e6 N m/rad on the hub (a contact of ~3.6 kHz against the hub's own inertia, far
    faster than the 1 ms step), no damping anywhere: the stop holds, and the mechanism's energy
    (kinetic + elastic) after the torque is off never exceeds what it had then."""
    plant = Plant(mechanism=with_stop(LINK, "A", lower=-0.2, upper=0.2, stiffness=1e6, damping=0.0),
                  elements=[4], command_timeout=100)
    plant.command([0.3])
    angle, energy = [], []
    for i in range(3000):
        if i == 300:
            plant.command([0.0])
        plant.step()
        model, x = plant._chart_model(), plant.sim.x
        energy.append(sum(model.energy(plant.atlas.systems[plant.sim.chart].table.at(x[model.n + model.n_u]), x)))
        angle.append(plant._pos[0])
    assert plant.status == "running"
    assert np.all(np.abs(angle) < 0.2 + 2e-3)
    assert plant.sim.stops.contact_steps > 20                    # several impacts
    e = np.array(energy[301:])
    assert e.max() <= energy[300] * (1 + 1e-3)
    # a rebound, not a stick: at t = 1 s, after the first impacts, most of the energy is there
    # (0.59-0.60 of it); what the 1 ms step takes out over the many impacts that follow depends
    # on their timing, which a change in the 12th digit moves (0.11-0.29 of it left at 3 s)
    assert e[1000 - 301] > 0.5 * energy[300] and e[-1] > 0.05 * energy[300]


def test_the_four_bar_survives_a_saturated_crank_against_its_rocker_stop():
    rocker0 = 0.8136594
    lower, upper = rocker0 - 0.3, rocker0 + 0.3
    plant = Plant(mechanism=with_stop(FOURBAR, "D", lower=lower, upper=upper),
                  command_timeout=100, damping_ratio=0.01)
    k = plant.joint_names.index("rocker_joint")
    rocker = []
    for sign in (1, -1, 1):
        out = run(plant, 2.0 * sign, 1500)
        assert plant.status == "running", plant.error
        rocker.append(out[:, k])
    rocker = np.concatenate(rocker)
    assert plant.model_limit_events == 0                # within the model's range throughout
    assert rocker.min() > lower - 0.02 and rocker.max() < upper + 0.02
    assert rocker.min() < lower + 0.01 and rocker.max() > upper - 0.01     # both stops reached


def test_stops_leave_the_linear_model_as_it_is():
    with_stops = FlexibleModel(Mechanism(with_stop(FOURBAR, "A", lower=-1, upper=1)))
    plain = FlexibleModel(Mechanism(FOURBAR))
    a, b = linearize(with_stops, 0.3), linearize(plain, 0.3)
    assert a.G.shape == b.G.shape and np.array_equal(a.G, b.G) and np.array_equal(a.F, b.F)


def test_the_experiments_refuse_a_mechanism_with_stops(tmp_path):
    path = tmp_path / "stops.yaml"
    path.write_text(yaml.safe_dump({"mechanism": with_stop(FOURBAR, "A", lower=-1, upper=1)}))
    with pytest.raises(ConfigurationError, match="without end stops"):
        simulate("E1", config=str(path), t_end=0.01)


def test_the_rig_sensors_read_a_mechanism_in_contact():
    """Accelerometers take the state derivative under every input, the stops' included: the
    plant's compiled sensor step from its state and the same suite on Plant.kinematics agree
    while the rocker presses on its stop."""
    import os

    rig = os.path.join(config_dir(), "rig.yaml")
    desc = with_stop(FOURBAR, "D", lower=0.8136594 - 0.3, upper=0.8136594 + 0.3)
    plants = [Plant(mechanism=desc, command_timeout=100, damping_ratio=0.01, sensors=rig, drive=rig)
              for _ in range(2)]
    plants[1].sensors.sense = lambda *args: None           # the path through Plant.kinematics
    readings = []
    for p in plants:
        p.command([1.0])
        out = []
        for _ in range(800):
            p.step()
            out += p.take_readings()
        assert p.status == "running" and p.sim.stops.contact_steps > 0, p.error
        readings.append(out)
    a, b = readings
    assert {r.kind for r in a} == {"encoders", "strain", "accel"}
    assert len(a) == len(b) > 0
    for ra, rb in zip(a, b):
        assert (ra.kind, ra.stamp) == (rb.kind, rb.stamp)
        for field in ("position", "velocity", "value"):
            if getattr(ra, field, None) is not None:
                np.testing.assert_allclose(getattr(ra, field), getattr(rb, field), rtol=1e-9, atol=1e-12)
