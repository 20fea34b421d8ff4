"""The physics core and the model CLI never import rclpy; the core exports its API flat."""

import subprocess
import sys


def test_core_and_cli_do_not_import_rclpy():
    code = ("import sys, flexmech_ros.core, flexmech_ros.core.experiments, flexmech_ros.cli.commands; "
            "assert 'rclpy' not in sys.modules, 'rclpy imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_core_exports_its_public_api():
    import flexmech_ros.core as core

    missing = [name for name in core.__all__ if not hasattr(core, name)]
    assert not missing, f"__all__ names missing: {missing}"
    assert isinstance(core.NonlinearSystem(core.FlexibleModel(core.load_mechanism())), core.System)


def test_plant_from_a_mechanism_object():
    from flexmech_ros.core import ConfigurationError, Plant, load_mechanism

    mech = load_mechanism(elements=[2, 2, 2])
    plant = Plant(mechanism=mech)
    assert [link.n_elements for link in plant.mech.links] == [2, 2, 2]
    # the mechanism's own gravity and damping hold unless the Plant is given others (they were
    # switched off by the Plant's defaults: found comparing a falling arm with Exudyn)
    heavy = Plant(mechanism=load_mechanism(elements=[2, 2, 2], gravity=True, beta=1e-5), prebuild=False)
    assert heavy.mech.gravity_on and heavy.mech.beta == 1e-5 and heavy.mech.alpha == 0.0
    assert heavy.x[heavy.mech.n_q:].any(), "with gravity it starts in its static deflection"
    light = Plant(mechanism=heavy.mech, gravity=False, beta=0.0, prebuild=False)
    assert not light.mech.gravity_on and light.mech.beta == 0.0
    assert plant.joint_names == ["crank_joint", "coupler_joint", "rocker_joint"]
    try:
        Plant(mechanism=mech, config="x.yaml")
    except ConfigurationError as exc:
        assert "not both" in str(exc)
    else:
        raise AssertionError("a mechanism and a config file were both accepted")
