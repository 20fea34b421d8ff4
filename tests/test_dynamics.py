"""Non-linear model: matrix properties, Jacobians, equilibrium, rigid-link limit, bad input."""

import numpy as np
import pytest

from flexmech_ros.core.dynamics import FlexibleModel
from flexmech_ros.core.errors import ConfigurationError, NonFiniteError
from flexmech_ros.core.experiments import simulate
from flexmech_ros.core.linearization import linearize, static_equilibrium
from flexmech_ros.core.mechanism import Mechanism, load_description, load_mechanism, with_overrides

import rigid_fourbar


@pytest.fixture(scope="module", params=[False, True], ids=["no-gravity", "gravity"])
def model(request):
    return FlexibleModel(load_mechanism(gravity=request.param))


def fd_jacobian(model, x, v, steps):
    J = np.zeros((model.n_state, model.n_state))
    for i in range(model.n_state):
        e = np.zeros(model.n_state); e[i] = steps[i]
        J[:, i] = (model.rhs(x + e, v) - model.rhs(x - e, v)) / (2 * steps[i])
    return J


def fd_steps(model):
    n, nu = model.n, model.n_u
    h = np.full(model.n_state, 1e-4)      # velocities (quadratic terms: central FD exact)
    h[n:n + nu] = 1e-7                    # elastic displacements [m]
    h[n + nu:] = 1e-6                     # q [rad]
    return h


@pytest.mark.parametrize("q", [0.0, 0.78, -1.0])
def test_reduced_mass_symmetric_positive_and_erls_is_strain_free(model, q):
    st, T, M, K, MG = model.full_matrices([q])
    np.testing.assert_allclose(M, M.T, atol=1e-15, err_msg="M symmetric")
    np.testing.assert_allclose(K, K.T, atol=1e-6, err_msg="K symmetric")
    W = np.hstack([model.P, st.S])
    assert np.linalg.eigvalsh(W.T @ M @ W).min() > 0, "W^T M W positive definite"
    np.testing.assert_allclose(K @ st.S[:, 0], 0, atol=1e-9 * np.abs(K).max(),
                               err_msg="K S = 0: ERLS motion is rigid (eq. 30 has no K)")


@pytest.mark.parametrize("stiffening", [False, True], ids=["linear-elastic", "geometric-stiffening"])
@pytest.mark.parametrize("q", [0.0, 0.78])
def test_rest_jacobian_against_finite_differences(model, q, stiffening):
    if stiffening:                      # the prestressed Jacobian of the option's terms too
        model = FlexibleModel(load_mechanism(gravity=True, geometric_stiffening=True))
    rng = np.random.default_rng(1)
    u = rng.normal(size=model.n_u) * 1e-5
    v = np.array([0.03])
    x = model.rest_state([q], u)
    Fx, Fv = model.jacobian_at_rest([q], u, v)
    J = fd_jacobian(model, x, v, fd_steps(model))
    scale = np.abs(Fx).max(axis=0)
    rel = np.abs(J - Fx).max(axis=0) / np.where(scale > 0, scale, 1)
    assert rel.max() < 1e-6, f"column {rel.argmax()} ({model.state_names[rel.argmax()]}): rel err {rel.max():.2e}"
    Gfd = (model.rhs(x, v + 1e-3) - model.rhs(x, v - 1e-3)) / 2e-3
    np.testing.assert_allclose(Fv[:, 0], Gfd, rtol=1e-7, atol=1e-9 * np.abs(Gfd).max(), err_msg="G")


def test_velocity_terms_are_quadratic_in_qd(model):
    x = model.rest_state([0.3])
    v = np.zeros(1)
    a0 = model.rhs(x, v)[:model.n]
    x[model.n - 1] = 2.0
    a2 = model.rhs(x, v)[:model.n]
    x[model.n - 1] = 4.0
    a4 = model.rhs(x, v)[:model.n]
    np.testing.assert_allclose(a4 - a0, 4 * (a2 - a0), rtol=1e-7, atol=1e-9 * np.abs(a4 - a0).max(),
                               err_msg="centripetal terms ~ qd^2")


def test_gravity_equilibrium_residual():
    model = FlexibleModel(load_mechanism(gravity=True))
    for q_e in (0.0, 0.78):
        u_e, tau_e = static_equilibrium(model, [q_e])
        res = model.rhs(model.rest_state([q_e], u_e), tau_e)
        assert np.abs(res).max() < 1e-9, f"q_e={q_e}: residual {np.abs(res).max():.2e}"
    assert abs(tau_e[0]) > 0.1, "holding torque under gravity is not small"


def test_holding_torque_matches_rigid_virtual_work():
    # tau_e = -S^T f_g: the potential energy slope of the rigid ERLS (u_e only changes it slightly).
    model = FlexibleModel(load_mechanism(gravity=True, stiffness_scale=1e6))
    q, h, g = 0.78, 1e-6, 9.81

    def potential(q):
        B, C = rigid_fourbar.positions(q)
        m = rigid_fourbar.MU
        D = rigid_fourbar.D
        return g * (m * rigid_fourbar.L1 * B[1] / 2 + m * rigid_fourbar.L2 * (B[1] + C[1]) / 2
                    + m * rigid_fourbar.L3 * (C[1] + D[1]) / 2 + rigid_fourbar.MB * B[1] + rigid_fourbar.MC * C[1])
    expected = (potential(q + h) - potential(q - h)) / (2 * h)
    _, tau_e = static_equilibrium(model, [q])
    np.testing.assert_allclose(tau_e[0], expected, rtol=1e-6, err_msg="holding torque")


def test_rigid_link_limit_matches_independent_rigid_fourbar():
    # EJ, EA x 1e6: the crank response to the E1 pulse equals a rigid four-bar (Lagrange).
    res = simulate("E1", stiffness_scale=1e6, t_end=0.5)
    t = res["t"]
    q_rigid = rigid_fourbar.simulate_pulse(t)
    err = np.abs(res["q"] - q_rigid).max()
    assert err < 1e-5, f"max |q_flexible - q_rigid| = {err:.2e} rad"


def test_nonfinite_state_or_input_rejected(model):
    x = model.rest_state([0.0])
    with pytest.raises(NonFiniteError, match="input v"):
        model.rhs(x, np.array([np.nan]))
    x[0] = np.inf
    with pytest.raises(NonFiniteError, match="state x"):
        model.rhs(x, np.zeros(1))


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["links"][0].update(length=-0.36), r"link 'crank' length \[m\] must be finite and > 0"),
    (lambda d: d["links"][1].update(EJ=0.0), r"link 'coupler' EJ \[N m\^2\] must be"),
    (lambda d: d["point_masses"][0].update(mass=-1), r"point mass .* must be"),
    (lambda d: d["links"][2].update(to="E"), r"'to' joint 'E' is not a declared joint"),
    (lambda d: d["erls_zero"].clear(), r"erls_zero must list 1"),
    (lambda d: d["joints"]["D"].update(ground=[0.0]), r"joint D ground must be \[x, y\]"),
    (lambda d: d["links"][0].update(elements=0), r"elements must be an integer >= 1"),
], ids=["negative-length", "zero-stiffness", "negative-mass", "unknown-joint", "no-erls", "bad-point",
        "zero-elements"])
def test_invalid_mechanism_rejected_with_reason(edit, message):
    desc = load_description()
    edit(desc)
    with pytest.raises(ConfigurationError, match=message):
        Mechanism(desc)


def test_wrong_element_count_rejected():
    with pytest.raises(ConfigurationError, match="elements per link: got 2 values"):
        with_overrides(load_description(), elements=[1, 2])


def test_linearized_model_is_marginally_stable_without_gravity():
    lin = linearize(FlexibleModel(load_mechanism()), [0.0])
    eig = np.linalg.eigvals(lin.F)
    assert np.abs(eig.real).max() < 1e-6 * np.abs(eig).max(), "undamped: eigenvalues on the imaginary axis"


def test_linear_outputs_match_the_nonlinear_positions():
    model = FlexibleModel(load_mechanism(gravity=True))
    lin = linearize(model, [0.78])
    rng = np.random.default_rng(5)
    dx = np.zeros_like(lin.x_e)
    dx[model.n:] = rng.normal(size=model.n) * 1e-6        # small displacement and crank rotation
    x = lin.x_e + dx
    st = model.kin.solve(x[model.n + model.n_u:])
    b = st.r + model.P @ x[model.n:model.n + model.n_u]
    y = lin.y_e + lin.H @ dx
    for node in (2, 5, 7):
        k = lin.output_names.index(f"x({node})")
        np.testing.assert_allclose(y[k:k + 2], b[3 * node - 3:3 * node - 1], atol=1e-11,
                                   err_msg=f"node {node} position, first order")
    k = lin.output_names.index("shaft_angle")
    np.testing.assert_allclose(y[k], b[2], atol=1e-11, err_msg="shaft angle q + theta_1")
