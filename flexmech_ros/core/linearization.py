r"""Linearization about an operating point into state-space form (eqs. (37)-(47)).

The operating point is a static equilibrium at ``q_e``: zero velocities, the
static deflection ``u_e`` and the holding torque ``tau_e`` under gravity
(both zero without gravity). There ``A(x_e) x_dot_e = 0`` (eq. 45), so the
derivative of ``A^{-1}`` drops out and eq. (46) is the exact Jacobian of
``f(x, v) = A^{-1}(B x + C v)``; it is computed analytically by
:meth:`FlexibleModel.jacobian_at_rest` and checked against finite
differences in the tests.
"""

import math

import numpy as np
import scipy.linalg

from .errors import ConfigurationError


class LinearModel:
    r"""``dx/dt = F dx + G dv``, ``dy = H dx + D dv`` about ``(x_e, v_e)`` (eq. 33).

    ``dx = x - x_e``, ``dv = v - v_e``, ``dy = y - y_e``.

    Attributes
    ----------
    F : (n_x, n_x), G : (n_x, n_v), H : (n_y, n_x), D : (n_y, n_v)
    x_e : (n_x,)  operating state ``[ud, qd, u_e, q_e]``.
    v_e : (n_v,)  holding input ``tau_e`` [N m].
    y_e : (n_y,)  outputs at the operating point.
    state_names, input_names, output_names : list of str
    """

    def __init__(self, F, G, H, D, x_e, v_e, y_e, state_names, input_names, output_names, q_index):
        self.F, self.G, self.H, self.D = F, G, H, D
        self.x_e, self.v_e, self.y_e = x_e, v_e, y_e
        self.state_names = state_names
        self.input_names = input_names
        self.output_names = output_names
        self.q_index = q_index

    def as_dict(self):
        """Arrays and names, ready for ``numpy.savez`` or ``scipy.io.savemat``."""
        return {
            "F": self.F, "G": self.G, "H": self.H, "D": self.D,
            "x_e": self.x_e, "v_e": self.v_e, "tau_e": self.v_e, "y_e": self.y_e,
            "state_names": np.array(self.state_names), "input_names": np.array(self.input_names),
            "output_names": np.array(self.output_names),
        }


def static_equilibrium(model, q_e):
    r"""Static deflection and holding torque at ``q_e``.

    Solves the rest condition of eq. (31) for ``u_e`` and ``tau_e``:

    .. math::
        \mathbf W^T(\mathbf M\mathbf g + \mathbf B\tau_e - \mathbf K\mathbf P\mathbf u_e) = 0

    Returns
    -------
    u_e : ndarray, shape (n_u,)
        Static elastic displacements [m, rad].
    tau_e : ndarray, shape (n_in,)
        Holding torque [N m].
    """
    n_in = model.mech.n_in                  # the motors (an end stop is not in contact at rest)
    if n_in != model.n_q:
        raise ConfigurationError(
            f"static equilibrium needs as many inputs as free coordinates ({n_in} != {model.n_q})")
    t = model.terms(np.atleast_1d(q_e))
    A = np.hstack([t.K, -t.B[:, :n_in]])
    sol = np.linalg.solve(A, t.g)
    nu = model.n_u

    def residual(s):
        return t.g + model.geometric_force(t.r, t.S, s[:nu]) - A @ s

    # iterative refinement (the axial stiffness is large); with geometric stiffening, Newton on
    # its force, quadratic in u, with a central-difference tangent (the fixed-point iteration
    # on it diverged for a two-link arm under gravity: its stiffening outgrows K)
    for _ in range(12 if model.geometric else 2):
        r = residual(sol)
        J = A
        if model.geometric:
            J = A.copy()
            h = 1e-7 * max(1e-6, float(np.max(np.abs(sol[:nu]))))
            for j in range(nu):
                e = np.zeros(nu)
                e[j] = h
                J[:, j] -= (model.geometric_force(t.r, t.S, sol[:nu] + e)
                            - model.geometric_force(t.r, t.S, sol[:nu] - e)) / (2 * h)
        step = np.linalg.solve(J, r)
        sol += step
        if model.geometric and np.max(np.abs(step)) <= 1e-14 * (1.0 + np.max(np.abs(sol))):
            break                      # (without it: two refinements, as before)
    if not np.all(np.isfinite(sol)):
        raise ConfigurationError(f"the static equilibrium at q = {np.atleast_1d(q_e).tolist()} did not "
                                 "converge (geometric stiffening under gravity)")
    return sol[:nu], sol[nu:]


def output_map(model, st):
    """Linear output rows at an ERLS state ``st``: ``y = H x + y0`` to first order in ``q - q_e``.

    Outputs: ``shaft_angle`` (``q + theta`` at the input node), the free
    coordinates, and for every node ``s_x(i), s_y(i)`` (elastic, world frame)
    and ``x(i), y(i)`` (absolute positions, ``r(q) + s``, linearized as
    ``r(q_e) + S (q - q_e) + s``).

    Returns
    -------
    H : ndarray, shape (n_y, 2 n)
    names : list of str
    y0 : ndarray, shape (n_y,)
        ``r(q_e) - S q_e`` on the rows that hold ERLS positions, 0 elsewhere.
    """
    mech = model.mech
    n, nu = model.n, model.n_u
    rows, out, y0 = [], [], []

    def row(dof, erls):
        r = np.zeros(2 * n)
        k = mech.dofmap[dof]
        if k >= 0:
            r[n + k] = 1.0
        if not erls:
            return r, 0.0
        r[n + nu:] += st.S[dof]
        return r, st.r[dof] - st.S[dof] @ st.q

    def add(name, r_off):
        rows.append(r_off[0]); y0.append(r_off[1]); out.append(name)

    add("shaft_angle", row(3 * mech.input_nodes[0] + 2, True))
    for j, qn in enumerate(mech.q_names):
        r = np.zeros(2 * n); r[n + nu + j] = 1.0
        add(qn, (r, 0.0))
    for node in range(mech.n_nodes):
        for c, label in ((0, "s_x"), (1, "s_y")):
            add(f"{label}({node + 1})", row(3 * node + c, False))
    for node in range(mech.n_nodes):
        for c, label in ((0, "x"), (1, "y")):
            add(f"{label}({node + 1})", row(3 * node + c, True))
    return np.array(rows), out, np.array(y0)


def linearize(model, q_e):
    """Linear model about the static equilibrium at ``q_e`` [rad] (eqs. (37)-(47)).

    Returns
    -------
    LinearModel
    """
    q_e = np.atleast_1d(np.asarray(q_e, dtype=float))
    u_e, tau_e = static_equilibrium(model, q_e)
    n_in = model.mech.n_in
    F, G = model.jacobian_at_rest(q_e, u_e, np.concatenate([tau_e, np.zeros(model.n_in - n_in)]))
    G = G[:, :n_in]                         # the motors' inputs (end stops are off the linear model)
    x_e = model.rest_state(q_e, u_e)
    H, names, y0 = output_map(model, model.kin.solve(q_e))
    D = np.zeros((H.shape[0], n_in))
    return LinearModel(F, G, H, D, x_e, tau_e, H @ x_e + y0, model.state_names,
                       model.mech.input_names, names, model.n + model.n_u)


def discretize_zoh(F, G, dt):
    """Zero-order-hold discretization: ``x[k+1] = Ad x[k] + Bd v[k]``.

    Returns
    -------
    Ad : ndarray, shape (n_x, n_x)
        ``exp(F dt)``.
    Bd : ndarray, shape (n_x, n_v)
        ``int_0^dt exp(F s) ds G``.
    """
    nx, nv = G.shape
    aug = np.zeros((nx + nv, nx + nv))
    aug[:nx, :nx] = F * dt
    aug[:nx, nx:] = G * dt
    E = scipy.linalg.expm(aug)
    return E[:nx, :nx], E[:nx, nx:]


#: Taylor degree and largest 1-norm of the scaled matrix in :func:`exponential_phis`: the
#: truncation is below ``THETA^(m+1) / (m+3)! = 1e-16`` of ``phi_2``.
PHI_DEGREE, PHI_THETA = 12, 0.5


def exponential_phis(J, h):
    r"""``e^{hJ}``, ``h phi_1(hJ)`` and ``h phi_2(hJ)`` by scaling and squaring.

    .. math::
        \varphi_1(z) = \frac{e^z - 1}{z},\qquad \varphi_2(z) = \frac{e^z - 1 - z}{z^2}

    ``J`` is first balanced by a diagonal similarity: the state mixes velocities and
    positions, so the elastic block ``M^-1 K`` makes ``|hJ|`` ~1e7 while its eigenvalues are
    ~1e2; scaling the positions by ``sqrt(|M^-1 K|)`` brings the norm near the spectral radius
    (fewer squarings, smaller rounding). The phi functions commute with the similarity.

    ``Z = hJ / 2^s`` has a 1-norm of at most :data:`PHI_THETA`; ``phi_2(Z)`` is its Taylor
    polynomial (Horner), ``phi_1 = I + Z phi_2``, ``e = I + Z phi_1``; then ``s`` doublings

    .. math::
        e(2Z) = e^2,\quad \varphi_1(2Z) = \tfrac12 (e + I)\,\varphi_1,\quad
        \varphi_2(2Z) = \tfrac14 (e\,\varphi_2 + \varphi_1 + \varphi_2)

    (the squares of the block matrix ``exp([[Z, I, 0], [0, 0, I], [0, 0, 0]])``, whose first
    block row is ``[e, phi_1, phi_2]``) on matrices of the state's size: a tenth of the cost
    of the exponential of that ``3n`` block matrix, the same result to rounding (tested
    against it).

    Returns
    -------
    E, P, Q : ndarray, shape (n, n) each
    """
    n = J.shape[0]
    d = _balance(J)
    Z = J * (h * d[:, None] / d[None, :])
    norm = np.abs(Z).sum(axis=0).max()
    s = int(math.ceil(math.log2(norm / PHI_THETA))) if norm > PHI_THETA else 0
    Z = Z / 2.0 ** s
    eye = np.eye(n)
    p2 = eye / math.factorial(PHI_DEGREE + 2)
    for k in range(PHI_DEGREE - 1, -1, -1):
        p2 = Z @ p2
        p2[np.diag_indices(n)] += 1.0 / math.factorial(k + 2)
    p1 = Z @ p2
    p1[np.diag_indices(n)] += 1.0
    e = Z @ p1
    e[np.diag_indices(n)] += 1.0
    for _ in range(s):
        p2 = (e @ p2 + p1 + p2) * 0.25
        p1 = (e @ p1 + p1) * 0.5
        e = e @ e
    back = d[None, :] / d[:, None]                      # D^-1 A D elementwise
    return e * back, h * p1 * back, h * p2 * back


def phi1_step(J, h):
    """``h phi_1(h J)`` of a square matrix, via the exponential of an augmented matrix."""
    n = J.shape[0]
    aug = np.zeros((2 * n, 2 * n))
    aug[:n, :n] = J * h
    aug[:n, n:] = np.eye(n) * h
    return scipy.linalg.expm(aug)[:n, n:]


def _balance(J):
    """Diagonal ``d`` with ``D J D^-1`` balanced: 1 on the velocity half, ``s`` on the position half."""
    n = J.shape[0]
    half = n // 2
    block = np.abs(J[:half, half:2 * half]).sum(axis=1).max() if half else 0.0
    s = np.sqrt(block) if block > 1.0 else 1.0
    d = np.ones(n)
    d[half:2 * half] = s
    return d
