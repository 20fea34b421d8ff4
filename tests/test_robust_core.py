"""The core off the paper's path: undamped refined meshes for a minute, chart changes."""

import numpy as np
import pytest

from flexmech_ros.core.atlas import Atlas, build_atlas
from flexmech_ros.core.dynamics import FlexibleModel
from flexmech_ros.core.errors import ConfigurationError
from flexmech_ros.core.experiments import build, get_experiment
from flexmech_ros.core.linearization import phi1_step
from flexmech_ros.core.mechanism import load_mechanism
from flexmech_ros.core.plant import Plant
from flexmech_ros.core.simulator import Simulator
from flexmech_ros.core.tables import CoRotation, frame_pairs


def energy_history(elements, t_end, every=10):
    """Undamped open-loop E1: (t, kinetic, elastic) every ``every`` steps."""
    parts = build(get_experiment("E1"), elements=elements)
    system, model = parts["system"], parts["model"]
    sim = Simulator(system, parts["x0"], 1e-3)
    rows = []

    def sample(s, _v):
        if s.steps % every == 0:
            t = system.table.at(s.x[system.q_index])
            rows.append((s.t,) + model.energy(t, s.x)[:2])

    sim.advance_to(t_end, parts["schedule"], on_sample=sample)
    return np.array(rows)


@pytest.mark.parametrize("elements, duration", [([8, 8, 8], 60.0), ([16, 16, 16], 60.0)],
                         ids=["8,8,8", "16,16,16"])
def test_undamped_refined_mesh_runs_long_without_growth(elements, duration):
    # A conservative system after the pulse (t >= 0.2 s): kinetic + elastic energy constant.
    r = energy_history(elements, duration)
    t, total, elastic = r[:, 0], r[:, 1] + r[:, 2], r[:, 2]
    after = t >= 0.2
    drift = (total[after].max() - total[after].min()) / total[after].mean()
    assert drift < 0.005, f"{elements}: total energy varies by {drift:.3%} after the pulse"
    early = elastic[(t >= 1) & (t < 11)].max()
    late = elastic[t >= duration - 10].max()
    assert late <= 1.5 * early, f"{elements}: elastic energy envelope grew {late / early:.2f}x"


def test_corotated_propagators_keep_the_undamped_step_stable():
    # Spectral radius of the linear part of one step at q inside a table cell, 4,4,4 mesh:
    # linear interpolation of world-frame propagators grows (|lambda| ~ 1.0077 per step),
    # the co-rotated Catmull-Rom cubic stays within 1e-6 of one.
    model = FlexibleModel(load_mechanism(elements=[4, 4, 4]))
    rot = CoRotation(frame_pairs(model.mech), model.n, model.n_u)
    h, dq, k, w = 1e-3, 0.01, 50, 0.5
    nodes = [(k + j) * dq for j in (-1, 0, 1, 2)]

    def angles(q):
        return model.kin.solve([q]).r[rot.angle_dofs]

    P = [phi1_step(model.jacobian_at_rest([q])[0], h) for q in nodes]
    Pt = [rot.conjugate(p, angles(q)) for p, q in zip(P, nodes)]
    q = (k + w) * dq
    J = model.jacobian_at_rest([q])[0]
    eye = np.eye(J.shape[0])
    linear = eye + ((1 - w) * P[1] + w * P[2]) @ J
    c = [0.5 * (-w + 2 * w**2 - w**3), 0.5 * (2 - 5 * w**2 + 3 * w**3),
         0.5 * (w + 4 * w**2 - 3 * w**3), 0.5 * (w**3 - w**2)]
    Pq = sum(ci * p for ci, p in zip(c, Pt))
    a = angles(q)
    corotated = eye + rot.conjugate(Pq, -a) @ J                    # R(q)^T Pt R(q)
    rho_lin = np.abs(np.linalg.eigvals(linear)).max()
    rho_rot = np.abs(np.linalg.eigvals(corotated)).max()
    assert rho_lin > 1.001, f"plain interpolation should be unstable here, got {rho_lin}"
    assert rho_rot < 1 + 1e-6, f"co-rotated interpolation: spectral radius {rho_rot}"


@pytest.fixture(scope="module")
def atlas():
    return Atlas(build_atlas(load_mechanism()), 1e-3)


def test_atlas_covers_the_whole_configuration_curve(atlas):
    labels = [c.label for c in atlas.charts]
    assert labels[0] == "yaml" and atlas.charts[0].contains(0.0), atlas.charts[0].describe()
    # The paper's chart is singular where S0 = dC_x/dq vanishes (-1.78 and 2.56 rad); it is kept
    # where dC_x/dq is at least a quarter of the fastest node's rate, which holds E1-E6.
    c0 = atlas.charts[0]
    assert c0.q_lo < -1.0 and c0.q_hi > 2.4, c0.describe()
    assert not c0.contains(-1.78) and not c0.contains(2.56), c0.describe()
    assert any(lab.startswith("hub:") for lab in labels), labels


@pytest.mark.parametrize("q", [2.45, -1.05])
def test_chart_change_keeps_nodal_state_and_energy(atlas, q):
    src = 0
    rng = np.random.default_rng(1)
    model = atlas.charts[src].model
    x = model.rest_state([q])
    x[model.n_u] = 2.0                                          # the crank turning [rad/s]
    x[model.n:model.n + model.n_u] = 1e-5 * rng.standard_normal(model.n_u)
    x[:model.n_u] = 1e-3 * rng.standard_normal(model.n_u)
    hits = [(k, atlas.convert(x, src, k)) for k in range(len(atlas)) if k != src]
    hits = [(k, y) for k, y in hits if y is not None]
    assert hits, f"no other chart holds q = {q}"
    b0, bd0, _ = atlas.nodal_state(src, x)
    e0 = model.energy(atlas.systems[src].table.at(q), x)
    for k, y in hits:
        b1, bd1, _ = atlas.nodal_state(k, y)
        np.testing.assert_allclose(b1, b0, atol=1e-12, err_msg=f"positions, chart {src} -> {k}")
        np.testing.assert_allclose(bd1, bd0, atol=1e-10, err_msg=f"velocities, chart {src} -> {k}")
        m1 = atlas.charts[k].model
        e1 = m1.energy(atlas.systems[k].table.at(y[m1.n + m1.n_u]), y)
        assert abs(e1[0] - e0[0]) < 1e-5 * e0[0], f"kinetic energy {e0[0]} -> {e1[0]}"
        assert abs(e1[1] - e0[1]) < 1e-3 * e0[1], f"elastic energy {e0[1]} -> {e1[1]}"


@pytest.mark.parametrize("q0,torque,beyond", [(2.3, 0.02, 2.62), (-1.0, -0.03, -1.86)],
                         ids=["through 2.56", "through -1.78"])
def test_plant_passes_the_singularities_of_the_paper_erls(q0, torque, beyond):
    plant = Plant(initial_q=q0)
    inode = plant.mech.input_nodes[0]
    work = 0.0                                   # the plant starts at rest: energy 0
    for _ in range(20000):
        plant.command([torque])
        w0 = plant._nodal()[1][3 * inode + 2]
        assert plant.step(), plant.error
        w1 = plant._nodal()[1][3 * inode + 2]
        work += plant.tau * 0.5 * (w0 + w1) * plant.dt
        if (plant.q - beyond) * np.sign(torque) > 0:
            break
    else:
        pytest.fail(f"q = {plant.q} did not pass {beyond} rad")
    assert plant.atlas.switches >= 1
    chart = plant.atlas.charts[plant.sim.chart]
    system = plant.atlas.systems[plant.sim.chart]
    energy = sum(chart.model.energy(system.table.at(plant.x[system.q_index]), plant.x))
    assert abs(energy - work) < 0.01 * work, f"energy {energy:.6g} J vs work done {work:.6g} J"


def test_plant_tabulates_everything_before_stepping_and_reuses_the_cache():
    first = Plant()                                 # the session's cache starts empty or warm
    second = Plant()
    assert second.tables["cached"] == len(second.atlas), second.tables
    for plant in (first, second):
        tables = [t for s, i in zip(plant.atlas.systems, plant.atlas.integrators)
                  for t in (s.table, i.propagators)]
        assert all(t.frozen for t in tables)
        counts = [len(t) for t in tables]
        for _ in range(2100):                       # through q = 2.56 rad (a chart change)
            plant.command([0.05])
            assert plant.step(), plant.error
        assert [len(t) for t in tables] == counts, "a table node was computed while stepping"
    np.testing.assert_array_equal(first.x, second.x, err_msg="cached tables step differently")
    assert first.atlas.switches >= 1


def test_cache_entries_are_memory_mapped_copy_on_write_and_written_atomically(tmp_path, monkeypatch):
    from flexmech_ros.core import cache as disk

    monkeypatch.setenv("FLEXMECH_CACHE_DIR", str(tmp_path))
    key = disk.cache_key("test-entry", 1)
    assert disk.load(key) is None and not disk.exists(key)
    disk.save(key, {"store0": np.arange(6.0).reshape(2, 3), "filled": np.ones(2, np.uint8),
                    "empty": np.zeros(0)})
    assert disk.exists(key) and [p.name for p in tmp_path.iterdir()] == [key], "no temporary left"
    got = disk.load(key)
    assert type(got["store0"]) is np.ndarray and isinstance(got["store0"].base, np.memmap)
    assert got["store0"].flags.writeable
    np.testing.assert_array_equal(got["store0"], np.arange(6.0).reshape(2, 3))
    assert got["empty"].shape == (0,) and got["filled"].dtype == np.uint8
    got["store0"][0, 0] = 99.0                       # a process's own write stays its own
    assert disk.load(key)["store0"][0, 0] == 0.0
    disk.save(key, {"store0": np.zeros(1)})          # stored already (another process): kept
    assert disk.load(key)["store0"].shape == (2, 3)
    (tmp_path / key / "store0.npy").write_bytes(b"not an array")
    assert disk.load(key) is None, "unreadable: rebuilt, never an error"


@pytest.mark.parametrize("q", [0.5, 2.7])
def test_modes_on_the_other_assembly_branch_mirror_the_yaml_branch(q):
    """The paper's four-bar is symmetric about its ground line A-D: its other assembly
    configuration at q is the mirror image of the YAML branch's at -q, so the frequencies match."""
    from flexmech_ros.cli.commands import modes

    other = np.array(modes(q=q, branch=1)["frequencies_hz"])
    mirror = np.array(modes(q=-q)["frequencies_hz"])
    np.testing.assert_allclose(other, mirror, rtol=1e-9)
    assert np.max(np.abs(other / np.array(modes(q=q)["frequencies_hz"]) - 1)) > 1e-3   # not the same
    with pytest.raises(ConfigurationError, match="branch must be in 0..1"):
        modes(q=q, branch=2)


def test_charts_built_by_worker_processes_equal_a_serial_build(tmp_path, monkeypatch):
    """Atlas.build(workers=2) builds the missing charts in two spawned processes into the disk
    cache, then reads them: the tables are those of a build in this process, bit for bit."""
    monkeypatch.setenv("FLEXMECH_CACHE_DIR", str(tmp_path / "cache"))
    mech = load_mechanism(elements=[1, 1, 1])
    parallel, serial = Atlas.of(mech, 1e-3), Atlas.of(mech, 1e-3)
    got = parallel.build(workers=2)
    assert got["workers"] == 2 and got["cached"] == len(parallel), got
    for i in (0, len(serial) - 1):                 # two of the charts, built here
        for ta, tb in ((parallel.systems[i].table, serial.systems[i].table),
                       (parallel.integrators[i].propagators, serial.integrators[i].propagators)):
            tb.build()
            for x, y in zip(ta._stores, tb._stores):
                np.testing.assert_array_equal(x, y)


def test_a_rigid_retry_that_leaves_the_charts_tables_halts_the_four_bar():
    # an outside trial: the four-bar at speed near its crank's toggle under random 2 N m torques
    # met a step whose predictor and rigid retries left the tables of every chart they tried
    # (OutOfRangeError), a latched fault; the linkage now halts there and moves on
    from flexmech_ros.core.errors import OutOfRangeError

    plant = Plant(command_timeout=1e3)
    plant.command([0.5])
    for _ in range(300):
        plant.step()
    real, calls = plant.sim.step, []

    def leaves_the_tables(v, h=None):
        calls.append(h)
        raise OutOfRangeError("q = 2.6200 rad is outside the term table of this chart (for the test)")

    plant.sim.step = leaves_the_tables
    plant.step()
    plant.sim.step = real
    assert plant.error is None and plant.status == "running", plant.error
    assert calls == [None, None, pytest.approx(plant.dt / 4)], calls   # the step, rigid, in parts
    assert "reached the end of the linkage's range (q = 2.6200 rad is outside" in plant.model_limit
    m = plant._chart_model()
    assert np.all(plant.sim.x[:m.n] == 0.0) and np.all(plant.sim.x[m.n:m.n + m.n_u] == 0.0), "halted"
    for _ in range(200):                     # and on: the torque moves it again
        plant.step()
    assert plant.error is None and abs(plant.qd) > 0.1, plant.qd
