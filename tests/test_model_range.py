"""The plant beyond the model's range (``core/plant.py``, "The model's range"): a controller
that slams the linkage through its toggles, or a linkage falling freely under gravity, leaves the
linear-elastic model; the plant keeps running, passive, and counts it. On the paper's path
nothing of it happens."""

import numpy as np

from flexmech_ros.core import Pid, Plant
from flexmech_ros.core.pid import DEFAULT_GAINS
from flexmech_ros.core.plant import ENERGY_FLOOR, ENERGY_TOLERANCE

TAU = 2.0                                  # the plant's default torque limit [N m]


def energy(plant):
    model, x = plant._chart_model(), plant.sim.x
    table = plant.atlas.systems[plant.sim.chart].table
    return model.energy(table.at(x[model.n + model.n_u]), x)


def run(plant, torque, seconds):
    """Step ``plant`` with ``torque(t, plant)`` on its crank; check the energy balance between
    model-range events from the test's own accounting (work = torque x turn of the crank's joint,
    whose angle is the node the torque acts on), at the steps the plant checks it (a gain within
    a check's interval is its to take out). Returns the largest unexplained gain relative to
    the tolerance of the plant's check (<= 1: passive)."""
    crank = plant.joint_names.index("crank_joint")
    worst = 0.0
    e0, angle0, work, events = sum(energy(plant)), plant._pos[crank], 0.0, plant.model_limit_events
    for k in range(int(round(seconds / plant.dt))):
        plant.command([torque(k * plant.dt, plant)])
        plant.step()
        assert plant.status == "running", plant.error
        kinetic, elastic, potential = energy(plant)
        angle = plant._pos[crank]
        if plant.model_limit_events != events:       # the plant took energy out: a new stretch
            e0, work, events = kinetic + elastic + potential, 0.0, plant.model_limit_events
        else:
            work += plant.tau[0] * (angle - angle0)
            if plant._energy_count == 0:                 # the plant has just checked
                gain = kinetic + elastic + potential - e0 - work
                allowed = ENERGY_TOLERANCE * (kinetic + elastic) + ENERGY_FLOOR * plant._peak
                worst = max(worst, gain / (allowed + 1e-9))
        angle0 = angle
    return worst


def test_a_bang_bang_crank_keeps_the_plant_running_and_passive():
    """+-2 N m at 1 Hz, the plant's defaults (1 % damping): before, the model diverged at 0.33 s
    (a joint 'at 750 rad/s') and the plant faulted. The toggles are hit at 20-30 rad/s, where a
    geometrically exact code gives 20-33 mm vibrations. The motion is chaotic (a rounding-level
    change of the terms reaches 7e-2 rad within 3 s) and its vibrations come within reach of
    the default overdeflection limit (0.05 m: 51 mm at 6.4 s in one variant), a fault by design
    that this test does not judge: its limit is 0.1 m."""
    plant = Plant(damping_ratio=0.01, command_timeout=100, fault_max_deflection=0.1)
    worst = run(plant, lambda t, _: TAU if t % 1.0 < 0.5 else -TAU, 8.0)
    assert plant.faults == 0
    assert plant.model_limit_events > 0 and "energy" in plant.model_limit + "diverged"
    assert worst <= 1.0


def test_the_four_bar_falls_freely_through_its_toggles_under_gravity():
    """Zero torque, gravity, 1 % damping: before, the plant faulted at 4.23 s (diverged at 24
    rad/s near a toggle)."""
    plant = Plant(gravity=True, damping_ratio=0.01, command_timeout=100)
    worst = run(plant, lambda t, _: 0.0, 12.0)
    assert plant.faults == 0 and worst <= 1.0


def test_a_diverging_step_is_taken_again_from_the_rigid_state():
    plant = Plant(command_timeout=100)
    m = plant._chart_model()
    x = plant.sim.x.copy()
    x[:m.n_u] = 2e3                                   # the step leaves |x| <= 1000: diverged
    x[m.n_u] = 1.0                                    # the crank turning at 1 rad/s
    plant.sim.set_state(x)
    plant._watch_restart()                            # the energy balance from this state on
    plant.step()
    assert plant.status == "running" and plant.faults == 0
    assert plant.model_limit_events == 1 and "diverged" in plant.model_limit
    ud, qd = plant.sim.x[:m.n_u], plant.sim.x[m.n_u]
    assert np.max(np.abs(ud)) < 1.0 and 0.9 < qd < 1.1   # the rigid motion kept, the vibration not


def test_the_papers_path_never_meets_the_limit():
    """E1's pulse undamped, the built-in PID's 0.3 rad step, and the PID holding the linkage
    against gravity: no model-range event, and the balance holds."""
    plant = Plant(command_timeout=100)
    assert run(plant, lambda t, _: 0.05 if t < 0.1 else (-0.05 if t < 0.2 else 0.0), 2.0) <= 1.0
    assert plant.model_limit_events == 0
    plant = Plant(damping_ratio=0.01, command_timeout=100)
    pid = Pid(u_min=-TAU, u_max=TAU, **DEFAULT_GAINS)
    run(plant, lambda t, p: pid.update(0.3, p.q, p.dt), 3.0)
    assert plant.model_limit_events == 0 and abs(plant.q - 0.3) < 0.02
    plant = Plant(gravity=True, damping_ratio=0.01, command_timeout=100)
    pid.reset()
    run(plant, lambda t, p: pid.update(0.0, p.q, p.dt), 2.0)
    assert plant.model_limit_events == 0 and abs(plant.q) < 0.3


def test_a_deformed_state_no_other_chart_holds_passes_a_charts_end_at_speed():
    """An unstable controller (a PD on the shaft encoder, kp 2, kd 0.1) had pumped the crank's
    vibration to a 0.39 rad turn of its hub against its ERLS at 117 rad/s. No other chart holds
    so deformed a state (a turn of 0.1 rad is enough: their ERLS lie 0.1-0.6 m from this one's),
    so the plant stays in its chart to its
    end, and the step leaves the term table. The rigid retry stepped in the chart it started in,
    where even a quarter step left the table at that rate: the plant faulted on "q = ... is
    outside the term table of this chart". The retry chooses its chart first."""
    plant = Plant(command_timeout=100)
    chart = plant.atlas.charts[plant.sim.chart]
    m = chart.model
    x = np.zeros_like(plant.sim.x)
    x[m.n + m.n_u] = chart.q_hi - 0.002                 # 2 mrad before the chart's end
    x[m.n_u] = 117.0                                   # turning towards it at 117 rad/s
    x[m.n + list(m.mech.independent_dofs).index(2)] = 0.2    # theta(1): the crank's hub, turned
    plant.sim.set_state(x, chart=chart.index)
    assert all(plant.atlas.convert(x, chart.index, k) is None
               for k in range(len(plant.atlas.charts)) if k != chart.index)
    plant._read()
    plant._watch_restart()
    plant.step()
    assert plant.status == "running" and plant.faults == 0, plant.error
    assert plant.sim.chart != chart.index and "diverged" in plant.model_limit
    assert abs(plant.qd - 117.0) < 5.0                 # the rigid motion kept


def test_a_soft_pd_holding_the_four_bar_meets_no_limit():
    """A user's PD on the crank's shaft (kp 0.5 N m/rad, kd 0.01 N m s/rad, 500 Hz, its command a
    step late) holding 0.1 rad, the plant node's 1 % damping: the model's energy error in the
    move (5.9e-7 J at 5e-4 J) was once taken out seconds later as 17 % of the energy left then
    (velocities scaled by 0.89-0.94, every 5 s). The balance holds to the move's energy."""
    plant = Plant(damping_ratio=0.01, command_timeout=100)
    crank, held = plant.joint_names.index("crank_joint"), [0.0]

    def pd(t, p):
        if round(t / p.dt) % 2 == 0:
            sp = 0.1 if t >= 1.0 else 0.0
            held[0] = 0.5 * (sp - p._pos[crank]) - 0.01 * p._vel[crank]
        return held[0]
    e0 = sum(energy(plant))
    peak = work = 0.0
    angle0 = plant._pos[crank]
    for k in range(20000):
        plant.command([pd(k * plant.dt, plant)])
        plant.step()
        kinetic, elastic, _ = energy(plant)
        peak = max(peak, kinetic + elastic)
        work += plant.tau[0] * (plant._pos[crank] - angle0)
        angle0 = plant._pos[crank]
    assert plant.model_limit_events == 0 and plant.faults == 0
    assert abs(plant._pos[crank] - 0.1) < 0.03
    gain = sum(energy(plant)) - e0 - work            # the damping's loss makes it negative
    assert gain < 2 * ENERGY_FLOOR * peak
