"""Sampled-data channels of a rig's sensors: timing on the step grid, errors, noise, faults.

A :class:`Channel` is what every sensor shares, whatever it measures: a name, a rate that
is a whole number of physics steps per sample, a transport delay rounded up to whole steps,
and per component a constant bias, white noise and a quantization step. A
:class:`ChannelGroup` holds the channels of one kind that sample together and applies
those errors and the injected faults to all of them at once, so that a physics step costs a
few array operations (or one compiled call) whatever the number of sensors.
:mod:`~flexmech_ros.core.sensors` builds the sensors on it.

Noise streams: the channel ``name`` draws from ``SeedSequence(seed, spawn_key=utf-8 bytes
of name)``, so adding, removing or reordering channels leaves the others' noise unchanged.
"""

import math

import numpy as np

from .errors import ConfigurationError, require_nonnegative, require_positive

#: Fault modes (codes 1, 2, ... in this order; 0 is no fault).
FAULTS = ("dead", "stuck", "offset", "noisy")
_DEAD, _STUCK = 1, 2
#: Relative slack of "a whole number of steps".
TOL = 1e-9
#: Samples of noise drawn at once from each channel's stream (the per-step cost stays small;
#: the sequence does not depend on it).
NOISE_BLOCK = 1024


def real_number(where, value):
    """``float(value)``, or a :class:`ConfigurationError` naming ``where`` when not finite."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigurationError(f"{where} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ConfigurationError(f"{where} must be finite, got {value!r}")
    return v


def per_component(where, value, n, *, nonnegative=False):
    """A number (for every component) or a list of ``n`` numbers, as shape (n,)."""
    items = list(value) if isinstance(value, (list, tuple, np.ndarray)) else [value] * n
    if len(items) != n:
        raise ConfigurationError(f"{where} must be a number or a list of {n}, got {value!r}")
    v = np.array([real_number(where, x) for x in items])
    if nonnegative and np.any(v < 0):
        raise ConfigurationError(f"{where} must be >= 0, got {value!r}")
    return v


def whole_number(where, value):
    """An integer >= 1 (not a bool), or a :class:`ConfigurationError` naming ``where``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ConfigurationError(f"{where} must be an integer >= 1, got {value!r}")
    return int(value)


class Channel:
    """Name, sampling and delay of a sensor; bias, noise, quantization of its components.

    Parameters
    ----------
    where : str
        Path of its configuration, for error messages (``sensors.encoders[0]``).
    spec : dict
        ``name``, ``rate`` [Hz] (default every step), ``delay`` [s] (default 0), ``noise``
        (standard deviation) and ``bias``: a number or one per primary component.
    dt : float
        Physics step [s].
    default_name : str

    Attributes
    ----------
    width : int
        Components of one sample; noise, bias and a fault ``offset`` act on the first
        ``primary`` of them (subclasses may set the others).
    every, lag : int
        Steps per sample, steps from sampling to release.
    group_key : tuple
        Channels of one kind with one key sample together (:class:`ChannelGroup`).
    """

    width = primary = 1

    def __init__(self, where, spec, dt, default_name):
        self.name = str(spec.get("name", default_name))
        if not self.name:
            raise ConfigurationError(f"{where}.name must not be empty")
        rate = spec.get("rate")
        self.rate = 1.0 / dt if rate is None else require_positive(f"{where}.rate [Hz]", rate)
        steps = 1.0 / (self.rate * dt)
        self.every = round(steps)
        if self.every < 1 or abs(steps - self.every) > TOL * steps:
            raise ConfigurationError(
                f"{where}.rate: {self.rate:g} Hz on the physics step dt = {dt:g} s gives "
                f"1/(rate dt) = {steps:.6g} steps per sample; it must be a whole number >= 1")
        self.delay = require_nonnegative(f"{where}.delay [s]", spec.get("delay", 0.0))
        self.lag = math.ceil(self.delay / dt - TOL)
        self.group_key = (self.every, self.lag)
        self.noise, self.bias, self.quantization = np.zeros((3, self.width))
        p = self.primary
        self.noise[:p] = per_component(f"{where}.noise", spec.get("noise", 0.0), p,
                                       nonnegative=True)
        self.bias[:p] = per_component(f"{where}.bias", spec.get("bias", 0.0), p)


class ChannelGroup:
    """Channels of one kind that sample together (one rate, one delay), as arrays.

    Parameters
    ----------
    kind : int
        Index of their kind.
    channels : list of Channel
        In config order; one ``group_key``.
    order : sequence of int
        Their indices in the list of their kind.
    n_kind : int
        Channels of that kind.
    """

    def __init__(self, kind, channels, order, n_kind):
        self.kind, self.channels, self.names = kind, channels, [c.name for c in channels]
        self.every, self.lag, self.width = channels[0].every, channels[0].lag, channels[0].width
        self.order = np.array(order, dtype=int)
        self.idx = None if len(order) == n_kind else self.order
        self.noise, self.bias, self.quantization = (
            np.array([getattr(c, key) for c in channels]) for key in ("noise", "bias",
                                                                      "quantization"))
        q = self.quantization > 0
        self.quantized = "all" if q.all() else ("some" if q.any() else None)
        self.step = np.where(q, self.quantization, 1.0)
        n = len(channels)
        self.mode, self.offset = np.zeros(n, int), np.zeros((n, self.width))
        self.sigma, self.faulted, self.last, self.streams = self.noise.copy(), False, None, []
        #: ``0 v`` is 0 where ``v`` is finite, NaN elsewhere: :meth:`finite` is one product.
        self._zeros = np.zeros(n * self.width)

    def seed(self, seed):
        """Restart the noise streams from ``seed`` (an integer >= 0)."""
        self.streams = [np.random.default_rng(np.random.SeedSequence(
            seed, spawn_key=tuple(name.encode("utf-8")))) for name in self.names]
        self._noise = np.empty((NOISE_BLOCK, len(self.names), self.width))
        self._drawn = NOISE_BLOCK

    def _draw(self):
        """The next ``width`` standard normals of every channel's stream, shape (n, width)."""
        if self._drawn == NOISE_BLOCK:
            self.refill()
            self._drawn = 0
        self._drawn += 1
        return self._noise[self._drawn - 1]

    def refill(self):
        """The next :data:`NOISE_BLOCK` rows of ``width`` standard normals of every channel's
        stream into the block."""
        for c, stream in enumerate(self.streams):
            self._noise[:, c] = stream.standard_normal((NOISE_BLOCK, self.width))

    def sample(self, true):
        """Biased, noisy, quantized samples from the true values of the kind (n_kind, width).

        Quantization rounds to the nearest multiple of the step (0: none).
        """
        v = true if self.idx is None else true[self.idx]
        v = v + self.bias + self.sigma * self._draw()
        if self.quantized == "all":
            return self.quantization * np.rint(v / self.quantization)
        if self.quantized:
            return np.where(self.quantization > 0, self.quantization * np.rint(v / self.step), v)
        return v

    def post(self, v):
        """What the sensor's electronics make of the samples ``v`` (here: nothing)."""
        return v

    def finite(self, v):
        """Whether every entry of ``v`` (n, width) is finite."""
        return v.ravel().dot(self._zeros) == 0.0

    def set_fault(self, i, mode, value, where):
        """Fault ``mode`` of :data:`FAULTS` (or None: clear) on channel ``i``."""
        if mode is not None and mode not in FAULTS:
            raise ConfigurationError(f"{where}: unknown mode {mode!r} "
                                     f"(modes: {', '.join(FAULTS)} or None)")
        p = self.channels[i].primary
        offset, scale = np.zeros(self.width), 1.0
        if mode == "offset":
            offset[:p] = per_component(f"{where}: value", value, p)
        elif mode == "noisy":
            scale = require_nonnegative(f"{where}: value", value)
        elif value is not None:
            raise ConfigurationError(f"{where}: {mode!r} takes no value, got {value!r}")
        self.mode[i] = 0 if mode is None else FAULTS.index(mode) + 1
        self.offset[i], self.sigma[i] = offset, self.noise[i] * scale
        self.faulted = bool(self.mode.any())

    def fault(self, v):
        """The values the channels report for their samples ``v`` just taken, under their
        faults: a fault acts on the samples taken from its instant on (one set while a sample
        is in the transport delay leaves that sample as it was taken).

        ``dead`` reads 0, ``stuck`` holds the last sample's value, ``offset`` adds its value;
        ``noisy`` scaled the noise when sampling.
        """
        if self.faulted:
            v = v + self.offset
            v[self.mode == _DEAD] = 0.0
            if self.last is not None:
                hold = self.mode == _STUCK
                v[hold] = self.last[hold]
        self.last = v.copy()
        return v


def grouped(kind, channels, cls=ChannelGroup):
    """The channels of one kind as groups of one ``group_key`` each, in key order."""
    keys = sorted({c.group_key for c in channels})
    return [cls(kind, [c for c in channels if c.group_key == key],
                [i for i, c in enumerate(channels) if c.group_key == key], len(channels))
            for key in keys]
