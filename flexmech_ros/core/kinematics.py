"""Kinematics of the Equivalent Rigid Link System (ERLS) of a closed chain.

Each rigid link ``l`` is described by its start point and angle,
``z = [x_l, y_l, phi_l]`` for all links (shape (3 n_links,)). The loop
equations ``Phi(z, q) = 0`` say that link ends meeting at a joint coincide,
that grounded ends sit at their pivot, and that the links carrying free
coordinates have ``phi = q``. Newton on ``Phi`` gives the position; the
derivatives give the sensitivity matrix ``S`` of eq. (11) and ``dS/dq`` of
eq. (13).
"""

import math

import numpy as np

from . import kernels
from .errors import AssemblyError, SingularERLSError


class ErlsState:
    """ERLS configuration at one ``q``.

    Attributes
    ----------
    q : ndarray, shape (n_q,)
    z : ndarray, shape (3 n_links,)
        Link start points [m] and angles [rad].
    r : ndarray, shape (n_full,)
        Nodal ERLS positions ``[x, y, phi]`` [m, m, rad].
    S : ndarray, shape (n_full, n_q)
        Sensitivity coefficients ``dr/dq`` (eq. 11).
    dS : ndarray, shape (n_full, n_q, n_q)
        ``dS[:, j, k] = d S[:, j] / d q_k`` (eq. 13).
    phi, dphi : ndarray, shape (n_el,), (n_el, n_q)
        Element angles [rad] and their derivatives ``d phi / dq``.
    """

    __slots__ = ("q", "z", "r", "S", "dS", "phi", "dphi", "dz", "ddz")


class ErlsKinematics:
    """Position, velocity and acceleration analysis of the ERLS.

    Parameters
    ----------
    mech : Mechanism
    tol : float
        Newton tolerance on the loop residual [m].
    singular_tol : float
        ``S0`` (rows of ``S`` at the ERLS-zeroed DOFs) is singular when its
        smallest singular value falls below ``singular_tol * max|S|``.
    """

    def __init__(self, mech, tol=1e-14, singular_tol=1e-3):
        self.mech = mech
        self.tol = tol
        self.singular_tol = singular_tol
        nl = len(mech.links)
        self.n_z = 3 * nl
        self.lengths = np.array([link.length for link in mech.links])
        # Constraint pairs: end (link, s) minus end (link, s) or minus ground point.
        la, sa, lb, sb, ground, labels = [], [], [], [], [], []
        for name, nodes in mech.joint_nodes.items():
            ends = [(mech.node_link[n], mech.node_xi[n]) for n in nodes]
            jspec = mech.joints[name]
            if "ground" in jspec:
                for l, s in ends:
                    la.append(l); sa.append(s); lb.append(-1); sb.append(0.0)
                    ground.append(jspec["ground"]); labels.append(name)
            for l, s in ends[1:]:
                la.append(ends[0][0]); sa.append(ends[0][1]); lb.append(l); sb.append(s)
                ground.append(np.zeros(2)); labels.append(name)
        self.la, self.sa = np.array(la), np.array(sa)
        self.lb, self.sb = np.array(lb), np.array(sb)
        self.ground = np.array(ground)
        self.labels = labels
        self.n_pairs = len(la)
        self.has_b = self.lb >= 0
        self.q_links = np.array(mech.q_links)
        self.n_q = mech.n_q
        nodes_l = mech.node_link
        self.node_l = nodes_l
        self.node_s = mech.node_xi * self.lengths[nodes_l]
        self.el_link = mech.element_link
        self.erls_zero = np.array(mech.erls_zero_dofs)
        self._prepare()
        #: Newton and the velocity analysis in :func:`~flexmech_ros.core.kernels.erls_newton` and
        #: :func:`~flexmech_ros.core.kernels.erls_state` (set by :meth:`FlexibleModel.compile`);
        #: a failure there reruns the numpy path, which raises the error.
        self.compiled = False
        self._last = self._memo = None
        self._reference = self._initial_guess()

    # -- loop equations ----------------------------------------------------------------------
    def _prepare(self):
        """Index arrays of the loop equations, so that the hot path does no Python loops."""
        rows = np.arange(self.n_pairs) * 2
        ib = np.flatnonzero(self.has_b)
        # ends[k] = (pair rows, link, arm length L*s, sign) for the a-ends and the b-ends
        self._ends_ab = [
            (rows, self.la, self.sa * self.lengths[self.la], 1.0),
            (rows[ib], self.lb[ib], self.sb[ib] * self.lengths[self.lb[ib]], -1.0),
        ]
        self._ground_rows = np.flatnonzero(~self.has_b)
        self._J0 = np.zeros((self.n_z, self.n_z))
        for r, l, _, sign in self._ends_ab:
            self._J0[r, 3 * l] += sign
            self._J0[r + 1, 3 * l + 1] += sign
        self._J0[2 * self.n_pairs + np.arange(self.n_q), 3 * self.q_links + 2] = 1.0
        self._drive_rows = 2 * self.n_pairs + np.arange(self.n_q)
        # the pin rows as matrices: Phi_xy = J0_xy z + Ccos cos(phi) + Csin sin(phi) - ground
        n_rows, n_links = 2 * self.n_pairs, self.n_z // 3
        self._ccos, self._csin = np.zeros((n_rows, n_links)), np.zeros((n_rows, n_links))
        for r, l, arm, sign in self._ends_ab:
            np.add.at(self._ccos, (r, l), sign * arm)
            np.add.at(self._csin, (r + 1, l), sign * arm)
        self._offset = np.zeros(self.n_z)
        g = self._ground_rows
        self._offset[2 * g], self._offset[2 * g + 1] = self.ground[g, 0], self.ground[g, 1]
        self._J0xy = self._J0[:n_rows]
        self._q_dofs = 3 * self.q_links + 2
        self._k_ends = np.array([(row, l) for r, ls, _, _ in self._ends_ab for row, l in zip(r, ls)],
                                dtype=np.int64).reshape(-1, 2)
        self._k_arms = np.array([(sign, arm) for _, _, arms, sign in self._ends_ab for arm in arms],
                                dtype=float).reshape(-1, 2)
        self._k_nodes = (np.ascontiguousarray(self.node_l, dtype=np.int64),
                         np.ascontiguousarray(self.node_s, dtype=float),
                         np.ascontiguousarray(self.el_link, dtype=np.int64),
                         np.ascontiguousarray(self.erls_zero, dtype=np.int64))

    def residual(self, z, q):
        """Loop residual ``Phi(z, q)``, shape (3 n_links,)."""
        phi = z[2::3]
        res = -self._offset
        n_rows = self._J0xy.shape[0]
        res[:n_rows] += self._J0xy @ z + self._ccos @ np.cos(phi) + self._csin @ np.sin(phi)
        res[self._drive_rows] = z[3 * self.q_links + 2] - q
        return res

    def jacobian(self, z):
        """``d Phi / d z``, shape (3 n_links, 3 n_links)."""
        J = self._J0.copy()
        phi = z[2::3]
        n_rows = self._J0xy.shape[0]
        J[:n_rows, 2::3] = self._csin * np.cos(phi) - self._ccos * np.sin(phi)
        return J

    def _gamma(self, z, dz):
        """Second-derivative term ``d2 Phi/dz2 [dz_j, dz_k]``, shape (3 n_links, n_q, n_q)."""
        g = np.zeros((self.n_z, self.n_q, self.n_q))
        for r, l, arm, sign in self._ends_ab:
            phi = z[3 * l + 2]
            dphi = dz[3 * l + 2]
            outer = dphi[:, :, None] * dphi[:, None, :]
            g[r] -= sign * (arm * np.cos(phi))[:, None, None] * outer
            g[r + 1] -= sign * (arm * np.sin(phi))[:, None, None] * outer
        return g

    # -- position analysis -------------------------------------------------------------------
    def _initial_guess(self):
        mech = self.mech
        pos = {n: (j["ground"] if "ground" in j else j["guess"]) for n, j in mech.joints.items()}
        z = np.zeros(self.n_z)
        for link in mech.links:
            a, b = pos[link.start], pos[link.end]
            z[3 * link.index:3 * link.index + 2] = a
            z[3 * link.index + 2] = np.arctan2(b[1] - a[1], b[0] - a[0])
        q0 = mech.reference_q
        z[3 * self.q_links + 2] = q0
        return q0.copy(), self._newton(z, q0)

    def _newton(self, z, q, max_iter=30):
        if self.compiled:
            out = np.empty(self.n_z)
            if kernels.erls_newton(z, q, self._J0, self._ccos, self._csin, self._offset, self._q_dofs,
                                   self.tol, max_iter, out):
                return out
            if np.all(np.isfinite(out)):   # its last iterate: the same error, not 30 more in numpy
                self._not_assembled(out, q, max_iter)    # (a linkage pushed against the end of its
        for _ in range(max_iter):                        # range meets it at every step)
            res = self.residual(z, q)
            if np.max(np.abs(res)) < self.tol:
                return z
            J = self.jacobian(z)
            try:
                z = z - np.linalg.solve(J, res)
            except np.linalg.LinAlgError:
                raise AssemblyError(
                    f"the ERLS is at a kinematic singularity at q={np.round(q, 6).tolist()} rad "
                    "(loop Jacobian is singular)") from None
            if not np.all(np.isfinite(z)):
                break
        self._not_assembled(z, q, max_iter)

    def _not_assembled(self, z, q, max_iter):
        """Raise the :class:`AssemblyError` of a Newton that ended at ``z`` without converging."""
        res = self.residual(z, q) if np.all(np.isfinite(z)) else np.full(self.n_z, np.inf)
        worst = int(np.argmax(np.abs(res[:2 * self.n_pairs]))) // 2
        raise AssemblyError(
            f"the mechanism cannot be assembled at q={np.round(q, 6).tolist()} rad: the loop "
            f"closing at joint {self.labels[worst]} leaves a gap of "
            f"{np.hypot(*res[2 * worst:2 * worst + 2]):.3g} m after {max_iter} Newton iterations")

    def solve(self, q, check=True):
        """ERLS configuration at ``q``, following the assembly branch continuously.

        Starts from the last solution (or the reference configuration) and
        walks towards ``q`` in steps of at most 0.05 rad so that Newton stays
        on the branch selected by the joint guesses. ``check=False`` skips the test of the
        ERLS choice (:class:`SingularERLSError`): for the rigid configuration alone.

        Returns
        -------
        ErlsState
        """
        q = np.atleast_1d(np.asarray(q, dtype=float))
        if q.shape != (self.n_q,) or not np.isfinite(q).all():
            raise AssemblyError(f"q must hold {self.n_q} finite angle(s) [rad], got {q.tolist()}")
        key = q.tobytes()
        memo = self._memo
        if memo is not None and memo[0] == key and (memo[2] or not check):
            return memo[1]                 # the same q again (a step's state, then its readout)
        q_prev, z_prev, dz_prev = self._last if self._last is not None else (*self._reference, None)
        dq = q - q_prev
        n_sub = max(1, math.ceil(float(np.abs(dq).max()) / 0.05))
        z = z_prev
        if n_sub == 1 and dz_prev is not None:
            z = z_prev + dz_prev @ dq                        # first-order predictor
            z = self._newton(z, q)
        else:
            for k in range(1, n_sub + 1):
                z = self._newton(z, q_prev + dq * k / n_sub)
        st = self._state(z, q, check)
        self._memo = (key, st, check)
        return st

    def _state(self, z, q, check=True):
        if self.compiled:
            st = self._compiled_state(z, q, check)
            if st is not None:
                return st
        J = self.jacobian(z)
        rhs = np.zeros((self.n_z, self.n_q))
        rhs[2 * self.n_pairs + np.arange(self.n_q), np.arange(self.n_q)] = 1.0
        try:
            dz = np.linalg.solve(J, rhs)                       # Phi_z dz = -Phi_q
            ddz = np.linalg.solve(J, -self._gamma(z, dz).reshape(self.n_z, -1)).reshape(
                self.n_z, self.n_q, self.n_q)
        except np.linalg.LinAlgError:
            raise AssemblyError(
                f"the ERLS is at a kinematic singularity at q={np.round(q, 6).tolist()} rad") from None
        self._last = (q.copy(), z, dz)
        st = ErlsState()
        st.q, st.z, st.dz, st.ddz = q.copy(), z, dz, ddz
        l = self.node_l
        x0, y0, phi = z[3 * l], z[3 * l + 1], z[3 * l + 2]
        s = self.node_s
        c, sn = np.cos(phi), np.sin(phi)
        n_full = 3 * len(l)
        r = np.empty(n_full)
        r[0::3], r[1::3], r[2::3] = x0 + s * c, y0 + s * sn, phi
        dphi = dz[3 * l + 2]                                    # (nodes, n_q)
        S = np.empty((n_full, self.n_q))
        S[0::3] = dz[3 * l] - (s * sn)[:, None] * dphi
        S[1::3] = dz[3 * l + 1] + (s * c)[:, None] * dphi
        S[2::3] = dphi
        ddphi = ddz[3 * l + 2]
        outer = dphi[:, :, None] * dphi[:, None, :]
        dS = np.empty((n_full, self.n_q, self.n_q))
        dS[0::3] = ddz[3 * l] - (s * sn)[:, None, None] * ddphi - (s * c)[:, None, None] * outer
        dS[1::3] = ddz[3 * l + 1] + (s * c)[:, None, None] * ddphi - (s * sn)[:, None, None] * outer
        dS[2::3] = ddphi
        st.r, st.S, st.dS = r, S, dS
        st.phi = z[3 * self.el_link + 2]
        st.dphi = dz[3 * self.el_link + 2]
        if check:
            self._check_erls(S, q)
        return st

    def _compiled_state(self, z, q, check):
        n_z, n_q = self.n_z, self.n_q
        n_full, n_el = 3 * len(self.node_l), len(self.el_link)
        st = ErlsState()
        st.dz, st.ddz = np.empty((n_z, n_q)), np.empty((n_z, n_q, n_q))
        st.r, st.S, st.dS = np.empty(n_full), np.empty((n_full, n_q)), np.empty((n_full, n_q, n_q))
        st.phi, st.dphi = np.empty(n_el), np.empty((n_el, n_q))
        smin = np.empty(2)
        if not kernels.erls_state(z, self._J0, self._ccos, self._csin, n_q, self._k_ends, self._k_arms,
                                  *self._k_nodes, st.dz, st.ddz, st.r, st.S, st.dS, st.phi, st.dphi,
                                  smin):
            return None
        st.q, st.z = q.copy(), z
        self._last = (st.q.copy(), z, st.dz)
        if check and smin[0] < self.singular_tol * smin[1]:
            self._check_erls(st.S, q)                          # raises, with the numbers
        return st

    def _check_erls(self, S, q):
        S0 = S[self.erls_zero]
        smin = abs(S0[0, 0]) if self.n_q == 1 else np.linalg.svd(S0, compute_uv=False).min()
        scale = np.max(np.abs(S))
        if smin < self.singular_tol * scale:
            names = ", ".join(self.mech.dof_name(d) for d in self.erls_zero)
            raise SingularERLSError(
                f"the ERLS choice ({names} = 0) is singular at q={np.round(q, 6).tolist()} rad: "
                f"S0 = {np.round(S0.ravel(), 6).tolist()} (smallest singular value {smin:.3g}, "
                f"below {self.singular_tol:g} x max|S| = {self.singular_tol * scale:.3g}); "
                "choose another zeroed DOF (erls_zero) or avoid this configuration")

    def reset(self):
        """Forget the last solution; the next solve starts from the reference branch."""
        self._last = self._memo = None
