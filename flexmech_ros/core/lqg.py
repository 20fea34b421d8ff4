r"""Model-based vibration control from the linearized model: reduction, LQR, Kalman, scheduling.

The design chain of :func:`design_lqg` at an operating point ``q``:

1. **Linearize** (:func:`~flexmech_ros.core.linearization.linearize`, eqs. (35)-(47)):
   ``x' = F x + G u`` about the static equilibrium, ``x = [u_dot, q_dot, u, q]``.
2. **Reduce** (:func:`reduce_model`). An ordered real Schur form puts the ``2 n_q``
   rigid eigenvalues (zero without gravity; far below the first elastic mode) first; a
   Sylvester equation decouples them from the elastic block, so ``F`` becomes
   ``diag(A_r, A_e)`` exactly. The rigid block is kept whole, in the coordinates
   ``[q - q_e, q_dot]`` of the rigid motion. The damped elastic block is truncated:
   *modal* (the ``modes`` lowest elastic modes, real 2x2 blocks) or *balanced* (the
   ``2 modes`` states of largest Hankel singular value of the elastic block from the torque
   to the outputs, each output scaled to unit RMS response; the H-infinity error of the
   scaled elastic part is bounded by twice the sum of the truncated singular values). The
   measured frequency-response error of the reduced model is
   :func:`frequency_response_error`.
3. **Discretize** at the controller period ``T`` with the loop delay ``tau = m T + tau'``
   in the model: ``xi+ = Phi xi + Gam0 u_{j-m} + Gam1 u_{j-m-1}`` (the command of a sample
   acts from ``t_j + tau``; :class:`~flexmech_ros.core.loop_analysis._Sampled`, the same
   split as the loop analysis), the past commands ``u_{j-1} .. u_{j-m-1}`` as states, and
   the integral of the shaft-angle error ``z+ = z + T (r - y_shaft)``.
4. **LQR** on ``s = [xi, u_past, z]`` (``scipy.linalg.solve_discrete_are``), the weights of
   :class:`LqgWeights` (Bryson's rule: each weight is the inverse square of the value that
   costs as much as the others' reference values): the shaft angle, the shaft rate, the
   displacements of the performance points (the midspans of the links), the integral,
   the torque and its change per sample (a smooth command keeps its effect when the loop's
   timing jitters).
5. **Steady-state Kalman filter** (current estimator) of ``xi`` from the measurements a
   design would use: the shaft encoder and the elastic displacements of chosen points
   (the ``ground_truth/elastic_displacements`` topic; a design on the rig's strain gauges
   or accelerometers, :mod:`~flexmech_ros.core.sensors`, is not made yet), driven by a torque disturbance and a small process noise on every state; the noise
   levels are in :class:`LqgWeights`.

The control law of :class:`LqgController` per sample (measurement ``y_j``, set-point ``r``)::

    xh  = xp + L (y_j - C xp)                     measurement update
    u   = -Kx (xh - xi_ref(r)) - Ku u_past - Kz z  (saturated to [u_min, u_max])
    z  += T (r - y_j[shaft])  unless u is saturated and the error pushes it further (no windup)
    xp  = Phi xh + Gam0 u_{j-m} + Gam1 u_{j-m-1}  prediction

**Scheduling** (:class:`Schedule`): designs at a grid of ``q``; the controller uses the
design nearest to the measured shaft angle, with a hysteresis of a quarter of the grid
spacing. On a change its estimate moves to the new design's coordinates: the rigid
coordinates by their meaning (``q - q_e`` shifts by the change of ``q_e``), the elastic
state through the physical displacements and rates, ``xi_e' = W_e' V_e xi_e`` (``V_e``
the old design's elastic basis, ``W_e'`` the new one's projection). No coordinate is tied
to a mode's rank, so modes that change order along ``q`` leave the change defined; the
past command and the integral carry over unchanged.
"""

import math
from dataclasses import asdict, dataclass, field
from typing import List, Optional

import numpy as np
import scipy.linalg

from .errors import ConfigurationError
from .linearization import LinearModel, linearize


# -- reduction -------------------------------------------------------------------------------------

@dataclass
class ReducedModel:
    """``xi' = A xi + B u``, ``y = C xi`` approximating a :class:`LinearModel`.

    Attributes
    ----------
    A, B, C : ndarray
        Continuous-time reduced model; ``C`` has one row per name of ``output_names``.
    V : ndarray, shape (n_x, r)
        Basis: the full state is ``x ~ x_e + V xi``.
    W : ndarray, shape (r, n_x)
        Projection: ``xi = W (x - x_e)`` (``W V = I``).
    n_rigid : int
        The first ``n_rigid`` states: ``[q - q_e, q_dot]`` of the rigid motion (exact).
    method : str
        ``'modal'`` or ``'balanced'``.
    frequencies_hz : ndarray
        Natural frequencies of the retained elastic states.
    hsv : ndarray or None
        Hankel singular values of the (scaled) elastic block (balanced).
    error_bound : float or None
        ``2 sum`` of the truncated Hankel singular values (balanced).
    x_e : ndarray
        Operating state of the linear model.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    output_names: List[str]
    V: np.ndarray
    W: np.ndarray
    n_rigid: int
    method: str
    frequencies_hz: np.ndarray
    x_e: np.ndarray
    hsv: Optional[np.ndarray] = None
    error_bound: Optional[float] = None

    @property
    def order(self):
        return self.A.shape[0]


def _output_rows(lin, outputs):
    rows = []
    for name in outputs:
        if name not in lin.output_names:
            raise ConfigurationError(f"unknown output {name!r}; the model has e.g. "
                                     f"{lin.output_names[:6]} ... (shaft_angle, s_x(i), s_y(i), x(i), y(i))")
        rows.append(lin.H[lin.output_names.index(name)])
    return np.array(rows).reshape(len(outputs), lin.F.shape[0])


def _rigid_elastic_split(lin):
    """``(Vr, Wr, Ve, We)`` with ``F = Vr Ar Wr + Ve Ae We`` block-diagonal exactly."""
    F = lin.F
    n_x = F.shape[0]
    n_q = n_x - lin.q_index
    n_r = 2 * n_q
    mags = np.sort(np.abs(np.linalg.eigvals(F)))
    lo, hi = mags[n_r - 1], mags[n_r]
    if hi < 10.0 * max(lo, 1e-12) and lo > 0:
        raise ConfigurationError(
            f"no gap between the rigid ({lo:.3g} rad/s) and the elastic ({hi:.3g} rad/s) eigenvalues")
    thresh = math.sqrt(max(lo, 1e-12 * hi) * hi)

    def rigid(re, im):                                            # scipy passes (Re, Im)
        return abs(complex(re, im)) < thresh

    T, Z, sdim = scipy.linalg.schur(F, output="real", sort=rigid)
    if sdim != n_r:
        raise ConfigurationError(f"expected {n_r} rigid eigenvalues, found {sdim}")
    T11, T12, T22 = T[:n_r, :n_r], T[:n_r, n_r:], T[n_r:, n_r:]
    X = scipy.linalg.solve_sylvester(T11, -T22, -T12)          # T11 X - X T22 = -T12
    Zr, Ze = Z[:, :n_r], Z[:, n_r:]
    V_r, V_e = Zr, Zr @ X + Ze                                    # Z S, S = [[I, X], [0, I]]
    W_r, W_e = Zr.T - X @ Ze.T, Ze.T                              # S^-1 Z^T
    # rigid coordinates [q - q_e, q_dot]: R xi_r
    n = n_x // 2
    q_rows = list(range(lin.q_index, n_x)) + [lin.q_index - n + j for j in range(n_q)]
    R = V_r[q_rows]
    V_r = V_r @ np.linalg.inv(R)
    W_r = R @ W_r
    return V_r, W_r, V_e, W_e


def _psd_factor(P):
    """``L`` with ``L L^T = P`` for a symmetric positive semi-definite ``P`` (eigenvalues
    below rounding clipped)."""
    w, U = np.linalg.eigh(0.5 * (P + P.T))
    w = np.clip(w, 0.0, None)
    return U * np.sqrt(w)


def reduce_model(lin, *, modes=3, method="balanced", outputs=("shaft_angle",)):
    """Reduce a :class:`LinearModel` (see the module notes).

    Parameters
    ----------
    lin : LinearModel
    modes : int
        Elastic modes kept (``2 modes`` elastic states).
    method : {'balanced', 'modal'}
    outputs : sequence of str
        Outputs of the reduced model (``lin.output_names``); balanced truncation keeps what
        reaches them.
    """
    if not isinstance(lin, LinearModel):
        raise ConfigurationError(f"reduce_model needs a LinearModel, got {type(lin).__name__}")
    if method not in ("balanced", "modal"):
        raise ConfigurationError(f"method must be 'balanced' or 'modal', got {method!r}")
    outputs = list(outputs)
    H = _output_rows(lin, outputs)
    V_r, W_r, V_e, W_e = _rigid_elastic_split(lin)
    A_e = W_e @ lin.F @ V_e
    B_e = W_e @ lin.G
    C_e = H @ V_e
    n_e = A_e.shape[0]
    r = 2 * int(modes)
    if not (1 <= modes and r <= n_e):
        raise ConfigurationError(f"modes must be in [1, {n_e // 2}], got {modes}")
    lam = np.linalg.eigvals(A_e)
    hsv = bound = None
    if method == "modal":
        w, U = np.linalg.eig(A_e)
        cols, freqs = [], []                                # real 2x2 blocks, ascending |lambda|
        for i in np.argsort(np.abs(w)):
            if w[i].imag < -1e-9 * abs(w[i]):
                continue                                    # the conjugate of a pair
            real = abs(w[i].imag) <= 1e-9 * abs(w[i])
            cols.append([U[:, i].real] if real else [U[:, i].real, U[:, i].imag])
            freqs.append(abs(w[i]) / (2 * math.pi))
        Vall = np.column_stack([c for block in cols for c in block])
        Wall = np.linalg.inv(Vall)
        sizes = np.cumsum([len(block) for block in cols])
        n_blocks = int(np.searchsorted(sizes, r, side="right"))
        keep = int(sizes[n_blocks - 1])
        V_er, W_er = V_e @ Vall[:, :keep], Wall[:keep] @ W_e
        frequencies = np.array(freqs[:n_blocks])
    else:
        if np.max(lam.real) >= 0:
            raise ConfigurationError("balanced truncation needs a damped elastic part "
                                     "(damping_ratio > 0 or Rayleigh damping)")
        Pc = scipy.linalg.solve_continuous_lyapunov(A_e, -B_e @ B_e.T)
        scale = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", C_e, Pc, C_e), 1e-300))
        Cs = C_e / scale[:, None]
        Po = scipy.linalg.solve_continuous_lyapunov(A_e.T, -Cs.T @ Cs)
        Lc, Lo = _psd_factor(Pc), _psd_factor(Po)
        U, s, Vt = np.linalg.svd(Lo.T @ Lc)
        keep = s[:r] > 1e-14 * s[0]
        r = int(np.count_nonzero(keep))
        sr = 1.0 / np.sqrt(s[:r])
        Tb = Lc @ Vt[:r].T * sr                     # x_e-part = Tb xi_b
        Ti = (sr[:, None] * U[:, :r].T) @ Lo.T      # xi_b = Ti x_e-part
        V_er, W_er = V_e @ Tb, Ti @ W_e
        hsv, bound = s, float(2.0 * np.sum(s[r:]))
        frequencies = np.sort(np.abs(np.linalg.eigvals(Ti @ A_e @ Tb)))[::2] / (2 * math.pi)
    V = np.hstack([V_r, V_er])
    W = np.vstack([W_r, W_er])
    A = W @ lin.F @ V
    A[:V_r.shape[1], V_r.shape[1]:] = 0.0                   # exactly decoupled (rounding)
    A[V_r.shape[1]:, :V_r.shape[1]] = 0.0
    return ReducedModel(A=A, B=W @ lin.G, C=H @ V, output_names=outputs, V=V, W=W,
                        n_rigid=V_r.shape[1], method=method, frequencies_hz=frequencies,
                        x_e=lin.x_e.copy(), hsv=hsv, error_bound=bound)


def frequency_response_error(lin, red, frequencies_hz=None):
    """Measured error of the reduced model's frequency response, per output.

    The rigid block is exact in both, so the error is that of the elastic part: for each
    output ``max_w |G(jw) - G_r(jw)| / max_w |G_e(jw)|`` over ``frequencies_hz`` (default
    1-500 Hz, 2000 points), ``G_e`` the full elastic part (its peak is the resonance).

    Returns
    -------
    dict
        ``{output name: relative error}`` and ``"max"``.
    """
    f = np.logspace(0, math.log10(500.0), 2000) if frequencies_hz is None else np.asarray(frequencies_hz)
    H = _output_rows(lin, red.output_names)
    _, _, V_e, W_e = _rigid_elastic_split(lin)
    A_e, B_e, C_e = W_e @ lin.F @ V_e, W_e @ lin.G, H @ V_e
    nr = red.n_rigid
    Ar, Br, Cr = red.A[nr:, nr:], red.B[nr:], red.C[:, nr:]
    full = _response(A_e, B_e[:, 0], C_e, f)
    reduced = _response(Ar, Br[:, 0], Cr, f)
    out = {}
    for i, name in enumerate(red.output_names):
        peak = np.max(np.abs(full[i]))
        out[name] = float(np.max(np.abs(full[i] - reduced[i])) / peak) if peak > 0 else 0.0
    out["max"] = max(out.values())
    return out


def _response(A, b, C, f_hz):
    """``C (jw I - A)^-1 b`` at the frequencies, shape (n_out, n_f), via one eigen-decomposition."""
    w, U = np.linalg.eig(A)
    bt = np.linalg.solve(U, b)
    Ct = C @ U
    s = 2j * math.pi * np.asarray(f_hz)
    return Ct @ (bt[:, None] / (s[None, :] - w[:, None]))


# -- design ----------------------------------------------------------------------------------------

#: What each field of :class:`LqgWeights` means.
WEIGHT_DOCS = {
    "angle": "LQR: shaft-angle error worth one unit of cost [rad]",
    "rate": "LQR: shaft rate worth one unit [rad/s]",
    "vibration": "LQR: displacement of each performance point (s_x, s_y of the midspans) worth one unit [m]",
    "integral": "LQR: integral of the shaft-angle error worth one unit [rad s]",
    "torque": "LQR: torque worth one unit [N m]",
    "torque_rate": "LQR: change of the torque from one sample to the next worth one unit [N m]",
    "torque_noise": "Kalman: torque disturbance, standard deviation per sample [N m]",
    "state_noise": "Kalman: process noise on every reduced state, relative to the torque's effect [-]",
    "encoder_noise": "Kalman: shaft-angle measurement noise, standard deviation [rad]",
    "displacement_noise": "Kalman: elastic-displacement measurement noise, standard deviation [m]",
}


@dataclass
class LqgWeights:
    """Weights of the LQR (Bryson: the size of each quantity that costs one unit) and the
    noise levels of the Kalman filter. Units: rad, rad/s, m, rad s, N m."""

    angle: float = 0.003
    rate: float = 1.0
    vibration: float = 1e-6
    integral: float = 0.1
    torque: float = 0.5
    torque_rate: float = 0.01
    torque_noise: float = 0.02
    state_noise: float = 1e-3
    encoder_noise: float = 1e-3
    displacement_noise: float = 2e-6

    def check(self):
        for k, v in asdict(self).items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigurationError(f"LQG weight {k} must be a finite number > 0, got {v!r}")
        return self


def lqr_gain(A, B, Q, R, N=None):
    """Discrete LQR gain ``K`` (``u = -K x``) minimizing ``sum x'Qx + u'Ru + 2 x'Nu`` for
    ``x+ = A x + B u`` (``scipy.linalg.solve_discrete_are``)."""
    P = scipy.linalg.solve_discrete_are(A, B, Q, R, s=N)
    cross = 0.0 if N is None else N.T
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + cross)


def kalman_gain(A, C, Q, R):
    """Steady-state current-estimator gain ``L`` (``x_{k|k} = x_{k|k-1} + L (y - C x_{k|k-1})``)
    of ``x+ = A x + w``, ``y = C x + v`` with covariances ``Q``, ``R``."""
    S = scipy.linalg.solve_discrete_are(A.T, C.T, Q, R)          # prior covariance
    return S @ C.T @ np.linalg.inv(C @ S @ C.T + R)


def midspan_outputs(mech):
    """``s_x(i), s_y(i)`` of the midspan node of every link with an even number of elements."""
    names = []
    for link in mech.links:
        if link.n_elements % 2 == 0 and link.n_elements > 0:
            node = mech.midspan_node(link.name) + 1
            names += [f"s_x({node})", f"s_y({node})"]
    return names


@dataclass
class LqgDesign:
    """One design at ``q``: the discrete model, the gains and the closed-loop poles.

    The controller state is ``s = [xi (order), u_{j-1} .. u_{j-n_past}, z]`` (``n_past = m + 1``,
    ``m`` whole samples of delay); ``u = -K s`` plus the
    reference term ``Kx xi_ref``. ``L`` is the current-estimator gain of ``xi`` from the
    measurements ``meas_names`` (``y - y_op = Cm xi``, ``y_op`` their values at the operating
    point).
    """

    q: float
    rate: float
    delay: float
    reduced: ReducedModel
    Phi: np.ndarray
    Gam0: np.ndarray
    Gam1: np.ndarray
    m: int
    Cm: np.ndarray
    meas_names: List[str]
    y_op: np.ndarray
    c_shaft: np.ndarray
    K: np.ndarray
    L: np.ndarray
    poles_regulator: np.ndarray
    poles_estimator: np.ndarray
    weights: LqgWeights = field(default_factory=LqgWeights)

    @property
    def order(self):
        return self.reduced.order

    @property
    def n_past(self):
        return self.m + 1

    def xi_ref(self, r):
        """Reduced state of the rigid rest at shaft angle ``r`` [rad]: ``q - q_e = r - q_e``."""
        xi = np.zeros(self.order)
        xi[0] = r - self.q
        return xi


def _delayed(A, B, T, tau):
    """``(Phi, Gam0, Gam1, m)``: ``x+ = Phi x + Gam0 u_{j-m} + Gam1 u_{j-m-1}``."""
    from .loop_analysis import _Sampled

    s = _Sampled(A, B[:, 0], np.zeros(A.shape[0]), T, tau)
    return s.Phi, s.Gam0, np.zeros(A.shape[0]) if s.Gam1 is None else s.Gam1, s.m


def _delay_chain(Phi, Gam0, Gam1, m, r, N):
    """``(A, B)`` of ``[x (r), u_{j-1} .. u_{j-m-1}]`` inside an ``N``-state model (rows/cols
    ``0 .. r + m``); the new command enters ``u_{j-1}`` of the next sample."""
    A, B = np.zeros((N, N)), np.zeros((N, 1))
    A[:r, :r] = Phi
    if m == 0:
        B[:r, 0] = Gam0
    else:
        A[:r, r + m - 1] = Gam0
    A[:r, r + m] += Gam1
    B[r, 0] = 1.0
    for i in range(1, m + 1):
        A[r + i, r + i - 1] = 1.0
    return A, B


def design_lqg(model, q=0.0, *, modes=4, method="balanced", rate=500.0, delay=2e-3,
               weights=None, measurements=(), performance=None):
    """An LQG design at the operating point ``q`` [rad] (see the module notes).

    Parameters
    ----------
    model : FlexibleModel
        The design model (mesh, damping): typically the paper's mesh with the plant's damping.
    modes, method : see :func:`reduce_model`
    rate : float
        Controller rate [Hz] (``T = 1 / rate``).
    delay : float
        Loop delay [s] from the sampling of a measurement to its torque taking effect. Over ROS
        the plant publishes a state, the command comes back and is applied from the physics
        step after the one it arrived in: 2 to 3 ms at the default rates on this machine (1 ms
        is the floor, offline). The design holds with a jitter of +-1 ms around it (the torque
        -rate weight).
    weights : LqgWeights
    measurements : sequence of str
        Measured outputs besides ``shaft_angle`` (the encoder), e.g. ``s_y(7)``; default none.
        The encoder alone observes the retained modes; displacement measurements with little
        noise make the observer fast and sensitive to the modes the reduced model leaves out
        (spill-over: on the 4,4,4 plant a design with them went unstable near 200 Hz).
    performance : sequence of str
        Displacements weighted by ``weights.vibration``; default :func:`midspan_outputs`.

    Returns
    -------
    LqgDesign
    """
    weights = (weights or LqgWeights()).check()
    rate = float(rate)
    if not (math.isfinite(rate) and rate > 0):
        raise ConfigurationError(f"rate must be > 0 [Hz], got {rate}")
    T = 1.0 / rate
    delay = float(delay)
    if not 0.0 <= delay <= 10 * T:
        raise ConfigurationError(f"delay must be in [0, 10 T] = [0, {10 * T:g}] s, got {delay}")
    if model.mech.n_in != 1:
        raise ConfigurationError(f"the LQG design drives one input; the mechanism has {model.mech.n_in}")
    perf = list(performance if performance is not None else midspan_outputs(model.mech))
    meas = list(measurements)
    outputs = ["shaft_angle"] + [o for o in dict.fromkeys(perf + meas) if o != "shaft_angle"]
    lin = linearize(model, [q])
    red = reduce_model(lin, modes=modes, method=method, outputs=outputs)
    A, B, C = red.A, red.B, red.C
    r = red.order
    Phi, Gam0, Gam1, m = _delayed(A, B, T, delay)
    # augmented s = [xi, u_{j-1} .. u_{j-m-1}, z]
    N = r + m + 2
    Aa, Ba = _delay_chain(Phi, Gam0, Gam1, m, r, N)
    c_shaft = C[0]
    Aa[-1, :r] = -T * c_shaft
    Aa[-1, -1] = 1.0
    # LQR weights on the outputs (Bryson)
    Cq = np.zeros((N, N))
    Cq[:r, :r] += np.outer(c_shaft, c_shaft) / weights.angle ** 2
    rate_row = np.zeros(r)
    rate_row[1] = 1.0                                   # xi[1] = q_dot (rigid coordinates)
    Cq[:r, :r] += np.outer(rate_row, rate_row) / weights.rate ** 2
    for name in perf:
        c = C[outputs.index(name)]
        Cq[:r, :r] += np.outer(c, c) / weights.vibration ** 2
    Cq[-1, -1] = 1.0 / weights.integral ** 2
    wr = 1.0 / weights.torque_rate ** 2                # (u_j - u_{j-1})^2 / torque_rate^2
    Cq[r, r] += wr
    Rq = np.array([[1.0 / weights.torque ** 2 + wr]])
    Nq = np.zeros((N, 1))
    Nq[r, 0] = -wr
    K = lqr_gain(Aa, Ba, Cq, Rq, Nq)
    # Kalman filter of xi (the past commands are known): xi+ = Phi xi + (known) + w
    rows = [outputs.index("shaft_angle")] + [outputs.index(o) for o in meas]
    Cm = C[rows]
    y_op = lin.y_e[[lin.output_names.index(outputs[i]) for i in rows]]
    gam = Gam0 + Gam1
    Qn = weights.torque_noise ** 2 * np.outer(gam, gam)
    Qn += np.diag((weights.state_noise * np.abs(gam).max()) ** 2 * np.ones(r))
    Rn = np.diag([weights.encoder_noise ** 2] + [weights.displacement_noise ** 2] * len(meas))
    L = kalman_gain(Phi, Cm, Qn, Rn)
    design = LqgDesign(q=float(q), rate=rate, delay=delay, reduced=red, Phi=Phi, Gam0=Gam0,
                       Gam1=Gam1, m=m, Cm=Cm,
                       meas_names=["shaft_angle"] + meas, y_op=y_op, c_shaft=c_shaft, K=K,
                       L=L, poles_regulator=np.linalg.eigvals(Aa - Ba @ K),
                       poles_estimator=np.linalg.eigvals(Phi - Phi @ L @ Cm), weights=weights)
    return design


# -- the controller --------------------------------------------------------------------------------

class LqgController:
    """The sampled LQG law of one design or a :class:`Schedule` (see the module notes).

    On a change of design both run for ``blend`` samples on the same measurements and the same
    applied commands, and the command passes linearly from the old design's to the new one's
    (bumpless transfer: the gains differ between operating points).

    Parameters
    ----------
    schedule : Schedule or LqgDesign
    u_min, u_max : float
        Torque limits [N m].
    blend : int
        Samples of the transfer between two designs.
    """

    def __init__(self, schedule, u_min=-2.0, u_max=2.0, blend=25):
        self.schedule = schedule if isinstance(schedule, Schedule) else Schedule([schedule])
        if not (u_min < u_max):
            raise ConfigurationError(f"need u_min < u_max, got {u_min}, {u_max}")
        self.u_min, self.u_max = float(u_min), float(u_max)
        self.blend = max(1, int(blend))
        self.reset()

    def reset(self):
        """Forget the state; the next update starts from rest at the measured angle."""
        self.index = None
        self.xp = None
        self.past = None
        self.z = 0.0
        self.switches = 0
        self.saturated = False
        self._fading = None            # (old design index, its estimate, samples done)

    @property
    def design(self):
        return self.schedule.designs[self.index]

    def _start(self, y_shaft):
        self.index = self.schedule.nearest(y_shaft)
        d = self.design
        self.xp = d.xi_ref(y_shaft)
        self.past = np.zeros(d.n_past)

    @staticmethod
    def _predict(d, xh, past, u):
        u_m = u if d.m == 0 else past[d.m - 1]                      # u_{j-m}
        return d.Phi @ xh + d.Gam0 * u_m + d.Gam1 * past[d.m]

    def coast(self, periods=1, commands=None):
        """Advance the estimate over ``periods`` samples without a measurement: the plant applied
        ``commands`` (one per sample) or, by default, kept the last command."""
        if self.index is None:
            return
        for k in range(int(periods)):
            u = self.past[0] if commands is None else float(commands[k])
            self.xp = self._predict(self.design, self.xp, self.past, u)
            if self._fading is not None:
                i, xo, k = self._fading
                self._fading = (i, self._predict(self.schedule.designs[i], xo, self.past, u), k)
            self.past[1:] = self.past[:-1]
            self.past[0] = u

    def _law(self, d, xp, r, y):
        """``(estimate, unsaturated command)`` of design ``d``."""
        xh = xp + d.L @ (y - d.y_op - d.Cm @ xp)
        nr = d.order
        u = -d.K[0, :nr] @ (xh - d.xi_ref(r)) - d.K[0, nr:nr + d.n_past] @ self.past - d.K[0, -1] * self.z
        return xh, u

    def update(self, r, y):
        """One sample: set-point ``r`` [rad] (shaft angle), measurements ``y`` in the order of
        ``meas_names`` (shaft angle first); returns the torque [N m]. Call :meth:`coast` first
        for samples whose measurement was missed."""
        y = np.asarray(y, dtype=float)
        if self.index is None:
            self._start(y[0])
        new = self.schedule.select(self.index, y[0])
        if new != self.index:
            self._switch(new)
        d = self.design
        xh, u_free = self._law(d, self.xp, r, y)
        if self._fading is not None:
            i, xo, k = self._fading
            xho, u_old = self._law(self.schedule.designs[i], xo, r, y)
            lam = (k + 1) / (self.blend + 1)
            u_free = (1.0 - lam) * u_old + lam * u_free
        u = min(max(u_free, self.u_min), self.u_max)
        self.saturated = u != u_free
        T, e, kz = 1.0 / d.rate, r - y[0], d.K[0, -1]
        # anti-windup: integrate unless saturated and the error pushes further into saturation
        if not (self.saturated and (u_free - u) * (-kz * T * e) > 0):
            self.z += T * e
        self.xp = self._predict(d, xh, self.past, u)
        if self._fading is not None:
            i, xo, k = self._fading
            od = self.schedule.designs[i]
            self._fading = None if k + 1 >= self.blend else (i, self._predict(od, xho, self.past, u), k + 1)
        self.past[1:] = self.past[:-1]
        self.past[0] = u
        return float(u)

    def _switch(self, new):
        old, d = self.design, self.schedule.designs[new]
        a, b = old.reduced, d.reduced
        nr = a.n_rigid
        xp = np.empty(d.order)
        # the rigid coordinates [q - q_e, q_dot] move with q_e; the elastic state goes through
        # its physical displacements and rates (the other blocks of the oblique projections
        # are artefacts of the bases: the rigid shape at the old point is not elastic motion)
        xp[:nr] = self.xp[:nr]
        xp[0] += old.q - d.q
        xp[nr:] = b.W[nr:] @ (a.V[:, nr:] @ self.xp[nr:])
        self._fading = (self.index, self.xp, 0)
        self.xp = xp
        self.index = new
        self.switches += 1


class Schedule:
    """Designs at ascending operating points; the nearest one is used, with hysteresis."""

    def __init__(self, designs, hysteresis=0.25):
        if not designs:
            raise ConfigurationError("a schedule needs at least one design")
        self.designs = sorted(designs, key=lambda d: d.q)
        self.q = np.array([d.q for d in self.designs])
        rates = {(d.rate, d.delay) for d in self.designs}
        if len(rates) != 1:
            raise ConfigurationError(f"the designs of a schedule must share one rate and delay, got "
                                     f"{sorted(rates)}")
        names = {tuple(d.meas_names) for d in self.designs}
        if len(names) != 1:
            raise ConfigurationError("the designs of a schedule must share their measurements")
        spacing = np.min(np.diff(self.q)) if len(self.q) > 1 else 0.0
        self.band = hysteresis * spacing

    @property
    def meas_names(self):
        return self.designs[0].meas_names

    @property
    def rate(self):
        return self.designs[0].rate

    def nearest(self, q):
        return int(np.argmin(np.abs(self.q - q)))

    def select(self, current, q):
        """The design to use at ``q`` having used ``current``."""
        best = self.nearest(q)
        if best == current:
            return current
        if abs(q - self.q[current]) - abs(q - self.q[best]) > self.band:
            return best
        return current


def design_schedule(model, q_points, **kwargs):
    """:func:`design_lqg` at every point of ``q_points``; a :class:`Schedule`."""
    return Schedule([design_lqg(model, float(q), **kwargs) for q in q_points])


# -- closed-loop check on a full linear plant ------------------------------------------------------

def closed_loop_poles(design, lin, *, measurements=None):
    """Poles of the sampled, delayed loop of ``design`` (unsaturated) on the full linear plant
    ``lin`` (any mesh and parameters with the same outputs): the stability check of a design
    against a plant that is not its design model.

    ``lin`` must have the outputs ``design.meas_names``. Returns the eigenvalues of the lifted
    loop ``[x, xp, u_past, z]``.
    """
    T = 1.0 / design.rate
    Cy = _output_rows(lin, measurements or design.meas_names)
    c_shaft = Cy[0]
    Phi, Gam0, Gam1, m = _delayed(lin.F, lin.G, T, design.delay)
    if m != design.m:
        raise ConfigurationError("the plant's delay split differs from the design's")
    nx, r, npst = lin.F.shape[0], design.order, design.n_past
    # state [x (nx), xp (r), u_{j-1} .. u_{j-m-1} (npst), z]
    N = nx + r + npst + 1
    ip, iu = slice(nx, nx + r), slice(nx + r, nx + r + npst)
    Kx, Ku, Kz = design.K[0, :r], design.K[0, r:r + npst], design.K[0, -1]
    # xh = (I - L Cm) xp + L Cy x;  u = -Kx xh - Ku u_past - Kz z;  z+ = z - T c x
    Xh = np.zeros((r, N))
    Xh[:, :nx] = design.L @ Cy
    Xh[:, ip] = np.eye(r) - design.L @ design.Cm
    U = -Kx @ Xh
    U[iu] -= Ku
    U[-1] -= Kz
    # the plant and the prediction, each on its own delay chain of the shared past commands
    A = np.zeros((N, N))
    for rows, (Ph, G0, G1), base in ((slice(0, nx), (Phi, Gam0, Gam1), None),
                                     (ip, (design.Phi, design.Gam0, design.Gam1), Xh)):
        if base is None:
            A[rows, rows] = Ph
        else:
            A[rows] = Ph @ base
        if m == 0:
            A[rows] += np.outer(G0, U)
        else:
            A[rows, nx + r + m - 1] += G0
        A[rows, nx + r + m] += G1
    A[nx + r] = U
    for i in range(1, npst):
        A[nx + r + i, nx + r + i - 1] = 1.0
    A[-1, :nx] = -T * c_shaft
    A[-1, -1] = 1.0
    return np.linalg.eigvals(A)


def save_design(path, schedule):
    """Write a schedule (or one design) to ``path`` (``.npz``): per design its gains, observer,
    discrete and continuous reduced model, poles and names; loadable with :func:`load_design`."""
    sched = schedule if isinstance(schedule, Schedule) else Schedule([schedule])
    arrays = {"q": sched.q, "rate": np.array(sched.rate), "meas_names": np.array(sched.meas_names)}
    for i, d in enumerate(sched.designs):
        red = d.reduced
        for key, value in {
                "K": d.K, "L": d.L, "Phi": d.Phi, "Gam0": d.Gam0, "Gam1": d.Gam1, "Cm": d.Cm,
                "c_shaft": d.c_shaft, "y_op": d.y_op, "m": np.array(d.m), "delay": np.array(d.delay),
                "A": red.A, "B": red.B, "C": red.C, "V": red.V, "W": red.W, "x_e": red.x_e,
                "n_rigid": np.array(red.n_rigid), "frequencies_hz": red.frequencies_hz,
                "output_names": np.array(red.output_names), "method": np.array(red.method),
                "poles_regulator": d.poles_regulator, "poles_estimator": d.poles_estimator,
                "hsv": red.hsv if red.hsv is not None else np.zeros(0),
                "weights": np.array([getattr(d.weights, k) for k in LqgWeights.__dataclass_fields__]),
        }.items():
            arrays[f"d{i}_{key}"] = value
    np.savez(path, **arrays)


def load_design(path):
    """The :class:`Schedule` written by :func:`save_design`."""
    try:
        data = np.load(path)
    except (OSError, ValueError) as exc:
        raise ConfigurationError(f"cannot read the LQG design {path!r}: {exc}") from None
    with data:
        try:
            designs = []
            names = [str(x) for x in data["meas_names"]]
            wnames = list(LqgWeights.__dataclass_fields__)
            for i, q in enumerate(data["q"]):
                g = lambda k: data[f"d{i}_{k}"]              # noqa: E731
                hsv = g("hsv")
                red = ReducedModel(A=g("A"), B=g("B"), C=g("C"),
                                   output_names=[str(x) for x in g("output_names")], V=g("V"),
                                   W=g("W"), n_rigid=int(g("n_rigid")), method=str(g("method")),
                                   frequencies_hz=g("frequencies_hz"), x_e=g("x_e"),
                                   hsv=hsv if hsv.size else None)
                designs.append(LqgDesign(
                    q=float(q), rate=float(data["rate"]), delay=float(g("delay")), reduced=red,
                    Phi=g("Phi"), Gam0=g("Gam0"), Gam1=g("Gam1"), m=int(g("m")),
                    Cm=g("Cm"), meas_names=names, y_op=g("y_op"), c_shaft=g("c_shaft"), K=g("K"), L=g("L"),
                    poles_regulator=g("poles_regulator"), poles_estimator=g("poles_estimator"),
                    weights=LqgWeights(**dict(zip(wnames, map(float, g("weights")))))))
        except KeyError as exc:
            raise ConfigurationError(f"{path!r} is not an LQG design file (missing {exc})") from None
    return Schedule(designs)
