r"""Motor drives as on a rig: the torque command goes through a current-controlled motor.

Each input of the mechanism has a drive. The command stays a torque [N m]; the drive turns
it into the torque that reaches the joint, in this order:

1. **command delay** ``command_delay`` [s], rounded up to whole physics steps (bus and
   drive cycle);
2. **current reference** ``i_ref = tau_c / k_t`` (``torque_constant`` [N m/A]), clipped at
   ``+/- current_limit`` [A];
3. **current loop**, first order with time constant ``T`` (``current_time_constant`` [s]):
   ``di/dt = (i_ref - i) / T``, solved exactly over each step with ``i_ref`` held (a ``T``
   of 0 is an ideal loop, ``i = i_ref``). The step applies the step's mean current
   ``i_ref + (i_k - i_ref) (T/h) (1 - e^{-h/T})``, so that the torque's integral over every
   step is the ODE's;
4. **friction** at the joint, viscous ``b omega`` (``viscous_friction`` [N m s/rad]) and Coulomb
   ``F_c`` (``coulomb_friction`` [N m]) with a stick-slip-safe law (Karnopp's, with a one-step
   prediction): the Coulomb torque is the torque that would bring the joint to rest within the
   step, ``J omega / h + tau_m - b omega``, clipped at ``+/- F_c``. A moving joint feels
   ``F_c sign(omega)``; a joint at rest under a motor torque below ``F_c`` stays at rest;
   the friction never reverses the joint's motion within a step (no chattering at
   ``omega = 0``). ``J`` is the joint's step inertia (``h`` over the change of the joint's rate
   in one step per unit torque, from the plant).

The motor torque ``k_t i`` is what a drive reports (the joint's effort); the joint receives
``k_t i`` minus the friction. Every key is optional; the defaults are the ideal torque source.
"""

import math

import numpy as np

from . import kernels
from .errors import ConfigurationError
from .mechanism import check_keys, every_unknown_key

#: Keys of one drive, with their defaults (the ideal source) and meaning.
DRIVE_KEYS = {
    "torque_constant": (1.0, "motor torque per current [N m/A]"),
    "current_limit": (math.inf, "current saturation [A]"),
    "current_time_constant": (0.0, "first-order current loop time constant [s] (0: ideal)"),
    "coulomb_friction": (0.0, "Coulomb friction torque at the joint [N m]"),
    "viscous_friction": (0.0, "viscous friction at the joint [N m s/rad]"),
    "command_delay": (0.0, "command delay [s], rounded up to whole physics steps"),
}


def _drive_params(where, spec):
    check_keys(where, spec, DRIVE_KEYS)
    out = {}
    for key, (default, meaning) in DRIVE_KEYS.items():
        v = spec.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) or v < 0:
            raise ConfigurationError(f"{where}.{key} ({meaning}) must be a number >= 0, got {v!r}")
        if key in ("torque_constant", "current_limit") and v == 0:
            raise ConfigurationError(f"{where}.{key} ({meaning}) must be > 0, got {v!r}")
        if key != "current_limit" and not math.isfinite(v):
            raise ConfigurationError(f"{where}.{key} ({meaning}) must be finite, got {v!r}")
        out[key] = float(v)
    return out


class Drives:
    """The drives of all inputs, stepped with the plant.

    Parameters
    ----------
    config : dict or None
        The YAML's ``drive:`` section: either one drive's keys (:data:`DRIVE_KEYS`, for every
        input) or a mapping ``input name -> keys``; None or empty: ideal torque sources.
    input_names : sequence of str
        The mechanism's inputs (YAML order).
    dt : float
        Physics step [s].
    """

    def __init__(self, config, input_names, dt):
        self.names = list(input_names)
        self.dt = float(dt)
        config = config or {}
        if not isinstance(config, dict):
            raise ConfigurationError(f"drive must be a mapping, got {type(config).__name__} {config!r}")
        with every_unknown_key():
            if config and all(k in self.names for k in config):
                per = {name: _drive_params(f"drive.{name}", config.get(name, {})) for name in self.names}
            else:
                one = _drive_params("drive", config)
                per = {name: one for name in self.names}
        col = {key: np.array([per[n][key] for n in self.names]) for key in DRIVE_KEYS}
        self.k_t, self.i_max = col["torque_constant"], col["current_limit"]
        self.coulomb, self.viscous = col["coulomb_friction"], col["viscous_friction"]
        T = col["current_time_constant"]
        h = self.dt
        with np.errstate(divide="ignore", invalid="ignore"):
            self._decay = np.where(T > 0, np.exp(-h / np.where(T > 0, T, 1.0)), 0.0)
            # mean over the step of e^{-s/T}, s in [0, h]
            self._mean = np.where(T > 0, (T / h) * (1.0 - self._decay), 0.0)
        self._delay_each = np.ceil(col["command_delay"] / h - 1e-9).astype(int)
        self.delay_steps = int(self._delay_each.max(initial=0))
        self.ideal = (not np.any(col["current_time_constant"]) and not np.any(self.coulomb)
                      and not np.any(self.viscous) and self.delay_steps == 0
                      and not np.any(np.isfinite(self.i_max)))
        #: Step with :func:`~flexmech_ros.core.kernels.drive_step` (numba installed): one call
        #: per step; else Python floats (the same arithmetic, bit for bit).
        self.compiled = not self.ideal and kernels.available("drive")
        self._params_array = np.column_stack([
            self.k_t, self.i_max, self._mean, self._decay, self.viscous, self.coulomb,
            self._delay_each, np.full(len(self.names), h), np.zeros(len(self.names))])
        #: The delay line's rows, then the currents (:func:`~.kernels.drive_step`).
        self._state = np.zeros((self.delay_steps + 2, len(self.names)))
        self._no_dofs = np.zeros(0, dtype=np.int64)
        self.reset()

    def reset(self):
        """Zero current, empty delay line."""
        n = len(self.names)
        self._current = [0.0] * n
        self._motor = np.zeros(n)
        self._friction = np.zeros(n)
        self._line = [[0.0] * n for _ in range(self.delay_steps + 1)]
        self._state[:] = 0.0
        self._k = 0
        # per input, as floats: a drive's step is a few scalar operations (numpy calls on
        # arrays of one or two inputs would cost more than the arithmetic)
        self._params = [tuple(float(v[j]) for v in (self.k_t, self.i_max, self._mean, self._decay, self.viscous,
                                                    self.coulomb)) + (int(self._delay_each[j]),) for j in range(n)]

    @property
    def current(self):
        """Motor current of each drive at the end of the last step [A], shape (n_in,)."""
        return self._state[-1].copy() if self.compiled else np.array(self._current)

    @property
    def motor_torque(self):
        """Torque of each motor over the last step [N m] (its reported effort), shape (n_in,)."""
        m = self._motor
        if m.__class__ is list:           # made an array when first asked for
            m = self._motor = np.array(m)
        return m

    @property
    def friction(self):
        """Friction torque at each joint over the last step [N m], shape (n_in,)."""
        f = self._friction
        if f.__class__ is list:
            f = self._friction = np.array(f)
        return f

    def step(self, command, omega, inertia):
        """Torque on the joints over the next step [N m], shape (n_in,).

        Parameters
        ----------
        command : (n_in,) torque command [N m] latched for this step.
        omega : (n_in,) joint rates [rad/s] at the step's start.
        inertia : (n_in,) step inertia of each joint [kg m^2] (see the module docstring).
        """
        if self.ideal:
            self._motor = np.array(command, dtype=float)
            return self._motor
        if self.compiled:
            return self._compiled_step(np.asarray(command, dtype=float),
                                       np.asarray(omega, dtype=float), self._no_dofs,
                                       np.asarray(inertia, dtype=float))
        k, line, h, current = self._k, self._line, self.dt, self._current
        n_line = len(line)
        line[k % n_line] = command.tolist() if command.__class__ is np.ndarray else \
            [float(c) for c in command]
        self._k = k + 1
        out, tau_ms, frictions = [], [], []
        j = 0
        for kt, i_max, mean, decay, b, fc, d in self._params:
            delayed = line[(k - d) % n_line][j] if k >= d else 0.0
            i_ref = min(max(delayed / kt, -i_max), i_max)
            i = current[j]
            current[j] = i_ref + (i - i_ref) * decay
            tau_m = kt * (i_ref + (i - i_ref) * mean)
            w = float(omega[j])
            stop = float(inertia[j]) * w / h + tau_m - b * w
            friction = b * w + min(max(stop, -fc), fc)
            tau_ms.append(tau_m)
            frictions.append(friction)
            out.append(tau_m - friction)
            j += 1
        self._motor, self._friction = tau_ms, frictions
        return np.array(out)

    def step_nodal(self, command, rates, dofs, inertia):
        """:meth:`step` with each joint's rate the entry ``dofs[j]`` of the nodal rates
        ``rates`` (plus 0.0: ``B.T @ rates`` for an input matrix ``B`` that selects them).
        ``dofs`` (n_in,) int64; ``command``, ``inertia`` float arrays."""
        if self.ideal or not self.compiled:
            return self.step(command, [rates[d] + 0.0 for d in dofs], inertia)
        return self._compiled_step(command, rates, dofs, inertia)

    def stepper(self, dofs, inertia):
        """:meth:`step_nodal` with its ``dofs`` and ``inertia`` bound, as a function of
        ``(command, rates)`` (a plant's step: its compiled call made with the arguments
        prepared once, the drives' parameters as they are now)."""
        if self.ideal or not self.compiled:
            return lambda command, rates: self.step_nodal(command, rates, dofs, inertia)
        kernel, params, state, n = kernels.drive_step, self._params_array.copy(), self._state, len(self.names)
        params[:, kernels.D_INERTIA] = inertia

        def step(command, rates):
            out = np.empty((3, n))
            kernel(command, rates, dofs, params, state, self._k, out)
            self._k += 1
            self._motor, self._friction = out[1], out[2]
            return out[0]
        return step

    def _compiled_step(self, command, rate, dofs, inertia):
        params = self._params_array
        params[:, kernels.D_INERTIA] = inertia
        out = np.empty((3, len(self.names)))
        kernels.drive_step(command, rate, dofs, params, self._state, self._k, out)
        self._k += 1
        self._motor, self._friction = out[1], out[2]
        return out[0]
