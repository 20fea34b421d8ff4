"""A URDF of any mechanism from its YAML, and the frames of its deformed nodes.

The URDF draws the rigid links (the ERLS) in the XY plane. Its movable joints are exactly the
measured joints of the mechanism (``Mechanism.joint_states``, the YAML ``state:`` names), so
``robot_state_publisher`` fed with the plant's ``joint_states`` poses the links.

A closed chain is cut into a tree:

- a ground pin with a state is a joint from the base frame to its link (the first listed there);
- a pin between links with a state is a joint from the first link listed there (the parent)
  to the second (the child); the parent is listed before the child, so the tree has no cycle;
- every link must get exactly one parent that way (else :class:`ConfigurationError`);
- the loop-closing connections are not URDF joints: the pins without a state, and the links at
  a pin with a state beyond the one or two it connects. The URDF lists them in a comment at the
  top. They close in the model, not in the URDF: the URDF poses every link from the joints alone.

The shipped mechanisms: ``fourbar.yaml`` and ``crank_rocker.yaml`` give ``world -> crank``
(``crank_joint``, pin A), ``crank -> coupler`` (``coupler_joint``, pin B) and ``world -> rocker``
(``rocker_joint``, pin D); pin C (coupler, rocker) closes the loop. ``single_link.yaml`` gives
``world -> link`` (``hub_joint``, pin A).

Frames (``P`` the frame prefix): the base ``P<base_frame>`` (the mechanism's world frame), one
frame ``P<link>`` per link, origin at the pin to its parent, x axis along the link pointing
away from that pin, z out of the plane; joint axes are +Z, the joints ``continuous`` (the
readings are multi-turn). A link's frame angle is its nodal rotation at the parent pin, plus pi
where that pin is the link's end: a ground-pin reading is already that angle (the joint origin
sits at the pin, yaw 0); a pin reading is ``theta_child - theta_parent``, so its origin has the
yaw ``offset_child - offset_parent`` and sits at the pin in the parent's frame. With the ERLS
rotations (a rest state) the frames are the rigid link poses at any configuration.

Each node ``i`` (1-based, as in the plant's ``node<i>_s_x`` names) has the frame
``P<link>_node<i>`` under the frame of its link, at the deformed nodal position and rotation
``b``. Nodes are numbered link by link, so a pin has one node per link end (shared
translations, own rotations) and every node belongs to exactly one link.
"""

import math
import xml.etree.ElementTree as ET

import numpy as np

from .core.errors import ConfigurationError


class _Tree:
    """The URDF tree of a mechanism.

    Attributes
    ----------
    parent : list of int or None
        Parent link of each link (None: the base frame).
    joint : list of int
        Index in ``mech.joint_states`` of the joint to each link's parent.
    origin : list of tuple
        ``(x, y, yaw)`` of that joint's origin in the parent frame.
    offset : list of float
        Frame angle minus the link's angle (start to end): 0 or pi.
    loops : list of str
        The loop-closing connections, one line each.
    """

    def __init__(self, mech):
        joint_of = {n: j for j, nodes in mech.joint_nodes.items() for n in nodes}
        n_links = len(mech.links)
        links_of = [[] for _ in range(n_links)]
        for k, (_, a, b, _) in enumerate(mech.joint_states):
            links_of[mech.node_link[a if b is None else b]].append(k)
        for link, ks in zip(mech.links, links_of):
            if len(ks) != 1:
                raise ConfigurationError(self._why(mech, link, ks, joint_of))
        self.joint = [ks[0] for ks in links_of]
        self.parent, self.offset, self.origin = [None] * n_links, [0.0] * n_links, [None] * n_links
        for l in range(n_links):                      # parents are listed before their children
            _, a, b, off = mech.joint_states[self.joint[l]]
            if b is None:
                self.offset[l] = off
                self.origin[l] = (*mech.joints[joint_of[a]]["ground"], 0.0)
            else:
                p = int(mech.node_link[a])
                self.parent[l] = p
                self.offset[l] = math.pi if b == mech.link_nodes[l][-1] else 0.0
                s = mech.node_xi[a] * mech.links[p].length
                x = s if self.offset[p] == 0.0 else mech.links[p].length - s
                self.origin[l] = (x, 0.0, self.offset[l] - self.offset[p])
        used = {n for _, a, b, _ in mech.joint_states for n in (a, b) if n is not None}
        self.loops = []
        for j, nodes in mech.joint_nodes.items():
            kind = "ground pin" if "ground" in mech.joints[j] else "pin"
            free = [mech.links[mech.node_link[n]].name for n in nodes if n not in used]
            if not free or (len(nodes) == 1 and kind == "pin"):
                continue
            names = ", ".join(mech.links[mech.node_link[n]].name for n in nodes)
            self.loops.append(f"{kind} {j} ({names})" if len(free) == len(nodes) else
                              f"{kind} {j} ({names}): {', '.join(free)} not attached there")

    @staticmethod
    def _why(mech, link, ks, joint_of):
        where = f"URDF tree: link '{link.name}'"
        if ks:
            names = ", ".join(f"{mech.joint_states[k][0]} (pin {joint_of[mech.joint_states[k][1]]})"
                              for k in ks)
            return (f"{where} gets {len(ks)} parents, through the state joints {names}; a URDF is "
                    "a tree: remove the 'state' of all but one of these pins in the YAML (the "
                    "others then close the loop)")
        mine = set(mech.link_nodes[link.index])
        pins = [j for j, nodes in mech.joint_nodes.items()
                if ("ground" in mech.joints[j] and nodes[0] in mine)
                or ("ground" not in mech.joints[j] and len(nodes) > 1 and nodes[1] in mine)]
        fix = (f"add a 'state' to one of the pins {', '.join(pins)}" if pins else
               "no pin can give it one: it must be the first link at a ground pin or the second "
               "at a pin between links (links are counted in the order listed)")
        return (f"{where} has no parent: no state joint is a ground pin of it or a pin where it "
                f"is the second link listed; {fix}")

    def poses(self, joint_position):
        """World poses ``(x, y, angle)`` of the link frames for the given joint values."""
        out = []
        for l, (x, y, yaw) in enumerate(self.origin):
            value = float(joint_position[self.joint[l]])
            if self.parent[l] is None:
                out.append((x, y, yaw + value))
            else:
                px, py, pa = out[self.parent[l]]
                c, s = math.cos(pa), math.sin(pa)
                out.append((px + c * x - s * y, py + s * x + c * y, pa + yaw + value))
        return out


def _num(v):
    return repr(float(v))


def _xyz(*v):
    return " ".join(_num(c) for c in v)


def mechanism_urdf(mech, *, frame_prefix="", base_frame="world"):
    """The URDF of a mechanism's rigid links (see the module docstring for the tree).

    Parameters
    ----------
    mech : Mechanism
    frame_prefix : str
        Prefix of every link (frame) name, the base frame's too (two plants' frames apart).
    base_frame : str
        The mechanism's world frame (the ground pins are given in it).

    Returns
    -------
    str
        URDF XML. Each link is a box of the link's length with the square section of its
        ``EA`` and ``EJ`` (side ``sqrt(12 EJ / EA)``), mass ``mu L``; the inertia is a
        slender rod's about its centre (``m L^2 / 12``), lumped masses left out.

    Raises
    ------
    ConfigurationError
        A link gets no parent or two parents from the state joints, or the base frame is
        named like a link.
    """
    tree = _Tree(mech)
    if base_frame in [link.name for link in mech.links]:
        raise ConfigurationError(f"URDF base frame {base_frame!r} is also the name of a link")
    names = [frame_prefix + link.name for link in mech.links]
    robot = ET.Element("robot", name=mech.name)
    ET.SubElement(robot, "link", name=frame_prefix + base_frame)
    for link, name in zip(mech.links, names):
        L, m = link.length, link.mu * link.length
        side = math.sqrt(12.0 * link.EJ / link.EA)
        el = ET.SubElement(robot, "link", name=name)
        inertial = ET.SubElement(el, "inertial")
        ET.SubElement(inertial, "origin", xyz=_xyz(L / 2, 0, 0), rpy="0 0 0")
        ET.SubElement(inertial, "mass", value=_num(m))
        ET.SubElement(inertial, "inertia", ixx=_num(m * side ** 2 / 6), ixy="0", ixz="0",
                      iyy=_num(m * L ** 2 / 12), iyz="0", izz=_num(m * L ** 2 / 12))
        for kind in ("visual", "collision"):
            shape = ET.SubElement(el, kind)
            ET.SubElement(shape, "origin", xyz=_xyz(L / 2, 0, 0), rpy="0 0 0")
            ET.SubElement(ET.SubElement(shape, "geometry"), "box", size=_xyz(L, side, side))
    for k, (jname, *_) in enumerate(mech.joint_states):
        l = tree.joint.index(k)
        p = tree.parent[l]
        x, y, yaw = tree.origin[l]
        joint = ET.SubElement(robot, "joint", name=jname, type="continuous")
        ET.SubElement(joint, "parent", link=frame_prefix + base_frame if p is None else names[p])
        ET.SubElement(joint, "child", link=names[l])
        ET.SubElement(joint, "origin", xyz=_xyz(x, y, 0), rpy=_xyz(0, 0, yaw))
        ET.SubElement(joint, "axis", xyz="0 0 1")
    ET.indent(robot)
    loops = "; ".join(tree.loops) or "none"
    comment = (f"Mechanism {mech.name} by flexmech_ros (flexmech urdf). Movable joints: the "
               f"mechanism's joint states. Loop-closing connections, not URDF joints: {loops}.")
    return ('<?xml version="1.0"?>\n<!-- ' + comment.replace("--", "- -") + " -->\n"
            + ET.tostring(robot, encoding="unicode") + "\n")


def node_transforms(mech, b, joint_position, *, frame_prefix=""):
    """Frames of the deformed nodes, each under the URDF frame of its link.

    Parameters
    ----------
    mech : Mechanism
    b : array_like, shape (n_full,)
        Deformed nodal positions ``x, y, theta`` per node, world frame (``Plant.measurements``).
    joint_position : array_like, shape (n_joints,)
        The joint values published with them (``joint_position``); the link frames are the
        URDF's forward kinematics of these, as ``robot_state_publisher`` computes them.
    frame_prefix : str
        As given to :func:`mechanism_urdf`.

    Returns
    -------
    list of tuple
        ``(parent_frame, child_frame, x, y, yaw)`` per node in node order: the link frame
        ``P<link>``, the node frame ``P<link>_node<i>`` (``i`` 1-based) and the node's position
        [m] and rotation [rad] (in ``(-pi, pi]``) in the link frame.
    """
    b = np.asarray(b, dtype=float)
    poses = _Tree(mech).poses(joint_position)
    out = []
    for n in range(mech.n_nodes):
        link = mech.links[mech.node_link[n]]
        fx, fy, fa = poses[link.index]
        c, s = math.cos(fa), math.sin(fa)
        dx, dy = b[3 * n] - fx, b[3 * n + 1] - fy
        yaw = math.remainder(b[3 * n + 2] - fa, 2 * math.pi)
        out.append((frame_prefix + link.name, f"{frame_prefix}{link.name}_node{n + 1}",
                    c * dx + s * dy, -s * dx + c * dy, yaw))
    return out
