r"""Scenario files: one YAML mapping ``scenario:`` names a whole controller test.

A scenario gives the run's duration, the plant's parameters, the sensor and drive models,
the set-point profile of every motor joint, an optional payload, disturbances and the
criteria that judge the run (see ``config/scenarios/`` for examples). Loading is strict:
an unknown key anywhere, a wrong type, a non-finite number or an inconsistent time line
raises :class:`ConfigurationError` naming the key's path.

Set-point segments (``scenario.setpoints.<joint>.segments``), in time order, not
overlapping; *before* is the set-point held when the segment starts:

- ``step``: ``time`` [s], ``value`` [rad]: the set-point jumps to ``value`` at ``time``.
- ``ramp``: ``start``, ``end`` [s], ``value`` [rad]: linear from *before* to ``value``.
- ``sine_sweep``: ``start``, ``end`` [s], ``amplitude`` [rad], ``f0``, ``f1`` [Hz],
  ``offset`` [rad] (default: *before*): a linear chirp on top of ``offset``,

  .. math::
      r(t) = offset + A \sin\left(2\pi\left(f_0 s + \frac{(f_1 - f_0) s^2}
      {2 (end - start)}\right)\right),\qquad s = t - start,

  and ``offset`` from ``end`` on (a jump there unless the chirp ends at a zero).

Disturbances: ``torque_pulse`` (``time``, ``duration`` [s], ``torque`` [N m], ``input``) and
``sensor_fault`` (``time``, ``sensor``, ``mode`` of :data:`FAULT_MODES`, ``value``).
Criteria: metric name (:data:`~.metrics.METRICS`) -> ``{max, min}`` or a list of such; step
metrics may name ``joint`` and ``step``, joint metrics ``joint``, vibration metrics
``quantity`` (a displacement at ``point: {link, position}``, a strain or acceleration at
``sensor``) and ``from`` [s].
"""

import math
import os
import re
from dataclasses import dataclass

import numpy as np

from ..core.errors import ConfigurationError
from ..core.mechanism import check_keys, config_dir, every_unknown_key, read_yaml
from .metrics import METRICS, Criterion

__all__ = ["SCHEMA", "Scenario", "Setpoints", "load_scenario", "resolve_path"]

#: Allowed keys of every mapping of a scenario (strict: anything else is an error).
SCHEMA = {
    "scenario": ("name", "description", "duration", "plant", "sensors", "drive", "setpoints",
                 "payload", "disturbances", "criteria"),
    "setpoints.*": ("initial", "segments"),
    "step": ("type", "time", "value"),
    "ramp": ("type", "start", "end", "value"),
    "sine_sweep": ("type", "start", "end", "amplitude", "f0", "f1", "offset"),
    "payload": ("joint", "mass"),
    "torque_pulse": ("type", "time", "duration", "torque", "input"),
    "sensor_fault": ("type", "time", "sensor", "mode", "value"),
    "criteria.step": ("joint", "step", "max", "min"),
    "criteria.joint": ("joint", "max", "min"),
    "criteria.vibration": ("quantity", "point", "sensor", "from", "max", "min"),
    "point": ("link", "position"),
}
SEGMENT_TYPES = ("step", "ramp", "sine_sweep")
DISTURBANCE_TYPES = ("torque_pulse", "sensor_fault")
#: Sensor fault modes: dead (reads 0), stuck (holds its last value), offset (adds ``value``),
#: noisy (multiplies the sensor's noise by ``value``).
FAULT_MODES = ("dead", "stuck", "offset", "noisy")
QUANTITIES = ("displacement", "strain", "acceleration")
_NAME = re.compile(r"[A-Za-z0-9_-]+")
#: Numbers YAML 1.1 reads as strings: an exponent without a dot or a sign (1e-3, 1.0e3).
_EXPONENT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _required(where, spec, key):
    if key not in spec:
        raise ConfigurationError(f"{where}: missing key {key!r}")
    return spec[key]


def _float(where, value, unit=""):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        hint = ""
        if isinstance(value, str) and _EXPONENT.fullmatch(value.strip()):
            hint = " (YAML reads it as a string: write a dot and a signed exponent, 1.0e-3)"
        raise ConfigurationError(f"{where} must be a number{unit}, got {value!r}{hint}")
    if not math.isfinite(value):
        raise ConfigurationError(f"{where} must be finite{unit}, got {value!r}")
    return float(value)


def _at_least(where, value, low, unit="", strict=False):
    v = _float(where, value, unit)
    if v < low or (strict and v == low):
        raise ConfigurationError(f"{where} must be {'>' if strict else '>='} {low:g}{unit}, "
                                 f"got {v!r}")
    return v


def _string(where, value, pattern=None):
    if not isinstance(value, str) or not value or (pattern and not pattern.fullmatch(value)):
        want = f"a string matching {pattern.pattern}" if pattern else "a non-empty string"
        raise ConfigurationError(f"{where} must be {want}, got {value!r}")
    return value


def _list(where, value):
    if not isinstance(value, list):
        raise ConfigurationError(f"{where} must be a list, got {type(value).__name__} {value!r}")
    return value


def _typed(where, spec, types):
    """The ``type`` of a list entry, after checking the entry's keys against its type."""
    if not isinstance(spec, dict):
        raise ConfigurationError(f"{where} must be a mapping, got {type(spec).__name__} {spec!r}")
    kind = _required(where, spec, "type")
    if kind not in types:
        raise ConfigurationError(f"{where}.type: unknown type {kind!r} "
                                 f"(allowed: {', '.join(types)})")
    check_keys(where, spec, SCHEMA[kind])
    return kind


def _span(segment):
    """Start and end [s] of a set-point segment (equal for a step)."""
    if segment["type"] == "step":
        return segment["time"], segment["time"]
    return segment["start"], segment["end"]


def _parse_segment(where, spec, before, duration):
    kind = _typed(where, spec, SEGMENT_TYPES)
    seg = {"type": kind}
    times = ("time",) if kind == "step" else ("start", "end")
    for key in times:
        seg[key] = _at_least(f"{where}.{key}", _required(where, spec, key), 0.0, " [s]")
        if seg[key] > duration or (key != "end" and seg[key] == duration):
            raise ConfigurationError(f"{where}.{key} must be {'<=' if key == 'end' else '<'} the "
                                     f"scenario's duration {duration:g} s, got {seg[key]:g} s")
    if kind != "step" and not seg["end"] > seg["start"]:
        raise ConfigurationError(f"{where}: end ({seg['end']:g} s) must be after start "
                                 f"({seg['start']:g} s)")
    if kind == "sine_sweep":
        seg["amplitude"] = _at_least(f"{where}.amplitude", _required(where, spec, "amplitude"),
                                     0.0, " [rad]", strict=True)
        for key in ("f0", "f1"):
            seg[key] = _at_least(f"{where}.{key}", _required(where, spec, key), 0.0, " [Hz]")
        seg["offset"] = _float(f"{where}.offset", spec.get("offset", before), " [rad]")
    else:
        seg["value"] = _float(f"{where}.value", _required(where, spec, "value"), " [rad]")
    return seg


def _parse_setpoints(spec, duration):
    if not isinstance(spec, dict) or not spec:
        raise ConfigurationError("scenario.setpoints must be a non-empty mapping joint name -> "
                                 f"profile, got {spec!r}")
    profiles = {}
    for joint, profile in spec.items():
        where = f"scenario.setpoints.{joint}"
        _string(f"scenario.setpoints: joint name {joint!r}", joint)
        check_keys(where, profile, SCHEMA["setpoints.*"])
        initial = _float(f"{where}.initial", profile.get("initial", 0.0), " [rad]")
        held, segments = initial, []
        for i, seg_spec in enumerate(_list(f"{where}.segments", profile.get("segments", []))):
            seg = _parse_segment(f"{where}.segments[{i}]", seg_spec, held, duration)
            start, end = _span(seg)
            if segments:
                prev_start, prev_end = _span(segments[-1])
                if start < prev_end:
                    raise ConfigurationError(
                        f"{where}.segments[{i}] ({seg['type']}) starts at {start:g} s, before "
                        f"segments[{i - 1}] ({segments[-1]['type']}) ends at {prev_end:g} s: "
                        "segments must be in time order and must not overlap")
                # Two steps at one instant would leave the first a window of zero length.
                if start == end == prev_start == prev_end:
                    raise ConfigurationError(f"{where}.segments[{i}]: a second step at "
                                             f"{start:g} s, the time of segments[{i - 1}]")
            segments.append(seg)
            held = seg["offset"] if seg["type"] == "sine_sweep" else seg["value"]
        profiles[joint] = {"initial": initial, "segments": segments}
    return profiles


#: Plant parameters the bench sets itself (``flexmech test-controller`` and its options): a
#: scenario's ``plant:`` may not.
BENCH_PARAMETERS = {"publish_clock": "always true: the run is on simulated time",
                    "scenario": "the scenario itself",
                    "lockstep": "its --lockstep option", "lockstep_answers": "its --lockstep option",
                    "start_wait": "its --start-timeout option"}


def _parse_plant(spec):
    from ..parameters import PLANT_PARAMETERS

    if not isinstance(spec, dict):
        raise ConfigurationError(f"scenario.plant must be a mapping parameter name -> value, "
                                 f"got {type(spec).__name__} {spec!r}")
    check_keys("scenario.plant", {k: v for k, v in spec.items() if k not in BENCH_PARAMETERS},
               [k for k in PLANT_PARAMETERS if k not in BENCH_PARAMETERS])
    for name, value in spec.items():
        _string(f"scenario.plant: parameter name {name!r}", name)
        if name in BENCH_PARAMETERS:
            raise ConfigurationError(f"scenario.plant.{name}: the bench sets it "
                                     f"({BENCH_PARAMETERS[name]}); remove it from the scenario")
        for v in value if isinstance(value, list) else [value]:
            if not isinstance(v, (bool, int, float, str)):
                raise ConfigurationError(f"scenario.plant.{name} must be a scalar or a list of "
                                         f"scalars, got {value!r}")
            if isinstance(v, float) and not math.isfinite(v):
                raise ConfigurationError(f"scenario.plant.{name} must be finite, got {value!r}")
    return dict(spec)


def _parse_disturbance(where, spec, duration):
    kind = _typed(where, spec, DISTURBANCE_TYPES)
    time = _at_least(f"{where}.time", _required(where, spec, "time"), 0.0, " [s]")
    if not time < duration:
        raise ConfigurationError(f"{where}.time is {time:g} s, not before the scenario's "
                                 f"duration {duration:g} s")
    if kind == "torque_pulse":
        inp = spec.get("input")
        return {"type": kind, "time": time,
                "duration": _at_least(f"{where}.duration", _required(where, spec, "duration"),
                                      0.0, " [s]", strict=True),
                "torque": _float(f"{where}.torque", _required(where, spec, "torque"), " [N m]"),
                "input": None if inp is None else _string(f"{where}.input", inp)}
    mode = _required(where, spec, "mode")
    if mode not in FAULT_MODES:
        raise ConfigurationError(f"{where}.mode: unknown mode {mode!r} "
                                 f"(allowed: {', '.join(FAULT_MODES)})")
    fault = {"type": kind, "time": time, "sensor": _string(f"{where}.sensor",
                                                           _required(where, spec, "sensor")),
             "mode": mode}
    if mode in ("dead", "stuck"):
        if "value" in spec:
            raise ConfigurationError(f"{where}: mode {mode!r} takes no 'value'")
    elif mode == "offset":
        fault["value"] = _float(f"{where}.value", _required(where, spec, "value"))
    else:
        fault["value"] = _at_least(f"{where}.value", _required(where, spec, "value"), 0.0)
    return fault


def _criterion_joint(where, spec, profiles):
    joints = list(profiles)
    if "joint" not in spec:
        if len(joints) != 1:
            raise ConfigurationError(f"{where}: name the joint (the scenario drives "
                                     f"{', '.join(joints)})")
        return joints[0]
    joint = spec["joint"]
    if not isinstance(joint, str) or joint not in profiles:
        raise ConfigurationError(f"{where}.joint: {joint!r} has no set-point "
                                 f"(scenario.setpoints: {', '.join(joints)})")
    return joint


def _parse_criterion(where, metric, spec, profiles, duration):
    kind = METRICS[metric].kind
    check_keys(where, spec, SCHEMA[f"criteria.{kind}"])
    bounds = {k: _float(f"{where}.{k}", spec[k]) for k in ("min", "max") if k in spec}
    if not bounds:
        raise ConfigurationError(f"{where}: needs a bound, 'max' and/or 'min'")
    if bounds.get("min", -math.inf) > bounds.get("max", math.inf):
        raise ConfigurationError(f"{where}: min ({bounds['min']:g}) is above max "
                                 f"({bounds['max']:g})")
    if kind != "vibration":
        joint = _criterion_joint(where, spec, profiles)
        if kind == "joint":
            return Criterion(metric, joint=joint, **bounds)
        step = spec.get("step", 0)
        n_steps = sum(seg["type"] == "step" for seg in profiles[joint]["segments"])
        if isinstance(step, bool) or not isinstance(step, int) or step < 0:
            raise ConfigurationError(f"{where}.step must be an integer >= 0, got {step!r}")
        if step >= n_steps:
            raise ConfigurationError(f"{where}: judges step {step} of {joint}, which has "
                                     f"{n_steps} step segment(s)")
        return Criterion(metric, joint=joint, step=step, **bounds)
    quantity = spec.get("quantity", "displacement")
    if quantity not in QUANTITIES:
        raise ConfigurationError(f"{where}.quantity: unknown quantity {quantity!r} "
                                 f"(allowed: {', '.join(QUANTITIES)})")
    t_from = spec.get("from")
    if t_from is not None:
        t_from = _at_least(f"{where}.from", t_from, 0.0, " [s]")
    if t_from is not None and not t_from < duration:
        raise ConfigurationError(f"{where}.from is {t_from:g} s, not before the scenario's "
                                 f"duration {duration:g} s")
    if quantity == "displacement":
        if "sensor" in spec:
            raise ConfigurationError(f"{where}: a displacement (the default quantity) is judged at "
                                     "a 'point', not at a 'sensor'; a sensor's readings are judged "
                                     "with quantity: strain or acceleration")
        at = f"{where}.point"
        point = _required(where, spec, "point")
        check_keys(at, point, SCHEMA["point"])
        link = _string(f"{at}.link", _required(at, point, "link"))
        position = _at_least(f"{at}.position", _required(at, point, "position"), 0.0, " [m]")
        return Criterion(metric, quantity=quantity, link=link, position=position, t_from=t_from,
                         **bounds)
    if "point" in spec:
        raise ConfigurationError(f"{where}: a {quantity} is measured by a 'sensor', "
                                 "not at a 'point'")
    sensor = _string(f"{where}.sensor", _required(where, spec, "sensor"))
    return Criterion(metric, quantity=quantity, sensor=sensor, t_from=t_from, **bounds)


def _parse_criteria(spec, profiles, duration):
    if not isinstance(spec, dict) or not spec:
        raise ConfigurationError(f"scenario.criteria must be a non-empty mapping metric name -> "
                                 f"bounds, got {spec!r}")
    criteria = {}
    for metric, entries in spec.items():
        if metric not in METRICS:
            raise ConfigurationError(f"scenario.criteria: unknown metric {metric!r} "
                                     f"(allowed: {', '.join(METRICS)})")
        entries = entries if isinstance(entries, list) else [entries]
        for i, entry in enumerate(entries):
            where = f"scenario.criteria.{metric}" + (f"[{i}]" if len(entries) > 1 else "")
            c = _parse_criterion(where, metric, entry, profiles, duration)
            if c.key in criteria:
                raise ConfigurationError(f"{where}: a second criterion on {c.key}")
            criteria[c.key] = c
    return tuple(criteria.values())


@dataclass(frozen=True)
class Scenario:
    """A parsed, validated scenario: plain values, with the defaults filled in.

    Attributes
    ----------
    name, description : str
    duration : float
        Simulated time of the run [s].
    plant : dict
        ``plant_node`` parameters by name, unchanged (the plant validates them).
    sensors, drive : str
        ``''``/``'ideal'``, ``'rig'`` or a YAML path, see :func:`resolve_path`.
    setpoints : dict
        Motor joint name -> ``{"initial": float, "segments": [dict, ...]}``, in YAML order;
        a sweep's ``offset`` is filled in.
    payload : dict or None
        ``{"joint": str, "mass": float}`` [kg], added at t = 0.
    disturbances : tuple of dict
        Torque pulses (``input`` None: the mechanism's only input) and sensor faults.
    criteria : tuple of Criterion
        Distinct by :attr:`Criterion.key`; a vibration criterion's ``t_from`` is its ``from``,
        else None: judged after the last event (:func:`~flexmech_ros.bench.judge.vibration_start`).
    path : str or None
        The file the scenario was read from.
    events_end : float
        The latest end of a set-point ramp or sweep or of a torque pulse [s] (0 when none).
    """

    name: str
    description: str
    duration: float
    plant: dict
    sensors: str
    drive: str
    setpoints: dict
    payload: dict | None
    disturbances: tuple
    criteria: tuple
    path: str | None = None
    events_end: float = 0.0

    @property
    def joint_names(self):
        """Motor joints with a set-point, in YAML order."""
        return list(self.setpoints)

    def disturbance_torque(self, t, *, inputs):
        """Sum of the torque pulses active at ``t`` [N m], per mechanism input.

        A pulse acts on ``time <= t < time + duration``.

        Parameters
        ----------
        t : float or array_like, shape (n,)
            Time(s) [s].
        inputs : sequence of str
            The mechanism's input names; the result's columns follow this order.

        Returns
        -------
        ndarray, shape (len(inputs),) for a scalar t, else (n, len(inputs))
        """
        inputs = list(inputs)
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape + (len(inputs),))
        for i, d in enumerate(self.disturbances):
            if d["type"] != "torque_pulse":
                continue
            if d["input"] is None and len(inputs) != 1:
                raise ConfigurationError(f"scenario.disturbances[{i}] names no input, and the "
                                         f"mechanism has {len(inputs)}: {', '.join(inputs)}")
            if d["input"] is not None and d["input"] not in inputs:
                raise ConfigurationError(f"scenario.disturbances[{i}].input: {d['input']!r} is "
                                         f"not an input of the mechanism ({', '.join(inputs)})")
            col = 0 if d["input"] is None else inputs.index(d["input"])
            active = (t >= d["time"]) & (t < d["time"] + d["duration"])
            out[..., col] += np.where(active, d["torque"], 0.0)
        return out


class Setpoints:
    """The set-point profiles of a scenario as functions of time.

    Parameters
    ----------
    scenario : Scenario
    joints : list of str, optional
        The order of :attr:`joint_names` (the scenario's joints, reordered); default: the
        scenario's order.
    """

    def __init__(self, scenario, joints=None):
        self.joint_names = scenario.joint_names if joints is None else list(joints)
        self._profiles = scenario.setpoints
        self._duration = scenario.duration

    def _profile(self, joint):
        if joint not in self._profiles:
            raise ConfigurationError(f"no set-point for joint {joint!r} "
                                     f"(scenario.setpoints: {', '.join(self.joint_names)})")
        return self._profiles[joint]

    def _segments(self, joint):
        """``(segment, held value before, held value after)`` of each segment of ``joint``."""
        profile = self._profile(joint)
        held = profile["initial"]
        for seg in profile["segments"]:
            after = seg["offset"] if seg["type"] == "sine_sweep" else seg["value"]
            yield seg, held, after
            held = after

    def value(self, t):
        """Set-points [rad] at ``t`` [s]: shape (n_joints,) for a scalar, (n, n_joints) for
        an array of n times; joints in :attr:`joint_names` order."""
        t = np.asarray(t, dtype=float)
        if t.ndim > 1:
            raise ValueError(f"t must be a scalar or a 1-D array of times [s], "
                             f"got shape {t.shape}")
        return np.stack([self._joint_value(joint, t) for joint in self.joint_names], axis=-1)

    def _joint_value(self, joint, t):
        v = np.full(t.shape, self._profile(joint)["initial"])
        for seg, before, after in self._segments(joint):
            start, end = _span(seg)
            s = t - start
            inside = (t >= start) & (t < end)
            if seg["type"] == "ramp":
                v = np.where(inside, before + (after - before) * s / (end - start), v)
            elif seg["type"] == "sine_sweep":
                phase = 2.0 * np.pi * (seg["f0"] * s + (seg["f1"] - seg["f0"]) * s**2
                                       / (2.0 * (end - start)))
                v = np.where(inside, seg["offset"] + seg["amplitude"] * np.sin(phase), v)
            v = np.where(t >= end, after, v)
        return v

    def steps(self, joint):
        """Step segments of ``joint``: list of ``(time [s], value before, value after)``."""
        return [(seg["time"], before, after) for seg, before, after in self._segments(joint)
                if seg["type"] == "step"]

    def step_window(self, joint, index):
        """``(t_step, t_end)`` [s] of step ``index`` of ``joint``: from the step to the start
        of the joint's next segment, or to the scenario's duration."""
        segments = self._profile(joint)["segments"]
        positions = [i for i, seg in enumerate(segments) if seg["type"] == "step"]
        if not 0 <= index < len(positions):
            raise ConfigurationError(f"{joint} has {len(positions)} step segment(s), "
                                     f"no step {index}")
        i = positions[index]
        t_end = _span(segments[i + 1])[0] if i + 1 < len(segments) else self._duration
        return segments[i]["time"], t_end


def load_scenario(source):
    """Read and validate a scenario.

    Parameters
    ----------
    source : str, os.PathLike or dict
        A YAML file, or its content: a mapping with the single key ``scenario``.

    Returns
    -------
    Scenario

    Raises
    ------
    ConfigurationError
        The file cannot be read or is not valid YAML, or the scenario is invalid; the message
        names the file and the key's path.
    """
    if not isinstance(source, (str, os.PathLike)):
        with every_unknown_key():
            return _parse(source, None)
    path = os.fspath(source)
    data = read_yaml(path, "scenario")
    try:
        with every_unknown_key():
            return _parse(data, path)
    except ConfigurationError as exc:
        raise ConfigurationError(f"{path}: {exc}") from None


def _parse(data, path):
    if not isinstance(data, dict) or not isinstance(data.get("scenario"), dict):
        raise ConfigurationError("expected a top-level 'scenario:' mapping")
    extra = [k for k in data if k != "scenario"]
    if extra:
        raise ConfigurationError(f"unknown top-level key {extra[0]!r} (allowed: scenario)")
    spec = data["scenario"]
    check_keys("scenario", spec, SCHEMA["scenario"])
    name = _string("scenario.name", _required("scenario", spec, "name"), _NAME)
    description = spec.get("description", "")
    if not isinstance(description, str):
        raise ConfigurationError(f"scenario.description must be a string, got {description!r}")
    duration = _at_least("scenario.duration", _required("scenario", spec, "duration"), 0.0,
                         " [s]", strict=True)
    profiles = _parse_setpoints(_required("scenario", spec, "setpoints"), duration)
    models = {}
    for key in ("sensors", "drive"):
        models[key] = spec.get(key, "ideal")
        if not isinstance(models[key], str):
            raise ConfigurationError(f"scenario.{key} must be a string ('ideal', 'rig' or a "
                                     f"YAML path), got {models[key]!r}")
    payload = spec.get("payload")
    if payload is not None:
        check_keys("scenario.payload", payload, SCHEMA["payload"])
        payload = {"joint": _string("scenario.payload.joint",
                                    _required("scenario.payload", payload, "joint")),
                   "mass": _at_least("scenario.payload.mass",
                                     _required("scenario.payload", payload, "mass"), 0.0,
                                     " [kg]", strict=True)}
    disturbances = tuple(_parse_disturbance(f"scenario.disturbances[{i}]", d, duration)
                         for i, d in enumerate(_list("scenario.disturbances",
                                                     spec.get("disturbances", []))))
    # Residual vibration is judged, unless told, after the last event: the end of the last ramp,
    # sweep or torque pulse, and the instant the joints first reach 98 % of their last step
    # (measured in the run: bench.judge.vibration_start), whichever is later.
    ends = [_span(seg)[1] for p in profiles.values() for seg in p["segments"] if seg["type"] != "step"]
    ends += [d["time"] + d["duration"] for d in disturbances if d["type"] == "torque_pulse"]
    criteria = _parse_criteria(_required("scenario", spec, "criteria"), profiles, duration)
    return Scenario(name=name, description=description, duration=duration,
                    plant=_parse_plant(spec.get("plant", {})), setpoints=profiles,
                    payload=payload, disturbances=disturbances, criteria=criteria, path=path,
                    events_end=max(ends, default=0.0), **models)


def resolve_path(spec, kind, *, base=None):
    """The YAML file a scenario's ``sensors`` or ``drive`` names, or None for the ideal model.

    Parameters
    ----------
    spec : str
        ``''`` or ``'ideal'`` (None), ``'rig'`` (the package's ``config/rig.yaml``) or a path.
    kind : {'sensors', 'drive'}
        Which model (for the messages).
    base : str, optional
        Folder a relative path is taken from (e.g. the scenario file's); else the current one.

    Raises
    ------
    ConfigurationError
        ``kind`` is unknown or the file does not exist.
    """
    if kind not in ("sensors", "drive"):
        raise ConfigurationError(f"kind must be 'sensors' or 'drive', got {kind!r}")
    if spec in ("", "ideal"):
        return None
    if spec == "rig":
        path = os.path.join(config_dir(), "rig.yaml")
    else:
        path = os.path.join(base or "", spec)
    if not os.path.isfile(path):
        raise ConfigurationError(f"scenario.{kind}: {spec!r} names {path}, which is not a file")
    return path
