"""The compiled per-step paths (nodal kinematics, accelerations, sensors) equal the numpy ones."""

import os

import numpy as np
import pytest
import yaml

from flexmech_ros.core import kernels
from flexmech_ros.core.atlas import Atlas
from flexmech_ros.core.errors import NonFiniteError
from flexmech_ros.core.mechanism import config_dir, load_mechanism
from flexmech_ros.core.plant import JointReadout, Plant
from flexmech_ros.core.sampling import NOISE_BLOCK
from flexmech_ros.core.sensors import SensorSuite

pytestmark = pytest.mark.skipif(not kernels.available(), reason="numba is not installed")

RIG = os.path.join(config_dir(), "rig.yaml")
ROWS = ("r", "S", "dS/dq", "b", "b_dot", "b_ddot")


@pytest.mark.parametrize("config,label", [(None, "yaml"), (None, "hub:crank"),
                                          (None, "hub:coupler"), ("crank_rocker.yaml", None)],
                         ids=["fourbar chart 0", "fourbar hub:crank", "fourbar hub:coupler",
                              "crank-rocker periodic chart"])
def test_nodal_kinematics_compiled_equal_numpy_and_the_old_lookups(config, label):
    # a lazily filled atlas: the first lookup in a cell takes the numpy path and fills it
    atlas = Atlas.of(load_mechanism(config and os.path.join(config_dir(), config)), 1e-3)
    i = next(i for i, c in enumerate(atlas.charts) if (c.label == label if label else c.periodic))
    chart, table = atlas.charts[i], atlas.systems[i].table
    model = chart.model
    n, nu = model.n, model.n_u
    lo, hi = (0.0, 3 * np.pi) if chart.periodic else (chart.q_lo, chart.q_hi)   # a turn and more
    rng = np.random.default_rng(1)
    for q in np.linspace(lo, hi, 5)[1:-1] + 0.003:        # off the nodes: inside cells
        x = np.concatenate([rng.normal(0, 0.01, nu), [rng.normal(0, 3.0)],
                            rng.normal(0, 1e-4, nu), [q]])
        x_dot = rng.normal(0, 1.0, 2 * n)
        assert table.kernels.nodal(x) is None, "a fresh cell: the numpy path runs (and fills it)"
        slow = table.nodal(x, x_dot)
        fast = table.kernels.nodal(x, x_dot)
        assert fast is not None, "the filled cell: the compiled path"
        for row, name in enumerate(ROWS):
            scale = np.max(np.abs(slow[row]))
            np.testing.assert_allclose(fast[row], slow[row], rtol=0, atol=1e-12 * scale,
                                       err_msg=f"{name} at q = {q:.3f}, chart {i}")
        # the lookups the plant made before: value and slope of the interpolant, P as a matrix
        r, S = table.field(q, "r"), table.slope(q, "r")
        expected = [r, S, None, r + model.P @ x[n:n + nu], S * x[nu] + model.P @ x[:nu]]
        for row, ref in enumerate(expected):
            if ref is not None:
                np.testing.assert_allclose(fast[row], ref, rtol=0,
                                           atol=1e-13 * np.max(np.abs(ref)),
                                           err_msg=f"{ROWS[row]} at q = {q:.3f}, chart {i}")
        # dS/dq is the derivative of the interpolated S (a quadratic in the cell: the central
        # difference is exact but for rounding, eps |S| / h)
        h = 1e-5
        dS = (table.jet(q + h, "r")[1] - table.jet(q - h, "r")[1]) / (2 * h)
        np.testing.assert_allclose(fast[2], dS, rtol=0, atol=1e-8 * np.max(np.abs(dS)),
                                   err_msg=f"dS/dq at q = {q:.3f}, chart {i}")


@pytest.fixture(scope="module")
def crossing():
    """A plant swinging from q = 2.3 rad through a change of chart: (plant, [kinematics, x,
    chart, input]) at steps before and after the change."""
    plant = Plant(initial_q=2.3, prebuild=False, command_timeout=1e3)
    plant.command([0.1])
    states = []
    for k in range(600):
        assert plant.step(), plant.error
        if k % 50 == 25:
            states.append((plant.kinematics(accelerations=True), plant.x.copy(), plant.sim.chart,
                           plant.tau + plant.disturbance))
    assert {s[2] for s in states} >= {0} and len({s[2] for s in states}) > 1, "no change of chart"
    return plant, states


def test_plant_accelerations_equal_the_numpy_path_and_the_rate_of_the_velocities(crossing):
    plant, states = crossing
    for kin, x, chart, v in states:
        system = plant.atlas.systems[chart]
        table, model = system.table, system.model
        n, nu = model.n, model.n_u
        slow = system.rhs(x, v)                         # NonlinearSystem.rhs: numpy
        fast = table.kernels.rhs(x, v)
        assert fast is not None
        # reassociated sums (as the compiled step's): the generalized forces are sums whose
        # terms (K u above all) are ~5e3 times the result, so rounding is ~eps 5e3 per sum
        np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-10 * np.max(np.abs(slow)),
                                   err_msg=f"state derivative, chart {chart}")
        r, S, dS = table.jet(x[n + nu], "r")
        bdd = S * slow[nu] + dS * x[nu] ** 2 + model.P @ slow[:nu]
        scale = np.max(np.abs(bdd))
        np.testing.assert_allclose(kin["bdd"], bdd, rtol=0, atol=1e-10 * scale,
                                   err_msg=f"bdd, chart {chart}")
        # independent: b_dot along the flow, d/dt b_dot = (b_dot(x + h f) - b_dot(x - h f)) / 2h
        # to O(h^2) (2e-12 relative measured at h = 1e-6 s; rounding eps |b_dot| / h)
        h = 1e-6
        fd = (table.nodal(x + h * slow)[4] - table.nodal(x - h * slow)[4]) / (2 * h)
        np.testing.assert_allclose(kin["bdd"], fd, rtol=0, atol=1e-9 * scale,
                                   err_msg=f"bdd against the rate of b_dot, chart {chart}")
        np.testing.assert_allclose(kin["bd"], S * x[nu] + model.P @ x[:nu], rtol=0,
                                   atol=1e-13 * np.max(np.abs(kin["bd"])), err_msg="bd")
        np.testing.assert_allclose(kin["u"], model.P @ x[n:n + nu], rtol=0, atol=1e-15,
                                   err_msg="u")


def test_sensor_kernels_equal_numpy(crossing):
    _, states = crossing
    kins = [kin for kin, *_ in states]
    gauges = (("crank", 0.0), ("crank", 0.02), ("coupler", 0.264), ("rocker", 0.5))
    imus = (("coupler", 0.0), ("coupler", 0.1), ("rocker", 0.318))
    ideal = {"strain_gauges": [{"link": link, "position": pos} for link, pos in gauges],
             "accelerometers": [{"link": link, "position": pos, "gyro": True}
                                for link, pos in imus]}
    mech = load_mechanism()
    with open(RIG) as f:
        rig = yaml.safe_load(f)["sensors"]
    for config in (ideal, rig):
        got = []
        for compiled in (True, False):
            suite = SensorSuite(config, mech, 1e-3, seed=2, gravity=(0.0, -9.81),
                                compiled=compiled)
            assert suite.compiled == compiled
            suite.reset(kins[0])
            got.append([r for k, kin in enumerate(kins[1:], 1)
                        for r in suite.update(k * 1e-3, kin)])
        assert len(got[0]) == len(got[1]) > 0
        for a, b in zip(*got):
            assert (a.kind, a.stamp, a.names, a.angular_rate is None) == \
                (b.kind, b.stamp, b.names, b.angular_rate is None)
            for field in ("position", "velocity", "value", "angular_rate"):
                x, y = getattr(a, field), getattr(b, field)
                if x is not None:
                    np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-15,
                                               err_msg=f"{a.kind} {field} at {a.stamp}")


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
def test_each_channel_draws_its_own_stream_across_noise_blocks(compiled):
    # a gauge and an IMU at rest without gravity read their noise alone (true value 0, no bias,
    # no quantization); the stream is SeedSequence(seed, spawn_key=name's utf-8 bytes)
    mech = load_mechanism(os.path.join(config_dir(), "single_link.yaml"))
    at = {"link": "link", "position": 0.3, "noise": 1.0}
    suite = SensorSuite({"encoders": [], "strain_gauges": [{"name": "g", **at}],
                         "accelerometers": [{"name": "imu", **at, "gyro": {"noise": 1.0}}]},
                        mech, 1e-3, seed=11, compiled=compiled)
    kin = {key: np.zeros(mech.n_full) for key in ("r", "u", "bd", "bdd")}
    kin["r"][0::3] = np.linspace(0.0, 0.6, mech.n_nodes)      # the link along x
    suite.reset(kin)
    steps = NOISE_BLOCK + 300
    out = [suite.update(k * 1e-3, kin) for k in range(1, steps + 1)]

    def stream(name, width):
        seq = np.random.SeedSequence(11, spawn_key=tuple(name.encode("utf-8")))
        return np.random.default_rng(seq).standard_normal((steps, width))

    np.testing.assert_array_equal([r[0].value[0] for r in out], stream("g", 1)[:, 0])
    np.testing.assert_array_equal([[*r[1].value, r[1].angular_rate] for r in out],
                                  stream("imu", 3))


def test_joint_readout_equals_the_selection_it_replaced():
    # and the compiled readout (kernels.read_state's) equals it bit for bit
    mech = load_mechanism()
    readout, compiled = JointReadout(mech), JointReadout(mech)
    assert kernels.available("nodal")
    js = mech.joint_states
    a = np.array([3 * j[1] + 2 for j in js])
    b = np.array([3 * j[2] + 2 if j[2] is not None else 3 * j[1] + 2 for j in js])
    rel = np.array([j[2] is not None for j in js])
    off = np.array([j[3] for j in js])
    rng = np.random.default_rng(4)
    angles = np.cumsum(rng.normal(0.0, 1.0, (200, mech.n_full)), axis=0)   # turning, many turns
    angles[50:60] = np.pi * np.arange(-5, 5)[:, None]          # on the turns' boundaries
    prev = None
    for k, nodal in enumerate(angles):
        rate = rng.normal(0.0, 5.0, mech.n_full)
        pos, vel = readout.read(nodal, rate)
        raw = np.where(rel, nodal[b] - nodal[a], nodal[a] + off)
        if prev is None:
            ref = np.remainder(raw + np.pi, 2 * np.pi) - np.pi
            ref[~rel & (off == 0)] = raw[~rel & (off == 0)]
        else:
            ref = prev + np.remainder(raw - prev + np.pi, 2 * np.pi) - np.pi
        prev = ref
        np.testing.assert_array_equal(pos, ref, err_msg=f"joint angles at sample {k}")
        np.testing.assert_array_equal(vel, np.where(rel, rate[b] - rate[a], rate[a]),
                                      err_msg=f"joint rates at sample {k}")
        pv = np.empty((2, len(js)))
        kernels._readout(nodal, rate, compiled.ri, compiled.rf, compiled.fresh, pv[0], pv[1])
        compiled.fresh = False
        np.testing.assert_array_equal(pv, [pos, vel], err_msg=f"compiled, at sample {k}")


# -- the sensors' compiled step ------------------------------------------------------------
def _readings_equal(got, ref, exact):
    """Two lists of Readings: the same kinds, stamps, names; values exactly or to 1e-12."""
    assert len(got) == len(ref) > 0
    for a, b in zip(got, ref):
        assert (a.kind, a.stamp, a.names, a.angular_rate is None) == \
            (b.kind, b.stamp, b.names, b.angular_rate is None), (a, b)
        for field in ("position", "velocity", "value", "angular_rate"):
            x, y = getattr(a, field), getattr(b, field)
            if x is None:
                assert y is None
            elif exact:
                np.testing.assert_array_equal(x, y, err_msg=f"{a.kind} {field} at {a.stamp}")
            else:
                np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-15,
                                           err_msg=f"{a.kind} {field} at {a.stamp}")


#: The rig's sensors at several rates and delays (groups of one kind that meet at a stamp),
#: a counting encoder of its own rate and window, an IMU without gyro.
MIXED = {"encoders": [{"joint": "crank_joint", "counts_per_rev": 4096, "velocity_window": 3,
                       "rate": 500.0, "delay": 0.002, "noise": 1e-3},
                      {"joint": "rocker_joint", "name": "rocker_enc", "noise": 1e-3},
                      {"joint": "crank_joint", "name": "crank_enc_2", "counts_per_rev": 1000,
                       "rate": 250.0}],
         "strain_gauges": [{"link": "crank", "position": 0.02, "rate": 500.0, "delay": 0.0015,
                            "noise": 1e-6, "quantization": 1e-7},
                           {"link": "coupler", "position": 0.1, "noise": 1e-6, "name": "g2",
                            "delay": 0.003},
                           {"link": "rocker", "position": 0.3, "rate": 500.0, "delay": 0.0015,
                            "name": "g3", "noise": 2e-6, "bias": 1e-6}],
         "accelerometers": [{"link": "coupler", "position": 0.2, "rate": 200.0, "delay": 0.001,
                             "noise": 0.1, "gyro": True},
                            {"link": "rocker", "position": 0.1, "noise": [0.1, 0.2],
                             "quantization": 0.01}]}


def _drive_plant(plant, steps, events=None, take="take_readings", start=0):
    """Step ``plant`` under a torque that flips every 0.1 s (and ``events[k](plant)``), steps
    ``start`` to ``start + steps``: its readings, in order (``take``: the plant's method that
    takes them at every step; None: none taken)."""
    out, taken = [], getattr(plant, take) if take else list
    for k in range(start, start + steps):
        if k % 100 == 0:
            plant.command([0.1 if (k // 100) % 2 == 0 else -0.1])
        if events and k in events:
            events[k](plant)
        assert plant.step() or plant.paused, plant.error
        out += taken()
    return out


def _events(names):
    """Faults, a reset, a pause and a restart along a run, on the sensors ``names`` (an
    encoder, two gauges, an IMU)."""
    enc, g1, g2, imu = names
    return {150: lambda p: p.sensors.set_fault(g1, "stuck"),
            160: lambda p: p.sensors.set_fault(enc, "offset", 0.5),
            170: lambda p: p.sensors.set_fault(imu, "dead"),
            200: lambda p: p.sensors.set_fault(g2, "noisy", 3.0),
            250: lambda p: p.sensors.set_fault(g1, None),
            300: lambda p: p.reset(),
            350: lambda p: p.pause(),
            370: lambda p: p.resume(),
            450: lambda p: p.restart(seed=9)}


@pytest.mark.parametrize("config,names", [
    (RIG, ("crank_joint", "coupler_mid_gauge", "rocker_mid_gauge", "coupler_imu")),
    (MIXED, ("rocker_enc", "g2", "g3", "coupler_accel0"))], ids=["rig", "mixed rates and delays"])
def test_plant_sensors_from_the_state_equal_numpy_and_the_kinematics_path(config, names,
                                                                          monkeypatch):
    # the plant's compiled step from its state (accelerations in the same call) against the
    # numpy suite on the plant's kinematics (to rounding) and against the compiled suite on
    # Plant.kinematics (bit for bit): the same noise, delays, faults, reset, pause, restart
    fast = Plant(command_timeout=1e3, sensors=config, seed=3)
    slow = Plant(command_timeout=1e3, sensors=config, seed=3)
    with open(RIG) as f:
        section = yaml.safe_load(f)["sensors"] if config == RIG else config
    slow.sensors = SensorSuite(section, slow.mech, slow.dt, seed=3, compiled=False)
    slow.restart()
    via_kin = Plant(command_timeout=1e3, sensors=config, seed=3)
    monkeypatch.setattr(via_kin.sensors, "read_sense", _not_read)
    monkeypatch.setattr(via_kin.sensors, "sense", lambda *args: None)
    steps, events = 600, _events(names)
    got = _drive_plant(fast, steps, events)
    assert {r.kind for r in got} == {"encoders", "strain", "accel"}
    _readings_equal(got, _drive_plant(slow, steps, events), exact=False)
    _readings_equal(got, _drive_plant(via_kin, steps, events), exact=True)
    for kernel in (kernels.read_sense, kernels.read_state, kernels.sense_state):
        assert len(kernel.signatures) == 1, "one specialization: no compiling per step"


@pytest.mark.parametrize("config", [RIG, MIXED], ids=["rig", "mixed rates and delays"])
def test_the_nodes_unpacked_readings_equal_the_readings(config):
    # Plant.take_released (the node publishes from it; no Reading made) against take_readings,
    # through groups of several rates that meet (one Reading of a kind at a stamp), faults and
    # a reset
    from flexmech_ros.core.sensors import _item

    a, b = (Plant(command_timeout=1e3, sensors=config, seed=3) for _ in range(2))
    events = _events(("crank_joint", "coupler_mid_gauge", "rocker_mid_gauge", "coupler_imu") if config == RIG
                     else ("rocker_enc", "g2", "g3", "coupler_accel0"))
    readings, items = _drive_plant(a, 500, events), _drive_plant(b, 500, events, take="take_released")
    assert len(items) > 1000 and items == [_item(r) for r in readings]
    assert {i[0] for i in items} == {"encoders", "strain", "accel"}
    assert all(type(v) is float for i in items for v in i[3])


def _not_read(*args):
    """:meth:`SensorSuite.read_sense` declining (the plant then reads with numpy and samples at
    the step's end, :meth:`Plant._sense`)."""
    return kernels.SENSE_NO_CELL


def test_a_step_read_again_samples_its_last_state_once(monkeypatch):
    # the sensors sample within the plant's read of its state; a step that changes the state
    # after it (the energy balance's scaling, a fault's hold) reads it again and samples again,
    # the first sample undone: the readings equal those sampled at the step's end, bit for
    # bit, across a refill of the noise blocks (1024 samples) and the steps held by the fault
    plants = [Plant(command_timeout=1e3, sensors=RIG, seed=5) for _ in range(3)]
    monkeypatch.setattr(plants[1].sensors, "read_sense", _not_read)
    plants[2].sensors = SensorSuite.from_yaml(RIG, plants[2].mech, plants[2].dt, seed=5,
                                              compiled=False)
    plants[2].restart()
    for plant in plants:
        def limits(plant=plant, real=plant._limit_violation):
            k = plant.steps
            if k % 97 == 0:                       # as _drop_energy: scaled, then read again
                x = plant.sim.x.copy()
                x[:plant._chart_model().n] *= 0.5
                plant.sim.set_state(x, chart=plant.sim.chart)
                plant._read()
            return "a fault for the test" if k == 700 else real()
        plant._limit_violation = limits
    events = {720: lambda p: p.reset()}
    got = [_drive_plant_through_faults(p, 1100, events) for p in plants]
    assert sum(r.kind == "accel" for r in got[0]) > 2000
    _readings_equal(got[0], got[1], exact=True)
    _readings_equal(got[0], got[2], exact=False)


def _drive_plant_through_faults(plant, steps, events):
    out = []
    for k in range(steps):
        if k % 100 == 0:
            plant.command([0.1 if (k // 100) % 2 == 0 else -0.1])
        if k in events:
            events[k](plant)
        plant.step()
        out += plant.take_readings()
    assert plant.faults == 1
    return out


def test_compiled_suite_equals_numpy_with_gaps_non_finite_samples_and_resets():
    # kinematics given as a dict (SensorSuite.update): steps skipped, non-finite samples (the
    # queues of the groups that sampled keep their samples and grow), resets with a new seed
    plant = Plant(command_timeout=1e3)
    plant.command([0.1])
    kins = []
    for _ in range(400):
        plant.step()
        kins.append(plant.kinematics(accelerations=True))
    bad = {**kins[0], "bdd": np.full(plant.mech.n_full, np.nan)}
    got = []
    for compiled in (True, False):
        suite = SensorSuite(MIXED, plant.mech, plant.dt, seed=4, gravity=(0.0, -9.81),
                            compiled=compiled)
        suite.reset(kins[0])
        out, errors = [], []
        for k, kin in enumerate(kins[1:], 1):
            if k == 120:
                suite.set_fault("g2", "stuck")
            if k == 300:
                suite.reset(kin, seed=5)
            if 200 <= k < 230 and k % 3:
                continue                                 # steps without an update
            try:
                out += suite.update(k * plant.dt, bad if 250 <= k < 262 else kin)
            except NonFiniteError as exc:
                errors.append((k, str(exc)))
        got.append((out, errors))
    (fast, fast_errors), (slow, slow_errors) = got
    assert [k for k, _ in fast_errors] == [k for k, _ in slow_errors] == list(range(250, 262))
    assert [m.split(" [")[0] for _, m in fast_errors] == [m.split(" [")[0] for _, m in slow_errors]
    _readings_equal(fast, slow, exact=False)


def test_a_sensor_that_does_not_sample_makes_no_call_and_needs_no_accelerations(monkeypatch):
    # not a timing: the sensors' step runs within the plant's read only at the steps where a
    # sensor samples or a sample is due, and it asks for the accelerations only where an
    # accelerometer samples
    calls = []
    config = {"encoders": [], "strain_gauges": [{"link": "crank", "position": 0.02,
                                                 "rate": 250.0, "delay": 0.002}]}
    plant = Plant(command_timeout=1e3, sensors=config)
    real = kernels.read_sense

    def spy(*a):                          # a[12]: the step; sense_next: the next one to sample at
        if a[12] >= kernels.sense_next(a[12], plant.sensors._ibuf):
            calls.append(a[12])
        return real(*a)

    monkeypatch.setattr(kernels, "read_sense", spy)
    monkeypatch.setattr(kernels, "sense_state", None)     # not called from Python
    _drive_plant(plant, 40)
    assert calls == list(range(4, 41, 2)), "sampled at 4, 8, ..., released 2 steps later"
    suite = SensorSuite({"encoders": [], "accelerometers": [{"link": "rocker", "position": 0.1,
                                                             "rate": 500.0}]},
                        plant.mech, plant.dt)
    suite.reset(plant.kinematics(accelerations=True))
    state = (plant._jet, plant._pos, plant._vel, plant.x, plant._inputs(), None)
    # without a table: the steps where the IMU samples need the kinematics, the others not
    assert suite.sense(1 * plant.dt, *state) == []
    assert suite.sense(2 * plant.dt, *state) is None and suite._step == 1, "nothing changed"
    assert [r.kind for r in suite.update(2 * plant.dt, plant.kinematics(True))] == ["accel"]
    assert suite.sense(3 * plant.dt, *state) == []


@pytest.mark.parametrize("config, overrides", [
    ("fourbar.yaml", {"gravity": True, "alpha": 1.0, "beta": 1e-5}),
    ("fourbar.yaml", {"elements": [4, 4, 4]}),
    ("crank_rocker.yaml", {}),
    ("single_link.yaml", {}),
    ("two_link_arm.yaml", {"gravity": True}),
    ("five_bar.yaml", {"beta": 1e-5}),
], ids=["fourbar-gravity-damped", "fourbar-4,4,4", "crank-rocker", "single-link", "arm-gravity", "five-bar"])
def test_compiled_terms_and_kinematics_equal_numpy(config, overrides):
    """:meth:`FlexibleModel.terms` and the ERLS analysis in the compiled kernels equal the numpy
    path to 1e-12 of each field's largest entry, along a walk through the configurations (the
    branch followed by both), and the compiled right-hand side equals numpy's."""
    from flexmech_ros.core.dynamics import TERM_FIELDS, FlexibleModel

    mech = load_mechanism(os.path.join(config_dir(), config), **overrides)
    numpy_model, compiled_model = FlexibleModel(mech), FlexibleModel(mech)
    numpy_model.compiled = False
    assert compiled_model.compile()
    rng = np.random.default_rng(1)
    n, nu = mech.n, mech.n_u
    for step in range(12):
        q = mech.reference_q + 0.06 * step * np.cos(np.arange(mech.n_q) + 1)
        a, b = numpy_model.terms(q), compiled_model.terms(q)
        for field in TERM_FIELDS + ("S", "Mr"):
            want, got = np.asarray(getattr(a, field)), np.asarray(getattr(b, field))
            assert got.shape == want.shape
            assert np.abs(got - want).max() <= 1e-12 * max(np.abs(want).max(), 1e-300), field
        sa, sb = numpy_model.kin.solve(q), compiled_model.kin.solve(q)
        for field in ("z", "dz", "ddz", "r", "S", "dS", "phi", "dphi"):
            want, got = getattr(sa, field), getattr(sb, field)
            assert np.abs(got - want).max() <= 1e-12 * max(np.abs(want).max(), 1.0), field
        x = numpy_model.rest_state(q, rng.normal(size=nu) * 1e-5)
        x[:n] = rng.normal(size=n) * 1e-2
        v = rng.normal(size=mech.n_in + mech.n_stops)
        want = numpy_model.rhs(x, v)
        assert np.abs(compiled_model.rhs(x, v) - want).max() <= 1e-11 * np.abs(want).max()


#: Two gauges of one rate, different delays: their readings of one stamp are released at two
#: steps in turn (two Readings, as the numpy suite gives them, however rarely they are taken).
TWO_DELAYS = {"encoders": [], "strain_gauges": [
    {"link": "crank", "position": 0.02, "name": "gA", "delay": 0.002, "noise": 1e-6},
    {"link": "rocker", "position": 0.1, "name": "gB", "delay": 0.003, "noise": 1e-6}]}


@pytest.mark.parametrize("config,names", [
    (RIG, ("crank_joint", "coupler_mid_gauge", "rocker_mid_gauge", "coupler_imu")),
    (MIXED, ("rocker_enc", "g2", "g3", "coupler_accel0")), (TWO_DELAYS, None)],
    ids=["rig", "mixed rates and delays", "one rate, two delays"])
def test_readings_taken_once_after_many_steps_equal_those_taken_at_every_step(config, names):
    # a compiled suite keeps what it releases in its buffers until taken; steps that may not fit
    # in what is left of them take them aside first (every 16 steps or so on the rig): taken
    # once after 700 steps (through faults, a reset, a pause and a refill of the noise), or
    # every 7 steps, they are the readings taken at every step, and the numpy suite's (a
    # restart drops what was not taken: none here)
    events = {} if names is None else _events(names)
    events.pop(450, None)
    every = _drive_plant(Plant(command_timeout=1e3, sensors=config, seed=3), 700, events)
    once = Plant(command_timeout=1e3, sensors=config, seed=3)
    _drive_plant(once, 700, events, take=None)
    sometimes = Plant(command_timeout=1e3, sensors=config, seed=3)
    items = []
    for k in range(0, 700, 7):
        _drive_plant(sometimes, 7, events, take=None, start=k)
        items += sometimes.take_released()
    numpy = Plant(command_timeout=1e3, sensors=config, seed=3)
    section = yaml.safe_load(open(RIG))["sensors"] if config == RIG else config
    numpy.sensors = SensorSuite(section, numpy.mech, numpy.dt, seed=3, compiled=False)
    numpy.restart()
    from flexmech_ros.core.sensors import _item
    assert len(every) > 1000
    _readings_equal(once.take_readings(), every, exact=True)
    assert items == [_item(r) for r in every]
    _readings_equal(_drive_plant(numpy, 700, events), every, exact=False)
