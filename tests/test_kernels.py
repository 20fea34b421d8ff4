"""The compiled step (core/kernels.py) is the Python step, faster: same states, same errors."""

import os

import numpy as np
import pytest

from flexmech_ros.core import kernels
from flexmech_ros.core.atlas import Atlas, build_atlas
from flexmech_ros.core.dynamics import FlexibleModel
from flexmech_ros.core.errors import IntegrationError
from flexmech_ros.core.integration import ExponentialIntegrator
from flexmech_ros.core.mechanism import config_dir, load_mechanism
from flexmech_ros.core.systems import NonlinearSystem

pytestmark = pytest.mark.skipif(not kernels.available(), reason="numba is not installed")


def _pair(system):
    python = ExponentialIntegrator(system, 1e-3, compiled=False)
    compiled = ExponentialIntegrator(system, 1e-3, propagators=python.propagators)
    assert compiled._compiled is not None and python._compiled is None
    return python, compiled


def _run_both(python, compiled, x, torque, steps, flip):
    worst = 0.0
    y = x.copy()
    for k in range(steps):
        v = np.array([torque if (k // flip) % 2 == 0 else -torque])
        x = python.step(x, v)
        y = compiled.step(y, v)
        worst = max(worst, np.max(np.abs(x - y)) / np.max(np.abs(x)))
    return worst, x, y


def test_compiled_step_equals_the_python_step_on_the_papers_mesh():
    model = FlexibleModel(load_mechanism(elements=[2, 2, 2]))
    python, compiled = _pair(NonlinearSystem(model))
    worst, x, _ = _run_both(python, compiled, model.rest_state([0.0]), 0.05, 1500, 300)
    assert abs(x[model.n + model.n_u]) > 0.1                  # the crank swung: many cells
    assert worst < 1e-8                                       # reassociated sums only
    # the first steps filled cells through the Python step, the rest ran compiled
    assert 0 < compiled._compiled.fallbacks < 100


def test_compiled_step_wraps_a_periodic_table_over_revolutions():
    mech = load_mechanism(os.path.join(config_dir(), "crank_rocker.yaml"))
    atlas = Atlas(build_atlas(mech), 1e-3)
    i = next(i for i, c in enumerate(atlas.charts) if c.periodic)
    system = atlas.systems[i]
    python, compiled = _pair(system)
    x = system.model.rest_state([0.0])
    x[system.model.n_u] = 40.0                               # crank rate [rad/s]
    worst, x, _ = _run_both(python, compiled, x, 0.0, 600, 600)
    assert x[system.q_index] > 4 * np.pi                    # two turns and more
    assert worst < 1e-8


def test_compiled_step_reports_divergence_like_the_python_step():
    model = FlexibleModel(load_mechanism())
    integ = ExponentialIntegrator(NonlinearSystem(model), 1e-3)
    integ.prefill(-0.05, 0.05)
    assert integ._compiled is not None
    x = model.rest_state([0.0])
    assert integ._compiled.step(x, np.array([0.0])) is not None
    with pytest.raises(IntegrationError, match="diverged"):
        integ.step(x, np.array([np.nan]))


def test_compiled_zoh_step_of_the_linear_model_equals_numpy():
    from flexmech_ros.core.linearization import linearize
    from flexmech_ros.core.systems import LinearSystem

    system = LinearSystem(linearize(FlexibleModel(load_mechanism()), [0.3]))
    python = ExponentialIntegrator(system, 1e-3, compiled=False)
    compiled = ExponentialIntegrator(system, 1e-3)
    assert compiled._zoh_kernel is not None and python._zoh_kernel is None
    x = y = system.lin.x_e.copy()
    for k in range(500):
        v = np.array([0.05 if (k // 100) % 2 else -0.05])
        x, y = python.step(x, v), compiled.step(y, v)
    np.testing.assert_allclose(y, x, rtol=1e-9, atol=1e-15)
    with pytest.raises(IntegrationError, match="diverged"):
        compiled.step(y, np.array([np.inf]))
