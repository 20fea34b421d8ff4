"""Figures of merit of time responses: step metrics and peak-normalised differences."""

import numpy as np


def step_metrics(t, y, *, t_step, y_start, y_target, band=0.02):
    """Overshoot [%], settling time into a ``band`` around the target [s], final error [% of step].

    The settling time is NaN when the response has not settled by the end.
    """
    t, y = np.asarray(t), np.asarray(y)
    sel = t >= t_step
    t, y = t[sel] - t_step, y[sel]
    amp = y_target - y_start
    if amp == 0 or not len(t):
        return {"overshoot_pct": 0.0, "settling_time_s": float("nan"), "final_error_pct": float("nan")}
    rel = (y - y_start) / amp
    outside = np.flatnonzero(np.abs(rel - 1.0) > band)
    if not len(outside):
        settle = 0.0
    elif outside[-1] == len(t) - 1:
        settle = float("nan")
    else:
        settle = float(t[outside[-1] + 1])
    return {"overshoot_pct": float(max(0.0, rel.max() - 1.0) * 100.0), "settling_time_s": settle,
            "final_error_pct": float((rel[-1] - 1.0) * 100.0)}


def normalised_difference(reference, other):
    """Max and RMS of ``other - reference``, both divided by the peak excursion of ``reference``.

    The peak excursion is ``max |reference - reference[0]|``, so a signal that
    starts from a static deflection is judged by how far it moves.
    """
    reference, other = np.asarray(reference), np.asarray(other)
    peak = float(np.abs(reference - reference[0]).max())
    d = other - reference
    if peak == 0:
        return {"peak": 0.0, "max_rel": float("nan"), "rms_rel": float("nan")}
    return {"peak": peak, "max_rel": float(np.abs(d).max() / peak), "rms_rel": float(np.sqrt(np.mean(d**2)) / peak)}
