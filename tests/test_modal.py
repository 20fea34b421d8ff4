"""Modal analysis through the whole mechanism machinery (ERLS, reduction, DOF maps)."""

import numpy as np
import pytest

from flexmech_ros.core.dynamics import FlexibleModel
from flexmech_ros.core.mechanism import Mechanism
from flexmech_ros.core.modal import modal_analysis
from flexmech_ros.cli.commands import modes

L, EJ, MU = 0.636, 20.142, 0.272


def single_link(n_el):
    """A one-link 'mechanism' pinned at A; the ERLS follows the root tangent (theta(1) = 0)."""
    return Mechanism({
        "material": {"EJ": EJ, "EA": 6.714e6, "mu": MU},
        "joints": {"A": {"ground": [0, 0]}, "T": {"guess": [L, 0]}},
        "links": [{"name": "beam", "from": "A", "to": "T", "length": L, "elements": n_el}],
        "free_coordinates": [{"name": "q", "link": "beam"}],
        "erls_zero": [{"link": "beam", "end": "start", "component": "theta"}],
        "inputs": [{"name": "tau", "link": "beam", "end": "start"}],
    })


def eb_hz(beta_l):
    return np.asarray(beta_l) ** 2 * np.sqrt(EJ / (MU * L**4)) / (2 * np.pi)


def bending_only(modes):
    """Drop axial modes: at q = 0 the link lies along X, so axial modes are mostly s_x."""
    sx = [i for i, n in enumerate(modes.names) if n.startswith("s_x")]
    sy = [i for i, n in enumerate(modes.names) if n.startswith("s_y")]
    keep = [k for k in range(modes.shapes.shape[1])
            if np.linalg.norm(modes.shapes[sx, k]) < np.linalg.norm(modes.shapes[sy, k])]
    return modes.frequencies_hz[keep]


def test_clamped_link_is_a_cantilever():
    model = FlexibleModel(single_link(8))
    f = bending_only(modal_analysis(model, [0.0], clamp_crank=True))[:3]
    exact = eb_hz([1.875104, 4.694091, 7.854757])
    np.testing.assert_array_less(np.abs(f / exact - 1), 5e-3, err_msg=f"{f} vs {exact}")


def test_free_link_is_a_pinned_free_beam():
    # The ERLS rigid mode couples to the elastic ones through W^T M W: pinned-free beam,
    # beta L = 3.9266, 7.0686, 10.2102 (plus the rigid rotation, left out).
    model = FlexibleModel(single_link(8))
    f = bending_only(modal_analysis(model, [0.0]))[:3]
    exact = eb_hz([3.926602, 7.068583, 10.210176])
    np.testing.assert_array_less(np.abs(f / exact - 1), 5e-3, err_msg=f"{f} vs {exact}")


@pytest.mark.parametrize("clamped", [False, True], ids=["free", "clamped"])
def test_fourbar_frequencies_converge_under_refinement(clamped):
    f = [np.array(modes(q=0.0, clamp_crank=clamped, elements=[n] * 3, count=6)["frequencies_hz"])
         for n in (2, 4, 8, 16)]
    d = [np.abs(f[k + 1] / f[k] - 1).max() for k in range(3)]
    assert d[2] < d[1] < d[0], f"successive relative changes {d} must shrink"
    assert d[2] < 2e-3, f"16 vs 8 elements per link differ by {d[2]:.2%}"


def test_paper_mesh_is_close_to_converged():
    paper = np.array(modes(q=0.0, elements=[1, 2, 2], count=3)["frequencies_hz"])
    fine = np.array(modes(q=0.0, elements=[8, 8, 8], count=3)["frequencies_hz"])
    np.testing.assert_allclose(paper, fine, rtol=0.03, err_msg="first 3 modes of the 1,2,2 mesh")
