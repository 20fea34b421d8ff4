"""Typed parameters without ROS, and the plant's parameter table.

:class:`Param` is a node parameter's default, description, rule and mutability; the nodes
declare their tables through :class:`flexmech_ros.nodes.common.Parameters`. The plant's table
lives here, with its cross-parameter rules and the :class:`~flexmech_ros.core.plant.Plant`
they describe, so that offline runs (:mod:`flexmech_ros.bench.offline`) take exactly the
``plant_node`` parameters, with the same checks, without ROS.
"""

import array
import math

from .core.errors import ConfigurationError
from .core.plant import DEFAULT_DAMPING_RATIO


class Param:
    """A typed node parameter: its default, description, mutability and rule.

    A float parameter takes floats and integers (converted: ``-p torque_limit:=2``), never
    booleans or strings; other types take exactly their own. ``lo``/``hi`` bound numbers
    (``open`` makes a bound exclusive), ``choices`` strings. The same :meth:`check` runs at
    start-up and on every later set. ``per_motor`` (a number or a string parameter) also takes
    a non-empty list of such values, each checked alike: one per motor of a controller.
    """

    def __init__(self, default, description, *, read_only=True, lo=None, hi=None, lo_open=False,
                 hi_open=False, choices=None, allow_nan=False, per_motor=False):
        self.default, self.description, self.read_only = default, description, read_only
        self.lo, self.hi, self.lo_open, self.hi_open = lo, hi, lo_open, hi_open
        self.choices, self.allow_nan, self.per_motor = choices, allow_nan, per_motor

    def rule(self):
        """The rule in words (for messages and the descriptor)."""
        d = self.default
        if isinstance(d, list):
            kind = "a list of " + ("integers" if d and isinstance(d[0], int) else "strings")
        else:
            kind = {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}[type(d)]
        if self.per_motor:
            kind += " or a list of " + {float: "numbers", str: "strings"}[type(d)] + " (one per motor)"
        parts = [kind]
        if self.lo is not None:
            parts.append(f"{'>' if self.lo_open else '>='} {self.lo:g}")
        if self.hi is not None:
            parts.append(f"{'<' if self.hi_open else '<='} {self.hi:g}")
        if self.choices:
            parts.append("one of " + ", ".join(repr(c) for c in self.choices))
        return " ".join(parts[:1]) + (", " + " and ".join(parts[1:]) if parts[1:] else "")

    def descriptor(self, name):
        from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

        d = ParameterDescriptor(name=name, description=self.description, read_only=self.read_only,
                                additional_constraints=self.rule(),
                                dynamic_typing=isinstance(self.default, float) or self.per_motor)
        if self.lo is not None and self.hi is not None:
            if isinstance(self.default, float):
                d.floating_point_range = [FloatingPointRange(from_value=float(self.lo), to_value=float(self.hi))]
            elif isinstance(self.default, int) and not isinstance(self.default, bool):
                d.integer_range = [IntegerRange(from_value=int(self.lo), to_value=int(self.hi))]
        return d

    def check(self, name, value):
        """``value`` converted to the parameter's type; raises ConfigurationError naming name, value and rule.
        A ``per_motor`` parameter given a list gives a list of converted values."""
        if self.per_motor and isinstance(value, (list, tuple, array.array)) and len(value):
            try:
                return [self._check_one(name, v) for v in value]
            except ConfigurationError:
                raise ConfigurationError(f"parameter {name} = {list(value)!r} rejected: it must be "
                                         f"{self.rule()}") from None
        return self._check_one(name, value)

    def _check_one(self, name, value):
        if value is None:                       # rclpy's value of an empty list given on the command line
            raise ConfigurationError(f"parameter {name} has no value (an empty list?): it must be {self.rule()}")

        def bad():
            return ConfigurationError(f"parameter {name} = {value!r} rejected: it must be {self.rule()}")

        d = self.default
        if isinstance(d, bool):
            if not isinstance(value, bool):
                raise bad()
        elif isinstance(d, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise bad()
            value = float(value)
            if math.isnan(value) and not self.allow_nan or math.isinf(value):
                raise bad()
        elif isinstance(d, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise bad()
        elif isinstance(d, str):
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                raise bad()
        else:
            value = list(value) if isinstance(value, (list, tuple)) else value
            item = int if d and isinstance(d[0], int) else str
            if not isinstance(value, list) or not all(isinstance(v, item) and not isinstance(v, bool)
                                                      for v in value):
                raise bad()
        if isinstance(value, (int, float)) and not isinstance(value, bool) and not math.isnan(value):
            if self.lo is not None and (value < self.lo or (self.lo_open and value == self.lo)):
                raise bad()
            if self.hi is not None and (value > self.hi or (self.hi_open and value == self.hi)):
                raise bad()
        return value



PLANT_PARAMETERS = {
    "physics_dt": Param(0.001, "physics step [s]", lo=1e-5, hi=0.01),
    "publish_rate": Param(500.0, "rate of joint_states and ground_truth/joint_states, /erls [Hz] (<= 1/physics_dt)",
                          lo=0.0, hi=1e5, lo_open=True),
    "elastic_rate": Param(0.0, "ground_truth/elastic_displacements rate [Hz], a divisor of publish_rate "
                               "(0: publish_rate)", lo=0.0, hi=1e5),
    "marker_rate": Param(30.0, "mechanism_markers and /tf rate [Hz] (0: off)", read_only=False,
                         lo=0.0, hi=1000.0),
    "diagnostics_rate": Param(1.0, "/diagnostics rate [Hz]", lo=0.0, hi=100.0, lo_open=True),
    "model": Param("nonlinear", "'nonlinear' or 'linear' (linearized about initial_q)",
                   choices=("nonlinear", "linear")),
    "mechanism_config": Param("", "mechanism YAML; empty: the paper's four-bar"),
    "elements": Param([0], "beam elements per link, in YAML order ([0]: the mesh of the YAML)"),
    "gravity": Param(False, "gravity along -Y"),
    "damping_ratio": Param(DEFAULT_DAMPING_RATIO, "structural damping: modal damping ratio of the first two elastic "
                                 "modes [-] (Rayleigh fit); 0: rayleigh_alpha/beta (the paper: undamped)",
                           lo=0.0, hi=1.0, hi_open=True),
    "rayleigh_alpha": Param(0.0, "Rayleigh damping alpha [1/s] (with damping_ratio 0)", lo=0.0, hi=1e6),
    "rayleigh_beta": Param(0.0, "Rayleigh damping beta [s] (with damping_ratio 0)", lo=0.0, hi=1.0),
    "initial_q": Param(0.0, "ERLS coordinate at start and after reset [rad]", lo=-1e3, hi=1e3),
    "torque_limit": Param(2.0, "torque saturation of every input [N m]", read_only=False,
                          lo=0.0, hi=1e6, lo_open=True),
    "command_timeout": Param(0.1, "watchdog: zero torque after this long without a command [s]",
                             read_only=False, lo=0.0, hi=1e6, lo_open=True),
    "fault_max_rate": Param(200.0, "fault: a joint rate beyond this [rad/s]", lo=0.0, hi=1e6, lo_open=True),
    "fault_max_deflection": Param(0.05, "fault: an elastic displacement beyond this [m]",
                                  lo=0.0, hi=10.0, lo_open=True),
    "start_paused": Param(False, "hold the mechanism at rest (time running) until ~/start is called"),
    "state_history": Param(3000, "history depth of the state publishers (reliable: a subscriber "
                                 "stalled this many publications loses nothing)", lo=1, hi=100000),
    "command_depth": Param(5, "history depth of the command subscription (best effort, keep last)",
                           lo=1, hi=1000),
    "publish_clock": Param(False, "publish /clock with simulated time (other nodes: use_sim_time)"),
    "real_time_factor": Param(1.0, "simulated seconds per wall second (!= 1 only with publish_clock)",
                              lo=0.0, hi=1000.0, lo_open=True),
    "overload_policy": Param("stretch", "when the machine cannot keep up: 'stretch' (at most max_burst "
                                        "steps per wake-up; simulated time drops what lags beyond max_lag) "
                                        "or 'catch_up' (every missed step, at once)",
                             choices=("stretch", "catch_up")),
    "max_burst": Param(3, "stretch: most steps integrated back to back after a late wake-up", lo=1, hi=1000),
    "max_lag": Param(0.05, "stretch: simulated time behind wall time beyond this [s] is dropped",
                     lo=0.0, hi=10.0, lo_open=True),
    "deflection_scale": Param(100.0, "scale of the elastic deflection in the markers [-]",
                              read_only=False, lo=0.0, hi=1e6),
    "frame_prefix": Param("<namespace>", "prefix of the TF, URDF and marker frames ('<namespace>': the "
                                         "node's namespace, e.g. 'r1/' under /r1)"),
    "sensors": Param("", "the rig's sensors: '' (ideal: the joints measured exactly), 'rig' (config/rig.yaml) "
                         "or a YAML file with a 'sensors:' section"),
    "drive": Param("", "the motor drives: '' (ideal torque sources), 'rig' (config/rig.yaml) or a YAML "
                       "file with a 'drive:' section"),
    "stiffness_scale": Param(1.0, "factor on every link's EJ and EA (model uncertainty; 1: the YAML's)",
                             lo=0.0, hi=100.0, lo_open=True),
    "sensor_seed": Param(0, "seed of the sensors' noise", lo=0, hi=10**9),
    "payload_joint": Param("", "joint carrying a payload point mass ('': none)"),
    "payload_mass": Param(0.0, "payload point mass [kg] at payload_joint", lo=0.0, hi=1e3),
    "scenario": Param("", "scenario YAML whose events the plant plays on simulated time: set-points "
                          "(crank_setpoint for one motor, setpoints for several), torque pulses, sensor "
                          "faults ('': none)"),
    "lockstep": Param(False, "deterministic lockstep: simulated time advances only when the controller "
                             "has answered each joint_states message (one command per message) or "
                             "lockstep_timeout passed; stamps are simulated time, /clock is published"),
    "lockstep_timeout": Param(1.0, "lockstep: wall time to wait for the controller's answer [s] (then "
                                   "the step goes on, counted)", lo=0.0, hi=60.0, lo_open=True),
    "start_wait": Param(3.0, "lockstep or a scenario: wall time [s] the first step waits at most for a "
                             "subscriber on every published topic and a publisher of the commands",
                        lo=0.0, hi=600.0),
    "lockstep_answers": Param("joint_states", "lockstep: the measurement the controller answers with one "
                                              "command each: 'joint_states' or 'sensors/encoders' (needs "
                                              "encoders configured: the rig's sensors)",
                              choices=("joint_states", "sensors/encoders")),
}


def check_plant_parameters(p):
    """Rules between the plant's parameters (each one's own rule is in :data:`PLANT_PARAMETERS`)."""
    dt = p["physics_dt"]
    every = 1.0 / (p["publish_rate"] * dt)
    if every < 1.0 - 1e-9 or abs(every - round(every)) > 1e-6:
        raise ConfigurationError(f"parameter publish_rate = {p['publish_rate']:g} Hz rejected: it must be "
                            f"1/physics_dt = {1 / dt:g} Hz divided by a whole number")
    ratio = p["publish_rate"] / (p["elastic_rate"] or p["publish_rate"])
    if not (ratio >= 1.0 - 1e-9 and abs(ratio - round(ratio)) < 1e-6):
        raise ConfigurationError(f"parameter elastic_rate = {p['elastic_rate']:g} Hz rejected: it must divide "
                            f"publish_rate = {p['publish_rate']:g} Hz")
    if p["max_lag"] < p["max_burst"] * dt:
        raise ConfigurationError(f"parameter max_lag = {p['max_lag']:g} s rejected: it must be at least "
                            f"max_burst steps ({p['max_burst'] * dt:g} s)")
    if p["command_timeout"] < dt:             # no command could keep the torque on (an outside trial)
        raise ConfigurationError(f"parameter command_timeout = {p['command_timeout']:g} s rejected: it must "
                                 f"be at least one physics step (physics_dt = {dt:g} s)")
    if p["real_time_factor"] != 1.0 and not p["publish_clock"]:
        raise ConfigurationError(f"parameter real_time_factor = {p['real_time_factor']:g} rejected: "
                            "it can differ from 1 only with publish_clock:=true")


def check_parameters(table, values, who):
    """``values`` (a mapping of some parameters) checked against ``table``, merged over the
    defaults; unknown names are rejected with the table's names."""
    unknown = sorted(k for k in values if k not in table)
    if unknown:
        raise ConfigurationError(f"unknown parameter(s) {', '.join(unknown)} for {who}; its parameters: "
                            f"{', '.join(table)}")
    out = {name: spec.default for name, spec in table.items()}
    try:
        out.update({name: table[name].check(name, v) for name, v in values.items()})
    except ConfigurationError as exc:
        raise ConfigurationError(f"{who}: {exc}") from None
    return out


def _rig_file(value, kind):
    """The YAML a ``sensors`` / ``drive`` parameter names (None: ideal)."""
    if value in ("", "ideal"):
        return None
    import os

    if value == "rig":
        from .core.mechanism import config_dir

        return os.path.join(config_dir(), "rig.yaml")
    if not os.path.isfile(value):
        raise ConfigurationError(f"{kind} {value!r}: no such file (give 'ideal', 'rig' for "
                                 "config/rig.yaml, or a rig file's path)")
    return value


def plant_from_parameters(p, **kw):
    """The :class:`~flexmech_ros.core.plant.Plant` of checked ``plant_node`` parameters ``p``
    (all of them: :func:`check_parameters`); ``kw`` go to the plant (e.g. ``progress``)."""
    from .core.plant import Plant

    check_plant_parameters(p)
    payload = ({"joint": p["payload_joint"], "mass": p["payload_mass"]}
               if p["payload_joint"] or p["payload_mass"] else None)
    if payload and not (p["payload_joint"] and p["payload_mass"] > 0):
        raise ConfigurationError("parameters payload_joint and payload_mass go together: a joint and a mass > 0 kg")
    return Plant(model_kind=p["model"], config=p["mechanism_config"] or None,
                 elements=None if list(p["elements"]) == [0] else list(p["elements"]),
                 gravity=p["gravity"], damping_ratio=p["damping_ratio"],
                 alpha=p["rayleigh_alpha"], beta=p["rayleigh_beta"], dt=p["physics_dt"],
                 initial_q=p["initial_q"], torque_limit=p["torque_limit"],
                 command_timeout=p["command_timeout"], fault_max_rate=p["fault_max_rate"],
                 fault_max_deflection=p["fault_max_deflection"], sensors=_rig_file(p["sensors"], "sensors"),
                 drive=_rig_file(p["drive"], "drive"), payload=payload, seed=p["sensor_seed"],
                 stiffness_scale=p["stiffness_scale"], **kw)
