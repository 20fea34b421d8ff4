r"""The sampled, delayed PID loop on the linear model, exactly, in discrete time.

The loop the ROS nodes run (``plant_node`` + ``pid_controller_node``): the plant is
continuous; the controller samples the measurement ``y`` at ``t_j = j T``
(``T = 1 / rate``), runs :class:`~flexmech_ros.core.pid.Pid` (unsaturated) and the
torque ``u_j`` acts, held constant, from ``t_j + tau`` until the next command takes
over at ``t_{j+1} + tau`` (``tau`` = ``delay``, any value >= 0). With
``tau = m T + tau'`` (``0 <= tau' < T``) the input over ``[t_j, t_{j+1})`` is
``u_{j-m-1}`` on ``[t_j, t_j + tau')`` and ``u_{j-m}`` after, so the ZOH splits
exactly over the period:

.. math::
    x_{j+1} = \Phi x_j + \Gamma_0 u_{j-m} + \Gamma_1 u_{j-m-1},\quad
    \Phi = e^{FT},\ \Gamma_0 = \int_0^{T-\tau'} e^{Fs}ds\,G,\
    \Gamma_1 = e^{F(T-\tau')}\int_0^{\tau'} e^{Fs}ds\,G .

The PID difference equations are those of :meth:`Pid.update` with ``dt = T``
(``e_j = r - y_j``, set-point fixed, so ``r`` drops out of the perturbation loop)::

    I_j  = I_{j-1} + T e_j                              (rectangle rule, current sample)
    d_j  = d_{j-1} + a ((y_j - y_{j-1}) / T - d_{j-1}),  a = T / (tf + T)
    u_j  = kp e_j + ki I_j - kd d_j

The lifted state is ``[x_j, u_{j-1} .. u_{j-L}, I_{j-1}, d_{j-1}, y_{j-1}]`` (``L = m``
past commands, ``m + 1`` when ``tau'`` > 0; the integrator only with ``ki > 0``, the
filter state only with ``tf > 0``, ``y_{j-1}`` only with ``kd > 0``), and the loop is
``s_{j+1} = A_cl s_j``. Its eigenvalues are the closed-loop poles in the z-plane; the
loop is stable when the spectral radius ``rho < 1``; ``rho`` is the growth factor per
sample.

The plant's physics step (``dt_physics``, 1 ms in ``plant_node``) matters only through
the delay: a command takes effect at the first physics step boundary after it arrives,
so with ``dt_physics`` set the delay is rounded *up* to a multiple of it (a delay of
exactly one step stays one step). In the ROS loop the measurement is published at a
step boundary, the command arrives well within the next step, so the effective delay
is one physics step: ``delay = dt_physics = 1 ms`` (the default). ``dt_physics=None``
uses the delay as given.

Margins (all of the sampled loop; see :class:`LoopResult`):

* gain margins: the factors ``k`` on the whole controller (``kp, ki, kd`` together) at
  which ``rho`` crosses 1, above and below ``k = 1`` (log scan of
  ``[k_min, k_max]`` then bisection);
* delay margin: the smallest *extra* pure delay [s] (continuous, added to the
  effective delay, not rounded to physics steps) at which ``rho`` reaches 1 (scan of
  ``(0, 25 T]`` in steps of ``T / 16``, then bisection; an unstable window narrower
  than a step could be missed): the time-domain phase margin, exact for the sampled
  loop with its aliasing and its flexible modes. This is the reference margin;
* phase margin [deg] at the gain crossovers of the loop transfer function
  ``L(z) = C(z) P(z)`` on the unit circle ``z = e^{j w T}`` (``P`` the sampled plant
  with its delay, ``C`` the PID as above; characteristic equation ``1 + L = 0``):
  ``PM = 180 deg + arg L`` at ``|L| = 1`` (in ``(-180, 180]``), for every crossover in
  ``0 < w < pi / T``. A flexible plant has several crossovers (one pair per lightly
  damped resonance) and a stable loop may have a negative ``PM`` at one of them; what a
  delay must add there is the lag ``PM mod 360 deg``, i.e. an extra delay
  ``(PM mod 360) / w_c``. The reported phase margin is the ``PM`` of the crossover with
  the smallest such delay (the critical one). An extra delay of ``k`` whole samples
  multiplies ``L`` by ``e^{-j w k T}`` exactly; any other delay also changes the ZOH
  split, and a mode aliased from above ``rate / 2`` turns with its own frequency, not
  the base-band one. So ``lag / w_c`` is only an estimate of the delay margin (close for
  the low-frequency rigid-body crossover, wrong for aliased modes); the eigenvalue scan
  is the reference.
"""

import math
from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np
import scipy.linalg

from .errors import ConfigurationError
from .linearization import LinearModel, _balance, linearize

FEEDBACKS = ("q", "shaft")


# -- the plant -----------------------------------------------------------------------------------

def _plant(model_or_linear, feedback, q):
    """``(F, g, c)``: continuous ``x' = F x + g u``, measurement ``y = c x``.

    Accepts a :class:`FlexibleModel` or a :class:`Mechanism` (linearized at ``q``), a
    :class:`LinearModel`, a :class:`LinearSystem`, or a tuple ``(F, G, c)`` (``c`` the
    measured output row; ``feedback`` is then ignored).
    """
    if feedback not in FEEDBACKS:
        raise ConfigurationError(f"feedback must be 'q' or 'shaft', got {feedback!r}")
    if isinstance(model_or_linear, tuple):
        if len(model_or_linear) != 3:
            raise ConfigurationError("a plant tuple must be (F, G, c)")
        F, G, c = (np.asarray(a, dtype=float) for a in model_or_linear)
        F = np.atleast_2d(F)
        g = G.reshape(-1)
        c = c.reshape(-1)
        if F.shape != (g.size, g.size) or c.size != g.size:
            raise ConfigurationError(f"plant tuple shapes do not match: F {F.shape}, G {G.shape}, c {c.shape}")
        return F, g, c
    obj = model_or_linear
    if hasattr(obj, "lin") and isinstance(getattr(obj, "lin"), LinearModel):       # LinearSystem
        obj = obj.lin
    if not isinstance(obj, LinearModel):
        from .dynamics import FlexibleModel
        from .mechanism import Mechanism
        if isinstance(obj, Mechanism):
            obj = FlexibleModel(obj)
        if not isinstance(obj, FlexibleModel):
            raise ConfigurationError(f"expected a FlexibleModel, Mechanism, LinearModel or (F, G, c), "
                                     f"got {type(model_or_linear).__name__}")
        if obj.mech.n_in != 1:
            raise ConfigurationError(f"the loop closes one input; the mechanism has {obj.mech.n_in}")
        qv = np.atleast_1d(np.asarray(q, dtype=float))
        if qv.size != 1 or not np.all(np.isfinite(qv)):
            raise ConfigurationError(f"q must be one finite crank angle [rad], got {q!r}")
        obj = linearize(obj, qv)
    lin = obj
    if lin.G.shape[1] != 1:
        raise ConfigurationError(f"the loop closes one input; the linear model has {lin.G.shape[1]}")
    if feedback == "shaft":
        if "shaft_angle" not in lin.output_names:
            raise ConfigurationError("the linear model has no 'shaft_angle' output")
        c = lin.H[lin.output_names.index("shaft_angle")]
    else:
        c = np.zeros(lin.F.shape[0])
        c[lin.q_index] = 1.0
    return np.asarray(lin.F, dtype=float), np.asarray(lin.G[:, 0], dtype=float), np.asarray(c, dtype=float)


def _number(name, value, *, positive=False):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigurationError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v < 0 or (positive and v == 0):
        raise ConfigurationError(f"{name} must be finite and {'> 0' if positive else '>= 0'}, got {value!r}")
    return v


def effective_delay(delay, dt_physics):
    """The delay rounded up to the next physics step boundary (``dt_physics=None``: as given)."""
    delay = _number("delay [s]", delay)
    if dt_physics is None or dt_physics == 0:
        return delay
    h = _number("dt_physics [s]", dt_physics, positive=True)
    return math.ceil(delay / h - 1e-9) * h


def _zoh(F, g, h, d):
    """``(e^{Fh}, int_0^h e^{Fs} ds g)`` from one exponential of the ``(n+1)``-square augmented
    matrix, balanced by the diagonal similarity ``d`` (as in
    :func:`~flexmech_ros.core.linearization.exponential_phis`)."""
    n = F.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = F * (h * d[:, None] / d[None, :])
    aug[:n, n] = h * d * g
    X = scipy.linalg.expm(aug)
    return X[:n, :n] * (d[None, :] / d[:, None]), X[:n, n] / d


class _Sampled:
    """The plant sampled at ``T`` with its input delayed by ``tau`` (see the module notes)."""

    def __init__(self, F, g, c, T, tau):
        self.F, self.g, self.c, self.T, self.tau = F, g, c, T, tau
        m = int(math.floor(tau / T + 1e-9))
        frac = tau - m * T
        if frac < 1e-9 * T:
            frac = 0.0
        self.m, self.frac = m, frac
        d = _balance(F)
        self.Phi, Pg = _zoh(F, g, T, d)
        if frac == 0.0:
            self.Gam0, self.Gam1 = Pg, None
            self.L = m
        else:
            E0, self.Gam0 = _zoh(F, g, T - frac, d)
            _, P1g = _zoh(F, g, frac, d)
            self.Gam1 = E0 @ P1g
            self.L = m + 1
        self.n = F.shape[0]

    def plant_response(self, z):
        """``P(z) = c (zI - Phi)^-1 (Gam0 z^-m + Gam1 z^-m-1)`` at the points ``z`` (1-D array).

        One complex Schur form ``Phi = Q U Q^H``, then a back substitution vectorized over ``z``.
        """
        if not hasattr(self, "_schur"):
            U, Q = scipy.linalg.schur(self.Phi.astype(complex), output="complex")
            b1 = Q.conj().T @ self.Gam1 if self.Gam1 is not None else None
            self._schur = (U, self.c @ Q, Q.conj().T @ self.Gam0, b1)
        U, cq, b0, b1 = self._schur
        z = np.asarray(z, dtype=complex).reshape(-1)
        rhs = b0[:, None] * (z ** (-self.m))[None, :]
        if b1 is not None:
            rhs = rhs + b1[:, None] * (z ** (-self.m - 1))[None, :]
        n = self.n
        w = np.empty((n, z.size), dtype=complex)
        for i in range(n - 1, -1, -1):
            acc = rhs[i] + U[i, i + 1:] @ w[i + 1:] if i + 1 < n else rhs[i]
            w[i] = acc / (z - U[i, i])
        return cq @ w


@dataclass
class _Gains:
    kp: float
    ki: float
    kd: float
    tf: float

    def scaled(self, k):
        return _Gains(self.kp * k, self.ki * k, self.kd * k, self.tf)


def _controller_layout(gains, T):
    """Which controller states exist, and ``a`` of the derivative filter."""
    a = T / (gains.tf + T)
    has_i = gains.ki > 0
    has_y = gains.kd > 0
    has_d = has_y and a < 1.0
    return a, has_i, has_d, has_y


def _closed_loop(s, gains, layout):
    """The lifted closed-loop matrix ``A_cl`` (see the module notes)."""
    T, n, L, m = s.T, s.n, s.L, s.m
    a, has_i, has_d, has_y = layout
    i_I = n + L
    i_d = i_I + has_i
    i_y = i_d + has_d
    N = i_y + has_y
    kp, ki, kd = gains.kp, gains.ki, gains.kd
    # u_j = ur . s_j
    ur = np.zeros(N)
    ur[:n] = -(kp + ki * T + (kd * a / T if has_y else 0.0)) * s.c
    if has_i:
        ur[i_I] = ki
    if has_d:
        ur[i_d] = -kd * (1.0 - a)
    if has_y:
        ur[i_y] = kd * a / T
    A = np.zeros((N, N))
    A[:n, :n] = s.Phi
    if m == 0:
        A[:n] += np.outer(s.Gam0, ur)
    else:
        A[:n, n + m - 1] += s.Gam0
    if s.Gam1 is not None:
        A[:n, n + m] += s.Gam1
    if L:
        A[n] = ur
        for i in range(1, L):
            A[n + i, n + i - 1] = 1.0
    if has_i:
        A[i_I, i_I] = 1.0
        A[i_I, :n] = -T * s.c
    if has_d:
        A[i_d, i_d] = 1.0 - a
        A[i_d, :n] = (a / T) * s.c
        A[i_d, i_y] = -a / T
    if has_y:
        A[i_y, :n] = s.c
    return A


def _controller_response(gains, T, z):
    """``C(z)`` with ``u = -C(z) y``: ``kp + ki T z/(z-1) + kd a (z-1) / (T (z - (1-a)))``."""
    a = T / (gains.tf + T)
    C = gains.kp + np.zeros_like(z)
    if gains.ki > 0:
        C = C + gains.ki * T * z / (z - 1.0)
    if gains.kd > 0:
        C = C + gains.kd * a * (z - 1.0) / (T * (z - (1.0 - a)))
    return C


def _rho(A):
    return float(np.max(np.abs(np.linalg.eigvals(A))))


# -- results -------------------------------------------------------------------------------------

@dataclass
class Mode:
    """One closed-loop eigenvalue and its continuous equivalent ``s = ln(z) / T``.

    Attributes
    ----------
    z : complex            the eigenvalue (z-plane); ``Im z >= 0`` of a pair.
    magnitude : float      ``|z|``, the growth factor per sample.
    frequency_hz : float   ``|Im s| / 2 pi`` in the base band ``[0, rate / 2]``: a mode of a
                           higher frequency ``f`` shows at its alias ``|f - k rate|``.
    zeta : float           damping ratio ``-Re s / |s|`` (negative: growing; 1 for ``z = 0``).
    growth_per_s : float   ``Re s = ln|z| / T`` [1/s].
    plant_mode_hz : float or None
                           where the eigenvalue comes from: the natural frequency ``|lambda| / 2 pi``
                           of the open-loop plant pole ``e^{lambda T}`` it starts from when the
                           controller gain is raised from 0 to 1 (eigenvalues tracked by continuity),
                           i.e. the plant mode before aliasing; None: it starts at a controller or
                           delay state.
    """

    z: complex
    magnitude: float
    frequency_hz: float
    zeta: float
    growth_per_s: float
    plant_mode_hz: Optional[float] = None

    def as_dict(self):
        return {"z": [float(self.z.real), float(self.z.imag)], "magnitude": self.magnitude,
                "frequency_hz": self.frequency_hz, "zeta": self.zeta, "growth_per_s": self.growth_per_s,
                "plant_mode_hz": self.plant_mode_hz}


def _mode(z, T, origin=None):
    z = complex(z)
    if z.imag < 0:
        z = z.conjugate()
    mag = abs(z)
    if mag == 0.0:
        return Mode(z, 0.0, 0.0, 1.0, -math.inf, origin)
    sr, si = math.log(mag) / T, math.atan2(z.imag, z.real) / T
    wn = math.hypot(sr, si)
    zeta = -sr / wn if wn > 0 else (1.0 if sr < 0 else -1.0)
    return Mode(z, mag, abs(si) / (2 * math.pi), zeta, sr, origin)


@dataclass
class LoopResult:
    """The sampled closed loop (see the module notes for the definitions).

    Attributes
    ----------
    eigenvalues : ndarray (complex)  closed-loop poles, z-plane, descending ``|z|``.
    spectral_radius : float          ``rho = max |z|``: growth factor per sample.
    stable : bool                    ``rho < 1``.
    least_damped : Mode              the eigenvalue of largest ``|z|``: the slowest decay (or
                                     fastest growth) per sample, the one that sets ``rho``.
    lowest_zeta : Mode               the eigenvalue of smallest damping ratio (not the same: a
                                     lightly damped high mode decays faster per sample than a
                                     better damped slow one).
    gain_margin : float or None      the factor ``k > 1`` on the whole controller where ``rho``
                                     reaches 1 (None: stable up to ``k_max``, or unstable at 1).
    gain_margin_lower : float or None  the factor ``k < 1`` where ``rho`` reaches 1 (None:
                                     stable down to ``k_min``, or unstable at 1).
    stable_gain_ranges : list of (k_lo, k_hi)  the intervals of ``k`` in ``[k_min, k_max]``
                                     with ``rho < 1`` (edges at the scan limits are the limits).
    delay_margin : float or None     the smallest extra pure delay [s] that makes ``rho`` reach 1
                                     (0.0 when unstable; None: stable up to ``delay_max``).
    delay_margin_mode : Mode or None the mode that goes unstable there.
    phase_margin_deg : float or None the phase margin at the critical gain crossover of
                                     ``L(e^{jwT})`` (None: unstable, or no crossover).
    crossover_hz : float or None     the frequency of that crossover.
    crossovers : list of dict        every crossover: ``frequency_hz``, ``phase_margin_deg``
                                     (``(-180, 180]``), ``lag_margin_deg`` (``PM mod 360``),
                                     ``delay_margin_s`` (``lag / w_c``).
    settings : dict                  what was analysed (gains, rate, delays, feedback, q).
    """

    eigenvalues: np.ndarray
    spectral_radius: float
    stable: bool
    least_damped: Mode
    lowest_zeta: Optional[Mode] = None
    gain_margin: Optional[float] = None
    gain_margin_lower: Optional[float] = None
    stable_gain_ranges: List = field(default_factory=list)
    delay_margin: Optional[float] = None
    delay_margin_mode: Optional[Mode] = None
    phase_margin_deg: Optional[float] = None
    crossover_hz: Optional[float] = None
    crossovers: List = field(default_factory=list)
    settings: dict = field(default_factory=dict)

    def as_dict(self):
        """JSON-ready dict (eigenvalues as ``[re, im]`` pairs)."""
        return {
            "spectral_radius": self.spectral_radius, "stable": bool(self.stable),
            "least_damped": self.least_damped.as_dict(),
            "lowest_zeta": self.lowest_zeta.as_dict() if self.lowest_zeta else None,
            "gain_margin": self.gain_margin, "gain_margin_lower": self.gain_margin_lower,
            "stable_gain_ranges": [list(r) for r in self.stable_gain_ranges],
            "delay_margin_s": self.delay_margin,
            "delay_margin_mode": self.delay_margin_mode.as_dict() if self.delay_margin_mode else None,
            "phase_margin_deg": self.phase_margin_deg, "crossover_hz": self.crossover_hz,
            "crossovers": self.crossovers, "settings": self.settings,
            "eigenvalues": [[float(z.real), float(z.imag)] for z in self.eigenvalues],
        }


# -- the analysis --------------------------------------------------------------------------------

class SampledLoop:
    """The sampled loop of one plant, rate and delay; gains and extra delay vary cheaply.

    Parameters are those of :func:`sampled_loop`.
    """

    def __init__(self, model_or_linear, *, kp, ki=0.0, kd=0.0, tf=0.0, rate=500.0, delay=0.001,
                 feedback="q", dt_physics=1e-3, q=0.0):
        self.gains = _Gains(_number("kp", kp), _number("ki", ki), _number("kd", kd), _number("tf", tf))
        self.rate = _number("rate [Hz]", rate, positive=True)
        self.T = 1.0 / self.rate
        if dt_physics:
            h = _number("dt_physics [s]", dt_physics, positive=True)
            ratio = self.T / h
            if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
                raise ConfigurationError(
                    f"the plant publishes at physics step boundaries: the sample period 1/rate = "
                    f"{self.T:g} s must be a multiple of dt_physics = {h:g} s (or no rounding: "
                    "dt_physics=None, --physics-dt 0)")
        self.delay = _number("delay [s]", delay)
        self.tau = effective_delay(delay, dt_physics)
        self.feedback = feedback
        self.q = q
        self.dt_physics = dt_physics
        self.F, self.g, self.c = _plant(model_or_linear, feedback, q)
        self.plant_eig = np.linalg.eigvals(self.F)
        self.sampled = _Sampled(self.F, self.g, self.c, self.T, self.tau)
        self._layout = _controller_layout(self.gains, self.T)

    # matrices
    def matrix(self, k=1.0, extra_delay=0.0):
        """The lifted closed-loop matrix with the controller scaled by ``k`` and the delay
        lengthened by ``extra_delay`` [s]."""
        s = self.sampled if extra_delay == 0 else _Sampled(self.F, self.g, self.c, self.T,
                                                           self.tau + extra_delay)
        return _closed_loop(s, self.gains.scaled(k), self._layout)

    def spectral_radius(self, k=1.0, extra_delay=0.0):
        return _rho(self.matrix(k, extra_delay))

    def eigenvalues(self, k=1.0, extra_delay=0.0):
        ev = np.linalg.eigvals(self.matrix(k, extra_delay))
        return ev[np.lexsort((-ev.imag, -np.abs(ev)))]

    def origins(self, extra_delay=0.0, steps=48):
        """``(eigenvalues, origins)`` at ``k = 1``: each eigenvalue (order of :meth:`eigenvalues`)
        with the natural frequency [Hz] of the plant pole it continues from at ``k = 0``, or None
        for a controller or delay state (tracked over ``k`` in ``steps`` steps)."""
        from scipy.optimize import linear_sum_assignment

        # A(0): the plant poles e^{lambda T}, and the delay line and controller states (0, 1, 1 - a)
        ev0 = np.linalg.eigvals(self.matrix(0.0, extra_delay))
        zp = np.exp(self.plant_eig * self.T)
        hz = np.abs(self.plant_eig) / (2 * math.pi)
        assign = [None] * ev0.size
        rows, cols = linear_sum_assignment(np.abs(ev0[:, None] - zp[None, :]))
        for r_, c_ in zip(rows, cols):
            assign[r_] = float(hz[c_])
        cur, lab = ev0, assign
        for k in np.linspace(0.0, 1.0, steps + 1)[1:]:
            ev = np.linalg.eigvals(self.matrix(float(k), extra_delay))
            rows, cols = linear_sum_assignment(np.abs(cur[:, None] - ev[None, :]))
            new_lab = [None] * ev.size
            for r_, c_ in zip(rows, cols):
                new_lab[c_] = lab[r_]
            cur, lab = ev, new_lab
        order = np.lexsort((-cur.imag, -np.abs(cur)))
        return cur[order], [lab[i] for i in order]

    def mode(self, z, origin=None):
        return _mode(z, self.T, origin)

    def least_damped(self, extra_delay=0.0):
        """The :class:`Mode` of largest ``|z|``, with its origin."""
        ev, lab = self.origins(extra_delay)
        return self.mode(ev[0], lab[0])

    def loop_response(self, freqs_hz):
        """``L(e^{j 2 pi f T})`` at the frequencies [Hz] (the characteristic equation is ``1 + L = 0``)."""
        z = np.exp(2j * math.pi * np.asarray(freqs_hz, dtype=float) * self.T)
        return _controller_response(self.gains, self.T, z) * self.sampled.plant_response(z)

    # margins
    def gain_margins(self, k_min=1e-3, k_max=1e3, per_decade=30, rtol=1e-7):
        """``(upper, lower, stable_ranges)``: see :class:`LoopResult`."""
        n = int(math.ceil(per_decade * math.log10(k_max / k_min))) + 1
        ks = np.unique(np.append(np.geomspace(k_min, k_max, n), 1.0))
        stab = np.array([self.spectral_radius(k) < 1.0 for k in ks])

        def edge(k_stable, k_unstable):
            lo, hi = k_stable, k_unstable
            while abs(hi - lo) > rtol * min(lo, hi):
                mid = math.sqrt(lo * hi)
                if self.spectral_radius(mid) < 1.0:
                    lo = mid
                else:
                    hi = mid
            return 0.5 * (lo + hi)

        ranges = []
        i = 0
        while i < ks.size:
            if not stab[i]:
                i += 1
                continue
            j = i
            while j + 1 < ks.size and stab[j + 1]:
                j += 1
            lo = edge(ks[i], ks[i - 1]) if i > 0 else float(ks[0])
            hi = edge(ks[j], ks[j + 1]) if j + 1 < ks.size else float(ks[-1])
            ranges.append((float(lo), float(hi)))
            i = j + 1
        upper = lower = None
        i1 = int(np.flatnonzero(ks == 1.0)[0])
        if stab[i1]:
            for lo, hi in ranges:
                if lo <= 1.0 <= hi:
                    upper = None if hi >= k_max else hi
                    lower = None if lo <= k_min else lo
        return upper, lower, ranges

    def delay_margin(self, delay_max=None, step=None, tol=1e-7):
        """``(margin [s] or None, Mode at the margin)``: the smallest extra delay with ``rho >= 1``."""
        if self.spectral_radius() >= 1.0:
            return 0.0, None
        delay_max = 25 * self.T if delay_max is None else delay_max
        step = self.T / 16 if step is None else step
        prev = 0.0
        d = step
        while d <= delay_max + 1e-15:
            if self.spectral_radius(1.0, d) >= 1.0:
                lo, hi = prev, d
                while hi - lo > tol * self.T:
                    mid = 0.5 * (lo + hi)
                    if self.spectral_radius(1.0, mid) >= 1.0:
                        hi = mid
                    else:
                        lo = mid
                return hi, self.least_damped(hi)
            prev = d
            d += step
        return None, None

    def crossovers(self, n_grid=3000):
        """Gain crossovers of ``L`` in ``(0, rate / 2)``: list of dicts (see :class:`LoopResult`)."""
        fN = 0.5 * self.rate
        grid = np.geomspace(1e-3, fN * (1 - 1e-9), n_grid)
        # dense near the open-loop poles (resonances), where |L| changes fast
        angles = np.abs(np.angle(np.exp(self.plant_eig * self.T))) / (2 * math.pi * self.T)
        rel = np.concatenate([-np.geomspace(1e-1, 1e-7, 40), np.geomspace(1e-7, 1e-1, 40)])
        extra = (angles[:, None] * (1 + rel[None, :])).ravel()
        grid = np.unique(np.concatenate([grid, extra[(extra > 1e-3) & (extra < fN)]]))
        with np.errstate(divide="ignore", invalid="ignore"):
            Lw = self.loop_response(grid)
            g = np.log(np.abs(Lw))
        out = []
        ok = np.isfinite(g)
        idx = np.flatnonzero(ok[:-1] & ok[1:] & (np.sign(g[:-1]) != np.sign(g[1:])))
        for i in idx:
            lo, hi = grid[i], grid[i + 1]
            glo = g[i]
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                gm = float(np.log(np.abs(self.loop_response([mid])[0])))
                if np.sign(gm) == np.sign(glo):
                    lo, glo = mid, gm
                else:
                    hi = mid
                if hi - lo < 1e-12 * hi:
                    break
            f = 0.5 * (lo + hi)
            Lc = self.loop_response([f])[0]
            pm = math.degrees(math.atan2(-Lc.imag, -Lc.real))       # arg L + 180 deg, in (-180, 180]
            lag = pm % 360.0                                          # the lag a delay must add
            out.append({"frequency_hz": float(f), "phase_margin_deg": float(pm),
                        "lag_margin_deg": float(lag),
                        "delay_margin_s": float(math.radians(lag) / (2 * math.pi * f))})
        return out

    def settings(self):
        g = self.gains
        return {"kp": g.kp, "ki": g.ki, "kd": g.kd, "tf": g.tf, "rate": self.rate, "delay": self.delay,
                "effective_delay": self.tau, "dt_physics": self.dt_physics, "feedback": self.feedback,
                "q": float(np.atleast_1d(self.q)[0]) if np.size(self.q) == 1 else list(self.q)}

    def analyse(self, margins=True, k_max=1e3, delay_max=None):
        ev, lab = self.origins()
        rho = float(np.abs(ev[0]))
        modes = [self.mode(z, o) for z, o in zip(ev, lab) if z != 0]
        res = LoopResult(eigenvalues=ev, spectral_radius=rho, stable=rho < 1.0,
                         least_damped=self.mode(ev[0], lab[0]),
                         lowest_zeta=min(modes, key=lambda md: md.zeta) if modes else self.mode(ev[0]),
                         settings=self.settings())
        if margins:
            res.gain_margin, res.gain_margin_lower, res.stable_gain_ranges = self.gain_margins(
                k_min=1.0 / k_max, k_max=k_max)
            res.delay_margin, res.delay_margin_mode = self.delay_margin(delay_max)
            res.crossovers = self.crossovers()
            if res.crossovers and res.stable:
                worst = min(res.crossovers, key=lambda c: c["delay_margin_s"])
                res.phase_margin_deg, res.crossover_hz = worst["phase_margin_deg"], worst["frequency_hz"]
        return res


def sampled_loop(model_or_linear, *, kp, ki=0.0, kd=0.0, tf=0.0, rate=500.0, delay=0.001,
                 feedback="q", dt_physics=1e-3, q=0.0, margins=True, k_max=1e3, delay_max=None):
    """The exact discrete-time closed loop of the sampled, delayed PID on the linear plant.

    Parameters
    ----------
    model_or_linear : FlexibleModel, Mechanism, LinearModel, LinearSystem or (F, G, c)
        The plant; a non-linear model is linearized at ``q``.
    kp, ki, kd : float
        PID gains [N m/rad], [N m/(rad s)], [N m s/rad] (the law of :class:`Pid`, unsaturated).
    tf : float
        Derivative filter time constant [s] (``derivative_filter_tc``).
    rate : float
        Controller sample rate [Hz] (the measurement rate: ``joint_states`` at 500 Hz).
    delay : float
        From the sample instant to the torque taking effect [s] (any value >= 0).
    feedback : {'q', 'shaft'}
        Measured ``y``: the ERLS crank angle ``q`` or the shaft encoder ``q + theta_1``.
    dt_physics : float or None
        Physics step [s]: the delay is rounded up to a multiple of it (None: not rounded).
    q : float
        Operating point [rad].
    margins : bool
        Also compute the gain, delay and phase margins (slower).
    k_max : float
        Upper end of the gain-margin scan (``k_min = 1 / k_max``).
    delay_max : float, optional
        Upper end of the delay-margin scan [s] (25 sample periods by default).

    Returns
    -------
    LoopResult
    """
    loop = SampledLoop(model_or_linear, kp=kp, ki=ki, kd=kd, tf=tf, rate=rate, delay=delay,
                       feedback=feedback, dt_physics=dt_physics, q=q)
    return loop.analyse(margins=margins, k_max=k_max, delay_max=delay_max)


def stability_map(model, kp_values, kd_values, *, ki=0.0, tf=0.0, rate=500.0, delay=0.001,
                  feedback="q", dt_physics=1e-3, q=0.0):
    """Spectral radius of the sampled loop over a grid of gains.

    Returns
    -------
    ndarray, shape (len(kp_values), len(kd_values))
        ``rho[i, j]`` at ``kp_values[i]``, ``kd_values[j]`` (the same ``ki``, ``tf``, rate, delay).
    """
    kp_values = np.asarray(kp_values, dtype=float).reshape(-1)
    kd_values = np.asarray(kd_values, dtype=float).reshape(-1)
    if kp_values.size == 0 or kd_values.size == 0:
        raise ConfigurationError("stability_map needs at least one kp and one kd")
    if not (np.all(np.isfinite(kp_values)) and np.all(np.isfinite(kd_values))
            and kp_values.min() >= 0 and kd_values.min() >= 0):
        raise ConfigurationError("kp and kd values must be finite and >= 0")
    base = SampledLoop(model, kp=1.0, ki=ki, kd=1.0, tf=tf, rate=rate, delay=delay, feedback=feedback,
                       dt_physics=dt_physics, q=q)
    s, T = base.sampled, base.T
    rho = np.empty((kp_values.size, kd_values.size))
    for i, kp in enumerate(kp_values):
        for j, kd in enumerate(kd_values):
            gains = _Gains(float(kp), base.gains.ki, float(kd), base.gains.tf)
            rho[i, j] = _rho(_closed_loop(s, gains, _controller_layout(gains, T)))
    return rho


def plot_stability_map(path, kp_values, kd_values, rho, *, mark=None, title=None):
    """Write a PNG of ``rho`` over ``(kp, kd)``: filled contours, the ``rho = 1`` line, a marker.

    Parameters
    ----------
    path : str
    kp_values, kd_values : array_like
    rho : ndarray, shape (len(kp_values), len(kd_values))   from :func:`stability_map`.
    mark : (kp, kd), optional   a point to mark (the tuned gains).
    title : str, optional
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    kp = np.asarray(kp_values, dtype=float)
    kd = np.asarray(kd_values, dtype=float)
    rho = np.asarray(rho, dtype=float)
    if rho.shape != (kp.size, kd.size):
        raise ConfigurationError(f"rho must have shape ({kp.size}, {kd.size}), got {rho.shape}")
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    try:
        lo, hi = min(float(rho.min()), 0.999), max(float(rho.max()), 1.001)
        norm = TwoSlopeNorm(vmin=lo, vcenter=1.0, vmax=hi)        # green stable, red unstable
        if kp.size > 1 and kd.size > 1:
            levels = np.unique(np.concatenate([np.linspace(lo, 1.0, 21), np.linspace(1.0, hi, 21)]))
            cs = ax.contourf(kp, kd, rho.T, levels=levels, cmap="RdYlGn_r", norm=norm)
            if rho.min() < 1.0 < rho.max():
                ax.contour(kp, kd, rho.T, levels=[1.0], colors="k", linewidths=1.5)
        else:
            cs = ax.scatter(np.repeat(kp, kd.size), np.tile(kd, kp.size), c=rho.ravel(), cmap="RdYlGn_r",
                            norm=norm)
        fig.colorbar(cs, ax=ax, label="spectral radius rho per sample (black: rho = 1)")
        if kp.min() > 0 and kp.size > 1:
            ax.set_xscale("log")
        if kd.min() > 0 and kd.size > 1:
            ax.set_yscale("log")
        if mark is not None:
            ax.plot([mark[0]], [mark[1]], "k*", markersize=12, label=f"kp = {mark[0]:g}, kd = {mark[1]:g}")
            ax.legend(loc="best")
        ax.set_xlabel("kp [N m/rad]")
        ax.set_ylabel("kd [N m s/rad]")
        ax.set_title(title or "sampled loop: rho = 1 is the stability boundary")
        fig.tight_layout()
        fig.savefig(path, dpi=100)
    finally:
        plt.close(fig)
    return path


def joint_pd_radius(model, *, kp, kd, q=None, rate=500.0, delay=0.001, dt_physics=1e-3):
    r"""Spectral radius of the sampled, delayed joint PD loop of a mechanism with any number of
    motors, on its linear model at ``q``.

    Each motor's torque is ``u_i = -kp_i (theta_i - theta_i^*) - kd_i theta_dot_i`` from its
    joint's measured angle and rate (``joint_states``: the deformed nodal angles, elastic
    rotations included), sampled at ``rate`` and taking effect ``delay`` after the sample
    (rounded up to the physics step, :func:`effective_delay`), held until the next command:
    the loop an outside controller over ROS closes. With ``x_{j+1} = Phi x_j + Gam0 u_{j-m} +
    Gam1 u_{j-m-1}`` (module notes, one column per motor) the lifted state is
    ``[x_j, u_{j-1} .. u_{j-L}]``; the loop is stable when the radius is below 1.

    Parameters
    ----------
    model : FlexibleModel
    kp, kd : sequence of float
        One gain per motor, in the YAML's input order [N m/rad], [N m s/rad].
    q : array_like, optional
        Operating point (default: the YAML's ``reference_q``).

    Returns
    -------
    float
    """
    from .plant import JointReadout

    mech = model.mech
    kp, kd = (np.asarray(k, dtype=float).reshape(-1) for k in (kp, kd))
    if kp.shape != (mech.n_in,) or kd.shape != (mech.n_in,):
        raise ConfigurationError(f"kp and kd take one gain per motor ({mech.n_in}), got {kp.size} and {kd.size}")
    q = mech.reference_q if q is None else np.atleast_1d(np.asarray(q, dtype=float))
    lin = linearize(model, q)
    F, G = np.asarray(lin.F, dtype=float), np.asarray(lin.G[:, :mech.n_in], dtype=float)
    n = model.n
    st = model.kin.solve(q)
    readout = JointReadout(mech)
    names = [js[0] for js in mech.joint_states]
    for name, joint in zip(mech.input_names, mech.motor_joints):   # each motor's measured joint
        if joint is None:
            raise ConfigurationError(f"input {name!r} acts at no measured joint")
    joints = [names.index(joint) for joint in mech.motor_joints]
    W = np.hstack([model.P, st.S])
    Jw = readout._gather[joints] @ W                           # joint angles per (u, q)
    Hp, Hv = np.zeros((mech.n_in, 2 * n)), np.zeros((mech.n_in, 2 * n))
    Hp[:, n:], Hv[:, :n] = Jw, Jw
    K = kp[:, None] * Hp + kd[:, None] * Hv                    # u_j = -K x_j
    T = 1.0 / _number("rate [Hz]", rate, positive=True)
    tau = effective_delay(delay, dt_physics)
    m = int(math.floor(tau / T + 1e-9))
    frac = tau - m * T
    frac = 0.0 if frac < 1e-9 * T else frac
    d = _balance(F)
    Phi = _zoh(F, G[:, 0], T, d)[0]
    cols = [(_zoh(F, G[:, i], T - frac, d), _zoh(F, G[:, i], frac, d)[1] if frac else None)
            for i in range(mech.n_in)]
    Gam0 = np.stack([c[0][1] for c in cols], axis=1)
    Gam1 = np.stack([c[0][0] @ c[1] for c in cols], axis=1) if frac else None
    L, ni, nx = m + (1 if frac else 0), mech.n_in, 2 * n
    A = np.zeros((nx + L * ni, nx + L * ni))
    A[:nx, :nx] = Phi
    def place(block, lag):                                     # the input u_{j-lag}
        if lag == 0:
            A[:nx, :nx] -= block @ K
        else:
            A[:nx, nx + (lag - 1) * ni:nx + lag * ni] += block
    place(Gam0, m)
    if Gam1 is not None:
        place(Gam1, m + 1)
    if L:
        A[nx:nx + ni, :nx] = -K
        for i in range(1, L):
            A[nx + i * ni:nx + (i + 1) * ni, nx + (i - 1) * ni:nx + i * ni] = np.eye(ni)
    return float(np.max(np.abs(np.linalg.eigvals(A))))
