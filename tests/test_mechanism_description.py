"""The mechanism description: inputs between links, joint states by name."""

import copy

import numpy as np
import pytest

from flexmech_ros.core.errors import ConfigurationError
from flexmech_ros.core.mechanism import Mechanism, load_description

ARM = {
    "name": "two_link_arm",
    "material": {"EJ": 20.142, "EA": 6.714e6, "mu": 0.272},
    "joints": {"S": {"ground": [0.0, 0.0], "state": "shoulder"},
               "E": {"guess": [0.4, 0.0], "state": "elbow"},
               "T": {"guess": [0.7, 0.0]}},
    "links": [{"name": "upper", "from": "S", "to": "E", "length": 0.4, "elements": 2},
              {"name": "fore", "from": "E", "to": "T", "length": 0.3, "elements": 2}],
    "free_coordinates": [{"name": "q1", "link": "upper"}, {"name": "q2", "link": "fore"}],
    "reference_q": [0.0, 0.0],
    "erls_zero": [{"link": "upper", "end": "start", "component": "theta"},
                  {"link": "fore", "end": "start", "component": "theta"}],
    "inputs": [{"name": "shoulder", "link": "upper", "end": "start"},
               {"name": "elbow", "link": "fore", "end": "start",
                "reaction": {"link": "upper", "end": "end"}}],
}


def test_elbow_motor_acts_on_one_link_and_reacts_on_the_other():
    mech = Mechanism(copy.deepcopy(ARM))
    B = mech.input_matrix
    upper, fore = mech.link_nodes
    assert B[3 * upper[0] + 2, 0] == 1.0 and np.count_nonzero(B[:, 0]) == 1
    assert B[3 * fore[0] + 2, 1] == 1.0 and B[3 * upper[-1] + 2, 1] == -1.0
    assert np.count_nonzero(B[:, 1]) == 2
    assert [j[0] for j in mech.joint_states] == ["shoulder", "elbow"]


def test_reaction_must_be_another_link_at_the_same_pin():
    desc = copy.deepcopy(ARM)
    desc["inputs"][1]["reaction"] = {"link": "upper", "end": "start"}
    with pytest.raises(ConfigurationError, match="reaction"):
        Mechanism(desc)


def test_fourbar_keeps_its_joint_names():
    mech = Mechanism(load_description())
    assert [j[0] for j in mech.joint_states] == ["crank_joint", "coupler_joint", "rocker_joint"]
