"""Beam element against Euler-Bernoulli theory and FE properties."""

import numpy as np
import pytest
import scipy.linalg

from flexmech_ros.core.beam import BeamElement, assemble_straight_beam, rotation, shape_functions

# One link of the four-bar: the rocker.
L, EJ, EA, MU = 0.636, 20.142, 6.714e6, 0.272


def eb_frequency(beta_l, length=L):
    """Euler-Bernoulli: omega = (beta L)^2 sqrt(EJ / (mu L^4)) [rad/s] -> Hz."""
    return beta_l**2 * np.sqrt(EJ / (MU * length**4)) / (2 * np.pi)


def bending_frequencies(n_el, bc):
    M, K = assemble_straight_beam(n_el, L, EJ, EA, MU)
    n = M.shape[0]
    fixed = {"clamped-free": [0, 1, 2], "pinned-pinned": [0, 1, n - 3, n - 2]}[bc]
    free = [d for d in range(n) if d not in fixed]
    lam, vec = scipy.linalg.eigh(K[np.ix_(free, free)], M[np.ix_(free, free)])
    # keep bending modes: mode shapes dominated by transverse (y) DOFs
    ydofs = [k for k, d in enumerate(free) if d % 3 == 1]
    xdofs = [k for k, d in enumerate(free) if d % 3 == 0]
    bending = [i for i in range(len(lam))
               if np.linalg.norm(vec[ydofs, i]) > np.linalg.norm(vec[xdofs, i])]
    return np.sqrt(lam[bending]) / (2 * np.pi)


@pytest.mark.parametrize("bc, beta_l", [
    ("clamped-free", (1.875104, 4.694091, 7.854757)),
    ("pinned-pinned", (np.pi, 2 * np.pi, 3 * np.pi)),
], ids=["clamped-free", "pinned-pinned"])
def test_first_three_frequencies_with_8_elements(bc, beta_l):
    f = bending_frequencies(8, bc)[:3]
    exact = eb_frequency(np.array(beta_l))
    np.testing.assert_array_less(np.abs(f / exact - 1), 5e-3,
                                 err_msg=f"{bc}: FE {f} Hz vs Euler-Bernoulli {exact} Hz")


def test_frequency_converges_at_fourth_order():
    # Consistent Hermite elements: frequency error ~ h^4 (log-log slope ~ -4).
    ns = np.array([2, 4, 8, 16])
    exact = eb_frequency(1.875104)
    err = np.array([bending_frequencies(n, "clamped-free")[0] / exact - 1 for n in ns])
    slope = np.polyfit(np.log(ns), np.log(np.abs(err)), 1)[0]
    assert slope < -3.5, f"convergence slope {slope:.2f}, errors {err}"


def test_static_tip_deflection():
    # Cantilever with tip load P: delta = P L^3 / (3 EJ), exact for cubic elements.
    M, K = assemble_straight_beam(4, L, EJ, EA, MU)
    free = list(range(3, K.shape[0]))
    f = np.zeros(K.shape[0]); f[-2] = 1.0
    u = np.linalg.solve(K[np.ix_(free, free)], f[free])
    np.testing.assert_allclose(u[-2], L**3 / (3 * EJ), rtol=1e-10, err_msg="tip deflection")


def test_total_mass_and_matrix_properties():
    M, K = assemble_straight_beam(5, L, EJ, EA, MU)
    translation = np.zeros(M.shape[0]); translation[0::3] = 1.0
    np.testing.assert_allclose(translation @ M @ translation, MU * L, rtol=1e-12, err_msg="total mass")
    np.testing.assert_allclose(M, M.T, atol=0, err_msg="M symmetric")
    np.testing.assert_allclose(K, K.T, atol=0, err_msg="K symmetric")
    assert np.linalg.eigvalsh(M).min() > 0, "M positive definite"
    lam = np.linalg.eigvalsh(K)
    assert np.sum(lam < 1e-9 * lam.max()) == 3, "K has exactly the 3 planar rigid-body modes"


@pytest.mark.parametrize("phi", [0.0, 0.7, -2.3])
def test_rigid_body_motion_has_no_strain_energy(phi):
    el = BeamElement(0.3, EJ, EA, MU)
    T = rotation(phi)
    a = np.array([0.1, -0.2])          # rigid motion: translation + small rotation w
    w = 0.05
    xb = 0.3 * np.array([np.cos(phi), np.sin(phi)])
    u = np.array([a[0], a[1], w, a[0] - w * xb[1], a[1] + w * xb[0], w])
    ul = T @ u
    assert abs(ul @ el.K @ ul) < 1e-9 * EA * 1e-4, "strain energy of a rigid motion"


def test_mass_matrix_equals_shape_function_integral():
    el = BeamElement(0.264, EJ, EA, MU)
    M_quad = el.integrate(lambda N: N.T @ N) * MU
    np.testing.assert_allclose(el.M, M_quad, rtol=1e-12, atol=1e-15, err_msg="closed form vs quadrature")
    np.testing.assert_allclose(el.G[:, :] + el.G.T + el.M @ _jhat() + (el.M @ _jhat()).T, 0, atol=1e-14,
                               err_msg="N^T J N part of G is antisymmetric")


def _jhat():
    from flexmech_ros.core.beam import J_HAT
    return J_HAT


def test_shape_functions_interpolate_nodes():
    n0, n1 = shape_functions(0.0, 0.5), shape_functions(1.0, 0.5)
    np.testing.assert_allclose(n0[:, [0, 1]], np.eye(2), err_msg="node a")
    np.testing.assert_allclose(n1[:, [3, 4]], np.eye(2), err_msg="node b")


@pytest.mark.parametrize("bad", [dict(length=-1.0), dict(EJ=0.0), dict(mu=float("nan")), dict(EA="x")],
                         ids=["negative-length", "zero-EJ", "nan-mass", "text-EA"])
def test_bad_element_data_rejected(bad):
    args = dict(length=0.3, EJ=EJ, EA=EA, mu=MU) | bad
    with pytest.raises(ValueError, match=r"must be"):
        BeamElement(**args)
