"""The URDF of a mechanism: its tree, its forward kinematics against the ERLS, the node frames."""

import argparse
import io
import math
import os

import numpy as np
import pytest
import yaml
import yourdfpy

from flexmech_ros.cli.common import CliError
from flexmech_ros.cli.urdf_command import add_parser
from flexmech_ros.core import (ConfigurationError, FlexibleModel, JointReadout, Plant,
                               load_description, load_mechanism, static_equilibrium)
from flexmech_ros.core.mechanism import config_dir
from flexmech_ros.urdf import mechanism_urdf, node_transforms

FOURBAR_TREE = {"crank": ("world", "crank_joint", "A"), "coupler": ("crank", "coupler_joint", "B"),
                "rocker": ("world", "rocker_joint", "D")}
#: config -> (link -> (parent, URDF joint, pin at the link frame's origin), configurations q)
SHIPPED = {
    "fourbar.yaml": (FOURBAR_TREE, [-1.5, -0.6, 0.0, 0.9, 2.2]),
    "crank_rocker.yaml": (FOURBAR_TREE, [0.0, 1.6, 3.1, 4.7, 6.0, 8.0]),
    "single_link.yaml": ({"link": ("world", "hub_joint", "A")}, [-2.0, 0.0, 1.0, 3.0]),
    "two_link_arm.yaml": ({"upper_arm": ("world", "shoulder_joint", "A"),
                           "forearm": ("upper_arm", "elbow_joint", "B")},
                          [(0.0, 0.0), (0.7, -1.2), (-2.5, 2.0)]),
    # D, the pin without a state, closes the loop
    "five_bar.yaml": ({"left_crank": ("world", "left_joint", "A"), "left_arm": ("left_crank", "left_elbow_joint", "B"),
                       "right_arm": ("left_arm", "effector_joint", "C"), "right_crank": ("world", "right_joint", "E")},
                      [(1.5707963, -1.5707963), (1.9, -1.3), (1.3, -1.9)]),
}
#: The four-bar with the coupler listed from C to B and the rocker hung from the coupler at C:
#: a child pin at the child's end and a parent frame at its link's end (both frame offsets pi).
REVERSED = ({"crank": ("world", "crank_joint", "A"), "coupler": ("crank", "coupler_joint", "B"),
             "rocker": ("coupler", "c_joint", "C")}, [-1.5, 0.0, 0.9, 2.2])
CASES = dict(SHIPPED, reversed=REVERSED)


def _config(name):
    return os.path.join(config_dir(), name)


def _write(tmp_path, states, reverse_coupler=False):
    """A variant of the four-bar YAML: ``states`` sets (or with None removes) joint states."""
    desc = load_description(_config("fourbar.yaml"))
    for joint, state in states.items():
        if state is None:
            desc["joints"][joint].pop("state", None)
        else:
            desc["joints"][joint]["state"] = state
    if reverse_coupler:
        desc["links"][1].update({"from": "C", "to": "B"})
    path = tmp_path / "variant.yaml"
    path.write_text(yaml.safe_dump({"mechanism": desc}))
    return str(path)


def _case(name, tmp_path, **kw):
    if name == "reversed":
        return load_mechanism(_write(tmp_path, {"C": "c_joint", "D": None}, True), **kw)
    return load_mechanism(_config(name), **kw)


def _load(text):
    return yourdfpy.URDF.load(io.BytesIO(text.encode()), build_scene_graph=True, load_meshes=False)


def _readings(mech, b):
    return JointReadout(mech).read(b, np.zeros_like(b))[0]


def _pose(robot, frame, base="world"):
    """``(origin xy, x axis xy, full 4x4)`` of a frame in the base frame by yourdfpy's FK."""
    T = robot.get_transform(frame, base)
    return T[:2, 3], T[:2, 0], T


def _end_node(mech, link, joint):
    return next(n for n in mech.joint_nodes[joint] if mech.node_link[n] == link.index)


@pytest.mark.parametrize("config", sorted(CASES))
def test_urdf_fk_is_the_erls_at_any_configuration(config, tmp_path):
    tree, qs = CASES[config]
    mech = _case(config, tmp_path)
    robot = _load(mechanism_urdf(mech))
    names = [j[0] for j in mech.joint_states]
    assert robot.actuated_joint_names == names
    assert {j.child: (j.parent, j.name) for j in robot.robot.joints} == {
        link: (parent, joint) for link, (parent, joint, _) in tree.items()}
    kin = FlexibleModel(mech).kin
    for q in qs:
        r = kin.solve(np.atleast_1d(q)).r
        robot.update_cfg(dict(zip(names, _readings(mech, r))))
        for link in mech.links:
            pin = tree[link.name][2]
            other = link.end if pin == link.start else link.start
            a, b = (r[3 * _end_node(mech, link, j):][:2] for j in (pin, other))
            origin, xaxis, T = _pose(robot, link.name)
            np.testing.assert_allclose(origin, a, atol=1e-9, err_msg=f"{config} q={q} {link.name}")
            np.testing.assert_allclose(xaxis, (b - a) / link.length, atol=1e-9,
                                       err_msg=f"{config} q={q} {link.name}")
            np.testing.assert_allclose(T[:3, 2], [0, 0, 1], atol=1e-12)
            assert abs(T[2, 3]) < 1e-12


def _check_node_frames(mech, robot, b, joint_position, prefix=""):
    robot.update_cfg(dict(zip([j[0] for j in mech.joint_states], joint_position)))
    frames = node_transforms(mech, b, joint_position, frame_prefix=prefix)
    assert len(frames) == mech.n_nodes
    for n, (parent, child, x, y, yaw) in enumerate(frames):
        link = mech.links[mech.node_link[n]].name
        assert (parent, child) == (prefix + link, f"{prefix}{link}_node{n + 1}")
        T = robot.get_transform(parent, prefix + "world")
        world = T @ [x, y, 0.0, 1.0]
        np.testing.assert_allclose(world[:2], b[3 * n:3 * n + 2], atol=1e-9, err_msg=child)
        angle = math.atan2(T[1, 0], T[0, 0]) + yaw
        assert abs(math.remainder(angle - b[3 * n + 2], 2 * math.pi)) < 1e-9, child
        assert -math.pi <= yaw <= math.pi


@pytest.mark.parametrize("config", sorted(CASES))
def test_node_frames_give_back_the_deformed_nodes(config, tmp_path):
    mech = _case(config, tmp_path, gravity=True)
    model = FlexibleModel(mech)
    robot = _load(mechanism_urdf(mech, frame_prefix="p/"))
    rng = np.random.default_rng(0)
    for q in CASES[config][1][:3]:
        u_e, _ = static_equilibrium(model, np.atleast_1d(q))
        u = u_e + 1e-3 * rng.standard_normal(mech.n_u)      # gravity sag plus any small field
        r = model.kin.solve(np.atleast_1d(q)).r
        b = r + mech.P @ u
        assert np.max(np.abs(b - r)) > 1e-4
        _check_node_frames(mech, robot, b, _readings(mech, b), prefix="p/")


def test_node_frames_from_the_plant_measurements():
    plant = Plant(gravity=True, prebuild=False)  # starts in the static deflection under gravity
    m = plant.measurements()
    assert np.max(np.abs(m["b"] - m["r"])) > 1e-4
    _check_node_frames(plant.mech, _load(mechanism_urdf(plant.mech)), m["b"], m["joint_position"])


def test_prefix_names_every_frame_and_loops_are_listed():
    mech = load_mechanism(_config("fourbar.yaml"))
    text = mechanism_urdf(mech, frame_prefix="left/", base_frame="map")
    robot = _load(text)
    assert sorted(robot.link_map) == ["left/coupler", "left/crank", "left/map", "left/rocker"]
    assert robot.base_link == "left/map"
    head = text.split("<robot", 1)[0]
    assert "Loop-closing" in head and "pin C (coupler, rocker)" in head
    assert "none" in mechanism_urdf(load_mechanism(_config("single_link.yaml"))).split("<robot")[0]


@pytest.mark.parametrize("states, words", [
    ({"C": "closing_joint"}, ["'rocker'", "2 parents", "closing_joint", "rocker_joint", "remove"]),
    ({"D": None}, ["'rocker'", "no parent", "add a 'state'", "C, D"]),
    ({"A": None}, ["'crank'", "no parent", "pins A"]),
    ({"A": None, "B": None, "D": None}, ["'rocker'", "2 parents", "C_joint", "D_joint"]),
])
def test_a_link_without_exactly_one_parent_is_named(tmp_path, states, words):
    mech = load_mechanism(_write(tmp_path, states))
    with pytest.raises(ConfigurationError) as err:
        mechanism_urdf(mech)
    for word in words:
        assert word in str(err.value)


def _cli(argv):
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_writes_the_urdf(tmp_path, capsys):
    out = tmp_path / "cr.urdf"
    assert _cli(["urdf", "--config", _config("crank_rocker.yaml"), "--frame-prefix", "a/",
                 "--out", str(out)]) == 0
    assert "crank_joint, coupler_joint, rocker_joint" in capsys.readouterr().out
    robot = _load(out.read_text())
    assert robot.actuated_joint_names == ["crank_joint", "coupler_joint", "rocker_joint"]
    assert "a/crank" in robot.link_map


def test_cli_errors(tmp_path):
    with pytest.raises(CliError, match="variant.yaml.*'rocker'.*2 parents"):
        _cli(["urdf", "--config", _write(tmp_path, {"C": "c_joint"}), "--out", str(tmp_path / "x")])
    with pytest.raises(CliError, match="cannot write"):
        _cli(["urdf", "--out", str(tmp_path / "no" / "such" / "x.urdf")])
