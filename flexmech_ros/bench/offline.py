"""Scenarios run offline: the core plant and a controller class, no ROS, deterministic.

The loop is the one the plant node runs in lockstep: every ``publish_rate`` period the
controller gets the measurements the plant publishes (``joint_states`` as the sensors give
it, the sensors' readings released since, the set-points) and answers with one command,
which the drives latch at the next step boundary. A controller is any object with

- ``reset()``: back to its initial state (called once before the run);
- ``update(t, measurements) -> torques``: ``t`` the measurements' time [s]; ``measurements``
  a :class:`Measurements`; returns one torque [N m] per input of the mechanism (a sequence
  of floats).

:class:`PidController` is the built-in PID node's law in that form. Controllers are named by
import path (``package.module:Class`` or ``package.module.Class``) with keyword parameters.
"""

import importlib
import math
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import ConfigurationError
from ..topics import stamp_parts
from ..core.pid import DEFAULT_GAINS, MotorPids, per_motor
from ..parameters import PLANT_PARAMETERS, check_parameters, plant_from_parameters
from .judge import RunData, gauge_units, judge
from .player import ScenarioPlayer


@dataclass
class Measurements:
    """What a controller gets at one publication, as over the plant's topics.

    Attributes
    ----------
    joint_names, position, velocity, effort : ``joint_states`` (the encoders' latest readings
        with a rig's sensors; exact with the ideal ones)
    erls_names, erls_position, erls_velocity : ``ground_truth/erls`` (the ERLS coordinates,
        not measurable on a rig)
    setpoints : dict joint name -> set-point [rad] (``crank_setpoint`` / ``setpoints``)
    readings : list of :class:`~flexmech_ros.core.sensors.Reading` released since the last
        publication (``sensors/...``)
    """

    joint_names: list
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    erls_names: list
    erls_position: np.ndarray
    erls_velocity: np.ndarray
    setpoints: dict
    readings: list = field(default_factory=list)

    def joint(self, name):
        """Position [rad] of a joint of ``joint_states`` or of an ERLS coordinate."""
        if name in self.joint_names:
            return float(self.position[self.joint_names.index(name)])
        if name in self.erls_names:
            return float(self.erls_position[self.erls_names.index(name)])
        raise ConfigurationError(f"no measured joint {name!r} (joint_states: {', '.join(self.joint_names)}; "
                                 f"ground_truth/erls: {', '.join(self.erls_names)})")


def stamped(t):
    """``t`` [s] as a ROS time stamp carries it (whole seconds and nanoseconds) and a node
    reads it back (``sec + nanosec 1e-9``): a controller's ``dt`` from stamps, to the bit."""
    sec, nsec = stamp_parts(t)
    return sec + nsec * 1e-9


class PidController:
    """The PID node's law (:class:`~flexmech_ros.core.pid.MotorPids`, the node's defaults).

    Parameters as the node's: ``feedback_joint`` one measured joint per motor, in the
    command's order (a name for one motor: ``crank_erls``, the ERLS coordinate; a joint of
    ``joint_states``, e.g. ``crank_joint``); every gain a number (every motor) or one per motor.
    ``joint``: the joint of each motor's set-point (default: the scenario's set-points in the
    motors' order, as the node gets them on ``setpoints``).
    """

    def __init__(self, kp=DEFAULT_GAINS["kp"], ki=0.0, kd=DEFAULT_GAINS["kd"], tau_ff=0.0, u_min=-2.0,
                 u_max=2.0, derivative_filter_tc=0.0, feedback_joint="crank_erls", joint=None):
        self.feedback = [feedback_joint] if isinstance(feedback_joint, str) else list(feedback_joint)
        n = len(self.feedback)
        self.joints = None if joint is None else per_motor("joint", joint, n)
        self.pids = MotorPids(n, kp, ki, kd, tau_ff=tau_ff, u_min=u_min, u_max=u_max, tf=derivative_filter_tc)
        self._t = None

    def reset(self):
        self.pids.reset()
        self._t = None

    def update(self, t, m):
        t = stamped(t)                    # dt from the stamps, as the node gets them
        dt = t - self._t if self._t is not None else 1e-3
        self._t = t
        if self.joints is None:
            if len(m.setpoints) != len(self.feedback):
                raise ConfigurationError(f"PidController on {len(self.feedback)} motor(s) "
                                         f"({', '.join(self.feedback)}) got {len(m.setpoints)} set-points "
                                         f"({', '.join(m.setpoints)})")
            sp = list(m.setpoints.values())
        else:
            missing = [j for j in self.joints if j not in m.setpoints]
            if missing:
                raise ConfigurationError(f"PidController: no set-point for {', '.join(missing)} "
                                         f"(the scenario's: {', '.join(m.setpoints)})")
            sp = [m.setpoints[j] for j in self.joints]
        return self.pids.update(sp, [m.joint(j) for j in self.feedback], dt)


def controller_class(path):
    """The class named by ``package.module:Class`` or ``package.module.Class``."""
    mod, sep, name = path.partition(":")
    if not sep:
        mod, _, name = path.rpartition(".")
    try:
        cls = getattr(importlib.import_module(mod), name)
    except (ImportError, AttributeError, ValueError) as exc:
        raise ConfigurationError(f"controller {path!r}: cannot import it ({exc})") from None
    for method in ("reset", "update"):
        if not callable(getattr(cls, method, None)):
            raise ConfigurationError(f"controller {path!r} has no {method}() method")
    return cls


def scenario_parameters(scenario, overrides=None):
    """The checked ``plant_node`` parameters of a scenario: its ``plant`` parameters,
    ``sensors``, ``drive`` and payload, with ``overrides`` on top. Relative paths of files
    (``mechanism_config``, ``sensors``, ``drive``) are from the scenario file's folder."""
    values = dict(scenario.plant)
    if values.get("mechanism_config"):
        values["mechanism_config"] = _relative(values["mechanism_config"], scenario)
    for key in ("sensors", "drive"):
        if getattr(scenario, key) not in ("", "ideal"):
            values.setdefault(key, _relative(getattr(scenario, key), scenario))
    if scenario.payload:
        values.setdefault("payload_joint", scenario.payload["joint"])
        values.setdefault("payload_mass", scenario.payload["mass"])
    values.update(overrides or {})
    return check_parameters(PLANT_PARAMETERS, values, f"scenario {scenario.name!r} (plant)")


def scenario_plant(scenario, overrides=None, **kw):
    """``(plant, parameters)`` of a scenario (:func:`scenario_parameters`)."""
    p = scenario_parameters(scenario, overrides)
    return plant_from_parameters(p, **kw), p


def scenario_mechanism(p):
    """The mechanism (geometry and mesh, with the payload) of checked plant parameters ``p``,
    without building the plant's tables."""
    from ..core.mechanism import Mechanism, load_mechanism, with_overrides

    desc = load_mechanism(p["mechanism_config"] or None).description
    payload = {"joint": p["payload_joint"], "mass": p["payload_mass"]} if p["payload_joint"] else None
    return Mechanism(with_overrides(desc, elements=None if list(p["elements"]) == [0] else p["elements"],
                                    payload=payload))


def check_scenario(scenario, p):
    """``scenario`` against its plant, of checked parameters ``p`` (its mechanism
    :func:`scenario_mechanism`), before anything runs: its set-points on the
    motor joints (:func:`~.player.motor_setpoints`), its torque pulses on inputs, its sensor
    faults on sensors of the plant, and its criteria's points on links and sensors of the kind
    their quantity needs (a strain on a gauge, an acceleration on an accelerometer). Raises
    :class:`ConfigurationError` naming the scenario and what is wrong; returns the mechanism."""
    from ..core.plant import check_several_coordinates
    from ..core.sensors import SensorSuite
    from ..parameters import _rig_file
    from .judge import link_of_point
    from .player import check_sensor_faults, motor_setpoints

    mech = scenario_mechanism(p)
    try:
        rig = _rig_file(p["sensors"], "sensors")
        check_several_coordinates(mech, p["model"], p["initial_q"], rig, _rig_file(p["drive"], "drive"))
        sensors = None if rig is None else SensorSuite.from_yaml(rig, mech, p["physics_dt"], compiled=False)
    except ConfigurationError as exc:
        raise ConfigurationError(f"scenario {scenario.name!r}: {exc}") from None
    motor_setpoints(scenario, mech)
    scenario.disturbance_torque(0.0, inputs=mech.input_names)
    check_sensor_faults(scenario, sensors)
    kinds = {"strain": ("a strain gauge", [] if sensors is None else sensors.gauges),
             "acceleration": ("an accelerometer", [] if sensors is None else sensors.accelerometers)}
    for c in scenario.criteria:
        where = f"scenario {scenario.name!r}: criterion {c.key}"
        if c.quantity == "displacement":
            try:
                link_of_point(mech, c.link, c.position)
            except ConfigurationError as exc:
                raise ConfigurationError(f"{where}: {exc}") from None
        elif c.quantity in kinds:
            kind, present = kinds[c.quantity]
            names = [s.name for s in present]
            if c.sensor not in names:
                raise ConfigurationError(f"{where}: {c.sensor!r} is not {kind} of the plant "
                                         f"({kind.split(' ', 1)[1]}s: {', '.join(names) or 'none'})")
    return mech


def parameters_gauge_units(p, mech):
    """The gauges' units (:func:`~.judge.gauge_units`) of the plant of checked parameters
    ``p`` (its ``sensors``) on ``mech``."""
    from ..core.sensors import SensorSuite
    from ..parameters import _rig_file

    path = _rig_file(p["sensors"], "sensors")
    return {} if path is None else gauge_units(
        SensorSuite.from_yaml(path, mech, p["physics_dt"], compiled=False))


def _relative(spec, scenario):
    import os

    if spec == "rig" or os.path.isabs(spec) or scenario.path is None:
        return spec
    return os.path.join(os.path.dirname(os.path.abspath(scenario.path)), spec)


def run_offline(scenario, controller, *, plant_overrides=None, plant=None):
    """Run ``scenario`` with ``controller``; returns ``(RunData, values, results)``.

    ``plant`` (optional) is a plant made by :func:`scenario_plant` with the same scenario and
    overrides, to reuse: it is restarted (:meth:`Plant.restart`, the sensors' noise from the
    overrides' ``sensor_seed``), so that a run never depends on the runs before it.
    """
    p = scenario_parameters(scenario, plant_overrides)
    if plant is None:
        plant = plant_from_parameters(p)
    else:
        plant.restart(seed=p["sensor_seed"])
    player = ScenarioPlayer(scenario, plant)
    pub_every = int(round(1.0 / (p["publish_rate"] * plant.dt)))
    n_pub = int(math.floor(scenario.duration / (pub_every * plant.dt) + 1e-9))
    controller.reset()
    motors = player.joint_names
    enc = [e.joint_name for e in plant.sensors.encoders] if plant.sensors is not None else []
    names = enc or list(plant.joint_names)                    # the joints of joint_states
    idx = [plant.joint_names.index(n) for n in names]
    motor_idx = [plant.joint_names.index(j) for j in motors]
    readings, rows = [], []
    u = np.empty((n_pub + 1, plant.mech.n_full))
    q = np.empty((n_pub + 1, len(plant.erls_names)))
    latest = {}
    released, faults = [], []
    for k in range(n_pub + 1):
        m = plant.measurements()
        t = plant.t
        for r in readings:
            if r.kind == "encoders":
                latest.update(zip(r.names, zip(r.position, r.velocity)))
        joint_torque = plant.joint_inputs @ plant.motor_torque
        if enc:
            pos = np.array([latest.get(n, (m["joint_position"][i], 0.0))[0] for n, i in zip(names, idx)])
            vel = np.array([latest.get(n, (0.0, m["joint_velocity"][i]))[1] for n, i in zip(names, idx)])
        else:
            pos, vel = m["joint_position"], m["joint_velocity"]
        sp = dict(zip(motors, player.setpoint(t)))
        rows.append((t, m["joint_position"][motor_idx], joint_torque[motor_idx]))
        u[k], q[k] = m["u"], m["erls_position"]
        if k == n_pub:
            break
        meas = Measurements(names, pos, vel, joint_torque[idx], plant.erls_names, m["erls_position"], m["erls_velocity"],
                            sp, readings)
        torque = controller.update(t, meas)
        try:
            plant.command(torque)
        except ValueError as exc:
            raise ConfigurationError(f"controller at t = {t:.4f} s: {exc}") from None
        readings = []
        for _ in range(pub_every):
            player.before_step()
            plant.step()
            readings.extend(plant.take_readings())
            if plant.error and plant.error not in faults:
                faults.append(plant.error)
        released.extend(readings)
    t = np.array([r[0] for r in rows])
    pos = np.array([r[1] for r in rows])
    eff = np.array([r[2] for r in rows])
    run = RunData(t=t, joints={j: pos[:, i] for i, j in enumerate(motors)},
                  effort={j: eff[:, i] for i, j in enumerate(motors)}, t_el=t, q=q, u=u,
                  torque_limit=p["torque_limit"], sensors=_sensor_series(released), faults=faults,
                  units=gauge_units(plant.sensors))
    values, results = judge(scenario, run, plant.mech)
    return run, values, results


def _sensor_series(readings):
    """Gauges' and accelerometers' readings as ``{name: (stamps, values)}``."""
    series = {}
    for r in readings:
        if r.kind == "strain":
            for name, v in zip(r.names, r.value):
                series.setdefault(name, ([], []))
                series[name][0].append(r.stamp)
                series[name][1].append(v)
        elif r.kind == "accel":
            series.setdefault(r.names[0], ([], []))
            series[r.names[0]][0].append(r.stamp)
            series[r.names[0]][1].append(r.value[:2])
    return {name: (np.array(ts), np.array(vs)) for name, (ts, vs) in series.items()}
