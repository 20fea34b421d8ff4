r"""PID law on a motor, as a pure class (like control_toolbox's ``Pid``); one per motor
(:class:`MotorPids`) for a mechanism with several.

.. math::
    \tau = \tau_{ff} + K_p e + K_i \int e\,dt - K_d \dot y_f,\qquad e = r - y

The derivative acts on the measurement (no kick at a set-point step),
through a first-order filter with time constant ``tf`` (``tf = 0``: the raw
backward difference). Output limits with anti-windup by conditional
integration: the integrator does not grow while the output is saturated in
the direction that would saturate it further.
"""

import math

from .errors import ConfigurationError

#: The controller node's gains, chosen with the sampled-loop analysis (README, "Loop stability"):
#: on q at 500 Hz, 2 ms delay, 1 % damping: phase margin 24 deg, gain margin 20. The paper's
#: kp 10, kd 0.1 leave 6.6 deg, a 7 ms delay margin that CPU stalls on a loaded machine exceed.
DEFAULT_GAINS = {"kp": 5.0, "kd": 0.2}


def _finite(name, value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigurationError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ConfigurationError(f"{name} must be finite, got {value!r}")
    return v


class Pid:
    """Discrete PID with derivative on measurement, filter and anti-windup.

    Parameters
    ----------
    kp : float  proportional gain [N m/rad].
    ki : float  integral gain [N m/(rad s)].
    kd : float  derivative gain [N m s/rad].
    tau_ff : float  feed-forward torque (static holding torque) [N m].
    u_min, u_max : float  output limits [N m].
    tf : float  derivative filter time constant [s] (0: unfiltered).
    """

    def __init__(self, kp, ki=0.0, kd=0.0, *, tau_ff=0.0, u_min=-math.inf, u_max=math.inf, tf=0.0):
        self.set_gains(kp=kp, ki=ki, kd=kd, tau_ff=tau_ff, u_min=u_min, u_max=u_max, tf=tf)
        self.reset()

    def set_gains(self, *, kp, ki, kd, tau_ff=0.0, u_min=-math.inf, u_max=math.inf, tf=0.0):
        """Validate and set gains; raises :class:`ConfigurationError` naming the bad one."""
        kp, ki, kd = _finite("kp", kp), _finite("ki", ki), _finite("kd", kd)
        tau_ff, tf = _finite("tau_ff", tau_ff), _finite("tf", tf)
        for name, val in (("kp", kp), ("ki", ki), ("kd", kd), ("tf", tf)):
            if val < 0:
                raise ConfigurationError(f"{name} must be >= 0, got {val}")
        u_min, u_max = float(u_min), float(u_max)
        if math.isnan(u_min) or math.isnan(u_max) or not u_min < u_max:
            raise ConfigurationError(f"output limits must satisfy u_min < u_max, got [{u_min}, {u_max}]")
        self.kp, self.ki, self.kd, self.tau_ff = kp, ki, kd, tau_ff
        self.u_min, self.u_max, self.tf = u_min, u_max, tf

    def reset(self):
        """Clear the integral and the derivative memory."""
        self.integral = 0.0
        self._y_prev = None
        self.dy = 0.0

    def update(self, setpoint, measurement, dt):
        """Advance by ``dt`` [s] and return the output torque [N m].

        ``dt`` is the time since the previous update; the first call has no
        derivative history and uses a zero measurement rate.
        """
        if not (dt > 0 and math.isfinite(dt)):
            raise ConfigurationError(f"dt must be a finite positive time step [s], got {dt}")
        if not (math.isfinite(setpoint) and math.isfinite(measurement)):
            raise ConfigurationError(f"set-point and measurement must be finite, got {setpoint}, {measurement}")
        e = setpoint - measurement
        if self._y_prev is not None:
            raw = (measurement - self._y_prev) / dt
            a = dt / (self.tf + dt)
            self.dy += a * (raw - self.dy)
        self._y_prev = measurement
        u_unsat = self.tau_ff + self.kp * e + self.ki * (self.integral + e * dt) - self.kd * self.dy
        saturating = (u_unsat > self.u_max and e > 0) or (u_unsat < self.u_min and e < 0)
        if not saturating:
            self.integral += e * dt
        u = self.tau_ff + self.kp * e + self.ki * self.integral - self.kd * self.dy
        return min(max(u, self.u_min), self.u_max)



def per_motor(name, value, n):
    """``value`` for each of ``n`` motors: one value (every motor) or a sequence of ``n``;
    raises :class:`ConfigurationError` naming ``name`` otherwise."""
    values = list(value) if isinstance(value, (list, tuple)) else [value]
    if len(values) == 1:
        return values * n
    if len(values) != n:
        raise ConfigurationError(f"{name} has {len(values)} values for {n} motor(s): give one "
                                 f"(every motor) or one per motor")
    return values


class MotorPids:
    """A :class:`Pid` on each of ``n`` motors, in the command's order (the YAML's inputs).

    Every gain is a number (every motor) or a sequence with one per motor (:func:`per_motor`).
    """

    def __init__(self, n, kp, ki=0.0, kd=0.0, *, tau_ff=0.0, u_min=-math.inf, u_max=math.inf, tf=0.0):
        self.pids = [Pid(1.0) for _ in range(n)]
        self.set_gains(kp=kp, ki=ki, kd=kd, tau_ff=tau_ff, u_min=u_min, u_max=u_max, tf=tf)

    def set_gains(self, **gains):
        """Validate every motor's gains (the keywords of :meth:`Pid.set_gains`), then set them
        all: a bad one changes nothing."""
        n = len(self.pids)
        columns = {k: per_motor(k, v, n) for k, v in gains.items()}
        rows = [{k: col[i] for k, col in columns.items()} for i in range(n)]
        for i, row in enumerate(rows):
            try:
                Pid(1.0).set_gains(**row)
            except ConfigurationError as exc:
                raise ConfigurationError(f"motor {i}: {exc}" if n > 1 else str(exc)) from None
        for pid, row in zip(self.pids, rows):
            pid.set_gains(**row)

    def reset(self):
        for pid in self.pids:
            pid.reset()

    def update(self, setpoints, measurements, dt):
        """One torque [N m] per motor from its set-point and measurement [rad] (:meth:`Pid.update`)."""
        return [pid.update(r, y, dt) for pid, r, y in zip(self.pids, setpoints, measurements)]
