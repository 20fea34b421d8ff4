r"""Non-linear dynamics of the flexible mechanism over its ERLS (eqs. (16)-(36)).

Generalized coordinates are ``xi = [u, q]``: the independent elastic DOFs
``u`` (world frame, shape (n_u,)) and the free coordinates ``q`` (n_q,). The
nodal motion is ``b = r(q) + P u`` (eqs. (1), (10)-(15)), so virtual
displacements are ``W d xi`` with ``W = [P | S]`` (shape (n_full, n)).
Projecting eq. (29) with ``P^T`` and eq. (30) with ``S^T`` (both at once,
``W^T``) gives eq. (31) in reduced form:

.. math::
    \mathbf{W}^T\mathbf{M}\mathbf{W}\,\ddot{\boldsymbol\xi}
    = \mathbf{W}^T\big(\mathbf{f}_g + \mathbf{B}\boldsymbol\tau
      - \mathbf{M}(\textstyle\sum_k \dot q_k\,\partial\mathbf{S}/\partial q_k)\dot{\mathbf q}
      - 2\mathbf{M}_G\mathbf{P}\dot{\mathbf u}
      - (\alpha\mathbf{M}+\beta\mathbf{K})\mathbf{P}\dot{\mathbf u}
      - \mathbf{K}\mathbf{P}\mathbf{u}\big)

with ``f_g = M g`` (Hermite shape functions reproduce a uniform translation,
so the consistent gravity load of eq. (20) plus the lumped masses is exactly
``M`` times the nodal gravity field). ``S^T K = 0`` because ERLS motions are
rigid, which removes ``K`` and ``beta`` from the ``q`` rows as eq. (30) has
it. The OCR of eqs. (31) and (34)-(35) is garbled (the paper's ``P^T``
projection of the elastic rows is implicit there); this is the derivation
used.

Geometric stiffening (option ``geometric_stiffening: true``, off by default so that the
paper's experiments stay the paper's model): the linear elastic energy misses the stiffening
of a bending beam under axial load, which matters for links that turn fast (a rotating beam
without it softens as ``omega^2 = omega_0^2 - Omega^2`` in the plane of rotation and buckles
once the spin exceeds its first frequency). With the option, each element's axial strain is the von Karman strain ``eps = u' + w'^2 / 2`` (local
axial ``u``, transverse ``w``), taken constant over the element (its mean, the membrane
strain of the element): ``U = EA L eps^2 / 2`` with ``eps = (u_b - u_a)/L + w^T G_g w / (2L)``,
beyond the linear ``K`` the terms

.. math::
    U_G = \tfrac12 N\,\mathbf w^T \mathbf G_g \mathbf w
        + \tfrac18 \tfrac{EA}{L} (\mathbf w^T \mathbf G_g \mathbf w)^2,
    \qquad N = \frac{EA}{L}(u_b - u_a),\qquad
    \mathbf G_g = \int_0^L \mathbf N_w'^T \mathbf N_w'\,dx

(``w = [v_a, theta_a, v_b, theta_b]``), whose gradient is the element force: ``-N_m G_g w``
on the bending DOFs with the membrane force ``N_m = N + EA/(2L) w^T G_g w`` (the classical
geometric stiffness) and ``-/+ EA / (2L) w^T G_g w`` on the axial ones. The quartic term
keeps ``U`` a square: without it a link free to shorten would soften (by 3 % of its bending
energy at slopes of 1e-3) instead of only foreshortening. All of it is expressed in the
element's ERLS frame like ``K`` and projected with ``P^T``; its energy ``U_G`` joins the
elastic energy. The option also completes the elastic force on ``q``: the strain energy
depends on ``q`` at fixed (world-frame) ``u`` through the element angles, and its
``-dU/dq`` (second order in ``u``, which the paper drops) joins the ``q`` rows, so that the
elastic forces derive from one potential.
The centrifugal stretch of a turning link is in ``u`` already (the inertial terms of eq. (31)
load the axial DOFs), so the stiffening follows from the state with no assumed load. It is
zero at rest with ``u = 0`` and quadratic in ``u``: the propagators (rest Jacobian) do not
change, the integrator treats it as part of the non-linear remainder.

Everything that depends on ``q`` only is gathered in :class:`ConfigTerms`,
computed exactly by :meth:`FlexibleModel.terms`; the fixed-step integrator
interpolates them from a table instead (:mod:`flexmech_ros.core.tables`).
"""

import numpy as np

from . import kernels
from .beam import J_HAT, BeamElement
from .errors import ConfigurationError, require_finite
from .kinematics import ErlsKinematics

TERM_FIELDS = ("Minv", "g", "B", "c", "K", "Gy", "D", "r", "Mg")
#: The fields whose columns form the force matrix ``F`` of the tabulated step, in order:
#: the generalized force is ``F @ [1, v, -qd^2, -u, -2 qd ud, -ud]`` (one free coordinate).
FORCE_FIELDS = ("g", "B", "c", "K", "Gy", "D")
#: Exact term evaluations of a model before it compiles itself (:meth:`FlexibleModel.compile`).
COMPILE_AFTER = 16


class ConfigTerms:
    """Configuration-dependent reduced matrices at one ``q``.

    Attributes
    ----------
    Minv : (n, n)   inverse of ``W^T M W``.
    g : (n,)        ``W^T M g``, generalized gravity force.
    B : (n, n_in)   ``W^T B``, generalized input matrix.
    c : (n, n_q^2)  ``W^T M dS``, so the velocity-quadratic force is ``c @ kron(qd, qd)``.
    Gy : (n, n_q n_u)  ``W^T M_G' P`` per unit ``qd``, Coriolis force ``2 Gy @ kron(qd, ud)``.
    D : (n, n_u)    ``W^T (alpha M + beta K) P``, Rayleigh damping.
    K : (n, n_u)    ``W^T K P``, elastic force.
    r : (n_full,)   ERLS nodal positions.
    Mg : (n_full,)  ``M g``, the nodal gravity load (its work gives the potential energy).
    S : (n_full, n_q)  ERLS sensitivities (exact terms only).
    Mr : (n, n)     ``W^T M W`` (exact terms only).
    """

    __slots__ = TERM_FIELDS + ("S", "Mr")


class FlexibleModel:
    """The non-linear model of Gasparetto (2001) for a :class:`Mechanism`.

    Parameters
    ----------
    mech : Mechanism

    Notes
    -----
    State ordering follows eq. (35): ``x = [ud, qd, u, q]``, shape (2 n,).
    """

    def __init__(self, mech):
        self.mech = mech
        self.kin = ErlsKinematics(mech)
        self.n_u, self.n_q, self.n = mech.n_u, mech.n_q, mech.n
        self.n_state = 2 * self.n
        #: The model's inputs: the motors' torques, then the end stops' (``mech.load_matrix``).
        self.n_in = mech.n_in + mech.n_stops
        els = [BeamElement(L, mech.links[l].EJ, mech.links[l].EA, mech.links[l].mu)
               for L, l in zip(mech.element_length, mech.element_link)]
        self.elements = els
        self.Ml = np.array([e.M for e in els])            # (n_el, 6, 6) local
        self.Kl = np.array([e.K for e in els])
        self.Gl = np.array([e.G for e in els])
        self.dMl = np.array([J_HAT @ e.M - e.M @ J_HAT for e in els])   # d(T^T M T)/dphi, local
        self.dKl = np.array([J_HAT @ e.K - e.K @ J_HAT for e in els])
        nodes = mech.elements
        self.edofs = np.concatenate([3 * nodes[:, :1] + np.arange(3), 3 * nodes[:, 1:] + np.arange(3)], 1)
        nf = mech.n_full
        self._flat = (self.edofs[:, :, None] * nf + self.edofs[:, None, :]).ravel()
        self.P = mech.P
        self.geometric = bool(mech.geometric_stiffening)
        if self.geometric:
            self._ea_l = np.array([e.EA / e.length for e in els])
            self._Gg = np.array([e.geometric_matrix() for e in els])        # (n_el, 4, 4)
            self._angle_dofs = 3 * nodes[:, 0] + 2          # ERLS angle of each element's link
        self.state_names = ([f"d/dt {s}" for s in mech.u_names] + [f"d/dt {s}" for s in mech.q_names]
                            + list(mech.u_names) + list(mech.q_names))
        #: :meth:`terms` (without derivatives) and the ERLS analysis in compiled kernels: see
        #: :meth:`compile`. None until decided: the first :data:`COMPILE_AFTER` evaluations run
        #: in numpy, so that a command evaluating a few configurations does not load kernels.
        self.compiled = None
        self._calls = 0
        self._kernel_args = (np.ascontiguousarray(self.Ml), np.ascontiguousarray(self.Kl),
                             np.ascontiguousarray(self.Gl), np.ascontiguousarray(self.edofs, dtype=np.int64),
                             np.ascontiguousarray(mech.lumped_mass, dtype=float),
                             np.ascontiguousarray(mech.dofmap, dtype=np.int64),
                             np.ascontiguousarray(mech.load_matrix, dtype=float),
                             np.ascontiguousarray(mech.gravity, dtype=float),
                             float(mech.alpha), float(mech.beta))

    def compile(self):
        """Evaluate the exact terms and the ERLS analysis with the compiled kernels of
        :mod:`~flexmech_ros.core.kernels` from now on (loaded, or compiled once per
        installation, here); the same arithmetic as the numpy path to rounding (``1e-12``
        relative: tested), about ten times faster. Returns False (and keeps numpy) when numba is
        not installed. A model compiles itself after :data:`COMPILE_AFTER` evaluations; a
        real-time user calls this before its first step."""
        if not self.compiled:
            self.compiled = kernels.available("terms")
            self.kin.compiled = self.compiled
        return self.compiled

    # -- indices into the state --------------------------------------------------------------
    @property
    def q_slice(self):
        return slice(self.n + self.n_u, 2 * self.n)

    def split(self, x):
        """``(ud, qd, u, q)`` views of a state of shape (2 n,)."""
        n, nu = self.n, self.n_u
        return x[:nu], x[nu:n], x[n:n + nu], x[n + nu:]

    def rest_state(self, q, u=None):
        """State at rest at ``q`` with elastic displacement ``u`` (zero when omitted)."""
        x = np.zeros(self.n_state)
        x[self.q_slice] = q
        if u is not None:
            x[self.n:self.n + self.n_u] = u
        return x

    # -- assembly ----------------------------------------------------------------------------
    def _rotations(self, phi):
        c, s = np.cos(phi), np.sin(phi)
        T = np.zeros((len(phi), 6, 6))
        for a in (0, 3):
            T[:, a, a] = c
            T[:, a, a + 1] = s
            T[:, a + 1, a] = -s
            T[:, a + 1, a + 1] = c
            T[:, a + 2, a + 2] = 1.0
        return T

    def _scatter(self, Ae):
        nf = self.mech.n_full
        return np.bincount(self._flat, weights=Ae.ravel(), minlength=nf * nf).reshape(nf, nf)

    def _global(self, T, Al):
        return self._scatter(np.transpose(T, (0, 2, 1)) @ Al @ T)

    def full_matrices(self, q):
        """Assembled world-frame matrices at ``q`` (before constraints).

        Returns
        -------
        st : ErlsState
        M, K : ndarray, shape (n_full, n_full)
            Mass (eq. 18, plus lumped masses and inertias) and stiffness (eq. 19).
        MG : ndarray, shape (n_q, n_full, n_full)
            ``M_G1 + M_G2`` (eqs. 21-23) per unit rate of each free coordinate.
        """
        st = self.kin.solve(q)
        T = self._rotations(st.phi)
        M = self._global(T, self.Ml) + np.diag(self.mech.lumped_mass)
        K = self._global(T, self.Kl)
        MG = np.array([self._global(T, self.Gl * st.dphi[:, k, None, None]) for k in range(self.n_q)])
        return st, T, M, K, MG

    def terms(self, q, derivatives=False):
        """Exact :class:`ConfigTerms` at ``q``.

        With ``derivatives=True`` also returns the analytic ``q``-derivatives of
        ``W^T M W``, ``g``, ``B`` and of ``W^T K P`` that the rest-state
        Jacobian needs, as a dict of arrays with a trailing axis of length n_q.
        """
        if not derivatives:
            if self.compiled is None:
                self._calls += 1
                if self._calls > COMPILE_AFTER:
                    self.compile()
            if self.compiled:
                return self._compiled_terms(q)
        mech = self.mech
        st, T, M, K, MG = self.full_matrices(q)
        W = np.hstack([self.P, st.S])
        Mr = W.T @ M @ W
        t = ConfigTerms()
        t.Minv = self._inverse(Mr, q)
        t.Mg = M @ mech.gravity
        t.g = W.T @ t.Mg
        t.B = W.T @ mech.load_matrix
        t.c = W.T @ (M @ st.dS.reshape(mech.n_full, -1))
        t.Gy = np.hstack([W.T @ MG[k] @ self.P for k in range(self.n_q)])
        t.D = W.T @ ((mech.alpha * M + mech.beta * K) @ self.P)
        t.K = W.T @ (K @ self.P)
        t.r = st.r
        t.S = st.S
        t.Mr = Mr
        if not derivatives:
            return t
        d = {"Mr": [], "g": [], "B": [], "KP": [], "Mr_value": Mr, "K_full": K, "M_full": M,
             "W": W, "st": st}
        for k in range(self.n_q):
            dW = np.zeros_like(W)
            dW[:, self.n_u:] = st.dS[:, :, k]
            dM = self._global(T, self.dMl * st.dphi[:, k, None, None])
            dK = self._global(T, self.dKl * st.dphi[:, k, None, None])
            d["Mr"].append(dW.T @ M @ W + W.T @ M @ dW + W.T @ dM @ W)
            d["g"].append(dW.T @ (M @ mech.gravity) + W.T @ (dM @ mech.gravity))
            d["B"].append(dW.T @ mech.load_matrix)
            d["KP"].append(dW.T @ (K @ self.P) + W.T @ (dK @ self.P))
        for key in ("Mr", "g", "B", "KP"):
            d[key] = np.stack(d[key], axis=-1)
        return t, d

    def _compiled_terms(self, q):
        st = self.kin.solve(q)
        n, nu, n_q, n_full = self.n, self.n_u, self.n_q, self.mech.n_full
        t = ConfigTerms()
        t.Mr, t.Minv, t.g, t.B = np.empty((n, n)), np.empty((n, n)), np.empty(n), np.empty((n, self.n_in))
        t.c, t.Gy = np.empty((n, n_q * n_q)), np.empty((n, n_q * nu))
        t.D, t.K, t.Mg = np.empty((n, nu)), np.empty((n, nu)), np.empty(n_full)
        if not kernels.config_terms(st.phi, st.dphi, st.S, st.dS.reshape(n_full, -1), *self._kernel_args,
                                    t.Mr, t.Minv, t.g, t.B, t.c, t.Gy, t.D, t.K, t.Mg):
            t.Minv = self._inverse(t.Mr, q)
        t.r, t.S = st.r, st.S
        return t

    @staticmethod
    def _inverse(Mr, q):
        try:
            return np.linalg.inv(Mr)
        except np.linalg.LinAlgError:
            raise ConfigurationError(f"reduced mass matrix is singular at q={np.ravel(q).tolist()}") from None

    # -- geometric stiffening ---------------------------------------------------------------
    def _geometric(self, r, u):
        """Element axial forces and bending parts of the von Karman term (see module notes)."""
        be = (self.P @ u)[self.edofs]                       # (n_el, 6) world frame
        phi = r[self._angle_dofs]
        c, s = np.cos(phi), np.sin(phi)
        ax_a, ax_b = c * be[:, 0] + s * be[:, 1], c * be[:, 3] + s * be[:, 4]
        w = np.stack([-s * be[:, 0] + c * be[:, 1], be[:, 2], -s * be[:, 3] + c * be[:, 4], be[:, 5]], 1)
        Gw = np.einsum("eij,ej->ei", self._Gg, w)
        wGw = np.einsum("ei,ei->e", w, Gw)
        return c, s, self._ea_l * (ax_b - ax_a), Gw, wGw, ax_a, ax_b, w

    def geometric_force(self, r, S, u):
        """Generalized force of the second-order elastic terms, shape (n,) (zero when off).

        Rows of ``u``: ``-P^T dU_G/db``. Rows of ``q``: ``-dU/dq`` at fixed ``u`` of the whole
        strain energy ``U = U_e + U_G``, which changes with the ERLS angles (the paper drops it,
        and ``W^T`` projects none of it: ``S^T K = 0``). ``r`` and ``S`` are the ERLS positions
        and sensitivities at ``q``, ``u`` the elastic DOFs.
        """
        if not self.geometric:
            return np.zeros(self.n)
        c, s, N, Gw, wGw, ax_a, ax_b, w = self._geometric(r, u)
        fa = 0.5 * self._ea_l * wGw                         # on the axial DOF of node a; -fa on b
        fw = -(N + fa)[:, None] * Gw                        # the membrane force N + EA/(2L) w^T G w
        fe = np.stack([c * fa - s * fw[:, 0], s * fa + c * fw[:, 0], fw[:, 1],
                       -c * fa - s * fw[:, 2], -s * fa + c * fw[:, 2], fw[:, 3]], 1)
        f = np.bincount(self.edofs.ravel(), weights=fe.ravel(), minlength=self.mech.n_full)
        # the change of the strain energy with the element angle at fixed world-frame b
        local = np.stack([ax_a, w[:, 0], w[:, 1], ax_b, w[:, 2], w[:, 3]], 1)
        grad = np.einsum("eij,ej->ei", self.Kl, local)
        grad[:, [0, 3]] -= np.stack([fa, -fa], 1)
        grad[:, [1, 2, 4, 5]] -= fw
        turn = np.stack([w[:, 0], -ax_a, np.zeros_like(ax_a), w[:, 2], -ax_b, np.zeros_like(ax_a)], 1)
        dU_dphi = np.einsum("ei,ei->e", grad, turn)
        return np.concatenate([self.P.T @ f, -(S[self._angle_dofs].T @ dU_dphi)])

    def _geometric_jacobian(self, t, q, u):
        """``(d f_G / d u, d f_G / d q)`` at ``(q, u)`` by central differences (a prestressed
        equilibrium; ``q`` moves the ERLS positions and sensitivities)."""
        hu = 1e-7 * max(1.0, float(np.abs(u).max()) * 1e3)
        du = [self.geometric_force(t.r, t.S, u + e) - self.geometric_force(t.r, t.S, u - e)
              for e in hu * np.eye(self.n_u)]
        q, hq, dq = np.atleast_1d(np.asarray(q, dtype=float)), 1e-6, []
        for e in hq * np.eye(self.n_q):
            plus, minus = self.kin.solve(q + e), self.kin.solve(q - e)
            dq.append(self.geometric_force(plus.r, plus.S, u) - self.geometric_force(minus.r, minus.S, u))
        self.kin.solve(q)                                   # continuation back at q
        return np.array(du).T / (2 * hu), np.array(dq).T / (2 * hq)

    def geometric_energy(self, r, u):
        """``U_G`` [J], the strain energy of the von Karman term (zero when off)."""
        if not self.geometric:
            return 0.0
        _, _, N, _, wGw = self._geometric(r, u)[:5]
        return float(0.5 * (N @ wGw) + 0.125 * (self._ea_l @ (wGw * wGw)))

    # -- equations of motion -----------------------------------------------------------------
    def generalized_force(self, t, x, v):
        """Right-hand side of eq. (31) in reduced form, shape (n,)."""
        ud, qd, u, q = self.split(x)
        f = t.g + t.B @ v - t.K @ u - self.velocity_force(t, x)
        if self.mech.alpha or self.mech.beta:
            f -= t.D @ ud
        if self.geometric:
            f += self.geometric_force(t.r, t.S, u)
        return f

    def energy(self, t, x):
        r"""Kinetic, elastic and gravitational potential energy [J] of state ``x`` given the terms at q.

        .. math::
            T = \tfrac12 \dot{\boldsymbol\xi}^T \mathbf W^T\mathbf M\mathbf W\dot{\boldsymbol\xi},\quad
            U_e = \tfrac12 \mathbf u^T \mathbf P^T\mathbf K\mathbf P\mathbf u\ (+\,U_G),\quad
            U_g = -(\mathbf r + \mathbf P\mathbf u)^T \mathbf M\mathbf g

        Returns
        -------
        tuple of float
            ``(T, U_e, U_g)``.
        """
        n, nu = self.n, self.n_u
        xi_dot = x[:n]
        u = x[n:n + nu]
        kinetic = 0.5 * float(xi_dot @ np.linalg.solve(t.Minv, xi_dot))
        elastic = 0.5 * float(u @ (t.K[:nu] @ u)) + self.geometric_energy(t.r, u)
        potential = -float((t.r + self.P @ u) @ t.Mg) if self.mech.gravity_on else 0.0
        return kinetic, elastic, potential

    def velocity_force(self, t, x):
        """Velocity-quadratic generalized force ``c qd^2 + 2 qd Gy ud`` of eq. (31), shape (n,)."""
        ud, qd, _, _ = self.split(x)
        if self.n_q == 1:
            return t.c[:, 0] * (qd[0] * qd[0]) + 2.0 * qd[0] * (t.Gy @ ud)
        return t.c @ np.outer(qd, qd).ravel() + 2.0 * (t.Gy @ np.outer(qd, ud).ravel())

    def rhs_from_terms(self, t, x, v):
        """``x_dot`` of eq. (36), ``A(x) x_dot = B(x) x + C(x) v``, given the terms at q."""
        if self.compiled and not self.geometric:
            out = np.empty(2 * self.n)
            kernels.exact_rhs(t.Minv, t.g, t.B, t.c, t.K, t.Gy, t.D, x, v, out)
            return out
        acc = t.Minv @ self.generalized_force(t, x, v)
        return np.concatenate([acc, x[:self.n]])

    def rhs(self, x, v):
        """``x_dot = f(x, v)`` of the non-linear model (eqs. (29)-(31), (35)-(36)).

        Parameters
        ----------
        x : array_like, shape (2 n,)
            State ``[ud, qd, u, q]``.
        v : array_like, shape (n_in,)
            Inputs (crank torque [N m]).
        """
        x = require_finite("state x", x)
        v = require_finite("input v", v)
        if x.shape != (self.n_state,) or v.shape != (self.n_in,):
            raise ValueError(f"x must have shape ({self.n_state},) and v ({self.n_in},), "
                             f"got {x.shape} and {v.shape}")
        return self.rhs_from_terms(self.terms(x[self.q_slice]), x, v)

    def jacobian_at_rest(self, q, u=None, v=None):
        r"""Exact Jacobian of ``f(x, v)`` at a rest state (``ud = 0``, ``qd = 0``).

        At rest the velocity-quadratic terms have zero derivative, so

        .. math::
            \frac{\partial \mathbf f}{\partial \mathbf x} =
            \begin{bmatrix} -\mathbf{M}_r^{-1}[\mathbf{D}\ \mathbf 0] &
              \mathbf{M}_r^{-1}[-\mathbf{K}\ \ \partial_q\mathbf h - \partial_q\mathbf{M}_r \mathbf a]\\
              \mathbf I & \mathbf 0\end{bmatrix},\quad
            \mathbf h = \mathbf g + \mathbf B\mathbf v - \mathbf K\mathbf u\ (+\,\mathbf f_G),\
            \mathbf a = \mathbf M_r^{-1}\mathbf h .

        At an equilibrium ``a = 0`` and this is eq. (46): ``A^{-1}`` times
        ``B(x_e) + dB/dx (x) x_e + dC/dx (x) v_e``.

        Returns
        -------
        Fx : ndarray, shape (2 n, 2 n)
        Fv : ndarray, shape (2 n, n_in)
        """
        n, nu = self.n, self.n_u
        u = np.zeros(nu) if u is None else np.asarray(u, dtype=float)
        v = np.zeros(self.n_in) if v is None else np.asarray(v, dtype=float)
        t, d = self.terms(q, derivatives=True)
        h = t.g + t.B @ v - t.K @ u
        if self.geometric:
            h = h + self.geometric_force(t.r, t.S, u)
        a = t.Minv @ h
        dh = d["g"] + np.einsum("ijk,j->ik", d["B"], v) - np.einsum("ijk,j->ik", d["KP"], u)
        dq = t.Minv @ (dh - np.einsum("ijk,j->ik", d["Mr"], a))
        Fx = np.zeros((2 * n, 2 * n))
        Fx[:n, :nu] = -t.Minv @ t.D
        Fx[:n, n:n + nu] = -t.Minv @ t.K
        if self.geometric and np.any(u):
            d_u, d_q = self._geometric_jacobian(t, q, u)
            Fx[:n, n:n + nu] += t.Minv @ d_u
            dq = dq + t.Minv @ d_q
        Fx[:n, n + nu:] = dq
        Fx[n:, :n] = np.eye(n)
        Fv = np.zeros((2 * n, self.n_in))
        Fv[:n] = t.Minv @ t.B
        return Fx, Fv
