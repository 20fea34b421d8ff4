"""Parameter sweeps: a scenario run offline over a grid of controller and plant parameters.

A sweep is the cartesian product of its grids (the first grid varies slowest), each grid
point run ``monte_carlo`` times (once without Monte Carlo): run ``g * monte_carlo + k`` is
Monte Carlo index ``k`` of grid point ``g``. Every run is :func:`~.offline.run_offline` of
the scenario with a new ``controller(**keywords)`` and plant parameters over the scenario's.

- **Routing.** A grid or fixed name is a keyword of the controller class's constructor or a
  plant parameter an offline run reads (:data:`OFFLINE_PARAMETERS`); neither or both is an
  error, and so is a parameter of the ROS node only (a sweep over it would repeat one run).
  Texts (:func:`parse_grid`, :func:`parse_fixed`) convert by the target's type: the
  plant parameter's default, the keyword's default value (without one: an integer, else a
  number, else ``true``/``false``, else a string); list-valued plant parameters take
  ``:``-separated items (``elements=1:2:2,2:4:4``).
- **Monte Carlo.** Run ``i`` takes the sensors' noise seed (plant parameter ``sensor_seed``)
  from the ``i``-th child of ``numpy.random.SeedSequence(seed).spawn(n_runs)``:
  ``child.generate_state(1, numpy.uint64)[0] % (MAX_SENSOR_SEED + 1)``. The same ``seed``
  gives the same seeds whatever the engine and the number of workers, and every run its own.
- **Engines.** In-process (``workers=0``), a Dask ``LocalCluster`` of single-threaded worker
  processes bound to 127.0.0.1 only (:func:`local_cluster`), or a given
  ``distributed.Client``; one task per run. Each worker thread keeps the plants it built,
  keyed by their parameters but ``sensor_seed``, which ``run_offline`` restarts for every run
  (:meth:`Plant.restart <flexmech_ros.core.plant.Plant.restart>`): a run's numbers never depend on what its process ran before, so
  an in-process and a Dask sweep give bit-identical metrics.
"""

import collections
import collections.abc
import csv
import inspect
import itertools
import json
import math
import os
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import ConfigurationError, FlexmechError
from ..parameters import PLANT_PARAMETERS, check_parameters, check_plant_parameters
from .metrics import METRICS
from .offline import (check_scenario, controller_class, parameters_gauge_units, run_offline,
                      scenario_mechanism, scenario_parameters, scenario_plant)
from .scenario import Scenario, load_scenario

__all__ = ["DEFAULT_CONTROLLER", "OFFLINE_PARAMETERS", "RunSpec", "Sweep", "SweepError",
           "SweepResult", "Target", "check_out_dir", "columns", "connect", "expand",
           "local_cluster", "parameter_targets", "parse_fixed", "parse_grid", "plan", "run_one",
           "run_sweep", "write_results"]

DEFAULT_CONTROLLER = "flexmech_ros.bench.offline:PidController"
#: Largest sensors' noise seed (the plant parameter's range).
MAX_SENSOR_SEED = PLANT_PARAMETERS["sensor_seed"].hi
#: Plants each worker thread keeps (the most recently used).
PLANT_CACHE_SIZE = 4
#: The plant parameters (:data:`~flexmech_ros.parameters.PLANT_PARAMETERS`) an offline run
#: reads, the plant's a sweep takes. The others are the ROS node's alone: its other topics'
#: rates, QoS depths, pacing, ``/clock``, lockstep, the markers, the scenario it plays.
OFFLINE_PARAMETERS = ("physics_dt", "publish_rate", "model", "mechanism_config", "elements",
                      "gravity", "damping_ratio", "rayleigh_alpha", "rayleigh_beta", "initial_q",
                      "torque_limit", "command_timeout", "fault_max_rate", "fault_max_deflection",
                      "sensors", "drive", "stiffness_scale", "sensor_seed", "payload_joint",
                      "payload_mass")
#: Columns of ``results.csv`` that no grid name may take.
RESERVED = ("run", "mc_index", "passed", "wall_time_s")
#: The plant parameters a scenario's set-points, pulses, faults and criteria are checked on
#: (:func:`~.offline.check_scenario`: once per grid point of new values of them).
SCENARIO_FIT = ("mechanism_config", "elements", "payload_joint", "payload_mass", "sensors",
                "physics_dt")
#: Grid values up to this many are the plots' ticks.
MAX_TICKS = 12
_CACHE = threading.local()


class SweepError(FlexmechError, RuntimeError):
    """A run of a sweep failed (the message names the run and its values), or its engine did."""


@dataclass(frozen=True)
class Target:
    """Where a sweep parameter goes: ``kind`` ``'controller'`` (a constructor keyword) or
    ``'plant'`` (a plant parameter), and its ``default`` (None: none to type values by)."""

    kind: str
    default: object = None


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: everything a worker needs (picklable).

    Attributes
    ----------
    index : int
        Run number (its row of ``results.csv``).
    point : dict
        The run's grid values by name, in grid order.
    mc_index : int
        Monte Carlo index (0 without Monte Carlo).
    sensor_seed : int
        The sensors' noise seed of the run (drawn, or the plant's own).
    controller : str
        Import path of the controller class.
    controller_kwargs, plant_overrides : dict
        Constructor keywords; plant parameters over the scenario's.
    scenario : Scenario
    """

    index: int
    point: dict
    mc_index: int
    sensor_seed: int
    controller: str
    controller_kwargs: dict
    plant_overrides: dict
    scenario: Scenario

    @property
    def label(self):
        """The run's values in words: ``kp=5.0, mc 1 (sensor_seed 123)``."""
        return ", ".join([*(f"{k}={_text(v)}" for k, v in self.point.items()),
                          f"mc {self.mc_index} (sensor_seed {self.sensor_seed})"])


@dataclass(frozen=True)
class Sweep:
    """A validated sweep (:func:`plan`): what to run, before any run.

    Attributes
    ----------
    scenario : Scenario
    controller : str
        Import path of the controller class.
    grid : dict
        Name -> list of typed values, in grid order.
    fixed : dict
        Name -> typed value of every run.
    targets : dict
        Name -> :class:`Target` of every grid and fixed name.
    monte_carlo : int or None
        Runs per grid point (None: one, the plant's own seed).
    seed : int or None
        Root of the Monte Carlo seeds (None without Monte Carlo).
    """

    scenario: Scenario
    controller: str
    grid: dict
    fixed: dict
    targets: dict
    monte_carlo: int | None
    seed: int | None

    @property
    def n_runs(self):
        return math.prod(len(v) for v in self.grid.values()) * (self.monte_carlo or 1)

    def runs(self):
        """The :class:`RunSpec` of every run, in run order."""
        n_mc = self.monte_carlo or 1
        seeds = _mc_seeds(self.seed, self.n_runs) if self.monte_carlo else None
        specs = []
        points = itertools.product(*self.grid.values())
        for g, point in enumerate(dict(zip(self.grid, combo)) for combo in points):
            kwargs, plant = self.split({**self.fixed, **point})
            own = check_parameters(PLANT_PARAMETERS, {**self.scenario.plant, **plant}, "plant")
            for k in range(n_mc):
                i = g * n_mc + k
                seed = seeds[i] if seeds else own["sensor_seed"]
                over = dict(plant, sensor_seed=seed) if seeds else plant
                specs.append(RunSpec(i, point, k, seed, self.controller, kwargs, over,
                                     self.scenario))
        return specs

    def split(self, values):
        """``(controller keywords, plant parameters)`` of ``values`` by name."""
        return ({n: v for n, v in values.items() if self.targets[n].kind == "controller"},
                {n: v for n, v in values.items() if self.targets[n].kind == "plant"})


@dataclass
class SweepResult:
    """The rows of a sweep (one dict per run, in run order, :func:`run_one`) and how they
    were made.

    ``bounds`` gives each criterion's bound in words, by key (the judge's criteria: the
    scenario's, then ``plant_faults``); ``engine`` is ``'serial'``, ``'dask-local'`` (a
    :func:`local_cluster` of this process) or ``'dask'`` (the cluster at ``scheduler``);
    ``elapsed`` [s] the wall time from the first submission to the last result, ``startup``
    [s] the cluster's start before it; ``notes`` what :func:`write_results` left out.
    """

    sweep: Sweep
    rows: list
    bounds: dict
    engine: str
    workers: int
    elapsed: float
    startup: float = 0.0
    scheduler: str | None = None
    notes: list = field(default_factory=list)

    @property
    def runs_per_s(self):
        return len(self.rows) / self.elapsed if self.elapsed > 0 else float("nan")

    def summary(self):
        """The content of ``summary.json`` (JSON types)."""
        s = self.sweep
        passed = sum(bool(r["passed"]) for r in self.rows)
        crit = {k: {"bound": b, "passed": sum(bool(r[f"pass[{k}]"]) for r in self.rows)}
                for k, b in self.bounds.items()}
        return {"scenario": {"name": s.scenario.name, "path": s.scenario.path},
                "controller": s.controller, "grid": s.grid, "fixed": s.fixed,
                "monte_carlo": s.monte_carlo, "seed": s.seed,
                "counts": {"runs": len(self.rows), "grid_points": s.n_runs // (s.monte_carlo or 1),
                           "passed": passed, "failed": len(self.rows) - passed},
                "criteria": crit, "elapsed_s": self.elapsed, "startup_s": self.startup,
                "runs_per_s": self.runs_per_s, "engine": self.engine, "workers": self.workers,
                "scheduler": self.scheduler, "dask_version": _dask_version()}


# -- parameters ------------------------------------------------------------------------------
def _controller(controller):
    """``(import path, class)`` of a controller given by path or class."""
    if isinstance(controller, str):
        return controller, controller_class(controller)
    path = f"{controller.__module__}:{controller.__qualname__}"
    if "<" in path or controller_class(path) is not controller:
        raise ConfigurationError(f"controller {controller!r} cannot be imported as {path} (the "
                                 "workers import it): define it at a module's top level")
    return path, controller


def parameter_targets(controller=DEFAULT_CONTROLLER):
    """Every name a sweep takes: the controller's constructor keywords and the plant's
    parameters an offline run reads (:data:`OFFLINE_PARAMETERS`).

    Returns
    -------
    controller_names, plant_names : dict
        Name -> :class:`Target`, the keywords in signature order.
    """
    path, cls = _controller(controller)
    try:
        sig = inspect.signature(cls)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"controller {path}: cannot read its keywords ({exc})") from None
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    ctrl = {n: Target("controller", None if p.default is inspect.Parameter.empty else p.default)
            for n, p in sig.parameters.items() if p.kind in kinds}
    return ctrl, {n: Target("plant", PLANT_PARAMETERS[n].default) for n in OFFLINE_PARAMETERS}


def _route(name, controller):
    ctrl, plant = parameter_targets(controller)
    names = (f"keywords of {_controller(controller)[0]}: {', '.join(ctrl) or 'none'}; "
             f"plant parameters: {', '.join(plant)}")
    if name in ctrl and name in plant:
        raise ConfigurationError(f"sweep parameter {name!r} is both a keyword of the controller "
                                 f"and a plant parameter: ambiguous ({names})")
    if name not in ctrl and name in PLANT_PARAMETERS and name not in plant:
        raise ConfigurationError(f"sweep parameter {name!r} is a parameter of the ROS plant node "
                                 "only: an offline run does not read it, every run would be the "
                                 f"same ({names})")
    if name not in ctrl and name not in plant:
        raise ConfigurationError(f"unknown sweep parameter {name!r}: neither a keyword of the "
                                 f"controller nor a plant parameter ({names})")
    return ctrl.get(name) or plant[name]


def _describe(name, target):
    if target.kind == "plant":
        return f"{name} (plant parameter: {PLANT_PARAMETERS[name].rule()})"
    return f"{name} (controller keyword, default {target.default!r})"


def _convert(name, text, target):
    """The typed value of ``text`` for parameter ``name`` of :class:`Target` ``target``."""
    d = target.default
    if not text:
        raise ConfigurationError(f"empty value for {_describe(name, target)}")

    def bad(expected):
        return ConfigurationError(f"value {text!r} for {_describe(name, target)} rejected: "
                                  f"expected {expected}")

    if isinstance(d, bool):
        if text.lower() not in ("true", "false"):
            raise bad("true or false")
        return text.lower() == "true"
    if isinstance(d, (int, float)):
        kind = type(d)
        try:
            v = kind(text)
        except ValueError:
            raise bad("an integer" if kind is int else "a number") from None
        if not math.isfinite(v):
            raise bad("a finite number")
        return v
    if isinstance(d, str):
        return text
    if isinstance(d, list):
        item = int if d and isinstance(d[0], int) else str
        try:
            return [item(v) for v in text.split(":")]
        except ValueError:
            raise bad("':'-separated integers") from None
    for kind in (int, float):             # no default to go by: the narrowest type that reads
        try:
            return kind(text)
        except ValueError:
            pass
    return text.lower() == "true" if text.lower() in ("true", "false") else text


def _checked(name, value, target):
    """``value`` checked: a plant parameter's rule, a keyword's default's type."""
    if target.kind == "plant":
        try:
            return PLANT_PARAMETERS[name].check(name, value)
        except FlexmechError as exc:
            raise ConfigurationError(str(exc)) from None
    d = target.default
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(d, bool):
        ok = isinstance(value, bool)
    elif isinstance(d, int):
        ok = number and isinstance(value, int)
    elif isinstance(d, float):
        ok = number and math.isfinite(value)
    elif isinstance(d, str):
        ok = isinstance(value, str)
    else:                                 # no (scalar) default to go by
        return value
    if not ok:
        raise ConfigurationError(f"controller keyword {name} = {value!r} rejected: it must be "
                                 f"{'a number' if isinstance(d, float) else type(d).__name__}, "
                                 f"as its default {d!r}")
    return float(value) if isinstance(d, float) else value


def _split(option, item):
    name, sep, text = item.partition("=")
    if not sep or not name.strip():
        raise ConfigurationError(f"{option} {item!r}: expected NAME=VALUE")
    return name.strip(), text


def parse_grid(items, *, controller=DEFAULT_CONTROLLER):
    """Grids from ``NAME=V1,V2,...`` texts (``--grid``), typed by their targets.

    Returns
    -------
    dict
        Name -> list of values, in the order given.
    """
    grid = {}
    for item in items:
        name, text = _split("--grid", item)
        if name in grid:
            raise ConfigurationError(f"--grid {name} given twice: give its values in one --grid")
        target = _route(name, controller)
        grid[name] = [_convert(name, v.strip(), target) for v in text.split(",")]
    return grid


def parse_fixed(items, *, controller=DEFAULT_CONTROLLER):
    """Fixed values from ``NAME=VALUE`` texts (``--set``), typed by their targets."""
    fixed = {}
    for item in items:
        name, text = _split("--set", item)
        if name in fixed:
            raise ConfigurationError(f"--set {name} given twice")
        fixed[name] = _convert(name, text.strip(), _route(name, controller))
    return fixed


# -- planning --------------------------------------------------------------------------------
def _mc_seeds(seed, n):
    """The sensors' noise seeds of ``n`` runs from ``SeedSequence(seed)`` (see the module)."""
    return [int(c.generate_state(1, np.uint64)[0] % (MAX_SENSOR_SEED + 1))
            for c in np.random.SeedSequence(seed).spawn(n)]


def _integer(name, value, low):
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigurationError(f"{name} must be an integer >= {low}, got {value!r}")
    return value


def _grid_values(name, values, target):
    if isinstance(values, (str, bytes)) or not isinstance(values, collections.abc.Sequence) \
            or not values:
        raise ConfigurationError(f"grid {name} must be a non-empty list of values, got {values!r}")
    typed = [_checked(name, v, target) for v in values]
    seen = [repr(v) for v in typed]
    for i, v in enumerate(seen):
        if v in seen[:i]:
            raise ConfigurationError(f"grid {name} repeats the value {v}")
    return typed


def plan(scenario, controller=DEFAULT_CONTROLLER, grid=None, fixed=None, *, monte_carlo=None,
         seed=None):
    """A validated :class:`Sweep`.

    Parameters
    ----------
    scenario : str, os.PathLike or Scenario
    controller : str or type
        The controller class or its import path (``package.module:Class``).
    grid : dict, optional
        Name -> non-empty sequence of distinct values (typed; :func:`parse_grid` for texts).
    fixed : dict, optional
        Name -> value of every run.
    monte_carlo : int, optional
        Runs per grid point (>= 1), each with its own sensors' noise seed drawn from ``seed``.
    seed : int, optional
        Root of the Monte Carlo seeds (>= 0; default 0); only with ``monte_carlo``.

    Raises
    ------
    ConfigurationError
        A name neither (or both) a controller keyword and a plant parameter, or a result
        column; a bad or repeated value; a name both swept and fixed; ``sensor_seed`` swept or
        fixed with Monte Carlo, or Monte Carlo on ideal sensors (no noise to draw); plant
        parameters that do not go together; a controller that rejects its keywords.
    """
    scen = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    path, cls = _controller(controller)
    grid, fixed = dict(grid or {}), dict(fixed or {})
    for name in grid:
        if name in fixed:
            raise ConfigurationError(f"{name} is both swept and fixed: give it once")
        if name in RESERVED:
            raise ConfigurationError(f"grid name {name!r} is a column of results.csv "
                                     f"({', '.join(RESERVED)})")
    targets = {n: _route(n, path) for n in [*grid, *fixed]}
    if monte_carlo is not None:
        _integer("monte_carlo", monte_carlo, 1)
        seed = _integer("seed", 0 if seed is None else seed, 0)
        if "sensor_seed" in targets:
            raise ConfigurationError("sensor_seed is drawn per run by Monte Carlo: do not also "
                                     "sweep or set it")
    elif seed is not None:
        raise ConfigurationError("a seed needs Monte Carlo: it draws the runs' sensor seeds")
    sweep = Sweep(scen, path, {n: _grid_values(n, v, targets[n]) for n, v in grid.items()},
                  {n: _checked(n, v, targets[n]) for n, v in fixed.items()}, targets,
                  monte_carlo, seed)
    made, fitted = set(), set()
    for combo in itertools.product(*sweep.grid.values()):
        point = dict(zip(sweep.grid, combo))
        kwargs, plant = sweep.split({**sweep.fixed, **point})
        at = f" at {_kwtext(point)}" if point else ""
        if repr(kwargs) not in made:      # a controller that rejects its keywords: now, here
            made.add(repr(kwargs))
            try:
                cls(**kwargs)
            except Exception as exc:      # noqa: BLE001 - any rejection, named
                raise ConfigurationError(f"controller {path}({_kwtext(kwargs)}): {exc}") from None
        try:
            check_plant_parameters(check_parameters(PLANT_PARAMETERS, {**scen.plant, **plant},
                                                    f"scenario {scen.name!r}{at}"))
        except FlexmechError as exc:
            raise ConfigurationError(str(exc)) from None
        sensors = plant.get("sensors", scen.plant.get("sensors", scen.sensors))
        if monte_carlo and sensors in ("", "ideal"):
            raise ConfigurationError(f"Monte Carlo draws the sensors' noise seed, but the "
                                     f"plant{at} has ideal sensors (no noise): give the scenario "
                                     "sensors, or set sensors=rig")
        p = scenario_parameters(scen, plant)
        fit = tuple(repr(p[k]) for k in SCENARIO_FIT)
        if fit not in fitted:             # the set-points, pulses, faults and criteria on it
            fitted.add(fit)
            try:
                check_scenario(scen, p)
            except FlexmechError as exc:
                raise ConfigurationError(f"{exc}{at}") from None
    return sweep


def expand(scenario, controller=DEFAULT_CONTROLLER, grid=None, fixed=None, *, monte_carlo=None,
           seed=None):
    """The :class:`RunSpec` of every run of a sweep (:func:`plan`'s arguments), in run order."""
    return plan(scenario, controller, grid, fixed, monte_carlo=monte_carlo, seed=seed).runs()


# -- one run ---------------------------------------------------------------------------------
def _plant_key(scenario, overrides):
    """What a run's plant is built from (:func:`~.offline.scenario_plant`'s inputs), but the
    seed."""
    merged = {k: v for k, v in {**scenario.plant, **overrides}.items() if k != "sensor_seed"}
    return repr((scenario.path, scenario.sensors, scenario.drive, scenario.payload,
                 sorted(merged.items())))


def _plant(scenario, overrides):
    """This thread's plant for a run (built on first use; :func:`~.offline.run_offline`
    restarts it)."""
    cache = _CACHE.__dict__.setdefault("plants", collections.OrderedDict())
    key = _plant_key(scenario, overrides)
    if key not in cache:
        cache[key] = scenario_plant(scenario, overrides)[0]
        while len(cache) > PLANT_CACHE_SIZE:
            cache.popitem(last=False)
    cache.move_to_end(key)
    return cache[key]


def run_one(spec):
    """Run one :class:`RunSpec`; returns its row of ``results.csv``.

    The row: ``run``, the grid values, ``mc_index``, ``sensor_seed``, every value the judge
    measured (those of its criteria first, in its order: the scenario's, then the one every
    run has, ``plant_faults``), ``pass[<key>]`` per criterion, ``passed`` (all of them) and
    ``wall_time_s`` (the run's wall time [s], a plant built for it included).

    Raises
    ------
    SweepError
        Anything failed; the message names the run and its values.
    """
    return _run_task(spec)[0]


def _run_task(spec):
    """:func:`run_one`'s row, and each criterion's bound as the judge words it."""
    start = time.perf_counter()
    try:
        controller = controller_class(spec.controller)(**spec.controller_kwargs)
        plant = _plant(spec.scenario, spec.plant_overrides)
        _, values, results = run_offline(spec.scenario, controller,
                                         plant_overrides=spec.plant_overrides, plant=plant)
    except Exception as exc:              # noqa: BLE001 - any failure of a run names the run
        raise SweepError(f"run {spec.index} ({spec.label}): {type(exc).__name__}: {exc}") from exc
    row = {"run": spec.index, **spec.point, "mc_index": spec.mc_index,
           "sensor_seed": spec.sensor_seed}
    plain = {k: v.item() if isinstance(v, np.generic) else v for k, v in values.items()}
    row.update((r.name, plain[r.name]) for r in results)
    row.update((k, v) for k, v in plain.items() if k not in row)
    row.update((f"pass[{r.name}]", bool(r.passed)) for r in results)
    row["passed"] = all(r.passed for r in results)
    row["wall_time_s"] = time.perf_counter() - start
    return row, {r.name: (r.bound, r.passed) for r in results}


# -- engines ---------------------------------------------------------------------------------
def local_cluster(workers):
    """A Dask ``LocalCluster`` of ``workers`` single-threaded processes on 127.0.0.1 only: the
    scheduler, the workers, the nannies and their HTTP endpoints (no dashboard).

    The workers' statistical profiler is off: its 10 ms stack samples cost these pure-Python
    runs about 30 % (on a cluster of one's own, ``client``: start its workers with
    ``DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False``).
    """
    import logging

    import dask

    LocalCluster = _distributed().LocalCluster
    with dask.config.set({"distributed.worker.profile.enabled": False}):   # the nannies keep it
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            host="127.0.0.1", dashboard_address=None, protocol="tcp",
                            silence_logs=logging.ERROR,
                            scheduler_kwargs={"dashboard": False,
                                              "dashboard_address": "127.0.0.1:0"})


def connect(address, timeout=10.0):
    """A ``distributed.Client`` of the running scheduler at ``address`` (``tcp://host:port``).

    Raises
    ------
    SweepError
        It cannot be reached within ``timeout`` [s].
    """
    try:
        return _distributed().Client(address, timeout=f"{timeout}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise SweepError(f"cannot connect to the Dask scheduler at {address}: {exc}") from None


def _distributed():
    try:
        import distributed
    except ImportError:
        raise SweepError("Dask is not installed: pip install 'dask[distributed]' (the extra "
                         "flexmech_ros[sweep]), or run in this process (workers=0)") from None
    return distributed


def _run_serial(specs, progress, start):
    rows, bounds = [], {}
    for spec in specs:
        row, b = _run_task(spec)
        rows.append(row)
        _merge_bounds(bounds, b)
        progress(len(rows), len(specs), time.perf_counter() - start)
    return rows, bounds


def _merge_bounds(bounds, run):
    """The bound of each criterion as a passing run words it (a failing one may add why)."""
    for key, (text, passed) in run.items():
        if passed or key not in bounds:
            bounds[key] = text


def _run_dask(specs, client, progress, start):
    import uuid

    as_completed = _distributed().as_completed
    # the runs of one plant submitted together: each worker builds few plants
    order = sorted(specs, key=lambda s: (_plant_key(s.scenario, s.plant_overrides), s.index))
    token = uuid.uuid4().hex[:8]
    futures = [client.submit(_run_task, s, key=f"flexmech-sweep-{token}-{s.index}", pure=False)
               for s in order]
    index = {f.key: s.index for f, s in zip(futures, order)}
    rows, bounds = [None] * len(specs), {}
    try:
        for done, fut in enumerate(as_completed(futures, loop=client.loop), 1):
            try:
                row, b = fut.result()
            except SweepError:
                raise
            except Exception as exc:      # noqa: BLE001 - a worker lost, a task not run
                raise SweepError(f"run {index[fut.key]}: the Dask cluster failed: "
                                 f"{type(exc).__name__}: {exc}") from exc
            rows[row["run"]] = row
            _merge_bounds(bounds, b)
            progress(done, len(specs), time.perf_counter() - start)
    finally:
        client.cancel(futures)            # what is left after an error or an interrupt
    return rows, bounds


def run_sweep(scenario, controller=DEFAULT_CONTROLLER, grid=None, fixed=None, *, monte_carlo=None,
              seed=None, workers=None, client=None, progress=None):
    """Run a sweep (:func:`plan`'s arguments) and collect its rows.

    Parameters
    ----------
    workers : int, optional
        0: in-process, no Dask; K >= 1: a :func:`local_cluster` of K processes for the sweep;
        default: one per core. Not with ``client``.
    client : distributed.Client, optional
        Run on this cluster (its workers must import flexmech_ros and the controller, and read
        the scenario's files).
    progress : callable, optional
        ``progress(done, total, elapsed_s)`` after each result.

    Returns
    -------
    SweepResult
        ``rows`` in run order, the same numbers whatever the engine.
    """
    sweep = plan(scenario, controller, grid, fixed, monte_carlo=monte_carlo, seed=seed)
    specs = sweep.runs()
    progress = progress or (lambda done, total, elapsed: None)
    if client is not None and workers is not None:
        raise ConfigurationError("give workers or a client, not both")
    workers = len(os.sched_getaffinity(0)) if workers is None else _integer("workers", workers, 0)
    t0 = time.perf_counter()
    scheduler = None
    if client is not None:
        engine, workers, scheduler = "dask", len(client.nthreads()), client.scheduler.address
        if not workers:
            raise SweepError(f"the Dask scheduler at {scheduler} has no workers")
        start = time.perf_counter()
        rows, bounds = _run_dask(specs, client, progress, start)
        end = time.perf_counter()
    elif workers == 0:
        engine, start = "serial", t0
        rows, bounds = _run_serial(specs, progress, start)
        end = time.perf_counter()
    else:
        engine = "dask-local"
        with local_cluster(workers) as cluster, \
                _distributed().Client(cluster, set_as_default=False) as own:
            start = time.perf_counter()
            rows, bounds = _run_dask(specs, own, progress, start)
            end = time.perf_counter()     # the cluster's shut-down is not the runs'
    return SweepResult(sweep, rows, bounds, engine, workers, elapsed=end - start,
                       startup=start - t0, scheduler=scheduler)


# -- output ----------------------------------------------------------------------------------
def check_out_dir(out_dir):
    """Raise ConfigurationError when ``out_dir`` exists and is not an empty folder."""
    if os.path.exists(out_dir) and (not os.path.isdir(out_dir) or os.listdir(out_dir)):
        raise ConfigurationError(f"output folder {out_dir!r} exists and is not an empty folder: "
                                 "give a new or empty one (nothing is overwritten)")


def columns(result):
    """The columns of ``results.csv``, in order (:func:`run_one`'s row)."""
    cols = dict.fromkeys(k for r in result.rows for k in r if k not in ("passed", "wall_time_s"))
    return [*cols, "passed", "wall_time_s"]


def write_results(result, out_dir):
    """Write ``results.csv``, ``summary.json`` and ``metric_vs_<param>.png`` into ``out_dir``.

    Floats are written by :func:`repr` (they read back bit-identical), list values
    ``:``-separated. A plot per grid parameter shows every criterion's value against it, a
    marker per run, the bounds dashed; without matplotlib the plots are skipped, with a note
    in ``result.notes``.

    Returns
    -------
    list of str
        The files written.

    Raises
    ------
    ConfigurationError
        ``out_dir`` exists and is not empty (nothing is overwritten).
    """
    check_out_dir(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    cols = columns(result)
    written = [os.path.join(out_dir, "results.csv"), os.path.join(out_dir, "summary.json")]
    with open(written[0], "x", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        w.writerows([_text(r.get(c, "")) for c in cols] for r in result.rows)
    with open(written[1], "x", encoding="utf-8") as fh:
        json.dump(result.summary(), fh, indent=2)
        fh.write("\n")
    try:
        written += _plots(result, out_dir)
    except ImportError:
        result.notes.append("plots skipped: matplotlib is not installed (pip install matplotlib)")
    return written


def _plots(result, out_dir):
    from matplotlib.figure import Figure

    crit = {c.key: c for c in result.sweep.scenario.criteria}
    rows, out = result.rows, []
    try:                                      # a gauge's: strain or a bridge's volts
        p = scenario_parameters(result.sweep.scenario, result.sweep.split(result.sweep.fixed)[1])
        gauges = parameters_gauge_units(p, scenario_mechanism(p))
    except FlexmechError:
        gauges = {}
    for name, values in result.sweep.grid.items():
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        x = [r[name] if numeric else values.index(r[name]) for r in rows]
        fig = Figure(figsize=(6.4, 1.0 + 1.8 * len(result.bounds)), layout="constrained")
        axes = fig.subplots(len(result.bounds), 1, sharex=True, squeeze=False)[:, 0]
        for ax, (key, bound) in zip(axes, result.bounds.items()):
            y = np.array([float(r[key]) for r in rows])
            color = ["tab:green" if r[f"pass[{key}]"] else "tab:red" for r in rows]
            ax.scatter(x, y, c=color, marker="o", s=18, alpha=0.7)
            c = crit.get(key)
            for line in (c.min, c.max) if c is not None else ():   # the judge's own: in words
                if line is not None:
                    ax.axhline(line, ls="--", color="0.3", lw=1)
            n_nan = int(np.count_nonzero(~np.isfinite(y)))
            nan = f" ({n_nan} runs NaN: not shown)" if n_nan else ""
            ax.set_title(f"{key} {bound}{nan}", fontsize=8)
            ax.set_ylabel(f"[{_unit(c, gauges)}]", fontsize=8)
            ax.tick_params(labelsize=7)
        if not numeric:
            axes[-1].set_xticks(range(len(values)), [_text(v) for v in values])
        elif len(values) <= MAX_TICKS:
            axes[-1].set_xticks(values)
        axes[-1].set_xlabel(name)
        fig.suptitle(f"{result.sweep.scenario.name}: criteria vs {name} (green passes, red fails)",
                     fontsize=9)
        out.append(os.path.join(out_dir, f"metric_vs_{name}.png"))
        fig.savefig(out[-1], dpi=110)
    return out


def _unit(c, gauges):
    """The unit of a criterion's value (None: the judge's own, a count); ``gauges``: the
    gauges' units by name."""
    if c is None:
        return "-"
    if c.quantity == "strain":
        return gauges.get(c.sensor, "- or V")
    return {"displacement": "m", "acceleration": "m/s^2"}.get(c.quantity, METRICS[c.metric].unit)


def _text(v):
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return ":".join(str(x) for x in v)
    return str(v)


def _kwtext(values):
    return ", ".join(f"{k}={_text(v)}" for k, v in values.items())


def _dask_version():
    try:
        import distributed
    except ImportError:
        return None
    return distributed.__version__
