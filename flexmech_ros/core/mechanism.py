"""Description of a planar flexible-link mechanism: links, joints, nodes, DOFs.

A mechanism is a set of straight links, each meshed with ``elements`` beam
elements, whose ends meet at revolute joints (pins between link ends, or pins
to the ground). Nodes are numbered link by link from the link's start; each
node carries the world-frame elastic displacements ``[s_x, s_y, theta]``.
At a pin the translations of all nodes are one DOF, the rotations stay
independent; at a ground pin the translations are zero; the DOFs listed in
``erls_zero`` are zero by the ERLS definition (eq. (15)).

The description is a plain dict (usually from YAML, see
``config/fourbar.yaml``); :class:`Mechanism` validates it and derives the DOF
numbering used by kinematics and dynamics.
"""

import contextlib
import contextvars
import copy
import difflib
import os
import sys

import numpy as np

from .errors import ConfigurationError, require_nonnegative, require_positive

COMPONENTS = {"x": 0, "y": 1, "theta": 2}

_NODE = ("joint", "link", "end")
#: Allowed keys of every mapping of a mechanism description (strict: anything else is an error).
SCHEMA = {
    "mechanism": ("name", "material", "joints", "links", "free_coordinates", "reference_q",
                  "erls_zero", "point_masses", "rotary_inertias", "inputs", "gravity", "damping",
                  "geometric_stiffening"),
    "material": ("EJ", "EA", "mu"),
    "joints.*": ("ground", "guess", "state", "stop"),
    "joints.*.stop": ("lower", "upper", "stiffness", "damping"),
    "links[]": ("name", "from", "to", "length", "elements", "EJ", "EA", "mu"),
    "free_coordinates[]": ("name", "link"),
    "erls_zero[]": _NODE + ("component",),
    "point_masses[]": _NODE + ("mass",),
    "rotary_inertias[]": _NODE + ("inertia",),
    "inputs[]": ("name",) + _NODE + ("reaction",),
    "inputs[].reaction": ("link", "end", "joint"),
    "gravity": ("enabled", "g"),
    "damping": ("alpha", "beta"),
}


#: The unknown keys noted within :func:`every_unknown_key` (None: outside, they raise).
_UNKNOWN = contextvars.ContextVar("flexmech_unknown_keys", default=None)


def check_keys(where, value, allowed):
    """``value`` is a mapping of ``allowed`` keys only, else :class:`ConfigurationError` naming
    ``where`` and every unknown key (within :func:`every_unknown_key`: noted, the unknown keys
    ignored, and raised with the others at its end)."""
    if not isinstance(value, dict):
        raise ConfigurationError(f"{where} must be a mapping, got {type(value).__name__} {value!r}")
    unknown = [k for k in value if k not in allowed]
    if unknown:
        what = "key" if len(unknown) == 1 else "keys"
        near = [(k, m[0]) for k in unknown
                if (m := difflib.get_close_matches(str(k), [str(a) for a in allowed], n=1))]
        hint = "" if not near else " - did you mean " + (
            repr(near[0][1]) if len(unknown) == 1 else ", ".join(f"{m!r} for {k!r}" for k, m in near)) + "?"
        message = f"{where}: unknown {what} {', '.join(map(repr, unknown))} (allowed: {', '.join(allowed)}){hint}"
        noted = _UNKNOWN.get()
        if noted is None:
            raise ConfigurationError(message)
        noted.append(message)


@contextlib.contextmanager
def every_unknown_key():
    """Within it :func:`check_keys` notes unknown keys and the reading goes on past them; at its
    end one :class:`ConfigurationError` names them all, at every level of the file (with the
    error that stopped the reading, if one did), not one level per attempt."""
    noted = []
    token = _UNKNOWN.set(noted)
    try:
        yield
    except ConfigurationError as exc:
        if noted:
            raise ConfigurationError("; ".join([*noted, str(exc)])) from None
        raise
    finally:
        _UNKNOWN.reset(token)
    if noted:
        raise ConfigurationError("; ".join(noted))


@every_unknown_key()
def validate_keys(desc):
    """Reject unknown keys anywhere in a description, naming each one's path and the allowed
    names (all of them in one error)."""
    check_keys("mechanism", desc, SCHEMA["mechanism"])
    for key in ("material", "gravity", "damping"):
        if desc.get(key) is not None:
            check_keys(f"mechanism.{key}", desc[key], SCHEMA[key])
    joints = desc.get("joints")
    if isinstance(joints, dict):
        for name, spec in joints.items():
            check_keys(f"mechanism.joints.{name}", spec or {}, SCHEMA["joints.*"])
            if (spec or {}).get("stop") is not None:
                check_keys(f"mechanism.joints.{name}.stop", spec["stop"], SCHEMA["joints.*.stop"])
    for key in ("links", "free_coordinates", "erls_zero", "point_masses", "rotary_inertias", "inputs"):
        items = desc.get(key)
        if items is None:
            continue
        if not isinstance(items, list):
            raise ConfigurationError(f"mechanism.{key} must be a list, got {type(items).__name__}")
        for i, item in enumerate(items):
            check_keys(f"mechanism.{key}[{i}]", item, SCHEMA[f"{key}[]"])
            if key == "inputs" and item.get("reaction") is not None:
                check_keys(f"mechanism.inputs[{i}].reaction", item["reaction"],
                            SCHEMA["inputs[].reaction"])


class EndStopSpec:
    """A mechanical end stop of a measured joint (see :mod:`flexmech_ros.core.stops`): the
    joint's angle is limited to ``[lower, upper]`` [rad] (its ``joint_states`` convention);
    ``stiffness`` [N m/rad] and ``damping`` [N m s/rad], None where the YAML leaves them to the
    defaults."""

    __slots__ = ("joint", "name", "lower", "upper", "stiffness", "damping", "offset")

    def __init__(self, joint, name, lower, upper, stiffness, damping, offset):
        self.joint, self.name, self.lower, self.upper = joint, name, lower, upper
        self.stiffness, self.damping, self.offset = stiffness, damping, offset


def _number(what, value):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise ConfigurationError(f"{what} must be a finite number, got {value!r}")
    return float(value)


def config_dir():
    """The package's ``config/`` folder: the source tree's, or ``share/flexmech_ros/config``."""
    here = os.path.dirname(os.path.abspath(__file__))
    candidates = [os.path.join(here, "..", "..", "config"),
                  os.path.join(sys.prefix, "share", "flexmech_ros", "config")]
    prefixes = os.environ.get("AMENT_PREFIX_PATH", "")
    candidates += [os.path.join(p, "share", "flexmech_ros", "config") for p in prefixes.split(os.pathsep) if p]
    for candidate in candidates:
        if os.path.isfile(os.path.join(candidate, "fourbar.yaml")):
            return os.path.normpath(candidate)
    raise ConfigurationError("flexmech_ros config/ folder (fourbar.yaml) not found; "
                             f"looked in {candidates}")


def default_config_path():
    """Path of the package's ``fourbar.yaml`` (the paper's four-bar)."""
    return os.path.join(config_dir(), "fourbar.yaml")


def read_yaml(path, what):
    """The document of a YAML file; a :class:`ConfigurationError` naming ``what`` (e.g.
    ``'scenario'``) and the path when it cannot be read or is not valid YAML."""
    import yaml

    try:
        with open(path, encoding="utf-8") as fh:
            return yaml.safe_load(fh)
    except OSError as exc:
        raise ConfigurationError(f"cannot read {what} {path}: {exc}") from None
    except yaml.YAMLError as exc:
        flat = " ".join(str(exc).split())
        raise ConfigurationError(f"{what} {path} is not valid YAML: {flat}") from None


def load_description(path=None):
    """Read a mechanism description (the ``mechanism:`` mapping) from YAML."""
    path = path or default_config_path()
    data = read_yaml(path, "mechanism config")
    if not isinstance(data, dict) or not isinstance(data.get("mechanism"), dict):
        raise ConfigurationError(f"{path}: expected a top-level 'mechanism:' mapping")
    extra = [k for k in data if k != "mechanism"]
    if extra:
        raise ConfigurationError(f"{path}: unknown top-level key {extra[0]!r} (allowed: mechanism)")
    try:
        validate_keys(data["mechanism"])
    except ConfigurationError as exc:
        raise ConfigurationError(f"{path}: {exc}") from None
    return data["mechanism"]


def load_mechanism(path=None, *, elements=None, gravity=None, alpha=None, beta=None,
                   stiffness_scale=None, geometric_stiffening=None):
    """Load a :class:`Mechanism` from YAML, optionally overriding a few settings.

    Parameters
    ----------
    path : str, optional
        YAML file; the paper's four-bar when omitted.
    elements : sequence of int, optional
        Elements per link, in link order.
    gravity : bool, optional
        Switch gravity on or off.
    alpha, beta : float, optional
        Rayleigh damping coefficients [1/s], [s].
    stiffness_scale : float, optional
        Multiply EJ and EA of every link (the rigid-link limit uses 1e6).
    geometric_stiffening : bool, optional
        Switch the axial-bending coupling of :meth:`FlexibleModel.geometric_force` on or off.
    """
    path = path or default_config_path()
    desc = load_description(path)
    try:
        return Mechanism(with_overrides(desc, elements=elements, gravity=gravity, alpha=alpha,
                                        beta=beta, stiffness_scale=stiffness_scale,
                                        geometric_stiffening=geometric_stiffening))
    except ConfigurationError as exc:
        raise ConfigurationError(f"{path}: {exc}") from None


def with_overrides(desc, *, elements=None, gravity=None, alpha=None, beta=None,
                   stiffness_scale=None, geometric_stiffening=None, payload=None):
    """Copy of a description dict with the given settings replaced.

    ``payload``: ``{'joint': name, 'mass': kg}``, a point mass added at a joint (to any there).
    """
    desc = copy.deepcopy(desc)
    if payload:
        if not isinstance(payload, dict) or set(payload) != {"joint", "mass"}:
            raise ConfigurationError(f"payload must be a mapping with the keys joint and mass, got {payload!r}")
        if payload["joint"] not in (desc.get("joints") or {}):
            raise ConfigurationError(f"payload: joint {payload['joint']!r} is not a joint of the mechanism "
                                     f"(joints: {', '.join(desc.get('joints') or {})})")
        desc["point_masses"] = list(desc.get("point_masses") or []) + [dict(payload)]
    if geometric_stiffening is not None:
        desc["geometric_stiffening"] = bool(geometric_stiffening)
    if elements is not None:
        elements = list(elements)
        if len(elements) != len(desc.get("links", [])):
            raise ConfigurationError(
                f"elements per link: got {len(elements)} values {elements}, the mechanism has "
                f"{len(desc.get('links', []))} links")
        for link, n in zip(desc["links"], elements):
            link["elements"] = n
    if gravity is not None:
        desc.setdefault("gravity", {})["enabled"] = bool(gravity)
    if alpha is not None:
        desc.setdefault("damping", {})["alpha"] = alpha
    if beta is not None:
        desc.setdefault("damping", {})["beta"] = beta
    if stiffness_scale is not None:
        scale = require_positive("stiffness_scale", stiffness_scale)
        mat = desc.setdefault("material", {})
        for link in desc["links"]:
            for key in ("EJ", "EA"):
                link[key] = scale * float(link.get(key, mat.get(key, float("nan"))))
    return desc


def _point(name, value):
    try:
        p = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigurationError(f"{name} must be [x, y] in m, got {value!r}") from None
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise ConfigurationError(f"{name} must be [x, y] in m, got {value!r}")
    return p


class Link:
    """One straight flexible link: geometry, section properties, mesh."""

    def __init__(self, index, spec, material, joints):
        self.index = index
        self.name = str(spec.get("name", f"link{index + 1}"))
        where = f"link '{self.name}'"
        self.start = spec.get("from")
        self.end = spec.get("to")
        for key, joint in (("from", self.start), ("to", self.end)):
            if joint not in joints:
                raise ConfigurationError(f"{where}: '{key}' joint {joint!r} is not a declared joint")
        if self.start == self.end:
            raise ConfigurationError(f"{where}: starts and ends at the same joint {self.start!r}")
        self.length = require_positive(f"{where} length [m]", spec.get("length"))
        n = spec.get("elements", 1)
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ConfigurationError(f"{where}: elements must be an integer >= 1, got {n!r}")
        self.n_elements = int(n)
        self.EJ = require_positive(f"{where} EJ [N m^2]", spec.get("EJ", material.get("EJ")))
        self.EA = require_positive(f"{where} EA [N]", spec.get("EA", material.get("EA")))
        self.mu = require_positive(f"{where} distributed mass mu [kg/m]",
                                   spec.get("mu", material.get("mu")))


class Mechanism:
    """Validated mechanism with its node and DOF numbering.

    Attributes
    ----------
    links : list of Link
    n_nodes : int
        Number of FE nodes (``sum(elements + 1)`` over links).
    n_full : int
        World-frame elastic DOFs before constraints, ``3 n_nodes``.
    dofmap : ndarray of int, shape (n_full,)
        Independent elastic DOF index of each full DOF, -1 where it is zero.
    n_u : int
        Independent elastic DOFs.
    independent_dofs : ndarray of int, shape (n_u,)
        The full DOF that carries each independent one (``u = b_full[independent_dofs]``).
    n_q : int
        Free coordinates of the ERLS.
    elements : ndarray of int, shape (n_el, 2)
        Node indices (0-based) of each element.
    element_link : ndarray of int, shape (n_el,)
    node_link, node_xi : ndarray, shape (n_nodes,)
        Link of each node and its position along the link, 0 at start, 1 at end.
    lumped_mass : ndarray, shape (n_full,)
        Point masses [kg] on translations and rotary inertias [kg m^2] on rotations.
    input_matrix : ndarray, shape (n_full, n_in)
        Where each input (torque [N m]) acts.
    end_stops : list of EndStopSpec
        The mechanical end stops (``stop:`` of a measured joint), in joint order.
    load_matrix : ndarray, shape (n_full, n_in + n_stops)
        ``input_matrix`` followed by a column per end stop (where its contact torque acts):
        the model's inputs are the torques of the motors, then those of the stops.
    gravity : ndarray, shape (n_full,)
        Nodal acceleration field of gravity [m/s^2] (zero when switched off).
    """

    def __init__(self, desc):
        if not isinstance(desc, dict):
            raise ConfigurationError("mechanism description must be a mapping")
        validate_keys(desc)
        self.description = copy.deepcopy(desc)
        self.name = str(desc.get("name", "mechanism"))
        material = desc.get("material", {}) or {}
        self._parse_joints(desc.get("joints"))
        links = desc.get("links")
        if not isinstance(links, list) or not links:
            raise ConfigurationError("mechanism needs a non-empty list 'links'")
        self.links = [Link(i, spec, material, self.joints) for i, spec in enumerate(links)]
        names = [link.name for link in self.links]
        if len(set(names)) != len(names):
            raise ConfigurationError(f"link names must be unique, got {names}")
        self._number_nodes()
        self._parse_free_coordinates(desc)
        self._number_dofs(desc.get("erls_zero", []))
        self._parse_lumped(desc)
        self._parse_inputs(desc.get("inputs", []))
        self._parse_joint_states(desc.get("joints"))
        self._parse_stops(desc.get("joints"))
        grav = desc.get("gravity", {}) or {}
        self.gravity_on = bool(grav.get("enabled", False))
        self.g = require_nonnegative("gravity g [m/s^2]", grav.get("g", 9.81))
        self.gravity = np.zeros(self.n_full)
        if self.gravity_on:
            self.gravity[1::3] = -self.g
        stiffening = desc.get("geometric_stiffening", False)
        if not isinstance(stiffening, bool):
            raise ConfigurationError(f"geometric_stiffening must be true or false, got {stiffening!r}")
        self.geometric_stiffening = stiffening
        damp = desc.get("damping", {}) or {}
        self.alpha = require_nonnegative("Rayleigh alpha [1/s]", damp.get("alpha", 0.0))
        self.beta = require_nonnegative("Rayleigh beta [s]", damp.get("beta", 0.0))

    # -- parsing -----------------------------------------------------------------------------
    def _parse_joints(self, joints):
        if not isinstance(joints, dict) or not joints:
            raise ConfigurationError("mechanism needs a mapping 'joints'")
        self.joints = {}
        for name, spec in joints.items():
            spec = spec or {}
            if "ground" in spec:
                self.joints[name] = {"ground": _point(f"joint {name} ground", spec["ground"])}
            elif "guess" in spec:
                self.joints[name] = {"guess": _point(f"joint {name} guess", spec["guess"])}
            else:
                raise ConfigurationError(
                    f"joint {name}: give 'ground: [x, y]' or an assembly 'guess: [x, y]'")

    def _number_nodes(self):
        node_link, node_xi, elements, element_link = [], [], [], []
        self.link_nodes = []
        for link in self.links:
            first = len(node_link)
            for k in range(link.n_elements + 1):
                node_link.append(link.index)
                node_xi.append(k / link.n_elements)
            self.link_nodes.append(list(range(first, first + link.n_elements + 1)))
            for k in range(link.n_elements):
                elements.append((first + k, first + k + 1))
                element_link.append(link.index)
        self.n_nodes = len(node_link)
        self.n_full = 3 * self.n_nodes
        self.node_link = np.array(node_link)
        self.node_xi = np.array(node_xi)
        self.elements = np.array(elements)
        self.element_link = np.array(element_link)
        self.element_length = np.array(
            [self.links[l].length / self.links[l].n_elements for l in element_link])
        # Nodes at each joint: (node, link, end) for every link end meeting there.
        self.joint_nodes = {name: [] for name in self.joints}
        for link in self.links:
            self.joint_nodes[link.start].append(self.link_nodes[link.index][0])
            self.joint_nodes[link.end].append(self.link_nodes[link.index][-1])
        for name, nodes in self.joint_nodes.items():
            if not nodes:
                raise ConfigurationError(f"joint {name} is not used by any link")

    def _parse_free_coordinates(self, desc):
        fc = desc.get("free_coordinates")
        if not isinstance(fc, list) or not fc:
            raise ConfigurationError("mechanism needs 'free_coordinates': a list of {name, link}")
        by_name = {link.name: link.index for link in self.links}
        self.q_names, self.q_links = [], []
        for spec in fc:
            if spec.get("link") not in by_name:
                raise ConfigurationError(
                    f"free coordinate {spec!r}: link must be one of {sorted(by_name)}")
            self.q_names.append(str(spec.get("name", f"q{len(self.q_names) + 1}")))
            self.q_links.append(by_name[spec["link"]])
        self.n_q = len(self.q_links)
        ref = desc.get("reference_q", [0.0] * self.n_q)
        ref = np.atleast_1d(np.asarray(ref, dtype=float))
        if ref.shape != (self.n_q,) or not np.all(np.isfinite(ref)):
            raise ConfigurationError(f"reference_q must hold {self.n_q} finite angles [rad]")
        self.reference_q = ref
        n_pin_eq = sum(2 * (len(n) - 1 + ("ground" in self.joints[j]))
                       for j, n in self.joint_nodes.items())
        dof = 3 * len(self.links) - n_pin_eq
        if dof != self.n_q:
            raise ConfigurationError(
                f"the rigid linkage has {dof} degrees of freedom but {self.n_q} free coordinates "
                "are declared; they must match")

    def node_of(self, spec, what):
        """Node index named by ``{joint: J}`` or ``{link: L, end: start|end}``."""
        if "joint" in spec:
            if spec["joint"] not in self.joint_nodes:
                raise ConfigurationError(f"{what}: unknown joint {spec['joint']!r}")
            return self.joint_nodes[spec["joint"]][0]
        by_name = {link.name: link.index for link in self.links}
        if spec.get("link") not in by_name:
            raise ConfigurationError(f"{what}: give 'joint' or a 'link' among {sorted(by_name)}")
        end = spec.get("end", "start")
        if end not in ("start", "end"):
            raise ConfigurationError(f"{what}: end must be 'start' or 'end', got {end!r}")
        nodes = self.link_nodes[by_name[spec["link"]]]
        return nodes[0] if end == "start" else nodes[-1]

    def _number_dofs(self, erls_zero):
        # Union translations of nodes sharing a joint; ground them where grounded.
        owner = np.arange(self.n_full)
        zero = np.zeros(self.n_full, dtype=bool)
        for name, nodes in self.joint_nodes.items():
            for c in (0, 1):
                for n in nodes[1:]:
                    owner[3 * n + c] = 3 * nodes[0] + c
                if "ground" in self.joints[name]:
                    zero[[3 * n + c for n in nodes]] = True
        if not isinstance(erls_zero, list) or len(erls_zero) != self.n_q:
            raise ConfigurationError(
                f"erls_zero must list {self.n_q} elastic DOF(s), one per free coordinate (eq. 15)")
        self.erls_zero_dofs = []
        for spec in erls_zero:
            comp = spec.get("component")
            if comp not in COMPONENTS:
                raise ConfigurationError(f"erls_zero {spec!r}: component must be x, y or theta")
            node = self.node_of(spec, f"erls_zero {spec!r}")
            dof = owner[3 * node + COMPONENTS[comp]]
            if zero[dof]:
                raise ConfigurationError(f"erls_zero {spec!r}: that DOF is already zero")
            zero[dof] = True
            self.erls_zero_dofs.append(int(dof))
        independent = [d for d in range(self.n_full) if owner[d] == d and not zero[d]]
        index = {d: i for i, d in enumerate(independent)}
        self.dofmap = np.array([-1 if zero[owner[d]] else index[owner[d]]
                                for d in range(self.n_full)])
        self.n_u = len(independent)
        self.P = np.zeros((self.n_full, self.n_u))
        valid = self.dofmap >= 0
        self.P[np.flatnonzero(valid), self.dofmap[valid]] = 1.0
        self.independent_dofs = np.array(independent, dtype=np.int64)
        self.u_names = [self.dof_name(d) for d in independent]

    def dof_name(self, full_dof):
        """Name of a full DOF in the spec's 1-based node numbering, e.g. ``s_x(4)``."""
        node, comp = divmod(int(full_dof), 3)
        return ("s_x", "s_y", "theta")[comp] + f"({node + 1})"

    def _parse_lumped(self, desc):
        self.lumped_mass = np.zeros(self.n_full)
        for spec in desc.get("point_masses", []) or []:
            node = self.node_of(spec, f"point mass {spec!r}")
            m = require_positive(f"point mass at {spec!r} [kg]", spec.get("mass"))
            self.lumped_mass[3 * node:3 * node + 2] += m
        for spec in desc.get("rotary_inertias", []) or []:
            node = self.node_of(spec, f"rotary inertia {spec!r}")
            self.lumped_mass[3 * node + 2] += require_positive(
                f"rotary inertia at {spec!r} [kg m^2]", spec.get("inertia"))

    def _parse_joint_states(self, joints):
        """The measured joints: ``(name, node_a, node_b, offset)`` per joint with a ``state`` name.

        A ground pin measures the absolute angle of its link pointing away from the pin
        (``node_b`` is None; ``offset`` pi where the pin is the link's end); a pin between
        links measures the angle of the second link listed at it relative to the first.
        Without any ``state`` key every ground pin and every pin between two links is
        measured, named ``<joint>_joint``.
        """
        named = {j: spec.get("state") for j, spec in joints.items() if (spec or {}).get("state")}
        self.joint_states = []
        self._joint_state_index = {}           # YAML joint -> its index in joint_states
        for j, nodes in self.joint_nodes.items():
            ground = "ground" in self.joints[j]
            if named and j not in named:
                continue
            if not named and not (ground or len(nodes) >= 2):
                continue
            name = str(named.get(j, f"{j}_joint"))
            self._joint_state_index[j] = len(self.joint_states)
            if ground:
                node = nodes[0]
                at_end = node == self.link_nodes[self.node_link[node]][-1]
                self.joint_states.append((name, node, None, np.pi if at_end else 0.0))
            elif len(nodes) >= 2:
                self.joint_states.append((name, nodes[0], nodes[1], 0.0))
            else:
                raise ConfigurationError(f"joint {j}: 'state' needs a ground pin or a pin between links")
        names = [s[0] for s in self.joint_states]
        if len(set(names)) != len(names):
            raise ConfigurationError(f"joint state names must be unique, got {names}")

    def _parse_stops(self, joints):
        """End stops: ``stop: {lower, upper, stiffness, damping}`` on a measured joint."""
        self.end_stops = []
        columns = []
        for j, spec in joints.items():
            stop = (spec or {}).get("stop")
            if stop is None:
                continue
            where = f"mechanism.joints.{j}.stop"
            k = self._joint_state_index.get(j)
            if k is None:
                raise ConfigurationError(f"{where}: an end stop needs a measured joint (give {j} a 'state' name)")
            lower = _number(f"{where}.lower [rad]", stop.get("lower"))
            upper = _number(f"{where}.upper [rad]", stop.get("upper"))
            if not lower < upper < lower + 2 * np.pi:
                raise ConfigurationError(f"{where}: needs lower < upper < lower + 2 pi, got {lower}, {upper}")
            stiffness = stop.get("stiffness")
            damping = stop.get("damping")
            stiffness = None if stiffness is None else require_positive(f"{where}.stiffness [N m/rad]", stiffness)
            damping = None if damping is None else require_nonnegative(f"{where}.damping [N m s/rad]", damping)
            name, a, b, offset = self.joint_states[k]
            col = np.zeros(self.n_full)
            col[3 * a + 2] = -1.0 if b is not None else 1.0
            if b is not None:
                col[3 * b + 2] = 1.0
            self.end_stops.append(EndStopSpec(j, name, lower, upper, stiffness, damping, offset))
            columns.append(col)
        self.n_stops = len(self.end_stops)
        self.stop_matrix = np.array(columns).T.reshape(self.n_full, self.n_stops)
        self.load_matrix = np.hstack([self.input_matrix, self.stop_matrix])

    def _parse_inputs(self, inputs):
        if not isinstance(inputs, list) or not inputs:
            raise ConfigurationError("mechanism needs 'inputs': a list of torque inputs")
        self.input_names = []
        self.input_nodes = []
        self.input_matrix = np.zeros((self.n_full, len(inputs)))
        for k, spec in enumerate(inputs):
            node = self.node_of(spec, f"input {spec!r}")
            self.input_names.append(str(spec.get("name", f"tau{k + 1}")))
            self.input_nodes.append(node)
            self.input_matrix[3 * node + 2, k] = 1.0
            if spec.get("reaction") is not None:          # a motor between two links
                other = self.node_of(spec["reaction"], f"input {spec!r} reaction")
                if other == node or self.node_link[other] == self.node_link[node] \
                        or self.dofmap[3 * other] != self.dofmap[3 * node]:
                    raise ConfigurationError(
                        f"input {spec.get('name', k)!r}: the reaction must act on another link "
                        "at the same pin")
                self.input_matrix[3 * other + 2, k] = -1.0
        self.n_in = len(inputs)
        if len(set(self.input_names)) != self.n_in:
            raise ConfigurationError(f"input names must be unique, got {self.input_names}")

    # -- convenience -------------------------------------------------------------------------
    @property
    def n(self):
        """Generalized coordinates ``[u_in, q]``: ``n_u + n_q``."""
        return self.n_u + self.n_q

    @property
    def motor_joints(self):
        """The measured joint (a ``state`` name) at each input, its motor's shaft, in input
        order; None for an input without a joint state there."""
        return [next((name for name, a, b, _ in self.joint_states if node in (a, b)), None)
                for node in self.input_nodes]

    def midspan_node(self, link_name):
        """Node nearest to the middle of a link (node 4 / 7 on the paper's mesh)."""
        link = next((l for l in self.links if l.name == link_name), None)
        if link is None:
            raise ConfigurationError(f"no link named {link_name!r}")
        nodes = self.link_nodes[link.index]
        if link.n_elements % 2:
            raise ConfigurationError(
                f"link {link_name} has {link.n_elements} elements: no node at midspan "
                "(use an even number)")
        return nodes[link.n_elements // 2]
