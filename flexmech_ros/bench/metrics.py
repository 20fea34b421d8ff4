"""Figures of merit of the controller test bench, and the criteria that judge them.

The docstrings are the contract: an independent checker recomputes every figure from a
recorded bag with these definitions. Signals are 1-D arrays over strictly increasing,
possibly uneven, sample times ``t`` [s]. A *window* ``[a, b]`` is the set of samples with
``a <= t <= b`` to within 1 ns (a ROS stamp's resolution); integrals over it are trapezoidal over those samples (nothing is
extrapolated to ``a`` or ``b``), and a *time average* is that integral divided by the time
between the window's first and last sample. First crossings of a level are interpolated
linearly between the two samples that bracket them.
"""

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..core.errors import ConfigurationError, NonFiniteError, require_positive

__all__ = ["METRICS", "Criterion", "Metric", "Result", "evaluate", "reach_time",
           "residual_vibration", "step_response", "torque_usage", "tracking"]

#: Saturation is counted from ``|tau| >= limit * (1 - SATURATION_TOLERANCE)`` (a clipped
#: command equals the limit up to rounding).
SATURATION_TOLERANCE = 1e-9
#: Fraction of the step window, at its end, whose time average gives the steady-state error.
STEADY_STATE_FRACTION = 0.1
#: Settling band: a fraction of the step size on either side of the target.
SETTLING_BAND = 0.02


class Metric(NamedTuple):
    """A metric criteria may bound: what a criterion of it names, its unit, its definition."""

    kind: str  # 'step' (joint and step index), 'joint' (joint) or 'vibration' (point or sensor)
    unit: str
    definition: str


#: The metrics a scenario's criteria may bound. The *step window* is ``[t_step, t_end]``:
#: from the step to the joint's next set-point segment or the end of the run.
METRICS = {
    "rise_time": Metric("step", "s", "time from the first 10 % to the first 90 % crossing of "
                        "the step, in the step window"),
    "overshoot": Metric("step", "%", "largest excursion beyond the target in the step window, in "
                        "% of the step size (0 when none)"),
    "settling_time": Metric("step", "s", "time after the step from which the joint stays within "
                            "2 % of the step size around the target to the window's end"),
    "steady_state_error": Metric("step", "rad", "|time average of the joint over the last 10 % "
                                 "of the step window - target|"),
    "iae": Metric("step", "rad s", "integral of |target - joint| over the step window"),
    "peak_torque": Metric("joint", "N m", "largest |torque| of the joint's motor over the run"),
    "time_in_saturation": Metric("joint", "s", "total time the joint's motor torque is at its "
                                 "limit (each sample interval counted by its left sample)"),
    "tracking_rms_error": Metric("joint", "rad", "square root of the time average of "
                                 "(set-point - joint)^2 over the run"),
    "tracking_max_error": Metric("joint", "rad", "largest |set-point - joint| over the run"),
    "residual_vibration_rms": Metric("vibration", "m, -, V or m/s^2", "square root of the time "
                                     "average of s^2 over t >= from, s = the quantity minus its "
                                     "time average there"),
    "residual_vibration_peak": Metric("vibration", "m, -, V or m/s^2", "largest |s| over "
                                      "t >= from"),
}


def _signals(t, **signals):
    """``t`` and the named signals as float arrays, checked: 1-D, same length, finite."""
    arrays = {"t": np.asarray(t, dtype=float)}
    arrays.update({name: np.asarray(y, dtype=float) for name, y in signals.items()})
    t = arrays["t"]
    if t.ndim != 1 or len(t) < 2:
        raise ValueError(f"t must be a 1-D array of at least 2 sample times [s], "
                         f"got shape {t.shape}")
    for name, arr in arrays.items():
        if arr.shape != t.shape:
            raise ValueError(f"{name} must have the shape of t {t.shape}, got {arr.shape}")
        bad = np.flatnonzero(~np.isfinite(arr))
        if len(bad):
            raise NonFiniteError(f"{name}[{bad[0]}] is {arr[bad[0]]}: signals must be finite")
    back = np.flatnonzero(np.diff(t) <= 0)
    if len(back):
        i = back[0]
        raise ValueError(f"t must increase strictly, got t[{i + 1}] = {t[i + 1]} after "
                         f"t[{i}] = {t[i]}")
    return arrays.values()


#: Tolerance of the window edges [s].
WINDOW_TOL = 1e-9


def _window(t, a, b):
    """Mask of the samples with ``a <= t <= b`` to within a nanosecond (a ROS stamp's
    resolution: ``0.6`` s comes back from one as ``0.6000000000000001``); at least two."""
    sel = (t >= a - WINDOW_TOL) & (t <= b + WINDOW_TOL)
    if np.count_nonzero(sel) < 2:
        raise ValueError(f"the window [{a}, {b}] s holds {np.count_nonzero(sel)} sample(s), "
                         "at least 2 are needed")
    return sel


def _time_average(t, v):
    return float(np.trapezoid(v, t) / (t[-1] - t[0]))


def _first_crossing(t, r, level):
    """First time with ``r >= level``, interpolated; ``t[0]`` if already there, NaN if never."""
    above = np.flatnonzero(r >= level)
    if not len(above):
        return math.nan
    i = above[0]
    if i == 0:
        return float(t[0])
    return float(t[i - 1] + (level - r[i - 1]) / (r[i] - r[i - 1]) * (t[i] - t[i - 1]))


def _progress(t, y, t_step, y_start, y_target, t_end):
    """Samples of the step window and the normalised response ``(y - y_start) / step``."""
    if y_target == y_start:
        raise ConfigurationError(f"y_target equals y_start ({y_start}): a step of size 0")
    sel = _window(t, t_step, t[-1] if t_end is None else t_end)
    return t[sel], y[sel], (y[sel] - y_start) / (y_target - y_start)


def step_response(t, y, *, t_step, y_start, y_target, band=SETTLING_BAND, t_end=None):
    r"""Rise time, overshoot, settling time, steady-state error and IAE of one step.

    All figures use the step window ``[t_step, t_end]`` and the normalised response
    :math:`r = (y - y_{start}) / (y_{target} - y_{start})`, so a negative step is judged
    like a positive one.

    - ``rise_time`` [s]: :math:`t_{90} - t_{10}`, where :math:`t_x` is the first time
      :math:`r \ge x` (linearly interpolated between samples); NaN if ``r`` never reaches 0.9.
    - ``overshoot`` [% of the step]: :math:`100 \max(0, \max r - 1)`.
    - ``settling_time`` [s]: the time after ``t_step`` from which :math:`|r - 1| \le` ``band``
      holds for every later sample of the window. The time is interpolated between the last
      sample outside the band and the next one, on the band edge it crosses; 0 when no sample
      is outside, NaN when the last sample is.
    - ``steady_state_error`` [units of y]: :math:`|\bar y - y_{target}|`, with :math:`\bar y`
      the time average of ``y`` over ``[t_end - 0.1 (t_end - t_step), t_end]``.
    - ``iae`` [units of y times s]: :math:`\int_{t_{step}}^{t_{end}} |y_{target} - y|\,dt`.

    Parameters
    ----------
    t, y : array_like, shape (n,)
        Sample times [s] (strictly increasing) and the response (e.g. [rad]).
    t_step : float
        Time of the set-point step [s].
    y_start, y_target : float
        Set-point before and after the step (different).
    band : float
        Half width of the settling band, as a fraction of the step size (> 0).
    t_end : float, optional
        End of the step window [s]: the next set-point change; the last sample when omitted.

    Returns
    -------
    dict
        ``rise_time``, ``overshoot``, ``settling_time``, ``steady_state_error``, ``iae``.
    """
    t, y = _signals(t, y=y)
    band = require_positive("band", band)
    t, y, r = _progress(t, y, t_step, y_start, y_target, t_end)
    t_end = t[-1] if t_end is None else t_end
    outside = np.flatnonzero(np.abs(r - 1.0) > band)
    if not len(outside):
        settling = 0.0
    elif outside[-1] == len(r) - 1:
        settling = math.nan
    else:
        j = outside[-1]
        edge = 1.0 + band if r[j] > 1.0 else 1.0 - band
        settling = float(t[j] + (r[j] - edge) / (r[j] - r[j + 1]) * (t[j + 1] - t[j]) - t_step)
    tail = _window(t, t_end - STEADY_STATE_FRACTION * (t_end - t_step), t_end)
    return {
        "rise_time": _first_crossing(t, r, 0.9) - _first_crossing(t, r, 0.1),
        "overshoot": float(100.0 * max(0.0, r.max() - 1.0)),
        "settling_time": settling,
        "steady_state_error": abs(_time_average(t[tail], y[tail]) - y_target),
        "iae": float(np.trapezoid(np.abs(y_target - y), t)),
    }


def reach_time(t, y, *, t_step, y_start, y_target, reach=0.98):
    r"""First time [s] (absolute) at or after ``t_step`` with :math:`r \ge` ``reach``.

    :math:`r = (y - y_{start}) / (y_{target} - y_{start})`; the time is interpolated linearly
    between the bracketing samples, ``t`` of the first sample at or after ``t_step`` if that
    one is already there, NaN if ``r`` never gets there.
    """
    t, y = _signals(t, y=y)
    t, _, r = _progress(t, y, t_step, y_start, y_target, None)
    return _first_crossing(t, r, reach)


def tracking(t, y, ref):
    r"""Errors of ``y`` following ``ref`` over all samples, :math:`e = ref - y`.

    - ``iae`` [units of y times s]: :math:`\int |e|\,dt`.
    - ``rms_error`` [units of y]: :math:`\sqrt{\overline{e^2}}`, the square root of the time
      average of :math:`e^2`.
    - ``max_error`` [units of y]: :math:`\max |e|`.
    """
    t, y, ref = _signals(t, y=y, ref=ref)
    e = ref - y
    return {"iae": float(np.trapezoid(np.abs(e), t)),
            "rms_error": math.sqrt(_time_average(t, e**2)),
            "max_error": float(np.abs(e).max())}


def torque_usage(t, tau, *, limit):
    r"""Peak torque and time in saturation of one motor.

    - ``peak_torque`` [N m]: :math:`\max |\tau|`.
    - ``time_in_saturation`` [s]: :math:`\sum_i (t_{i+1} - t_i)` over the sample intervals
      whose left sample has :math:`|\tau_i| \ge` ``limit`` :math:`(1 - 10^{-9})`.

    Parameters
    ----------
    t, tau : array_like, shape (n,)
        Sample times [s] and the applied torque [N m].
    limit : float
        Torque limit of the motor [N m] (> 0).
    """
    t, tau = _signals(t, tau=tau)
    limit = require_positive("limit [N m]", limit)
    saturated = np.abs(tau[:-1]) >= limit * (1.0 - SATURATION_TOLERANCE)
    return {"peak_torque": float(np.abs(tau).max()),
            "time_in_saturation": float(np.diff(t)[saturated].sum())}


def residual_vibration(t, signal, *, t_from):
    r"""RMS and peak of the vibration of a signal over the samples with ``t >= t_from``.

    The vibration is the signal's deviation from its time average over that window,
    :math:`s = signal - \overline{signal}`: what oscillates about the static state (a static
    deflection under gravity, a gauge's offset or an accelerometer's gravity reading is not
    vibration).

    - ``rms`` [units of the signal]: the square root of the time average of ``s**2``.
    - ``peak`` [units of the signal]: :math:`\max |s|`.
    """
    t, signal = _signals(t, signal=signal)
    sel = _window(t, t_from, t[-1])
    t, s = t[sel], signal[sel]
    s = s - _time_average(t, s)
    return {"rms": math.sqrt(_time_average(t, s**2)), "peak": float(np.abs(s).max())}


@dataclass(frozen=True)
class Criterion:
    """One bound of a scenario on one metric, as parsed by :func:`~.scenario.load_scenario`.

    ``joint`` names the motor joint (step and joint metrics), ``step`` the 0-based index of
    the joint's step segment (step metrics); vibration metrics name ``quantity`` and either a
    point (``link``, ``position`` [m] from the link's start joint: displacement) or a
    ``sensor`` (strain, acceleration), and judge ``t >= t_from`` [s].
    """

    metric: str
    min: float | None = None
    max: float | None = None
    joint: str | None = None
    step: int | None = None
    quantity: str | None = None
    link: str | None = None
    position: float | None = None
    sensor: str | None = None
    t_from: float | None = None

    @property
    def key(self):
        """Name of the measured value: ``overshoot[crank_joint,step0]``,
        ``peak_torque[crank_joint]``, ``residual_vibration_rms[coupler@0.264]`` or
        ``residual_vibration_rms[strain:crank_root]``."""
        kind = METRICS[self.metric].kind
        if kind == "step":
            return f"{self.metric}[{self.joint},step{self.step}]"
        if kind == "joint":
            return f"{self.metric}[{self.joint}]"
        if self.quantity == "displacement":
            return f"{self.metric}[{self.link}@{self.position:g}]"
        return f"{self.metric}[{self.quantity}:{self.sensor}]"

    @property
    def bound(self):
        """The bound as text: ``<= 0.4``, ``>= 0.1`` or ``in [0.1, 0.4]``."""
        if self.min is None:
            return f"<= {self.max:g}"
        if self.max is None:
            return f">= {self.min:g}"
        return f"in [{self.min:g}, {self.max:g}]"

    def passes(self, value):
        """Whether ``value`` meets the bound; NaN never does."""
        value = float(value)
        return (math.isfinite(value) and (self.min is None or value >= self.min)
                and (self.max is None or value <= self.max))


class Result(NamedTuple):
    """The verdict on one criterion."""

    name: str  # the criterion's key
    value: float
    bound: str
    passed: bool
    #: A vibration criterion's judged window: from this instant [s] to the run's end.
    t_from: float | None = None
    #: The value's unit when the criterion's key does not tell it (a gauge's: ``-`` or ``V``).
    unit: str | None = None

    @property
    def judged(self):
        """The bound, with the judged window of a vibration criterion: ``<= 1e-06 over t >=
        2.02 s``."""
        if self.t_from is None:
            return self.bound
        if math.isnan(self.t_from):
            return f"{self.bound}, not judged: the motor never reached 98 % of its last step"
        return f"{self.bound} over t >= {self.t_from:.4g} s"


def evaluate(criteria, values):
    """Judge measured values against a scenario's criteria.

    Parameters
    ----------
    criteria : sequence of Criterion
        The criteria (``Scenario.criteria``).
    values : mapping
        Measured value of each criterion, by :attr:`Criterion.key`.

    Returns
    -------
    list of Result
        One per criterion, in order. A NaN value (never settled, never reached) fails.

    Raises
    ------
    KeyError
        A criterion has no measured value.
    """
    missing = [c.key for c in criteria if c.key not in values]
    if missing:
        raise KeyError(f"no measured value for {', '.join(missing)} "
                       f"(measured: {', '.join(values) or 'none'})")
    return [Result(c.key, float(values[c.key]), c.bound, c.passes(values[c.key]))
            for c in criteria]
