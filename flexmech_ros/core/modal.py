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
    if not clamp_crank:                     # the rigid-body (or pendulum) modes of the ERLS
        lam, vec = lam[model.n_q:], vec[:, model.n_q:]
    freqs = np.sqrt(np.clip(lam, 0.0, None)) / (2.0 * np.pi)
    shapes = Z @ vec
    return Modes(freqs, shapes, names)


def rayleigh_from_ratios(frequencies_hz, zetas):
    r"""Rayleigh ``alpha`` [1/s], ``beta`` [s] from damping ratios at two frequencies.

    Solves :math:`\zeta_i = \alpha / (2\omega_i) + \beta\omega_i / 2` for ``i = 1, 2``
    (:math:`\omega_i = 2\pi f_i`), the modal damping ratio of a proportionally damped system.

    Parameters
    ----------
    frequencies_hz : sequence of 2 float
        Two distinct positive natural frequencies [Hz].
    zetas : float or sequence of 2 float
        The damping ratios [-] wanted there (one value: the same at both).

    Returns
    -------
    alpha, beta : float
    """
    f = np.asarray(frequencies_hz, dtype=float).reshape(-1)
    z = np.broadcast_to(np.asarray(zetas, dtype=float), (2,)).astype(float)
    if f.shape != (2,) or not np.all(np.isfinite(f)) or np.any(f <= 0) or f[0] == f[1]:
        raise ConfigurationError(f"need two distinct positive frequencies [Hz], got {frequencies_hz!r}")
    if not np.all(np.isfinite(z)) or np.any(z < 0):
        raise ConfigurationError(f"damping ratios must be finite and >= 0, got {zetas!r}")
    w = 2.0 * np.pi * f
    A = np.array([[0.5 / w[0], 0.5 * w[0]], [0.5 / w[1], 0.5 * w[1]]])
    alpha, beta = np.linalg.solve(A, z)
    return float(alpha), float(beta)


def _damped_modes(F0, damp_a, damp_b, alpha, beta, n, nu, omegas):
    """The eigenvalues (``Im > 0``) of ``F0`` with Rayleigh damping added whose ``|lambda|`` are
    nearest to the undamped natural frequencies ``omegas`` [rad/s], one each (None: none left)."""
    F = F0.copy()
    F[:n, :nu] -= alpha * damp_a + beta * damp_b
    lam = np.linalg.eigvals(F)
    scale = max(1.0, np.abs(lam).max())
    lam = lam[lam.imag > 1e-9 * scale]
    if lam.size < len(omegas):
        return None
    picked = [lam[np.argmin(np.abs(np.abs(lam) - w))] for w in omegas]
    return np.array(picked)


def rayleigh_for_damping(mech_or_model, q, zeta, modes=(1, 2), *, tol=1e-12, max_iter=50):
    r"""Rayleigh ``alpha`` [1/s], ``beta`` [s] giving the damping ratio ``zeta`` at two elastic modes.

    The first guess is :func:`rayleigh_from_ratios` at the undamped natural frequencies of
    :func:`modal_analysis` (free crank). The model's damping ``W^T (alpha M + beta K) P``
    acts on the elastic velocities only, so the ``alpha`` part is not exactly proportional
    to the reduced mass matrix: the remainder ``alpha W^T M S qd`` acts on the ERLS velocity.
    For a free crank without gravity that remainder only couples the elastic modes one way
    into the rigid-body mode (they are mass-orthogonal to it), so the formula is exact there;
    in general (gravity: a pendulum mode) the guess is refined until the *damped*
    eigenvalues :math:`\lambda` of the model linearized at ``q``
    (``zeta_i = -Re lambda_i / |lambda_i|``, each mode the eigenvalue whose ``|lambda|`` is
    nearest its undamped frequency) have exactly ``zeta`` at the chosen modes.

    Parameters
    ----------
    mech_or_model : Mechanism or FlexibleModel
        Its own ``alpha``, ``beta`` are ignored.
    q : float or array_like, shape (n_q,)
        Operating point [rad] (with gravity: the static equilibrium there).
    zeta : float or sequence of 2 float
        Damping ratio [-] at both modes (or one per mode), in [0, 1).
    modes : pair of int
        Elastic modes, 1-based, ascending frequency.

    Returns
    -------
    alpha, beta : float
        [1/s], [s]; ``(0, 0)`` for ``zeta = 0``. Different ratios per mode that would need a
        negative coefficient raise :class:`ConfigurationError`.
    """
    from .dynamics import FlexibleModel
    from .linearization import linearize, static_equilibrium

    model = mech_or_model if isinstance(mech_or_model, FlexibleModel) else FlexibleModel(mech_or_model)
    zt = np.broadcast_to(np.asarray(zeta, dtype=float), (2,)).astype(float)
    if not np.all(np.isfinite(zt)) or np.any(zt < 0) or np.any(zt >= 1):
        raise ConfigurationError(f"damping ratio must be in [0, 1), got {zeta!r}")
    try:
        i1, i2 = (int(m) for m in modes)
    except (TypeError, ValueError):
        raise ConfigurationError(f"modes must be two mode numbers (1-based), got {modes!r}") from None
    if i1 < 1 or i2 < 1 or i1 == i2:
        raise ConfigurationError(f"modes must be two distinct mode numbers >= 1, got {modes!r}")
    qv = np.atleast_1d(np.asarray(q, dtype=float))
    u_e, tau_e = static_equilibrium(model, qv) if model.mech.gravity_on else (None, None)
    freqs = modal_analysis(model, qv, u=u_e, tau=tau_e).frequencies_hz
    if max(i1, i2) > freqs.size:
        raise ConfigurationError(f"the model has {freqs.size} elastic modes, asked for {modes!r}")
    if not np.any(zt > 0):
        return 0.0, 0.0
    alpha, beta = rayleigh_from_ratios([freqs[i1 - 1], freqs[i2 - 1]], zt)
    # The damping block of the linear model: F[:n, :nu] = -Minv (alpha Mr[:, :nu] + beta K P) + ...
    # with Mr = Minv^-1 = W^T M W, so that Minv Mr[:, :nu] = I[:, :nu].
    n, nu = model.n, model.n_u
    t = model.terms(qv)
    F0 = linearize(model, qv).F
    damp_a = np.eye(n)[:, :nu]
    damp_b = t.Minv @ t.K
    F0[:n, :nu] += model.mech.alpha * damp_a + model.mech.beta * damp_b      # undamped
    omegas = 2.0 * np.pi * np.array([freqs[i1 - 1], freqs[i2 - 1]])
    for _ in range(max_iter):
        lam = _damped_modes(F0, damp_a, damp_b, alpha, beta, n, nu, omegas)
        if lam is None or lam[0] == lam[1]:
            raise ConfigurationError(f"damping ratio {zeta!r}: modes {modes!r} are no longer "
                                     "oscillating modes of the damped model")
        w = np.abs(lam)
        err = zt - (-lam.real / w)
        if np.max(np.abs(err)) <= tol:
            break
        A = np.array([[0.5 / w[0], 0.5 * w[0]], [0.5 / w[1], 0.5 * w[1]]])
        da, db = np.linalg.solve(A, err)
        alpha, beta = alpha + da, beta + db
    else:
        raise ConfigurationError(f"Rayleigh damping for zeta = {zeta!r} did not converge "
                                 f"(residual {np.max(np.abs(err)):.3g})")
    if alpha < 0 or beta < 0:
        raise ConfigurationError(f"damping ratios {zeta!r} at modes {modes!r} need a negative Rayleigh "
                                 f"coefficient (alpha = {alpha:.4g}, beta = {beta:.4g})")
    return float(alpha), float(beta)
