"""Planar Euler-Bernoulli frame element (axial + bending), consistent matrices.

Local DOF layout of one element, node a then node b:
``[u_a, v_a, theta_a, u_b, v_b, theta_b]`` with ``u`` axial, ``v`` transverse
[m] and ``theta`` the rotation about Z [rad]. World-frame DOFs at a node are
``[s_x, s_y, theta]``; ``T`` of eqs. (3)-(9) maps world to local.
"""

import numpy as np

from .errors import require_positive

#: Local DOFs of one element.
DOFS_PER_ELEMENT = 6
#: World DOFs of one node: s_x, s_y, theta.
DOFS_PER_NODE = 3

_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(6)


def shape_functions(xi, length):
    """Shape-function matrix ``N`` of the element at ``xi = x / L``.

    Parameters
    ----------
    xi : float
        Position along the element, 0 at node a and 1 at node b [-].
    length : float
        Element length ``L`` [m].

    Returns
    -------
    ndarray, shape (2, 6)
        Row 0 interpolates the axial, row 1 the transverse displacement [m].
    """
    L = length
    n = np.zeros((2, 6))
    n[0, 0] = 1.0 - xi
    n[0, 3] = xi
    n[1, 1] = 1.0 - 3.0 * xi**2 + 2.0 * xi**3
    n[1, 2] = L * (xi - 2.0 * xi**2 + xi**3)
    n[1, 4] = 3.0 * xi**2 - 2.0 * xi**3
    n[1, 5] = L * (-(xi**2) + xi**3)
    return n


def hermite_derivatives(xi, length):
    """Slope and curvature rows of the transverse shape functions (:func:`shape_functions`).

    Parameters
    ----------
    xi : float
        Position along the element, 0 at node a and 1 at node b [-].
    length : float
        Element length ``L`` [m].

    Returns
    -------
    ndarray, shape (2, 6)
        Row 0 gives ``dw/dx`` [-], row 1 ``d2w/dx2`` [1/m] from the local element DOFs.
    """
    L = length
    d = np.zeros((2, 6))
    d[0, [1, 2, 4, 5]] = [6.0 * (xi**2 - xi) / L, 1.0 - 4.0 * xi + 3.0 * xi**2,
                          6.0 * (xi - xi**2) / L, 3.0 * xi**2 - 2.0 * xi]
    d[1, [1, 2, 4, 5]] = [(12.0 * xi - 6.0) / L**2, (6.0 * xi - 4.0) / L,
                          (6.0 - 12.0 * xi) / L**2, (6.0 * xi - 2.0) / L]
    return d


class BeamElement:
    """Uniform planar Euler-Bernoulli frame element.

    Parameters
    ----------
    length : float
        Element length [m].
    EJ : float
        Flexural stiffness [N m^2].
    EA : float
        Axial stiffness [N].
    mu : float
        Distributed mass [kg/m].

    Notes
    -----
    Rotary inertia of the section is neglected (spec). ``M`` and ``K`` are the
    classical closed forms; ``G`` (the local part of the Coriolis matrices
    eqs. (21)-(23)) is integrated from the shape functions.
    """

    dofs = DOFS_PER_ELEMENT
    nodes = 2

    def __init__(self, length, EJ, EA, mu):
        self.length = require_positive("element length [m]", length)
        self.EJ = require_positive("EJ [N m^2]", EJ)
        self.EA = require_positive("EA [N]", EA)
        self.mu = require_positive("distributed mass [kg/m]", mu)
        self.M = self._mass()
        self.K = self._stiffness()
        self.G = self._gyroscopic()

    def _mass(self):
        L, m = self.length, self.mu
        M = np.zeros((6, 6))
        ax = [0, 3]
        M[np.ix_(ax, ax)] = m * L / 6.0 * np.array([[2.0, 1.0], [1.0, 2.0]])
        tr = [1, 2, 4, 5]
        M[np.ix_(tr, tr)] = m * L / 420.0 * np.array([
            [156.0, 22.0 * L, 54.0, -13.0 * L],
            [22.0 * L, 4.0 * L**2, 13.0 * L, -3.0 * L**2],
            [54.0, 13.0 * L, 156.0, -22.0 * L],
            [-13.0 * L, -3.0 * L**2, -22.0 * L, 4.0 * L**2],
        ])
        return M

    def _stiffness(self):
        L = self.length
        K = np.zeros((6, 6))
        ax = [0, 3]
        K[np.ix_(ax, ax)] = self.EA / L * np.array([[1.0, -1.0], [-1.0, 1.0]])
        tr = [1, 2, 4, 5]
        K[np.ix_(tr, tr)] = self.EJ / L**3 * np.array([
            [12.0, 6.0 * L, -12.0, 6.0 * L],
            [6.0 * L, 4.0 * L**2, -6.0 * L, 2.0 * L**2],
            [-12.0, -6.0 * L, 12.0, -6.0 * L],
            [6.0 * L, 2.0 * L**2, -6.0 * L, 4.0 * L**2],
        ])
        return K

    def geometric_matrix(self):
        r"""``G_g = int_0^L N_w'^T N_w' dx`` on the bending DOFs ``[v_a, theta_a, v_b, theta_b]``.

        ``N G_g`` is the classical geometric stiffness of an element under the axial force ``N``.
        """
        L = self.length
        return np.array([[36.0, 3.0 * L, -36.0, 3.0 * L],
                         [3.0 * L, 4.0 * L**2, -3.0 * L, -(L**2)],
                         [-36.0, -3.0 * L, 36.0, -3.0 * L],
                         [3.0 * L, -(L**2), -3.0 * L, 4.0 * L**2]]) / (30.0 * L)

    def integrate(self, integrand):
        """Gauss-Legendre integral of ``integrand(N)`` over the element length.

        Six points integrate polynomials up to degree 11 exactly, more than the
        products of the cubic shape functions need.
        """
        L = self.length
        total = 0.0
        for x, w in zip(_GAUSS_X, _GAUSS_W):
            xi = 0.5 * (x + 1.0)
            total = total + 0.5 * w * L * integrand(shape_functions(xi, L))
        return total

    def _gyroscopic(self):
        r"""Local part of the Coriolis matrix per unit angular rate of the element.

        .. math::
            \mathbf{G} = \int_0^L \mathbf{N}^T \mathbf{J} \mathbf{N} \mu\, dx
            - \mathbf{M}\hat{\mathbf{J}},\qquad
            \mathbf{J} = \begin{bmatrix}0 & -1\\ 1 & 0\end{bmatrix}

        so that :math:`\mathbf{M}_{G1i} + \mathbf{M}_{G2i} = \dot\varphi_i
        \mathbf{T}_i^T \mathbf{G} \mathbf{T}_i` (eqs. (21)-(23)). The OCR of
        eqs. (21)-(23) is garbled; derived here from eq. (8): with
        :math:`\mathbf{R}^T\dot{\mathbf{R}} = \dot\varphi\mathbf{J}` the first
        term is :math:`\mathbf{M}_{G1i}`, and with
        :math:`\dot{\mathbf{T}} = -\dot\varphi\hat{\mathbf{J}}\mathbf{T}`
        (``J_hat`` rotates the translational part of each node by 90 degrees)
        the second is :math:`\mathbf{M}_{G2i}`.
        """
        J = np.array([[0.0, -1.0], [1.0, 0.0]])
        g1 = self.integrate(lambda N: N.T @ J @ N) * self.mu
        return g1 - self.M @ J_HAT


def _j_hat():
    j = np.zeros((6, 6))
    for a in (0, 3):
        j[a, a + 1] = -1.0
        j[a + 1, a] = 1.0
    return j


#: Derivative generator of ``T``: ``dT/dphi = -J_HAT @ T`` (shape (6, 6)).
J_HAT = _j_hat()


def rotation(phi):
    """World-to-local transformation ``T`` of one element at angle ``phi`` [rad].

    Returns
    -------
    ndarray, shape (6, 6)
    """
    c, s = np.cos(phi), np.sin(phi)
    t = np.zeros((6, 6))
    for a in (0, 3):
        t[a:a + 2, a:a + 2] = [[c, s], [-s, c]]
        t[a + 2, a + 2] = 1.0
    return t


def assemble_straight_beam(n_elements, length, EJ, EA, mu):
    """Mass and stiffness of a straight beam along X made of equal elements.

    Used by the beam-theory tests and as the simplest example of assembly.

    Returns
    -------
    M, K : ndarray, shape (3 (n_elements + 1), 3 (n_elements + 1))
        World-frame matrices, DOFs ``[s_x, s_y, theta]`` node by node.
    """
    el = BeamElement(length / n_elements, EJ, EA, mu)
    n = DOFS_PER_NODE * (n_elements + 1)
    M = np.zeros((n, n))
    K = np.zeros((n, n))
    for e in range(n_elements):
        sl = slice(3 * e, 3 * e + 6)
        M[sl, sl] += el.M
        K[sl, sl] += el.K
    return M, K
