"""Judging a run of a scenario: the measured value of every criterion, from the run's signals.

A run is judged on what the plant really did (its ground truth), not on what the sensors
under test read: the joints' exact angles, the motor torques the drives report, the exact
elastic displacements. Only strain and acceleration criteria, which name a sensor, use that
sensor's readings. The same :class:`RunData` comes from a recorded bag
(:func:`run_from_bag`, what ``flexmech test-controller`` judges) or from an offline run
(:mod:`flexmech_ros.bench.offline`), so both are judged by one function, :func:`judge`.

Definitions beyond :mod:`~flexmech_ros.bench.metrics`:

- a step criterion judges the joint's response from the set-point before the step
  (``y_start``) to the one after (``y_target``) over the step window;
- the **displacement at a point** ``(link, position)`` is the transverse elastic displacement
  ``w`` of the link there: the nodal elastic displacements (world frame) of the element that
  holds the point, rotated into the element's ERLS frame (the rigid link's direction at the
  run's ``q``), interpolated with the beam's Hermite shape functions (a point on an interior
  node belongs to the element on the link's start side);
- an **acceleration** criterion judges its accelerometer's ``a_y`` (across the link), a
  **strain** criterion its gauge's reading;
- residual vibration is judged from the criterion's ``from``, else after the scenario's last
  event (:func:`vibration_start`): the later of the end of its last ramp, sweep or torque pulse
  and the instant the joints first reach 98 % of their last step (the latest over the joints;
  NaN, which fails, when one never does).
"""

from dataclasses import dataclass, field

import numpy as np

from ..core.beam import shape_functions
from ..core.errors import ConfigurationError
from ..core.kinematics import ErlsKinematics
from . import metrics
from .scenario import Setpoints

#: Fraction of a step the joint must reach before residual vibration is judged.
REACH = 0.98


@dataclass
class RunData:
    """The signals of one run that the criteria judge (times are simulated time from the
    plant's start: the scenario's time).

    Attributes
    ----------
    t : (m,) sample times of the joints [s]
    joints, effort : dict joint name -> (m,) exact joint angle [rad], motor torque [N m]
    t_el : (k,) sample times of the elastic state [s]
    q : (k, n_q) ERLS coordinates
    u : (k, n_full) exact elastic nodal displacements, world frame, node by node
    sensors : dict sensor name -> ``(t (j,), values (j,) or (j, 2))``: gauges' readings,
        accelerometers' ``(a_x, a_y)``
    torque_limit : float
        The plant's torque saturation [N m] (time in saturation).
    faults : list of str
        The faults the plant latched during the run (each fails the run).
    units : dict gauge name -> its reading's unit as the report shows it, ``'-'`` (strain) or
        ``'V'`` (a bridge's output) (:func:`gauge_units`)
    """

    t: np.ndarray
    joints: dict
    effort: dict
    t_el: np.ndarray
    q: np.ndarray
    u: np.ndarray
    torque_limit: float
    sensors: dict = field(default_factory=dict)
    faults: list = field(default_factory=list)
    units: dict = field(default_factory=dict)


def gauge_units(sensors):
    """``{gauge name: '-' (strain) or 'V'}`` of a :class:`~flexmech_ros.core.sensors.SensorSuite`
    (None: no sensors)."""
    return {} if sensors is None else {g.name: "-" if g.unit == "strain" else g.unit
                                       for g in sensors.gauges}


def link_of_point(mech, link, position):
    """The link of the point ``position`` [m] from ``link``'s start joint; raises
    :class:`ConfigurationError` when there is no such link or the point is off it."""
    links = {lk.name: lk for lk in mech.links}
    if link not in links:
        raise ConfigurationError(f"point on link {link!r}: no such link (links: {', '.join(links)})")
    lk = links[link]
    if not 0.0 <= position <= lk.length * (1 + 1e-12):
        raise ConfigurationError(f"point {link}@{position:g}: outside the link, [0, {lk.length:g}] m")
    return lk


def transverse_displacement(mech, link, position, q, u):
    """Transverse elastic displacement [m] at ``position`` [m] from ``link``'s start joint.

    ``q`` (k, n_q) ERLS coordinates, ``u`` (k, n_full) elastic nodal displacements (world
    frame); returns (k,). See the module docstring for the definition.
    """
    lk = link_of_point(mech, link, position)
    n_el = lk.n_elements
    s = position / lk.length * n_el
    e = min(max(int(np.ceil(s - 1e-9)) - 1, 0), n_el - 1)
    element = int(np.flatnonzero(mech.element_link == lk.index)[e])
    a, b = mech.elements[element]
    N = shape_functions(min(max(s - e, 0.0), 1.0), lk.length / n_el)[1]       # (6,) transverse row
    kin = ErlsKinematics(mech)
    phi = np.array([kin.solve(qi, check=False).r[3 * a + 2] for qi in np.atleast_2d(q)])
    c, sn = np.cos(phi), np.sin(phi)
    w = np.zeros(len(phi))
    for k, node in enumerate((a, b)):
        sx, sy, th = (u[:, 3 * node + i] for i in range(3))
        w += N[3 * k + 1] * (-sn * sx + c * sy) + N[3 * k + 2] * th
    return w


def vibration_start(scenario, run, sp=None):
    """The instant residual vibration is judged from when a criterion does not say (its
    ``from``) [s]: the later of the end of the scenario's last ramp, sweep or torque pulse
    (``Scenario.events_end``) and the instant the joints first reach :data:`REACH` of their
    last step (the latest over the joints; NaN when one never does). A pulse during a step's
    rise so leaves the rise out of the residual vibration (an outside trial's pulse at 0.5 s,
    before its step reached 98 % at 0.78 s, had the rise judged as vibration)."""
    reached = _settled_from(scenario, run, Setpoints(scenario) if sp is None else sp)
    return reached if np.isnan(reached) else max(scenario.events_end, reached)


def _settled_from(scenario, run, sp):
    """The instant the joints first reach :data:`REACH` of their last step (the latest; 0
    without a step)."""
    times = []
    for j in sp.joint_names:
        steps = sp.steps(j)
        if steps:
            t_step, before, after = steps[-1]
            times.append(metrics.reach_time(run.t, run.joints[j], t_step=t_step, y_start=before,
                                            y_target=after, reach=REACH))
    return max(times) if times else 0.0


def measure(scenario, run, mech):
    """The measured value of each criterion of ``scenario`` in ``run``, by :attr:`Criterion.key`."""
    sp = Setpoints(scenario)
    values = {}
    settled = None
    for c in scenario.criteria:
        kind = metrics.METRICS[c.metric].kind
        if kind == "step":
            t_step, t_end = sp.step_window(c.joint, c.step)
            _, before, after = sp.steps(c.joint)[c.step]
            m = metrics.step_response(run.t, run.joints[c.joint], t_step=t_step, y_start=before,
                                      y_target=after, t_end=t_end)
            values[c.key] = m[c.metric]
        elif kind == "joint":
            if c.metric.startswith("tracking_"):
                ref = sp.value(run.t)[:, sp.joint_names.index(c.joint)]
                m = metrics.tracking(run.t, run.joints[c.joint], ref)
                values[c.key] = m[c.metric[len("tracking_"):]]
            else:
                m = metrics.torque_usage(run.t, run.effort[c.joint], limit=run.torque_limit)
                values[c.key] = m[c.metric]
        else:
            t_from = c.t_from
            if t_from is None:
                settled = vibration_start(scenario, run, sp) if settled is None else settled
                t_from = settled
            if np.isnan(t_from):
                values[c.key] = float("nan")
                continue
            if c.quantity == "displacement":
                t, y = run.t_el, transverse_displacement(mech, c.link, c.position, run.q, run.u)
            else:
                if c.sensor not in run.sensors:
                    raise ConfigurationError(
                        f"criterion {c.key}: the run has no readings of sensor {c.sensor!r} "
                        f"(sensors: {', '.join(run.sensors) or 'none'})")
                t, y = run.sensors[c.sensor]
                y = np.asarray(y)
                if c.quantity == "acceleration":
                    y = y[:, 1]
            if not np.any(t >= t_from - metrics.WINDOW_TOL):
                values[c.key] = float("nan")
                continue
            m = metrics.residual_vibration(t, y, t_from=t_from)
            values[c.key] = m["rms" if c.metric.endswith("_rms") else "peak"]
    return values


def faulted_sensor_warnings(scenario):
    """A warning per criterion that judges a sensor the scenario faults (a dead gauge reads 0
    and passes any bound on its vibration): the criterion judges the fault too."""
    out = []
    for c in scenario.criteria:
        faults = [d for d in scenario.disturbances
                  if d["type"] == "sensor_fault" and d["sensor"] == c.sensor and d["time"] < scenario.duration]
        if faults:
            what = ", ".join(f"{d['mode']} from t = {d['time']:g} s" for d in faults)
            out.append(f"criterion {c.key} judges the readings of {c.sensor}, which the scenario "
                       f"faults ({what}): what it measured from then on is the fault's")
    return out


def judge(scenario, run, mech, measured=True):
    """``(values, results)``: :func:`measure`, then :func:`~flexmech_ros.bench.metrics.evaluate`,
    and last the criterion every run has, ``plant_faults == 0``: a fault the plant latched
    (overspeed, overdeflection, divergence: the machine would have tripped) fails the run.
    Not ``measured`` (a run stopped before its end): every criterion's value NaN, failed."""
    values = measure(scenario, run, mech) if measured else \
        {c.key: float("nan") for c in scenario.criteria}
    values["plant_faults"] = len(run.faults)
    results, start = metrics.evaluate(scenario.criteria, values), None
    for i, c in enumerate(scenario.criteria):      # the vibration criteria's judged windows
        if measured and metrics.METRICS[c.metric].kind == "vibration":
            if c.t_from is None and start is None:
                start = vibration_start(scenario, run)
            results[i] = results[i]._replace(t_from=start if c.t_from is None else c.t_from,
                                             unit=run.units.get(c.sensor) if c.quantity == "strain" else None)
    results.append(metrics.Result("plant_faults", float(len(run.faults)),
                                  "== 0" + (f" ({run.faults[0]})" if run.faults else ""), not run.faults))
    return values, results


def run_from_bag(path, *, torque_limit, ns="/"):
    """The :class:`RunData` of a bag recorded by ``flexmech test-controller`` (plant stamps in
    simulated time: ``publish_clock``).

    Joints and efforts from ``ground_truth/joint_states`` and ``joint_states`` (the motor
    torque, matched by stamp), ``q`` and ``u`` from ``ground_truth/erls`` and
    ``ground_truth/elastic_displacements``, sensors from ``sensors/strain`` and
    ``sensors/accel/<name>``.
    """
    from .. import topics
    from ..bags import iter_messages

    pre = ns.rstrip("/") + "/"
    name = {k: pre + k for k in (topics.GT_JOINTS, topics.JOINT_STATES, topics.GT_ERLS, topics.GT_ELASTIC,
                                 topics.STRAIN)}
    accel = pre + topics.ACCEL_PREFIX
    gt, effort, erls, el, sensors = {}, {}, {}, {}, {}

    def stamp(m):
        return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9

    for topic, _, m in iter_messages(path):
        if topic == name[topics.GT_JOINTS]:
            gt[stamp(m)] = dict(zip(m.name, m.position))
        elif topic == name[topics.JOINT_STATES]:
            effort[stamp(m)] = dict(zip(m.name, m.effort))
        elif topic == name[topics.GT_ERLS]:
            erls[stamp(m)] = list(m.position)
        elif topic == name[topics.GT_ELASTIC]:
            el[stamp(m)] = np.asarray(m.position, dtype=float)
        elif topic == name[topics.STRAIN]:
            for n, v in zip(m.name, m.position):
                sensors.setdefault(n, ([], []))
                sensors[n][0].append(stamp(m))
                sensors[n][1].append(v)
        elif topic.startswith(accel):
            n = topic[len(accel):]
            sensors.setdefault(n, ([], []))
            sensors[n][0].append(stamp(m))
            sensors[n][1].append((m.linear_acceleration.x, m.linear_acceleration.y))
    t = np.array(sorted(set(gt) & set(effort)))
    if len(t) < 2:
        raise ConfigurationError(f"{path}: fewer than 2 joint states with their ground truth "
                                 f"({len(gt)} on {name[topics.GT_JOINTS]}, {len(effort)} on "
                                 f"{name[topics.JOINT_STATES]})")
    t_el = np.array(sorted(set(el) & set(erls)))
    joints = {j: np.array([gt[s][j] for s in t]) for j in gt[t[0]]}
    efforts = {j: np.array([effort[s].get(j, np.nan) for s in t]) for j in effort[t[0]]}
    return RunData(t=t, joints=joints, effort=efforts, t_el=t_el,
                   q=np.array([erls[s] for s in t_el]).reshape(len(t_el), -1),
                   u=np.array([el[s] for s in t_el]).reshape(len(t_el), -1), torque_limit=torque_limit,
                   sensors={n: (np.array(ts), np.array(vs)) for n, (ts, vs) in sensors.items()})
