"""A scenario's events on a plant, on simulated time: set-points, torque pulses, sensor faults.

The same player drives the ROS plant node (``plant_node`` parameter ``scenario``) and the
offline runs of :mod:`flexmech_ros.bench.offline`, so that both see the events at the same
physics steps.
"""

from ..core.errors import ConfigurationError
from .scenario import Setpoints


def motor_setpoints(scenario, mech):
    """The joints of ``scenario``'s set-points in the motors' order (the YAML's inputs), after
    the checks: each a motor joint of ``mech``, and every motor given one when it has several
    (they go out together, one per motor); raises :class:`ConfigurationError` naming the joint."""
    motors = [name for name in mech.motor_joints if name is not None]
    unknown = [j for j in scenario.joint_names if j not in motors]
    if unknown:
        raise ConfigurationError(f"scenario {scenario.name!r}: set-point for {unknown[0]!r}, which is "
                                 f"not a motor joint of {mech.name} (motor joints: {', '.join(motors)})")
    missing = [j for j in motors if j not in scenario.joint_names]
    if len(motors) > 1 and missing:
        raise ConfigurationError(
            f"scenario {scenario.name!r}: no set-point for {', '.join(missing)}: {mech.name} has "
            f"{len(motors)} motors ({', '.join(motors)}) and the set-points go to them together, one per "
            f"motor (give a held one as 'initial' without segments)")
    return [j for j in motors if j in scenario.joint_names]


def check_sensor_faults(scenario, sensors):
    """Every sensor fault of ``scenario`` on a sensor of ``sensors`` (a
    :class:`~flexmech_ros.core.sensors.SensorSuite`, None: ideal sensors); raises
    :class:`ConfigurationError` naming the first that is not."""
    names = sensors.names if sensors is not None else []
    for d in scenario.disturbances:
        if d["type"] == "sensor_fault" and d["sensor"] not in names:
            raise ConfigurationError(
                f"scenario {scenario.name!r}: sensor fault on {d['sensor']!r}, which is not a sensor "
                f"of the plant ({', '.join(names) or 'ideal sensors: none'})")


class ScenarioPlayer:
    """Applies a :class:`~flexmech_ros.bench.scenario.Scenario` to a
    :class:`~flexmech_ros.core.plant.Plant`.

    Call :meth:`before_step` before every ``plant.step()``: it sets the disturbance torque
    that acts over the step and applies the sensor faults whose time has come, both judged at
    the step's midpoint (a pulse on ``[time, time + duration)`` acts on the steps whose
    midpoint is inside it: whole steps, whatever the round-off of the times).
    """

    def __init__(self, scenario, plant):
        self.scenario, self.plant = scenario, plant
        #: The set-points in the motors' order (the command's: the YAML's inputs).
        self.setpoints = Setpoints(scenario, motor_setpoints(scenario, plant.mech))
        self._inputs = plant.mech.input_names
        scenario.disturbance_torque(0.0, inputs=self._inputs)         # names checked now
        self._faults = sorted((d for d in scenario.disturbances if d["type"] == "sensor_fault"),
                              key=lambda d: d["time"])
        check_sensor_faults(scenario, plant.sensors)
        self._next_fault = 0

    def setpoint(self, t):
        """Set-points [rad] at ``t`` [s], one per joint of :attr:`joint_names`."""
        return self.setpoints.value(float(t) + 1e-6 * self.plant.dt)    # a step at t counts at t

    @property
    def joint_names(self):
        return self.setpoints.joint_names

    def before_step(self):
        t = (self.plant.steps + 0.5) * self.plant.dt
        self.plant.set_disturbance(self.scenario.disturbance_torque(t, inputs=self._inputs))
        while self._next_fault < len(self._faults) and self._faults[self._next_fault]["time"] <= t:
            d = self._faults[self._next_fault]
            self.plant.sensors.set_fault(d["sensor"], d["mode"], d.get("value"))
            self._next_fault += 1
