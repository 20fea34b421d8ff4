"""Fixed-step exponential integrator against the accurate reference; tables; ZOH."""

import os

import numpy as np
import pytest

from flexmech_ros.core.dynamics import FlexibleModel
from flexmech_ros.core.errors import IntegrationError
from flexmech_ros.core.experiments import run_fixed_step, simulate
from flexmech_ros.core.integration import ExponentialIntegrator
from flexmech_ros.core.systems import LinearSystem, NonlinearSystem
from flexmech_ros.core.linearization import discretize_zoh, linearize
from flexmech_ros.core.mechanism import config_dir, load_mechanism
from flexmech_ros.core.tables import Grid, TermTable

SIGNALS = ["q", "shaft_angle", "s_midBC_x", "s_midBC_y", "s_midCD_x", "s_midCD_y"]


@pytest.fixture(scope="module", params=["E1", "E3"])
def runs(request):
    fixed = simulate(request.param, t_end=0.5)
    # rtol 1e-6: within 2.3e-5 of the peak of the 1e-7 solution on every signal (E3), in 2/3 of the time
    ref = simulate(request.param, t_end=0.5, reference=True, reference_rtol=1e-6)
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


@pytest.mark.parametrize("periodic", [False, True], ids=["bounded", "periodic"])
def test_built_table_slopes_from_neighbours_match_exact_terms(periodic):
    """``build()`` takes node slopes from the neighbours' values (one model evaluation per node):
    as accurate as the lazily filled table's, at the ends of a bounded grid (one-sided
    stencils) and across a periodic table's seam (the angles wind by 2 pi)."""
    path = os.path.join(config_dir(), "crank_rocker.yaml") if periodic else None
    model = FlexibleModel(load_mechanism(path, gravity=True))
    grid = Grid.periodic(0.01) if periodic else Grid(0.01, -40, 60)
    table = TermTable(model, grid)
    table.build()
    qs = (-0.3993, -0.3951, 0.0123, 0.5947, 0.5991) if not periodic else (-0.0041, 0.0037, 3.1, 6.279)
    for q in qs:
        exact = FlexibleModel(model.mech).terms([q])
        approx = table.at(q)
        for name in ("Minv", "g", "B", "c", "Gy", "K"):
            a, e = getattr(approx, name), getattr(exact, name)
            err = np.abs(a - e).max() / np.abs(e).max()
            assert err < 1e-8, f"{name} at q={q}: relative error {err:.2e}"
        np.testing.assert_allclose(np.cos(approx.r[2::3]), np.cos(exact.r[2::3]), atol=1e-9)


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


def test_exponential_phis_by_doubling_against_closed_forms_and_the_block_exponential():
    """``e^{hJ}``, ``h phi_1``, ``h phi_2`` of an undamped oscillator (``omega h`` = 60: many
    doublings) against their closed forms, and of the 4,4,4 four-bar against one ``expm`` of
    the 3n block matrix."""
    import scipy.linalg

    from flexmech_ros.core.linearization import _balance, exponential_phis

    def block_exponential(J, h):                  # one expm of [[hJ, I, 0], [0, 0, I], [0, 0, 0]]
        n = J.shape[0]
        d = _balance(J)
        aug = np.zeros((3 * n, 3 * n))
        aug[:n, :n] = J * (h * d[:, None] / d[None, :])
        aug[:n, n:2 * n] = aug[n:2 * n, 2 * n:] = np.eye(n)
        X = scipy.linalg.expm(aug)
        back = d[None, :] / d[:, None]
        return X[:n, :n] * back, h * X[:n, n:2 * n] * back, h * X[:n, 2 * n:] * back


    w, h = 6.0e4, 1e-3
    J = np.array([[0.0, -w * w], [1.0, 0.0]])             # velocity first, as the model's state
    E, P, Q = exponential_phis(J, h)
    lam = np.linalg.eigvals(J * h)
    V = np.linalg.eig(J * h)[1]
    f = lambda vals: (V @ np.diag(vals) @ np.linalg.inv(V)).real    # noqa: E731
    np.testing.assert_allclose(E, f(np.exp(lam)), atol=1e-12 * w)
    np.testing.assert_allclose(P, h * f((np.exp(lam) - 1) / lam), atol=1e-12 * w * h)
    np.testing.assert_allclose(Q, h * f((np.exp(lam) - 1 - lam) / lam**2), atol=1e-12 * w * h)
    model = FlexibleModel(load_mechanism(elements=[4, 4, 4], beta=5e-5))
    J, _ = model.jacobian_at_rest(np.array([0.9]))
    for a, b in zip(exponential_phis(J, h), block_exponential(J, h)):
        assert np.abs(a - b).max() < 1e-10 * np.abs(b).max()
