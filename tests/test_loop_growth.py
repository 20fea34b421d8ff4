"""The slow growth of the undamped sampled loop, in the non-linear plant, against the loop analysis.

The paper's PID (kp 10, kd 0.1) on q at 500 Hz with 2 ms loop delay on the undamped model: the
linear sampled-loop analysis finds a closed-loop pole at 243.86 Hz (the 256 Hz mode aliased)
with spectral radius 1.000142 per sample; the soaks of the first round diverged this way. The
non-linear plant, stepped as the ROS loop runs it, must show that pole's growth rate, and the
default 1 % damping must remove it.
"""

import numpy as np
import pytest

from flexmech_ros.core.loop_analysis import sampled_loop
from flexmech_ros.core.pid import Pid
from flexmech_ros.core.plant import DEFAULT_DAMPING_RATIO, Plant


def _component_growth(zeta, steps, f_hz=243.86, fit=(3.0, None), envelope=False):
    """Growth per sample of the crank rate's component at ``f_hz`` (fitted over the times ``fit``
    [s]), the plant stepped at 1 ms, the PID sampling every 2 ms and its command acting 2 ms after
    the sample; and the linear analysis of that loop."""
    plant = Plant(damping_ratio=zeta, command_timeout=100.0)
    loop = sampled_loop(plant.model, kp=10.0, kd=0.1, rate=500.0, delay=0.002, feedback="q")
    pid, qd, pending = Pid(10.0, 0.0, 0.1), [], None
    for k in range(1, steps + 1):
        plant.step()
        if pending is not None and k % 2 == 1:
            plant.command([pending])             # latched at this step's end: acts 2 ms after the sample
            pending = None
        if k % 2 == 0:
            qd.append(plant.qd)
            pending = pid.update(0.02, plant.q, 2e-3)
    hp = np.diff(np.array(qd), 2)                        # high-pass: the rigid motion out
    t = np.arange(len(hp)) * 2e-3
    z = hp * np.exp(-2j * np.pi * f_hz * t)              # demodulated: the component's envelope
    w = 50
    amp = np.array([abs(z[i:i + w].mean()) for i in range(0, len(z) - w + 1, w)])
    tc = (np.arange(len(amp)) + 0.5) * w
    lo, hi = fit
    sel = (tc * 2e-3 > lo) & (tc * 2e-3 < (hi or np.inf))
    growth = float(np.exp(np.polyfit(tc[sel], np.log(amp[sel]), 1)[0]))
    return (growth, loop, (tc, amp)) if envelope else (growth, loop)


def test_undamped_loop_grows_in_the_nonlinear_plant_as_the_analysis_predicts():
    growth, loop = _component_growth(0.0, 20000)
    assert loop.least_damped.frequency_hz == pytest.approx(243.86, abs=0.01)
    assert loop.spectral_radius > 1.0
    assert np.log(growth) == pytest.approx(np.log(loop.spectral_radius), rel=0.1), \
        f"non-linear plant {growth:.7f} per sample, linear analysis {loop.spectral_radius:.7f}"


def test_default_damping_removes_the_growth():
    # Analysis: with 1 % at the first two modes, Rayleigh gives the 256 Hz mode 3 % damping and
    # its aliased pole |z| = 0.904 per sample; measured, the component falls below the leakage of
    # the slow modes within a second. Undamped it stays (it grows): the ratio would be ~1.
    growth, loop, (tc, amp) = _component_growth(DEFAULT_DAMPING_RATIO, 3000, fit=(0.02, 0.3), envelope=True)
    z = loop.eigenvalues[np.argmin(np.abs(np.abs(np.angle(loop.eigenvalues)) / (2 * np.pi * 2e-3) - 243.86))]
    assert loop.spectral_radius < 1.0 and abs(z) < 0.95
    t = tc * 2e-3
    assert amp[(t > 1.0) & (t < 1.4)].max() < 0.01 * amp[t < 0.2].max(), "the 243.86 Hz component decays"
