"""Modal analysis of the mechanism linearized at an operating point.

Free crank: the generalized coordinates ``[u, q]``; the ERLS coordinate gives
one rigid-body mode (zero frequency without gravity, the pendulum-like mode
with it). Clamped crank: the motor shaft is locked, ``q + theta_1 = const``,
which removes ``q`` through ``dq = -d theta_1``.
"""

import numpy as np
import scipy.linalg

from .errors import ConfigurationError


class Modes:
    """Natural frequencies and mode shapes.

    Attributes
    ----------
    frequencies_hz : ndarray, shape (m,)
        Ascending natural frequencies [Hz], the rigid-body mode of a free crank
        left out.
    shapes : ndarray, shape (n, m)
        Mode shapes over the generalized coordinates ``[u, q]``, mass-normalized.
    names : list of str
        Names of the generalized coordinates.
    """

    def __init__(self, frequencies_hz, shapes, names):
        self.frequencies_hz = frequencies_hz
        self.shapes = shapes
        self.names = names


def modal_analysis(model, q, *, clamp_crank=False, u=None, tau=None):
    """Undamped modes of the model linearized about a rest state at ``q``.

    Parameters
    ----------
    model : FlexibleModel
    q : array_like, shape (n_q,)
        Operating point [rad].
    clamp_crank : bool
        Lock the crank shaft (``q + theta_1`` fixed) instead of leaving it free.
    u, tau : array_like, optional
        Static deflection and holding torque of the operating point (gravity).

    Returns
    -------
    Modes
    """
    n, nu = model.n, model.n_u
    Fx, _ = model.jacobian_at_rest(np.atleast_1d(q), u, tau)
    Kd = -Fx[:n, n:]                       # M^{-1} K_lin, shape (n, n)
    t = model.terms(np.atleast_1d(q))
    M = np.linalg.inv(t.Minv)
    K = M @ Kd
    names = model.mech.u_names + model.mech.q_names
    if clamp_crank:
        if model.n_q != 1:
            raise ConfigurationError("clamp_crank needs exactly one free coordinate")
        node = model.mech.input_nodes[0]
        theta = model.mech.dofmap[3 * node + 2]
        Z = np.zeros((n, nu))
        Z[:nu] = np.eye(nu)
        if theta >= 0:
            Z[nu, theta] = -1.0              # dq = -d theta_1 (theta_1 zeroed by the ERLS: dq = 0)
        M, K = Z.T @ M @ Z, Z.T @ K @ Z
    else:
        Z = np.eye(n)
    Ks = 0.5 * (K + K.T)
    if np.max(np.abs(K - K.T)) > 1e-8 * np.max(np.abs(K)):
        lam, vec = scipy.linalg.eig(K, M)
        lam, vec = lam.real, vec.real
    else:
        lam, vec = scipy.linalg.eigh(Ks, 0.5 * (M + M.T))
    order = np.argsort(lam)
    lam, vec = lam[order], vec[:, order]
    if not clamp_crank:
        lam, vec = lam[1:], vec[:, 1:]       # the rigid-body (or pendulum) mode of the ERLS
    freqs = np.sqrt(np.clip(lam, 0.0, None)) / (2.0 * np.pi)
    shapes = Z @ vec
    return Modes(freqs, shapes, names)
