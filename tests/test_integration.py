"""Fixed-step exponential integrator against the accurate reference; tables; ZOH."""

import numpy as np
import pytest

from flexmech_ros.core.dynamics import FlexibleModel
from flexmech_ros.core.errors import IntegrationError
from flexmech_ros.core.experiments import run_fixed_step, simulate
from flexmech_ros.core.integration import ExponentialIntegrator
from flexmech_ros.core.systems import LinearSystem, NonlinearSystem
from flexmech_ros.core.linearization import discretize_zoh, linearize
from flexmech_ros.core.mechanism import load_mechanism
from flexmech_ros.core.tables import TermTable

SIGNALS = ["q", "shaft_angle", "s_midBC_x", "s_midBC_y", "s_midCD_x", "s_midCD_y"]


@pytest.fixture(scope="module", params=["E1", "E3"])
def runs(request):
    fixed = simulate(request.param, t_end=0.5)
    ref = simulate(request.param, t_end=0.5, reference=True)
    return request.param, fixed, ref


@pytest.mark.parametrize("signal", SIGNALS)
def test_default_step_within_one_percent_of_reference(runs, signal):
    exp, fixed, ref = runs
    peak = np.abs(ref[signal] - ref[signal][0]).max()
    err = np.abs(fixed[signal] - ref[signal]).max() / peak
    assert err < 0.01, f"{exp} {signal}: peak-normalised error {err:.3%}"


def test_pulse_switches_at_its_exact_time():
    res = simulate("E1", t_end=0.25)
    t, tau = res["t"], res["tau"]
    assert np.all(tau[(t >= 0) & (t < 0.1 - 1e-9)] == 0.05)
    assert np.all(tau[(t >= 0.1 - 1e-9) & (t < 0.2 - 1e-9)] == -0.05)
    assert np.all(tau[t >= 0.2 - 1e-9] == 0.0)


def test_breakpoint_inside_a_step_is_exact_for_the_linear_model():
    # A torque switching at 0.4 ms inside a 1 ms step: split step == exact ZOH composition.
    lin = linearize(FlexibleModel(load_mechanism()), [0.0])
    integ = ExponentialIntegrator(LinearSystem(lin), 1e-3)
    sched = lambda t: (np.array([0.05]), 4e-4) if t < 4e-4 else (np.array([0.0]), np.inf)
    x = run_fixed_step(integ, lin.x_e, sched, 1e-3, lambda *a: None)
    A1, B1 = discretize_zoh(lin.F, lin.G, 4e-4)
    A2, _ = discretize_zoh(lin.F, lin.G, 6e-4)
    exact = lin.x_e + A2 @ (B1 @ np.array([0.05]))
    np.testing.assert_allclose(x, exact, rtol=1e-9, atol=1e-15, err_msg="split step")


def test_linear_model_steps_with_its_zoh_discretization():
    lin = linearize(FlexibleModel(load_mechanism(gravity=True)), [0.78])
    integ = ExponentialIntegrator(LinearSystem(lin), 1e-3)
    Ad, Bd = discretize_zoh(lin.F, lin.G, 1e-3)
    x, dx = lin.x_e.copy(), np.zeros_like(lin.x_e)
    for k in range(50):
        v = lin.v_e + 0.05 * np.sin(k)
        x = integ.step(x, v)
        dx = Ad @ dx + Bd @ (v - lin.v_e)
    np.testing.assert_allclose(x - lin.x_e, dx, rtol=1e-8, atol=1e-14, err_msg="ZOH")


def test_table_interpolation_matches_exact_terms():
    model = FlexibleModel(load_mechanism(gravity=True))
    table = TermTable(model)
    for q in (0.0123, 0.78, -1.2345, 2.2):
        exact = model.terms([q])
        approx = table.at(q)
        for name in ("Minv", "g", "B", "c", "Gy", "K", "r"):
            a, e = getattr(approx, name), getattr(exact, name)
            err = np.abs(a - e).max() / np.abs(e).max()
            assert err < 1e-8, f"{name} at q={q}: relative error {err:.2e}"


def test_divergence_and_nan_input_raise():
    model = FlexibleModel(load_mechanism())
    integ = ExponentialIntegrator(NonlinearSystem(model), 1e-3)
    with pytest.raises(IntegrationError, match="diverged"):
        integ.step(model.rest_state([0.0]), np.array([np.nan]))


def test_crossing_the_singular_erls_is_reported():
    # S0 = dC_x/dq changes sign near q = 2.55 rad: a step across it is an error, not numbers.
    from flexmech_ros.core.errors import SingularERLSError

    model = FlexibleModel(load_mechanism())
    table = TermTable(model)
    with pytest.raises(SingularERLSError, match="singular"):
        for q in np.arange(2.3, 2.7, 0.01):
            table.at(q)


def test_responses_converge_under_mesh_refinement():
    # E3 with light damping (stable loop): 4,4,4 against 8,8,8 elements per link.
    coarse = simulate("E3", elements=[4, 4, 4], beta=5e-5)
    fine = simulate("E3", elements=[8, 8, 8], beta=5e-5)
    for signal, tol in (("q", 1e-3), ("s_midCD_x", 0.02), ("s_midCD_y", 0.02), ("s_midBC_x", 0.02)):
        peak = np.abs(fine[signal]).max()
        err = np.abs(coarse[signal] - fine[signal]).max() / peak
        assert err < tol, f"{signal}: 4,4,4 vs 8,8,8 differ by {err:.2%} of the peak"


def test_rest_jacobian_from_the_table_equals_the_models():
    """The propagators use the Jacobian assembled from the term table's nodes (no further model
    evaluation): its q-column d(M^-1 g)/dq comes from the nodes' central differences."""
    model = FlexibleModel(load_mechanism(gravity=True, alpha=1.0, beta=5e-5))
    table = TermTable(model)
    for q in (0.0, 0.78, -1.23):
        exact, exact_v = model.jacobian_at_rest(np.array([q]))
        J, Jv = table.rest_jacobian(q)
        np.testing.assert_allclose(J[:, :-1], exact[:, :-1], rtol=0, atol=1e-12 * np.abs(exact).max())
        # the q-column is dMinv g + Minv dg from the float32 node slopes: they cancel to ~3e-6 of
        # the column (it only shapes the propagators; the step's rhs is exact to the table)
        np.testing.assert_allclose(J[:, -1], exact[:, -1], rtol=0, atol=1e-5 * np.abs(exact[:, -1]).max())
        np.testing.assert_allclose(Jv, exact_v, rtol=0, atol=1e-12 * np.abs(exact_v).max())
