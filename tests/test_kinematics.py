"""ERLS kinematics: position, sensitivity S (eq. 11), dS/dq (eq. 13), errors; each in numpy and
in the compiled kernels (the same results, the same errors)."""

import numpy as np
import pytest
import scipy.optimize

from flexmech_ros.core import kernels
from flexmech_ros.core.errors import AssemblyError, SingularERLSError
from flexmech_ros.core.kinematics import ErlsKinematics
from flexmech_ros.core.mechanism import load_mechanism

import rigid_fourbar


PATHS = pytest.mark.parametrize("compiled", [False, True], ids=["numpy", "compiled"])


def make_kin(compiled):
    kin = ErlsKinematics(load_mechanism())
    if compiled and not kernels.available("terms"):
        pytest.skip("numba is not installed")
    kin.compiled = compiled
    return kin


@pytest.fixture(scope="module", params=[False, True], ids=["numpy", "compiled"])
def kin(request):
    return make_kin(request.param)


def node_xy(st, node):
    return st.r[3 * (node - 1):3 * (node - 1) + 2]


def test_spec_configuration_at_q0(kin):
    st = kin.solve([0.0])
    np.testing.assert_allclose(node_xy(st, 5), [0.104832, 0.462248], atol=1e-6, err_msg="C at q = 0")
    np.testing.assert_allclose(node_xy(st, 2), node_xy(st, 3), atol=1e-14, err_msg="B shared by links 1, 2")
    np.testing.assert_allclose(node_xy(st, 8), [-0.332, 0.0], atol=1e-14, err_msg="D on the ground")


@pytest.mark.parametrize("q", [-1.5, -0.4, 0.0, 0.78, 1.6, 2.3])
def test_positions_match_closed_form_branch(kin, q):
    B, C = rigid_fourbar.positions(q)
    st = kin.solve([q])
    np.testing.assert_allclose(node_xy(st, 2), B, atol=1e-12, err_msg=f"B at q={q}")
    np.testing.assert_allclose(node_xy(st, 5), C, atol=1e-12, err_msg=f"C at q={q}")


@pytest.mark.parametrize("q", [-1.2, 0.0, 0.78, 2.0])
def test_sensitivity_and_its_derivative_against_finite_differences(kin, q):
    h = 1e-6
    st = kin.solve([q])
    rp, rm = kin.solve([q + h]), kin.solve([q - h])
    np.testing.assert_allclose(st.S[:, 0], (rp.r - rm.r) / (2 * h), atol=1e-8, err_msg="S = dr/dq")
    np.testing.assert_allclose(st.dS[:, 0, 0], (rp.S[:, 0] - rm.S[:, 0]) / (2 * h), atol=1e-7,
                               err_msg="dS/dq")


def test_cannot_assemble_beyond_the_limit(kin):
    with pytest.raises(AssemblyError, match=r"cannot be assembled at q=.*joint C"):
        kin.solve([2.9])
    kin.reset()
    assert np.isfinite(kin.solve([2.8]).r).all(), "still assembles just inside |q| < 2.838"


@PATHS
@pytest.mark.parametrize("bracket", [(-1.9, -1.6), (2.4, 2.7)], ids=["q=-1.78", "q=2.55"])
def test_singular_erls_is_reported(bracket, compiled):
    # S0 = dC_x/dq vanishes there: find the root with the closed-form four-bar.
    cx = lambda q: (rigid_fourbar.positions(q + 1e-7)[1][0] - rigid_fourbar.positions(q - 1e-7)[1][0]) / 2e-7
    q_star = scipy.optimize.brentq(cx, *bracket)
    kin = make_kin(compiled)
    with pytest.raises(SingularERLSError, match=r"s_x\(5\) = 0\) is singular"):
        kin.solve([q_star])


def test_branch_is_followed_continuously(kin):
    c0 = node_xy(kin.solve([0.0]), 5).copy()
    kin.solve([2.0]); kin.solve([-1.5])
    np.testing.assert_allclose(node_xy(kin.solve([0.0]), 5), c0, atol=1e-12, err_msg="same branch")


def test_nan_q_rejected(kin):
    with pytest.raises(AssemblyError, match="finite"):
        kin.solve([float("nan")])
