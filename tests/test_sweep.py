"""``flexmech sweep``: grid parsing and routing, Monte Carlo seeds, plant reuse, and the same
numbers in-process and on a Dask cluster (loopback only)."""

import csv
import json
import os

import numpy as np
import psutil
import pytest
import yaml

from flexmech_ros.bench import sweep
from flexmech_ros.bench.offline import PidController, run_offline
from flexmech_ros.cli.main import main
from flexmech_ros.core.errors import ConfigurationError

HERE = os.path.dirname(os.path.abspath(__file__))
STEP = os.path.join(HERE, "..", "config", "scenarios", "step.yaml")
GRID = {"kp": [5.0, 10.0], "stiffness_scale": [0.9, 1.0]}
#: The PID on the encoder; the accelerometer's criterion sees the noise each seed draws.
MC_FIXED = {"feedback_joint": "crank_joint"}


class ShadowingController(PidController):
    """A controller with a keyword that is also a plant parameter."""

    def __init__(self, damping_ratio=0.5, **kw):
        super().__init__(**kw)


class UntypedController(PidController):
    """A controller with a keyword without a default, and one whose default is None."""

    def __init__(self, gain, label=None):
        super().__init__(kp=float(gain))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """step.yaml cut to 0.6 s (the step at 0.1 s), with the rig's sensors and a criterion on
    the coupler's accelerometer (its noise differs between seeds)."""
    with open(STEP, encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    s = data["scenario"]
    s.update(name="tiny", duration=0.6, sensors="rig")
    s["setpoints"]["crank_joint"]["segments"][0]["time"] = 0.1
    s["criteria"] = {"rise_time": {"max": 0.5}, "overshoot": {"max": 25.0},
                     "peak_torque": {"max": 2.0},
                     "residual_vibration_rms": [
                         {"point": {"link": "coupler", "position": 0.264}, "from": 0.4,
                          "max": 1e-3},
                         {"quantity": "acceleration", "sensor": "coupler_imu", "from": 0.4,
                          "max": 5.0}]}
    path = tmp_path_factory.mktemp("scenario") / "tiny.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return str(path)


@pytest.fixture(scope="module")
def client():
    """A 2-worker LocalCluster of :func:`sweep.local_cluster` (the CLI's)."""
    from distributed import Client

    with sweep.local_cluster(2) as cluster, Client(cluster, set_as_default=False) as c:
        yield c


def same_numbers(a, b):
    """Rows equal but for wall time, NaN equal to NaN, floats bit for bit."""
    drop = ("wall_time_s",)
    return [{k: repr(v) for k, v in r.items() if k not in drop} for r in a] == \
        [{k: repr(v) for k, v in r.items() if k not in drop} for r in b]


# -- parsing and routing -------------------------------------------------------------------
@pytest.mark.parametrize("text, name, values, kind", [
    ("kp=5,10,20", "kp", [5.0, 10.0, 20.0], "controller"),
    ("feedback_joint=crank_joint,crank_erls", "feedback_joint", ["crank_joint", "crank_erls"],
     "controller"),
    ("stiffness_scale=0.9, 1.1", "stiffness_scale", [0.9, 1.1], "plant"),
    ("elements=1:2:2,2:4:4", "elements", [[1, 2, 2], [2, 4, 4]], "plant"),
    ("gravity=true,False", "gravity", [True, False], "plant"),
    ("sensor_seed=1,2", "sensor_seed", [1, 2], "plant"),
    ("sensors=rig", "sensors", ["rig"], "plant"),
], ids=["float-keyword", "str-keyword", "float-param", "list-param", "bool-param", "int-param",
        "str-param"])
def test_grid_values_are_typed_by_their_target(text, name, values, kind):
    grid = sweep.parse_grid([text])
    assert grid == {name: values}, grid
    assert [type(v) for v in grid[name]] == [type(v) for v in values]
    ctrl, plant = sweep.parameter_targets()
    assert (ctrl if kind == "controller" else plant)[name].kind == kind


class _Reads(dict):
    """A parameters mapping that notes every name read."""

    read = set()

    def __getitem__(self, name):
        self.read.add(name)
        return super().__getitem__(name)

    def get(self, name, default=None):
        self.read.add(name)
        return super().get(name, default)


def test_a_sweep_takes_the_plant_parameters_an_offline_run_reads(tiny, monkeypatch):
    # what an offline run (plant built, scenario played, metrics) reads of the plant's
    # parameters, beyond the node's cross-checks of them, is OFFLINE_PARAMETERS: the rest are
    # the node's, and a sweep rejects them (the drive and the payload read too)
    from flexmech_ros import parameters
    from flexmech_ros.bench import offline
    from flexmech_ros.bench.scenario import load_scenario

    real = offline.scenario_parameters
    monkeypatch.setattr(offline, "scenario_parameters", lambda *a: _Reads(real(*a)))
    monkeypatch.setattr(parameters, "check_plant_parameters", lambda p: None)
    _Reads.read = set()
    run_offline(load_scenario(tiny), PidController(),
                plant_overrides={"drive": "rig", "payload_joint": "C", "payload_mass": 0.1})
    assert _Reads.read <= set(sweep.OFFLINE_PARAMETERS), _Reads.read - set(sweep.OFFLINE_PARAMETERS)
    assert {"publish_rate", "sensors", "drive", "sensor_seed", "payload_mass"} <= _Reads.read
    _, plant = sweep.parameter_targets()
    assert list(plant) == list(sweep.OFFLINE_PARAMETERS)
    assert set(plant) <= set(parameters.PLANT_PARAMETERS)


def test_keywords_without_a_default_take_the_narrowest_type():
    grid = sweep.parse_grid(["gain=2,2.5", "label=true,abc"], controller=UntypedController)
    assert grid == {"gain": [2, 2.5], "label": [True, "abc"]}
    assert type(grid["gain"][0]) is int


@pytest.mark.parametrize("items, message", [
    (["kq=1,2"], "unknown sweep parameter 'kq': neither a keyword of the controller nor a plant "
                 "parameter (keywords of flexmech_ros.bench.offline:PidController: kp, ki, kd"),
    (["kp=5,,10"], "empty value for kp (controller keyword, default 5.0)"),
    (["kp="], "empty value for kp"),
    (["kp=fast"], "value 'fast' for kp (controller keyword, default 5.0) rejected: expected a "
                  "number"),
    (["kp=nan"], "expected a finite number"),
    (["sensor_seed=1.5"], "value '1.5' for sensor_seed (plant parameter: an integer"),
    (["lockstep=true,false"], "sweep parameter 'lockstep' is a parameter of the ROS plant node "
                              "only: an offline run does not read it, every run would be the same"),
    (["gravity=yes"], "expected true or false"),
    (["elements=1:x"], "':'-separated integers"),
    (["kp"], "--grid 'kp': expected NAME=VALUE"),
    (["kp=1", "kp=2"], "--grid kp given twice"),
], ids=["unknown", "empty-item", "no-values", "not-a-number", "nan", "not-an-int", "node-only",
        "not-a-bool", "bad-list", "no-equals", "twice"])
def test_bad_grids_are_rejected_by_name(items, message):
    with pytest.raises(ConfigurationError) as err:
        sweep.parse_grid(items)
    assert message in str(err.value)


def test_an_unknown_name_lists_both_sets_and_a_shadowing_keyword_is_ambiguous():
    with pytest.raises(ConfigurationError, match="plant parameters: physics_dt, publish_rate"):
        sweep.parse_fixed(["nope=1"])
    with pytest.raises(ConfigurationError, match="'damping_ratio' is both a keyword of the "
                                                 "controller and a plant parameter"):
        sweep.parse_grid(["damping_ratio=0.1"], controller=ShadowingController)


@pytest.mark.parametrize("kwargs, message", [
    ({"grid": {"kp": []}}, "grid kp must be a non-empty list"),
    ({"grid": {"kp": [5.0, 5]}}, "grid kp repeats the value 5.0"),
    ({"grid": {"kp": ["5"]}}, "controller keyword kp = '5' rejected: it must be a number"),
    ({"grid": {"stiffness_scale": [0.0]}}, "parameter stiffness_scale = 0.0 rejected"),
    ({"grid": {"kp": [-1.0]}}, "kp must be >= 0"),
    ({"grid": {"kp": [5.0]}, "fixed": {"kp": 3.0}}, "kp is both swept and fixed"),
    ({"fixed": {"publish_rate": 300.0}}, "1/physics_dt = 1000 Hz divided by a whole number"),
    ({"fixed": {"sensor_seed": 3}, "monte_carlo": 2},
     "sensor_seed is drawn per run by Monte Carlo"),
    ({"monte_carlo": 2, "fixed": {"sensors": ""}}, "has ideal sensors (no noise)"),
    ({"monte_carlo": 0}, "monte_carlo must be an integer >= 1"),
    ({"seed": 3}, "a seed needs Monte Carlo"),
], ids=["empty", "repeated", "str-for-float", "param-rule", "controller-rejects",
        "swept-and-fixed", "cross-rule", "seed-and-mc", "mc-without-noise", "mc-zero",
        "seed-alone"])
def test_bad_sweeps_are_rejected_before_any_run(tiny, kwargs, message):
    with pytest.raises(ConfigurationError) as err:
        sweep.plan(tiny, **kwargs)
    assert message in str(err.value)


# -- runs ----------------------------------------------------------------------------------
def test_runs_are_the_grid_product_times_monte_carlo_with_reproducible_distinct_seeds(tiny):
    specs = sweep.expand(tiny, grid={"kp": [5.0, 10.0], "ki": [0.0, 1.0]}, monte_carlo=3, seed=7)
    assert [(s.index, s.point["kp"], s.point["ki"], s.mc_index) for s in specs[:4]] == \
        [(0, 5.0, 0.0, 0), (1, 5.0, 0.0, 1), (2, 5.0, 0.0, 2), (3, 5.0, 1.0, 0)]
    assert len(specs) == 12
    seeds = [s.sensor_seed for s in specs]
    # run i: child i of SeedSequence(7), one 64-bit word modulo the parameter's range
    ref = [int(np.random.SeedSequence(7, spawn_key=(i,)).generate_state(1, np.uint64)[0]
               % (10**9 + 1)) for i in range(12)]
    assert seeds == ref
    assert len(set(seeds)) == 12, "every run its own seed"
    assert seeds == [s.sensor_seed for s in sweep.expand(tiny, grid={"kp": [5.0, 10.0],
                                                                     "ki": [0.0, 1.0]},
                                                       monte_carlo=3, seed=7)]
    assert seeds != [s.sensor_seed for s in sweep.expand(tiny, grid={"kp": [5.0, 10.0],
                                                                     "ki": [0.0, 1.0]},
                                                       monte_carlo=3, seed=8)]
    assert all(s.plant_overrides["sensor_seed"] == s.sensor_seed for s in specs)


def test_a_reused_plant_gives_the_numbers_of_a_new_one(tiny):
    """A worker's plant, restarted, runs as if built for the run: time from 0, no faults
    left, the noise from the run's own seed, whatever ran on it before."""
    a, b = sweep.expand(tiny, grid={"kp": [5.0, 10.0]}, fixed=MC_FIXED, monte_carlo=1, seed=3)
    fresh = run_offline(a.scenario, PidController(**a.controller_kwargs),
                        plant_overrides=a.plant_overrides)[1]
    first, other, again = sweep.run_one(a), sweep.run_one(b), sweep.run_one(a)
    assert same_numbers([first], [again])
    assert {k: repr(first[k]) for k in fresh} == {k: repr(v) for k, v in fresh.items()}
    assert other["kp"] == 10.0 and repr(other) != repr(first)
    plant = sweep._plant(a.scenario, a.plant_overrides)
    assert plant is sweep._plant(b.scenario, b.plant_overrides), \
        "one plant for both (only the seed differs)"


def test_cluster_listens_on_loopback_only(client):
    pids = {os.getpid(), *client.run(os.getpid).values()}
    listening = [(pid, c.laddr) for pid in pids
                 for c in psutil.Process(pid).net_connections(kind="inet")
                 if c.status == psutil.CONN_LISTEN]
    assert len(listening) >= 3, listening       # scheduler and two workers at least
    assert all(addr.ip == "127.0.0.1" for _, addr in listening), listening


def test_a_local_cluster_sweep_equals_the_serial_one(tiny):
    serial = sweep.run_sweep(tiny, grid=GRID, workers=0)
    dask = sweep.run_sweep(tiny, grid=GRID, workers=2)
    assert (serial.engine, dask.engine, dask.workers) == ("serial", "dask-local", 2)
    assert [r["run"] for r in dask.rows] == [0, 1, 2, 3], "rows in run order"
    assert [(r["kp"], r["stiffness_scale"]) for r in dask.rows] == \
        [(5.0, 0.9), (5.0, 1.0), (10.0, 0.9), (10.0, 1.0)]
    assert same_numbers(serial.rows, dask.rows)
    assert all(np.isfinite(r["overshoot[crank_joint,step0]"]) for r in dask.rows)
    assert len({r["overshoot[crank_joint,step0]"] for r in dask.rows}) == 4, "the grid matters"


def read_csv(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def test_cli_monte_carlo_on_a_scheduler_writes_what_a_serial_sweep_does(tiny, client, tmp_path,
                                                                        capsys):
    args = ["--scenario", tiny, "--grid", "kp=5,10", "--set", "feedback_joint=crank_joint",
            "--monte-carlo", "2", "--seed", "11"]
    assert main(["sweep", *args, "--scheduler", client.scheduler.address,
                 "--out", str(tmp_path / "dask")]) == 0, capsys.readouterr().err
    assert main(["sweep", *args, "--workers", "0", "--out", str(tmp_path / "serial")]) == 0
    out = capsys.readouterr()
    assert "sweep: 4/4 runs" in out.err and "4 runs (2 grid points x 2)" in out.out
    rows = read_csv(tmp_path / "dask" / "results.csv")
    ref = read_csv(tmp_path / "serial" / "results.csv")
    acc = "residual_vibration_rms[acceleration:coupler_imu]"
    keys = ["rise_time[crank_joint,step0]", "overshoot[crank_joint,step0]",
            "peak_torque[crank_joint]", "residual_vibration_rms[coupler@0.264]", acc,
            "plant_faults"]
    assert list(rows[0]) == ["run", "kp", "mc_index", "sensor_seed", *keys,
                             *(f"pass[{k}]" for k in keys), "passed", "wall_time_s"]
    assert [r["run"] for r in rows] == ["0", "1", "2", "3"]
    assert [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows] == \
        [{k: v for k, v in r.items() if k != "wall_time_s"} for r in ref], "the same digits"
    assert rows[0]["sensor_seed"] != rows[1]["sensor_seed"]
    assert rows[0][acc] != rows[1][acc], "each seed its own noise"
    summary = json.loads((tmp_path / "dask" / "summary.json").read_text())
    counts = summary["counts"]
    assert counts == {"runs": 4, "grid_points": 2, "passed": counts["passed"],
                      "failed": 4 - counts["passed"]}
    assert counts["passed"] == sum(r["passed"] == "True" for r in rows)
    assert (summary["engine"], summary["workers"], summary["monte_carlo"], summary["seed"]) == \
        ("dask", 2, 2, 11)
    assert summary["grid"] == {"kp": [5.0, 10.0]} and summary["fixed"] == MC_FIXED
    assert summary["criteria"]["plant_faults"]["bound"] == "== 0"
    assert (tmp_path / "dask" / "metric_vs_kp.png").stat().st_size > 10_000


def test_cli_refuses_a_non_empty_out_dir_and_unknown_names(tiny, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("a user's file")
    assert main(["sweep", "--scenario", tiny, "--grid", "kp=5", "--workers", "0",
                 "--out", str(out)]) == 2
    assert "exists and is not an empty folder" in capsys.readouterr().err
    assert (out / "mine.txt").read_text() == "a user's file" and len(os.listdir(out)) == 1
    new = str(tmp_path / "new")
    assert main(["sweep", "--scenario", tiny, "--grid", "kq=5", "--out", new]) == 2
    err = capsys.readouterr().err
    assert err.startswith("flexmech: error: unknown sweep parameter 'kq'") and err.count("\n") == 1
    assert not (tmp_path / "new").exists()
    assert main(["sweep", "--scenario", tiny, "--seed", "1", "--out", new]) == 2
    assert "--seed needs --monte-carlo" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        main(["sweep", "--scenario", tiny, "--workers", "2", "--scheduler", "tcp://127.0.0.1:1",
              "--out", new])
    assert exit_.value.code == 2
