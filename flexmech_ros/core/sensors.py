r"""Sensors of a rig: incremental encoders, strain gauges, accelerometers (with a gyro).

A :class:`SensorSuite` reads the kinematic state of the mechanism after every physics step
and returns what the rig's sensors report: each samples at its own rate on the physics step
grid, adds a constant bias and white noise, quantizes, and releases the reading a transport
delay later, stamped with its sampling instant. Faults can be injected by sensor name.

The kinematic state ``kin`` is a dict of full nodal vectors (shape (n_full,), node by node
``[s_x, s_y, theta]``, world frame, as in :mod:`~flexmech_ros.core.dynamics`): ``r`` (ERLS
positions, the theta entries the rigid link angles), ``u`` (elastic displacements), ``bd``
and ``bdd`` (nodal velocities and accelerations, d/dt of ``b = r + u``), and
``joint_position``, ``joint_velocity`` (over ``mech.joint_states``, continuous over turns).
A suite asks only for the entries its sensors use.

Conventions
-----------
- Element frame: the axis from the element's first to its second ERLS node (``r``), the
  transverse direction 90 degrees counter-clockwise of it (:func:`~.beam.rotation`).
- A point given by ``position`` [m] from the link's start joint that falls on an interior
  node belongs to the element on the link's start side (at its ``xi = 1``).
- Strain: the gauge sits on the +transverse face at ``half_height`` ``c`` off the neutral
  axis and reads :math:`\varepsilon = -c\,w''` (positive curvature bends towards
  +transverse and compresses that face).
- Accelerometer frame: x along the deformed tangent (element angle plus the elastic slope
  ``w'`` there), y 90 degrees counter-clockwise; it reads specific force, the acceleration
  minus gravity (at rest with gravity along -Y it reads +g upwards). One :class:`Reading`
  per accelerometer and instant, as one ``sensor_msgs/Imu`` per IMU frame.
- Noise streams: sensor ``name`` draws from ``SeedSequence(seed, spawn_key=utf-8 bytes of
  name)``, so adding, removing or reordering sensors leaves the others' noise unchanged.
"""

import heapq
import itertools
import math
import typing

import numpy as np

from . import kernels
from .beam import hermite_derivatives, shape_functions
from .errors import (ConfigurationError, FlexmechError, NonFiniteError, require_nonnegative,
                     require_positive)
from .mechanism import check_keys, every_unknown_key, read_yaml
from .sampling import (NOISE_BLOCK, TOL, Channel, ChannelGroup, grouped, per_component,
                       real_number, whole_number)

#: Reading kinds, in the order readings of one instant are returned.
KINDS = ("encoders", "strain", "accel")
#: A compiled suite's release buffers hold this many steps that each release every queued
#: sample (then :meth:`SensorSuite.take` empties them; a step that may not fit in what is left
#: takes them aside first).
RELEASE_STEPS = 16
#: Top-level sections of a rig file: ``sensors`` (read here) and ``drive`` (its own loader).
RIG_SECTIONS = ("sensors", "drive")
_COMMON = ("name", "rate", "noise", "bias", "delay")
#: Allowed keys of every mapping of a ``sensors:`` section.
SCHEMA = {
    "sensors": ("encoders", "strain_gauges", "accelerometers", "links"),
    "encoders[]": _COMMON + ("joint", "counts_per_rev", "velocity_window"),
    "strain_gauges[]": _COMMON + ("quantization", "link", "position", "half_height",
                                  "gauge_factor", "bridge"),
    "strain_gauges[].bridge": ("excitation", "type"),
    "accelerometers[]": _COMMON + ("quantization", "link", "position", "gyro"),
    "accelerometers[].gyro": ("noise", "bias", "quantization"),
    "links.*": ("half_height",),
}
#: ``beam.rotation(phi) = cos(phi) ROTATION_PARTS[0] + sin(phi) ROTATION_PARTS[1]
#: + ROTATION_PARTS[2]``, shape (3, 6, 6): a sensor's weights on world DOFs are linear in these.
ROTATION_PARTS = np.array([np.kron(np.eye(2), m) for m in (
    np.diag([1.0, 1.0, 0.0]), [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
    np.diag([0.0, 0.0, 1.0]))])


class SensorUsageError(FlexmechError, RuntimeError):
    """The suite was updated before :meth:`SensorSuite.reset`, or twice at one step."""


class Reading(typing.NamedTuple):
    """Readings of one kind taken at one instant (immutable).

    Attributes
    ----------
    kind : {'encoders', 'strain', 'accel'}
    stamp : float
        Sampling instant [s]; the reading was released ``delay`` later.
    names : list of str
        The sensors, in configuration order (one for ``'accel'``).
    position, velocity : ndarray, shape (n,)
        Encoders: joint angle [rad] and rate [rad/s].
    value : ndarray
        Strain: shape (n,), strain [-] or bridge output [V] per gauge (its ``unit``).
        Accel: shape (2,), specific force ``(a_x, a_y)`` [m/s^2] in the sensor frame, as
        ``sensor_msgs/Imu.linear_acceleration`` with ``frame_id`` the sensor's name.
    angular_rate : float or None
        Accel with a gyro: rate about z [rad/s] (``Imu.angular_velocity.z``).
    """

    kind: str
    stamp: float
    names: list
    position: np.ndarray = None
    velocity: np.ndarray = None
    value: np.ndarray = None
    angular_rate: float = None


class Released(typing.NamedTuple):
    """Readings compiled steps released, not unpacked yet (:meth:`SensorSuite.readings`,
    :meth:`SensorSuite.items`): ``records``, one ``[step, kind, group, offset, released]`` per
    group released (the sampling step, :data:`KINDS` index, its group, its values' offset in
    ``out``, the step that released it), and ``out``, the values."""

    records: list
    out: np.ndarray


def _runs(recs):
    """``(step, kind, group, offset, several)`` per run of compiled steps' records of one
    stamp and kind released at one step: ``several`` its records when it has more than one
    (groups of several rates met), else None."""
    i, n = 0, len(recs)
    while i < n:
        s, kind, j, at, k = recs[i]
        e = i + 1
        while e < n and recs[e][0] == s and recs[e][1] == kind and recs[e][4] == k:
            e += 1
        yield s, kind, j, at, (recs[i:e] if e > i + 1 else None)
        i = e


def _item(r):
    """A :class:`Reading` as :meth:`SensorSuite.items` gives it."""
    if r.kind == "encoders":
        values = [v for pair in zip(r.position.tolist(), r.velocity.tolist()) for v in pair]
    elif r.kind == "strain":
        values = r.value.tolist()
    else:
        values = r.value.tolist() + ([] if r.angular_rate is None else [r.angular_rate])
    return (r.kind, r.stamp, r.names, values)


#: ``_new(Reading, fields)``: a Reading from its seven fields without the keyword handling of
#: ``Reading(...)`` (a step makes several).
_new = tuple.__new__


def _items(config, key):
    items = config.get(key) or []
    if not isinstance(items, list):
        raise ConfigurationError(f"sensors.{key} must be a list, got {type(items).__name__}")
    for i, item in enumerate(items):
        check_keys(f"sensors.{key}[{i}]", item, SCHEMA[f"{key}[]"])
    return [(f"sensors.{key}[{i}]", item) for i, item in enumerate(items)]


def _directions(r, dofs, out):
    """``[cos, sin, 1]`` of the ERLS angle of each sensor's element into ``out`` (n, 3)."""
    d = r[dofs[:, 3:5]] - r[dofs[:, 0:2]]
    np.divide(d, np.hypot(d[:, 0], d[:, 1])[:, None], out=out[:, :2])
    return out


class Encoder(Channel):
    """Incremental encoder on a joint, decoded by a drive: components ``[angle, rate]``.

    It counts ``floor((angle - angle0) / res)`` from the angle ``angle0`` at the suite's reset
    (``res = 2 pi / counts_per_rev``) and reports ``angle0 + counts res`` [rad]; as velocity
    the count difference over ``velocity_window`` samples over that window's time [rad/s]
    (the window starts filled with the reset count: at rest). Noise and bias act on the angle
    before counting. Without ``counts_per_rev`` it reports the angle with its noise and bias,
    and the true rate.
    """

    width = 2

    def __init__(self, where, spec, dt, joints):
        if spec.get("joint") not in joints:
            raise ConfigurationError(f"{where}.joint: unknown joint {spec.get('joint')!r} "
                                     f"(joint states: {', '.join(joints)})")
        super().__init__(where, spec, dt, spec["joint"])
        self.joint_name = spec["joint"]
        self.joint = joints.index(self.joint_name)
        cpr = spec.get("counts_per_rev")
        self.counts_per_rev = None if cpr is None else whole_number(f"{where}.counts_per_rev", cpr)
        window = spec.get("velocity_window")
        if window is not None and cpr is None:
            raise ConfigurationError(f"{where}.velocity_window needs counts_per_rev (without "
                                     "counts the encoder reads the true rate)")
        self.window = 1 if window is None else whole_number(f"{where}.velocity_window", window)
        self.resolution = None if cpr is None else 2.0 * np.pi / self.counts_per_rev
        self.period = self.every * dt
        self.group_key += (cpr is not None,)


class _OnLink(Channel):
    """A sensor at a point of a link: its element and ``xi``, the element's DOFs."""

    def __init__(self, where, spec, dt, mech, stem):
        links = {link.name: link for link in mech.links}
        if spec.get("link") not in links:
            raise ConfigurationError(f"{where}.link: unknown link {spec.get('link')!r} "
                                     f"(links: {', '.join(links)})")
        self.link = links[spec["link"]]
        super().__init__(where, spec, dt, f"{self.link.name}_{stem}")
        if "position" not in spec:
            raise ConfigurationError(f"{where}.position [m] is required")
        self.position = real_number(f"{where}.position [m]", spec["position"])
        L, n_el = self.link.length, self.link.n_elements
        if not 0.0 <= self.position <= L:
            raise ConfigurationError(f"{where}.position = {self.position:g} m is outside the "
                                     f"link {self.link.name}: [0, {L:g}] m")
        k = self.position / L * n_el
        e = min(max(math.ceil(k - TOL) - 1, 0), n_el - 1)
        self.xi = min(max(k - e, 0.0), 1.0)
        self.element_length = L / n_el
        self.element = int(np.flatnonzero(mech.element_link == self.link.index)[e])
        a, b = mech.elements[self.element]
        self.dofs = np.r_[3 * a:3 * a + 3, 3 * b:3 * b + 3]
        self.slope, self.curvature = hermite_derivatives(self.xi, self.element_length)

    @staticmethod
    def _world(rows):
        """Weights ``rows`` (m, 6) on local DOFs as ``[cos, sin, 1]`` parts on world DOFs."""
        return np.asarray(rows) @ ROTATION_PARTS


class StrainGauge(_OnLink):
    r"""Surface strain gauge: :math:`\varepsilon = -c\,w''` on the +transverse face.

    With ``gauge_factor`` and a quarter ``bridge`` it reports the linearized bridge output
    :math:`V = V_{ex}\,GF\,\varepsilon / 4` [V] (:attr:`sensitivity` [V], :attr:`unit`);
    noise, bias and quantization are in the unit of the reading.
    """

    def __init__(self, where, spec, dt, mech, index, half_heights):
        super().__init__(where, spec, dt, mech, f"gauge{index}")
        link = self.link
        c = spec.get("half_height", half_heights.get(link.name, math.sqrt(3 * link.EJ / link.EA)))
        self.half_height = require_positive(f"{where}.half_height [m]", c)
        self.quantization[:] = require_nonnegative(f"{where}.quantization",
                                                   spec.get("quantization", 0.0))
        gf, bridge = spec.get("gauge_factor"), spec.get("bridge")
        if (gf is None) != (bridge is None):
            raise ConfigurationError(f"{where}: gauge_factor and bridge go together (both: the "
                                     "bridge output [V]; neither: strain [-])")
        self.sensitivity, self.unit = 1.0, "strain"
        if bridge is not None:
            check_keys(f"{where}.bridge", bridge, SCHEMA["strain_gauges[].bridge"])
            if bridge.get("type", "quarter") != "quarter":
                raise ConfigurationError(f"{where}.bridge.type: only 'quarter' is modelled, "
                                         f"got {bridge['type']!r}")
            gf = real_number(f"{where}.gauge_factor", gf)
            if gf == 0.0:
                raise ConfigurationError(f"{where}.gauge_factor must not be 0")
            ex = require_positive(f"{where}.bridge.excitation [V]", bridge.get("excitation"))
            self.sensitivity, self.unit = ex * gf / 4.0, "V"
        #: ``reading = [cos, sin, 1] @ weights @ u_e``, shape (3, 6).
        self.weights = -self.half_height * self.sensitivity * self._world(self.curvature)


class Accelerometer(_OnLink):
    """Planar accelerometer at a point of a link: components ``[a_x, a_y, omega_z]``.

    ``noise`` and ``bias`` are a number or a list per axis [m/s^2]; the gyro (``gyro: true``
    or a mapping of its ``noise``, ``bias``, ``quantization`` [rad/s]) reports ``omega_z``.
    """

    width, primary = 3, 2

    def __init__(self, where, spec, dt, mech, index):
        gyro = spec.get("gyro", False)
        if not isinstance(gyro, (bool, dict)):
            raise ConfigurationError(f"{where}.gyro must be true, false or a mapping, "
                                     f"got {gyro!r}")
        if isinstance(gyro, dict):
            check_keys(f"{where}.gyro", gyro, SCHEMA["accelerometers[].gyro"])
        self.gyro = gyro is not False
        super().__init__(where, spec, dt, mech, f"accel{index}")
        self.quantization[:2] = require_nonnegative(f"{where}.quantization",
                                                    spec.get("quantization", 0.0))
        g = gyro if isinstance(gyro, dict) else {}
        self.noise[2] = require_nonnegative(f"{where}.gyro.noise", g.get("noise", 0.0))
        self.bias[2] = real_number(f"{where}.gyro.bias", g.get("bias", 0.0))
        self.quantization[2] = require_nonnegative(f"{where}.gyro.quantization",
                                                   g.get("quantization", 0.0))
        #: ``[a_x, a_y, w', omega]`` in the element frame ``= [cos, sin, 1] @ weights @ x``
        #: with ``x = [u_e, bdd_e, bd_e]``, shape (3, 4, 18).
        self.weights = np.zeros((3, 4, 18))
        self.weights[:, :2, 6:12] = self._world(shape_functions(self.xi, self.element_length))
        self.weights[:, 2, 0:6] = self.weights[:, 3, 12:18] = self._world(self.slope)


class _EncoderGroup(ChannelGroup):
    """Encoders sampled together, all counting or all ideal: their counts since the reset."""

    def __init__(self, kind, sensors, order, n_kind):
        super().__init__(kind, sensors, order, n_kind)
        self.counted = sensors[0].resolution is not None
        self.joints = np.array([s.joint for s in sensors], dtype=int)
        self.res = np.array([s.resolution or 1.0 for s in sensors])
        self.window = np.array([s.window for s in sensors], dtype=int)
        #: The last ``max(window) + 1`` counts of each encoder, a ring (sample ``i``: column
        #: ``i mod`` its width).
        self.history = np.zeros((len(sensors), self.window.max() + 1))
        self.rows, self.span = np.arange(len(sensors)), self.window * sensors[0].period

    def reset(self, angles):
        self.angle0 = angles[self.joints]
        self.history[:] = 0.0
        self.i = 0

    def post(self, v):
        """Reported angles and rates from the sampled angles ``v[:, 0]``, shape (n, 2)."""
        if not self.counted:
            return v
        self.i += 1
        out = np.empty_like(v)
        counts = np.floor((v[:, 0] - self.angle0) / self.res)
        h = self.history
        h[:, self.i % h.shape[1]] = counts
        old = h[self.rows, (self.i - self.window) % h.shape[1]]
        out[:, 0] = self.angle0 + counts * self.res
        out[:, 1] = (counts - old) * self.res / self.span
        return out


class SensorSuite:
    """The sensors of a rig on a mechanism stepped at ``dt``.

    Parameters
    ----------
    config : dict or None
        The mapping under ``sensors:`` (see ``config/rig.yaml``): lists ``encoders``,
        ``strain_gauges``, ``accelerometers`` and a mapping ``links`` of per-link
        ``half_height`` [m]. Without ``encoders`` (or with ``config`` None) an ideal encoder
        sits on each motor joint (a joint state at an input's node).
    mech : Mechanism
    dt : float
        Physics step [s]; a sensor's ``1 / (rate dt)`` must be a whole number.
    seed : int
        Seed of the noise streams (one per sensor, from its name).
    gravity : array_like, shape (2,), optional
        Gravitational acceleration [m/s^2]; by default ``(0, -g)`` when the mechanism's
        gravity is enabled, else zero.
    compiled : bool
        Step the sensors with one compiled call (:func:`~flexmech_ros.core.kernels.sense_kin`,
        or :func:`~flexmech_ros.core.kernels.sense_state` from a plant's state, :meth:`sense`,
        or within the plant's read of its state, :meth:`read_sense`)
        when numba is installed: at a step where no sensor samples and no sample is due it
        makes no call at all, and it computes the true values only of the kinds that sample
        (the same arithmetic, to rounding, and the same noise); False: numpy.

    Attributes
    ----------
    encoders, gauges, accelerometers : list
        :class:`Encoder`, :class:`StrainGauge`, :class:`Accelerometer`, in config order.
    """

    def __init__(self, config, mech, dt, *, seed=0, gravity=None, compiled=True):
        self.mech = mech
        self.compiled = compiled and kernels.available("sensors")
        self.dt = require_positive("physics step dt [s]", dt)
        cfg = {} if config is None else config
        with every_unknown_key():
            check_keys("sensors", cfg, SCHEMA["sensors"])
            joints = [js[0] for js in mech.joint_states]
            motors = [js[0] for js in mech.joint_states if {js[1], js[2]} & set(mech.input_nodes)]
            enc = _items(cfg, "encoders") if "encoders" in cfg else [
                (f"motor joint {name}", {"joint": name}) for name in motors]
            self.encoders = [Encoder(w, s, dt, joints) for w, s in enc]
            heights = self._half_heights(cfg.get("links") or {})
            self.gauges = [StrainGauge(w, s, dt, mech, i, heights)
                           for i, (w, s) in enumerate(_items(cfg, "strain_gauges"))]
            self.accelerometers = [Accelerometer(w, s, dt, mech, i)
                                   for i, (w, s) in enumerate(_items(cfg, "accelerometers"))]
        names = [s.name for s in self.encoders + self.gauges + self.accelerometers]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ConfigurationError(f"sensors: the name {twice[0]!r} is used twice; sensor "
                                     "names must be unique")
        g = (0.0, -mech.g if mech.gravity_on else 0.0) if gravity is None else gravity
        self.gravity = per_component("gravity [m/s^2]", g, 2)
        self._groups = (grouped(0, self.encoders, _EncoderGroup) + grouped(1, self.gauges)
                        + grouped(2, self.accelerometers))
        self._where = {name: (g, i) for g in self._groups for i, name in enumerate(g.names)}
        self._truth = [self._encoder_truth, self._strain_truth, self._accel_truth]
        self._prepare()
        if self.compiled:
            self._prepare_compiled()
        self._seed(seed)
        self._pending, self._step, self._ready, self._spilled = [], None, False, []

    @property
    def names(self):
        """Every sensor's name: encoders (their joints), gauges, accelerometers."""
        return list(self._where)

    def _prepare(self):
        """Arrays of the per-step computations and the ``kin`` entries they need."""
        nf, e, g, a = self.mech.n_full, self.encoders, self.gauges, self.accelerometers
        n_js = len(self.mech.joint_states)
        #: Each encoder's joint in ``[joint_position, joint_velocity]``, shape (n_enc, 2).
        self._joints = np.array([[s.joint, n_js + s.joint] for s in e], dtype=int).reshape(-1, 2)
        self._g_dofs = np.array([s.dofs for s in g], dtype=int).reshape(-1, 6)
        self._g_weights = np.array([s.weights for s in g]).reshape(-1, 3, 6)
        self._a_dofs = np.array([s.dofs for s in a], dtype=int).reshape(-1, 6)
        self._a_x = np.hstack([self._a_dofs, self._a_dofs + nf, self._a_dofs + 2 * nf])
        self._a_weights = np.array([s.weights for s in a]).reshape(-1, 3, 4, 18)
        self._g_cs1, self._a_cs1 = np.ones((len(g), 3)), np.ones((len(a), 3))
        gx, gy = self.gravity
        self._gravity_local = np.array([[gx, gy], [gy, -gx]])  # [cos, sin] @ it: element frame
        self._no_rate = np.zeros(nf)
        self._no_joint = np.zeros(n_js)
        #: ``sense_state``'s table arguments when no accelerometer samples (never read).
        self._no_table = (np.zeros((1, 1)), np.zeros((1, 1), dtype=np.float32),
                          np.zeros(1, dtype=np.uint8), np.zeros(2), np.zeros(13, dtype=np.int64),
                          np.zeros(nf, dtype=np.int64))
        self._needs = {"joint_position": n_js, "joint_velocity": n_js} if e else {}
        self._needs.update({"r": nf, "u": nf} if g or a else {})
        self._needs.update({"bdd": nf} if a else {})
        self._needs.update({"bd": nf} if any(s.gyro for s in a) else {})

    def _prepare_compiled(self):
        """The tables of the compiled step (:func:`~flexmech_ros.core.kernels.sense_kin`): the
        groups' channels as rows, the noise blocks side by side, a queue of samples per group,
        all views of one integer and one float buffer (:func:`~.kernels.sense_layout`)."""
        groups = self._groups
        n_ch = sum(len(g.channels) for g in groups)
        gi = np.zeros((len(groups), 14), dtype=np.int64)
        ci = np.zeros((n_ch, 3), dtype=np.int64)
        cf = np.zeros((n_ch, 7, 3))
        c0 = col = 0
        ring = 1
        self._rows, self._builders, self._emit = [], [], []
        #: One group per kind: no two records of a step share a stamp and a kind.
        self._one_per_kind = len({g.kind for g in groups}) == len(groups)
        for j, g in enumerate(groups):
            n, w = len(g.channels), g.width
            counted = g.kind == 0 and g.counted
            gi[j, :8] = (g.kind, g.every, g.lag, c0, n, w, col, counted)
            for i, ch in enumerate(g.channels):
                ci[c0 + i, kernels.C_TRUTH] = ch.joint if g.kind == 0 else g.order[i]
                if counted:
                    ci[c0 + i, kernels.C_WINDOW] = ch.window
                    cf[c0 + i, kernels.F_ENC, 1:] = g.res[i], g.span[i]
                    ring = max(ring, ch.window + 1)
            self._rows.append(slice(c0, c0 + n))
            #: The names of the group's Reading and its sensors; accelerometers: of each, and
            #: whether it has a gyro.
            self._builders.append((g.names, n) if g.kind < 2 else
                                  [([ch.name], ch.gyro) for ch in g.channels])
            #: What :meth:`items` makes of the group's record: ``(kind, names, start, end)`` per
            #: item, its values' span from the record's offset.
            self._emit.append([(KINDS[0], g.names, 0, 2 * n)] if g.kind == 0 else
                              [(KINDS[1], g.names, 0, n)] if g.kind == 1 else
                              [(KINDS[2], [ch.name], 3 * i, 3 * i + (3 if ch.gyro else 2))
                               for i, ch in enumerate(g.channels)])
            c0, col = c0 + n, col + n * w
        #: Samples waiting for their release: per group a ring of ``slots`` (grows when full).
        slots = max([g.lag // g.every + 2 for g in groups], default=1)
        sizes = [len(groups), n_ch, len(self.gauges), len(self.accelerometers), ring, col, slots,
                 NOISE_BLOCK, 0, 0, self.mech.n_full]
        self._pack(sizes, {"gi": gi, "ci": ci, "gdofs": self._g_dofs, "adofs": self._a_dofs,
                           "cf": cf, "gweights": self._g_weights, "aweights": self._a_weights,
                           "gravity": self._gravity_local})
        self._misc[:] = (-1, 0, 0, -1)    # the first step to call unknown; nothing released, nor sampled
        for j in range(len(groups)):
            self._sync(j)

    def _pack(self, sizes, arrays):
        """New buffers of ``sizes`` (:func:`~.kernels.sense_header`; the release buffers' for
        :data:`RELEASE_STEPS` steps that release every queued sample) holding ``arrays`` (name
        -> array, as :func:`~.kernels.sense_layout` names them; the rest zero), their views as
        attributes."""
        G, N, C = sizes[kernels.H_GROUPS], sizes[kernels.H_CHANNELS], sizes[kernels.H_SLOTS]
        sizes[kernels.H_RECORDS], sizes[kernels.H_VALUES] = RELEASE_STEPS * G * C, RELEASE_STEPS * C * N * 3
        header, (n_int, n_float) = kernels.sense_header(sizes)
        ints, floats = kernels.sense_layout(header)
        self._ibuf = np.zeros(n_int, dtype=np.int64)
        self._ibuf[:kernels.SENSE_HEADER] = header
        self._fbuf = np.zeros(n_float)
        views = {}                        # at the header's offsets (O_GI ..., in layout order)
        bufs = [self._ibuf] * len(ints) + [self._fbuf] * len(floats)
        for buf, (name, shape), o in zip(bufs, ints + floats, header[kernels.O_GI:]):
            views[name] = buf[o:o + math.prod(shape)].reshape(shape)
        for name, v in arrays.items():
            views[name][...] = v
        self._views = views
        self._gi, self._ci, self._cf = views["gi"], views["ci"], views["cf"]
        self._history, self._misc, self._recs = views["history"], views["misc"], views["recs"]
        self._values = views["values"]
        self._noise_views = []
        for j, g in enumerate(self._groups):      # the groups' blocks of noise: its columns
            col, n, w = self._gi[j, kernels.G_NOISE], len(g.channels), g.width
            g._noise = views["noise"][:, col:col + n * w].reshape(NOISE_BLOCK, n, w)
            assert np.shares_memory(g._noise, self._fbuf)
            self._noise_views.append(g._noise)

    def _grow(self):
        """Twice the queue slots, the waiting samples kept in order (the released ones taken
        aside first, :meth:`_spill`)."""
        self._spill()
        old, sizes = self._views, self._ibuf[:kernels.O_GI].tolist()
        slots = sizes[kernels.H_SLOTS]
        sizes[kernels.H_SLOTS] = 2 * slots
        gi = old["gi"].copy()
        values, steps = np.zeros((2 * slots,) + old["fval"].shape[1:]), \
            np.zeros((2 * slots, gi.shape[0]), dtype=np.int64)
        for j, rows in enumerate(self._rows):       # from slot 0 on
            at = (gi[j, kernels.G_HEAD] + np.arange(gi[j, kernels.G_COUNT])) % slots
            values[:len(at), rows] = old["fval"][at, rows]
            steps[:len(at), j] = old["fstep"][at, j]
        gi[:, kernels.G_HEAD] = 0
        keep = {name: v.copy() for name, v in old.items()
                if name not in ("fval", "fstep", "recs", "values", "scratch", "int_undo", "float_undo")}
        self._pack(sizes, {**keep, "gi": gi, "fval": values, "fstep": steps})

    def _sync(self, j):
        """Group ``j``'s errors and faults into the compiled tables."""
        g, rows = self._groups[j], self._rows[j]
        w = g.width
        cf = self._cf
        cf[rows, kernels.F_BIAS, :w] = g.bias
        cf[rows, kernels.F_SIGMA, :w] = g.sigma
        cf[rows, kernels.F_QUANT, :w] = g.quantization
        cf[rows, kernels.F_OFFSET, :w] = g.offset
        self._ci[rows, kernels.C_MODE] = g.mode
        self._gi[j, kernels.G_FAULTED] = g.faulted

    @classmethod
    def from_yaml(cls, path, mech, dt, **kw):
        """A suite from the ``sensors:`` section of a rig file (sections: :data:`RIG_SECTIONS`)."""
        data = read_yaml(path, "rig config")
        if not isinstance(data, dict) or "sensors" not in data:
            raise ConfigurationError(f"{path}: expected a top-level 'sensors:' mapping")
        extra = [k for k in data if k not in RIG_SECTIONS]
        if extra:
            raise ConfigurationError(f"{path}: unknown top-level key {extra[0]!r} "
                                     f"(allowed: {', '.join(RIG_SECTIONS)})")
        try:
            return cls(data["sensors"], mech, dt, **kw)
        except ConfigurationError as exc:
            raise ConfigurationError(f"{path}: {exc}") from None

    def _half_heights(self, links):
        check_keys("sensors.links", links, [link.name for link in self.mech.links])
        out = {}
        for name, spec in links.items():
            check_keys(f"sensors.links.{name}", spec, SCHEMA["links.*"])
            if "half_height" in spec:
                out[name] = require_positive(f"sensors.links.{name}.half_height [m]",
                                             spec["half_height"])
        return out

    def _seed(self, seed):
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ConfigurationError(f"seed must be an integer >= 0, got {seed!r}")
        for j, g in enumerate(self._groups):
            g.seed(int(seed))
            if self.compiled:             # its block of noise (columns of the float buffer)
                g._noise = self._noise_views[j]
                g.refill()                # now, not at the first sample: the same numbers
                self._gi[j, kernels.G_DRAWN] = 0

    # -- state ---------------------------------------------------------------------------
    def reset(self, kin, seed=None):
        """At the plant's reset: encoders count from zero at ``kin``'s joint angles, pending
        readings (sampled, not released) are dropped; the released ones wait for :meth:`take`.
        Faults stay; ``seed`` restarts the noise streams (None: they go on).
        """
        if seed is not None:
            self._seed(seed)
        angles = self._kin(kin, "joint_position", len(self.mech.joint_states)) \
            if self.encoders else None
        for g in self._groups:
            g.last = None
            if g.kind == 0:
                g.reset(angles)
        if self.compiled:
            gi = self._gi
            for j, g in enumerate(self._groups):
                if g.kind == 0:
                    self._cf[self._rows[j], kernels.F_ENC, 0] = g.angle0
            for col in (kernels.G_HEAD, kernels.G_COUNT, kernels.G_LAST, kernels.G_I):
                gi[:, col] = 0
            self._history[:] = 0.0
            self._spill()
            self._misc[:] = (-1, 0, 0, -1)
        self._pending, self._step, self._ready = [], None, True

    def set_fault(self, sensor_name, mode, value=None):
        """Inject a fault into a sensor, from its next sample on (the samples already taken,
        waiting out their transport delay, are released as they were taken: a sensor's
        wire breaking does not change what its converter had sampled before).

        Parameters
        ----------
        sensor_name : str
        mode : {'dead', 'stuck', 'offset', 'noisy'} or None
            ``'dead'`` reads 0, ``'stuck'`` holds its last sample's value, ``'offset'`` adds
            ``value`` (a number or one per component it acts on: the encoder's position, the
            gauge's value, the accelerometer's ``a_x, a_y``), ``'noisy'`` multiplies the
            noise by ``value`` >= 0; None clears the fault.
        """
        if sensor_name not in self._where:
            raise ConfigurationError(f"set_fault: no sensor named {sensor_name!r} "
                                     f"(sensors: {', '.join(self._where)})")
        g, i = self._where[sensor_name]
        g.set_fault(i, mode, value, f"set_fault on {sensor_name}")
        if self.compiled:
            self._sync(self._groups.index(g))

    # -- stepping ------------------------------------------------------------------------
    def update(self, t, kin):
        """Sample the sensors due at the end ``t`` [s] of a physics step; release what is due.

        Returns
        -------
        list of Reading
            In stamp order, kinds in :data:`KINDS` order at one stamp; the sensors of one kind
            sampled at one instant share a Reading (in config order), except accelerometers.
        """
        k = self._step_of(t)
        self._step = k
        arrays = {key: self._kin(kin, key, n) for key, n in self._needs.items()}
        if self.compiled:
            if k < kernels.sense_next(k, self._ibuf):
                return self._taken_readings()
            none = self._no_rate
            bd = arrays.get("bd")
            if bd is None:                # the accelerometers' unreported rate reads it too
                bd = self._kin(kin, "bd", self.mech.n_full) \
                    if self.accelerometers and "bd" in kin else none
            js = self._no_joint
            args = (k, arrays.get("r", none), arrays.get("u", none), bd,
                    arrays.get("bdd", none), arrays.get("joint_position", js),
                    arrays.get("joint_velocity", js))
            status = kernels.sense_kin(*args, self._ibuf, self._fbuf)
            if status < 0:
                self._again(kernels.sense_kin, args, status, t)
            return self._taken_readings()
        truth = [None] * len(KINDS)
        for gi, g in enumerate(self._groups):
            if k % g.every:
                continue
            if truth[g.kind] is None:
                truth[g.kind] = self._truth[g.kind](arrays)
            v = g.post(g.sample(truth[g.kind]))
            if not g.finite(v):
                raise NonFiniteError(f"{KINDS[g.kind]} at t = {t:g} s: non-finite readings "
                                     f"{v.tolist()} from kin {sorted(arrays)}")
            heapq.heappush(self._pending, (k + g.lag, k, g.kind, gi, g.fault(v)))
        due = []
        while self._pending and self._pending[0][0] <= k:
            due.append(heapq.heappop(self._pending))
        due.sort(key=lambda item: item[1:4])
        return [r for (step, kind), items in itertools.groupby(due, key=lambda it: it[1:3])
                for r in self._readings(step * self.dt, kind, [
                    (self._groups[gi], v) for *_, gi, v in items])]

    def sense(self, t, jet, joint_position, joint_velocity, x, inputs, table):
        """:meth:`update` from a plant's state, in one compiled call
        (:func:`~flexmech_ros.core.kernels.sense_state`): ``jet`` holds the nodal kinematics of
        the state (shape (5, n_full), rows ``r``, ``S``, ``dS/dq``, ``b``, ``b_dot``, as
        :meth:`~flexmech_ros.core.tables.TermTable.nodal` gives them; the rows ``S`` and
        ``dS/dq`` are read only with ``table``), ``u = b - r`` and, when an accelerometer
        samples, ``bdd`` from the state derivative under the model's ``inputs`` on the term
        table's kernels ``table`` (:class:`~flexmech_ros.core.kernels.TermKernels`), as
        :meth:`~flexmech_ros.core.plant.Plant.kinematics` computes it.

        Returns
        -------
        list of Reading, or None
            None (and nothing changed) when this path cannot run: the suite is not compiled,
            or the accelerations are needed and ``table`` cannot give them (no table, a cell
            not filled, geometric stiffening); then call :meth:`update` with the kinematics.
        """
        if not self.compiled:
            return None
        k = round(t / self.dt)
        if not self._ready or abs(t / self.dt - k) > 1e-6 or (
                self._step is not None and k <= self._step):
            self._step_of(t)              # raises
        if k < kernels.sense_next(k, self._ibuf):
            self._step = k
            return self._taken_readings()
        tables = None if table is None else table.sense_tables()
        if tables is None:
            if self._needs_bdd(k):
                return None
            tables = self._no_table
        args = (k, jet, joint_position, joint_velocity, x, inputs, *tables)
        status = kernels.sense_state(*args, self._ibuf, self._fbuf)
        if status < 0 and self._again(kernels.sense_state, args, status, t) is None:
            return None
        return self._taken_readings()

    def read_sense(self, k, redo, x, tables, readout, jet, pv, inputs):
        """A plant's read of its state at step ``k`` and the sensors' step on it, in one
        compiled call (:func:`~flexmech_ros.core.kernels.read_sense`): ``x``, ``tables``
        (:meth:`~flexmech_ros.core.kernels.TermKernels.sense_tables`) and ``readout``
        (:class:`~flexmech_ros.core.plant.JointReadout`) give the nodal kinematics into ``jet``
        and the joints' angles and rates into ``pv`` (shape (2, n_joints)); the sensors sample
        what :meth:`sense` would from them (``inputs``: the model's, as there). What they
        release waits in the suite's buffers until :meth:`take`; until the next step the step
        may be read again (``redo``: this call first undoes the last one's), or the call
        undone (:meth:`undo`). Call it on a compiled suite only.

        Returns
        -------
        int
            :data:`~.kernels.SENSE_NO_CELL`: nothing read nor changed (the cell of ``q`` is not
            filled); another negative status: read, the sensors unchanged (call :meth:`sense`
            at the step's end); else the number of records released.
        """
        return kernels.read_sense(x, *tables, readout.ri, readout.rf, readout.fresh, jet, pv, k,
                                  inputs, self._ibuf, self._fbuf, redo)

    def undo(self):
        """The sensors as before the last :meth:`read_sense`."""
        kernels.sense_undo(self._ibuf, self._fbuf, False)

    def take(self):
        """What the compiled steps released since the last call: a list of :class:`Released`
        (in order; to unpack with :meth:`readings` or :meth:`items`), empty for a numpy suite
        (its :meth:`update` returns its Readings)."""
        if self.compiled:
            self._spill()
        out, self._spilled = self._spilled, []
        return out

    def _spill(self):
        """The release buffers' records and values, as a :class:`Released`, aside until
        :meth:`take`; the buffers emptied."""
        m = self._misc
        n = m.item(kernels.M_NREC)
        if n:
            self._spilled.append(_new(Released, (self._recs[:n].tolist(),
                                                 self._values[:m.item(kernels.M_NVAL)].copy())))
        m[kernels.M_NREC] = m[kernels.M_NVAL] = 0

    def _taken_readings(self):
        """:meth:`take` as Readings."""
        return [r for e in self.take() for r in self.readings(e)]

    @property
    def _step(self):
        """The last step the suite was called at since the reset, or None (a compiled suite
        keeps it in its buffers, where its kernels set it)."""
        if self.compiled:
            k = self._misc.item(kernels.M_STEP)
            return None if k < 0 else k
        return self._numpy_step

    @_step.setter
    def _step(self, k):
        if self.compiled:
            self._misc[kernels.M_STEP] = -1 if k is None else k
        else:
            self._numpy_step = k

    def _step_of(self, t):
        """The step of ``t``, after the usage checks of :meth:`update` (changes nothing)."""
        if not self._ready:
            raise SensorUsageError("SensorSuite.update before reset: call reset(kin) first")
        k = round(t / self.dt)
        if abs(t / self.dt - k) > 1e-6:
            raise SensorUsageError(f"t = {t!r} s is not at a physics step (dt = {self.dt:g} s)")
        if self._step is not None and k <= self._step:
            raise SensorUsageError(f"update at t = {t:g} s: step {k} follows step {self._step}; "
                                   "call update once per physics step")
        return k

    def _needs_bdd(self, k):
        """Whether an accelerometer samples at step ``k``."""
        return any(g.kind == 2 and k % g.every == 0 for g in self._groups)

    def _again(self, kernel, args, status, t):
        """``kernel(*args, ...)`` after it stopped with ``status`` before changing anything:
        the noise blocks refilled, the queues grown or the release buffers taken aside as it
        asked, until it runs. Returns its status; None on :data:`~.kernels.SENSE_NO_CELL`;
        raises on a non-finite sample (the step is then done: the next call samples)."""
        while status < 0:
            if status == kernels.SENSE_REFILL:
                for j, g in enumerate(self._groups):
                    if self._gi[j, kernels.G_DRAWN] >= NOISE_BLOCK:
                        g.refill()
                        self._gi[j, kernels.G_DRAWN] = 0
            elif status == kernels.SENSE_FULL:
                self._grow()
            elif status == kernels.SENSE_SPILL:
                self._spill()
            elif status == kernels.SENSE_NO_CELL:
                return None
            else:
                j = kernels.SENSE_NONFINITE - status
                g = self._groups[j]
                v = self._cf[self._rows[j], kernels.F_SAMPLE, :g.width]
                raise NonFiniteError(f"{KINDS[g.kind]} at t = {t:g} s: non-finite readings "
                                     f"{v.tolist()} from kin {sorted(self._needs)}")
            status = kernel(*args, self._ibuf, self._fbuf)
        return status

    def items(self, released):
        """What ``released`` (:class:`Released`, or a :class:`Reading`) holds, as the plant node
        publishes it: a list of ``(kind, stamp, names, values)``, ``values`` a list of floats
        (encoders: angle and rate of each in turn; strain: one per gauge; accel: ``a_x, a_y``
        and the rate with a gyro), in the order of :meth:`readings`. No Reading is made: the
        plant node fills its messages from these lists (taking a step's on the rig,
        :meth:`~flexmech_ros.core.plant.Plant.take_released`, 5.8 us; as Readings 10.6 us)."""
        if isinstance(released, Reading):
            return [_item(released)]
        recs, out = released
        return self._items(recs, out)

    def take_items(self):
        """:meth:`take` as :meth:`items` gives it (the release buffers read once, no
        :class:`Released` made: the plant node's path)."""
        items = [item for e in self._spilled for item in self.items(e)] if self._spilled else []
        self._spilled = []
        if self.compiled and (n := self._misc.item(kernels.M_NREC)):
            m = self._misc
            items += self._items(self._recs[:n].tolist(), self._values[:m.item(kernels.M_NVAL)])
            m[kernels.M_NREC] = m[kernels.M_NVAL] = 0
        return items

    def _items(self, recs, out):
        """:meth:`items` of ``recs`` and their values ``out`` (an array: its values are copied)."""
        values, dt, emit = out.tolist(), self.dt, self._emit
        if self._one_per_kind:            # a record is a run
            return [(kind, s * dt, names, values[at + a:at + b])
                    for s, _, j, at, _ in recs for kind, names, a, b in emit[j]]
        items = []
        for s, _, j, at, several in _runs(recs):
            if several:                   # groups of several rates met: one Reading
                items += [_item(r) for r in self.readings(Released(several, out))]
            else:
                items += [(kind, s * dt, names, values[at + a:at + b]) for kind, names, a, b in emit[j]]
        return items

    def readings(self, released):
        """The Readings of ``released`` (:class:`Released`, from :meth:`take`; or a
        :class:`Reading`: itself)."""
        if isinstance(released, Reading):
            return [released]
        recs, out = released
        dt, groups, builders = self.dt, self._groups, self._builders
        readings = []
        for s, kind, j, at, several in _runs(recs):
            if several:                   # groups of several rates met: one Reading
                readings += self._readings(s * dt, kind, [
                    (groups[jj], out[aa:aa + len(groups[jj].channels) * groups[jj].width].reshape(
                        -1, groups[jj].width)) for _, _, jj, aa, _ in several])
            elif kind == 2:
                stamp = s * dt
                for names, gyro in builders[j]:
                    readings.append(_new(Reading, ("accel", stamp, names[:], None, None,
                                                   out[at:at + 2],
                                                   out.item(at + 2) if gyro else None)))
                    at += 3
            elif kind == 0:
                names, m = builders[j]
                readings.append(_new(Reading, ("encoders", s * dt, names[:], out[at:at + 2 * m:2],
                                               out[at + 1:at + 2 * m:2], None, None)))
            else:
                names, m = builders[j]
                readings.append(_new(Reading, ("strain", s * dt, names[:], None, None,
                                               out[at:at + m], None)))
        return readings

    def _readings(self, stamp, kind, released):
        """The Readings of one kind at one stamp from ``[(group, values)]``."""
        names = [n for g, _ in released for n in g.names]
        sensors = [s for g, _ in released for s in g.channels]
        v = released[0][1]
        if len(released) > 1:             # groups of several rates met: one Reading, config order
            order = np.argsort(np.concatenate([g.order for g, _ in released]))
            names, sensors = [names[i] for i in order], [sensors[i] for i in order]
            v = np.concatenate([v for _, v in released])[order]
        if kind == 0:
            return [Reading("encoders", stamp, names, position=v[:, 0], velocity=v[:, 1])]
        if kind == 1:
            return [Reading("strain", stamp, names, value=v[:, 0])]
        return [Reading("accel", stamp, [s.name], value=row[:2],
                         angular_rate=float(row[2]) if s.gyro else None)
                for s, row in zip(sensors, v)]

    # -- the true values, every sensor of a kind at once ----------------------------------
    def _kin(self, kin, key, n):
        if key not in kin:
            raise ConfigurationError(f"kin has no {key!r} (the sensors need it; "
                                     f"got {', '.join(kin)})")
        v = np.ascontiguousarray(kin[key], dtype=float)        # the kernels' layout
        if v.shape != (n,):
            raise ConfigurationError(f"kin[{key!r}] must have shape ({n},), got {v.shape}")
        return v

    def _encoder_truth(self, kin):
        """Joint angle [rad] and rate [rad/s] at each encoder, shape (n_enc, 2)."""
        return np.concatenate((kin["joint_position"], kin["joint_velocity"]))[self._joints]

    def _strain_truth(self, kin):
        """Surface strain ``-c w''`` (or bridge output) of every gauge, shape (n_g, 1)."""
        d = self._g_dofs
        cs1 = _directions(kin["r"], d, self._g_cs1)
        return np.einsum("nk,nkj,nj->n", cs1, self._g_weights, kin["u"][d])[:, None]

    def _accel_truth(self, kin):
        r"""Specific force in the sensor frame and rate, ``[a_x, a_y, omega_z]``, shape (n_a, 3).

        The nodal accelerations ``bdd`` in the element frame, interpolated with the shape
        functions (exact for rigid motion: a rigid element's accelerations form a linear field
        whose transverse part Hermite interpolation reproduces with the angular acceleration
        as slope; exact at nodes; between nodes it omits the frame-rotation terms of order
        rate x elastic displacement), minus gravity, turned by the elastic slope ``w'``:

        .. math::
            \mathbf a = \mathbf R(-w')\big(\mathbf N\mathbf T\ddot{\mathbf b}_e
            - \mathbf R(\varphi)^T\mathbf g\big),\qquad
            \omega_z = \mathbf N_w'\mathbf T\dot{\mathbf b}_e

        (``omega_z`` is the rate of the tangent angle ``phi + w'``, to first order in ``u``.)
        """
        nf = self.mech.n_full
        cs1 = _directions(kin["r"], self._a_dofs, self._a_cs1)
        x = np.concatenate([kin["u"], kin["bdd"], kin.get("bd", np.zeros(nf))])[self._a_x]
        q = np.einsum("nk,nkoj,nj->no", cs1, self._a_weights, x)
        f = q[:, :2] - cs1[:, :2] @ self._gravity_local
        cw, sw = np.cos(q[:, 2]), np.sin(q[:, 2])
        return np.array([cw * f[:, 0] + sw * f[:, 1], cw * f[:, 1] - sw * f[:, 0], q[:, 3]]).T
