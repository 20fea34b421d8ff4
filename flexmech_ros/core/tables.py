r"""Tabulated configuration-dependent terms and propagators for the real-time step.

The exact :meth:`FlexibleModel.terms` costs about a millisecond (ERLS Newton
solve, element rotations, assembly, inversion), the propagator
``h phi_1(h J(q))`` an ``expm`` of the state size. Both are smooth in ``q``
inside a regular chart, so the fixed-step integrator reads them from tables
over a uniform grid of nodes ``q_k = q_0 + k dq``:

* :class:`TermTable`: cubic Hermite interpolation of every term from its
  values and ``q``-derivatives at the nodes (``O(dq^4)``; relative error below
  1e-8 at ``dq = 0.01 rad``, see ``tests/test_integration.py``). The terms
  need that accuracy: the world-frame stiffness rotates with the links, and
  an axial stiffness 1e4-1e5 times a bending one turns any interpolation
  error of the rotation into a large error of the soft modes.
* :class:`PropagatorTable`: the propagators are interpolated in the
  *co-rotated* frame, where each node's translations are expressed along its
  link, ``P(q) = R(q)^T Pt(q) R(q)``, and ``Pt`` (which hardly changes with
  ``q``) is a Catmull-Rom cubic of the four nearest nodes. A plain linear
  interpolation of the world-frame propagators mixes the stiff axial
  directions of neighbouring nodes into the soft ones and makes the
  undamped step grow (spectral radius 1.0077 per 1 ms step at 4,4,4 elements
  per link); co-rotated Catmull-Rom keeps it within 2e-7 of one at every
  mesh tried (1,2,2 to 16,16,16).

A table covers a range of nodes (:class:`Grid`), may be periodic (a crank
that turns fully: the node index wraps, memory does not grow with
revolutions) and is filled lazily; a node outside its range is an error.
"""

import math

import numpy as np

from .dynamics import TERM_FIELDS, ConfigTerms
from .errors import ConfigurationError, OutOfRangeError, SingularERLSError
from .linearization import phi1_step


class Grid:
    """Uniform nodes ``q_k = q0 + k dq``, ``k_lo <= k <= k_hi``, or periodic with ``n_period`` nodes.

    Parameters
    ----------
    dq : float
        Spacing [rad].
    k_lo, k_hi : int
        First and last node of a non-periodic grid.
    q0 : float
        Angle of node 0 [rad].
    n_period : int, optional
        Periodic grid: ``dq = 2 pi / n_period`` and node ``k`` is node ``k mod n_period``.
    """

    def __init__(self, dq, k_lo=-10**6, k_hi=10**6, q0=0.0, n_period=None):
        if not 1e-4 <= dq <= 0.1:
            raise ConfigurationError(f"table spacing dq must be in [1e-4, 0.1] rad, got {dq}")
        self.dq = float(dq)
        self.q0 = float(q0)
        self.n_period = None if n_period is None else int(n_period)
        if self.n_period is not None:
            self.dq = 2.0 * math.pi / self.n_period
            k_lo, k_hi = 0, self.n_period - 1
        self.k_lo, self.k_hi = int(k_lo), int(k_hi)

    @classmethod
    def periodic(cls, dq, q0=0.0):
        """A periodic grid whose spacing is the nearest divisor of ``2 pi`` to ``dq``."""
        return cls(dq, q0=q0, n_period=int(math.ceil(2.0 * math.pi / dq)))

    def locate(self, q):
        """``(k, t)``: the cell ``[q_k, q_k+1]`` holding ``q`` and the position in it, ``0 <= t < 1``."""
        s = (q - self.q0) / self.dq
        k = math.floor(s)
        return k, s - k

    def wrap(self, k):
        return k % self.n_period if self.n_period is not None else k

    def contains(self, k):
        return self.n_period is not None or self.k_lo <= k <= self.k_hi

    def node_q(self, k):
        return self.q0 + k * self.dq

class _NodeTable:
    """Values per grid node, each computed once by ``_compute(q)`` when first needed."""

    what = "table"

    def __init__(self, grid):
        self.grid = grid
        self._nodes = {}

    def _compute(self, q):
        raise NotImplementedError

    def node(self, k):
        k = self.grid.wrap(k)
        hit = self._nodes.get(k)
        if hit is None:
            if not self.grid.contains(k):
                q = self.grid.node_q(k)
                raise OutOfRangeError(
                    f"q = {q:.4f} rad is outside the {self.what} of this chart "
                    f"(nodes {self.grid.k_lo}..{self.grid.k_hi}, dq = {self.grid.dq:.5g} rad)")
            hit = self._compute(self.grid.node_q(k))
            self._nodes[k] = hit
        return hit

    def __len__(self):
        return len(self._nodes)


class TermTable(_NodeTable):
    """Cubic-Hermite table of :class:`ConfigTerms` over ``q`` (one free coordinate).

    Parameters
    ----------
    model : FlexibleModel
    grid : Grid or float
        Nodes, or a spacing [rad] for an unbounded lazily filled grid.
    fd_step : float
        Step of the central differences giving the node derivatives [rad]
        (``r`` uses its exact derivative ``S``).
    """

    what = "term table"

    def __init__(self, model, grid=0.01, fd_step=1e-5):
        if model.n_q != 1:
            raise ConfigurationError("the term table supports mechanisms with one free coordinate")
        super().__init__(grid if isinstance(grid, Grid) else Grid(grid))
        self.model = model
        self.dq = self.grid.dq
        self.fd_step = float(fd_step)
        probe = model.terms(model.mech.reference_q)
        self._slices, start = {}, 0
        for name in TERM_FIELDS:
            arr = getattr(probe, name)
            self._slices[name] = (slice(start, start + arr.size), arr.shape)
            start += arr.size
        self.size = start
        sl = self._slices["r"][0]
        self._zeroed = np.arange(sl.start, sl.stop)[model.mech.erls_zero_dofs]
        self._s0_sign = np.sign(probe.S[model.mech.erls_zero_dofs, 0])

    def _flatten(self, t):
        return np.concatenate([getattr(t, name).ravel() for name in TERM_FIELDS])

    def _compute(self, q):
        h = self.fd_step
        t0 = self.model.terms([q])
        plus = self._flatten(self.model.terms([q + h]))
        minus = self._flatten(self.model.terms([q - h]))
        deriv = (plus - minus) / (2.0 * h)
        deriv[self._slices["r"][0]] = t0.S[:, 0]
        if np.any(np.sign(deriv[self._zeroed]) != self._s0_sign):
            raise SingularERLSError(
                f"the ERLS chart is singular between its reference q = "
                f"{float(self.model.mech.reference_q[0]):.4f} rad and q = {q:.4f} rad: S0 changes sign "
                f"({self._s0_sign.tolist()} -> {np.sign(deriv[self._zeroed]).tolist()})")
        return np.stack([self._flatten(t0), deriv * self.dq])     # (2, size): value, dq * slope

    def _cell(self, q):
        k, t = self.grid.locate(q)
        a, b = self.node(k), self.node(k + 1)
        return a, b, t

    def flat(self, q, sl=slice(None)):
        """Interpolated flat term vector (or its slice ``sl``) at scalar ``q`` [rad]."""
        a, b, t = self._cell(q)
        t2, t3 = t * t, t * t * t
        return ((2 * t3 - 3 * t2 + 1) * a[0, sl] + (t3 - 2 * t2 + t) * a[1, sl]
                + (3 * t2 - 2 * t3) * b[0, sl] + (t3 - t2) * b[1, sl])

    def slope(self, q, name):
        """``d/dq`` of the interpolated term ``name`` at scalar ``q`` (for ``r``: ``S``)."""
        sl, shape = self._slices[name]
        a, b, t = self._cell(q)
        t2 = t * t
        d = ((6 * t2 - 6 * t) * a[0, sl] + (3 * t2 - 4 * t + 1) * a[1, sl]
             + (6 * t - 6 * t2) * b[0, sl] + (3 * t2 - 2 * t) * b[1, sl]) / self.dq
        return d.reshape(shape)

    def field(self, q, name):
        """One interpolated term ``name`` at ``q``."""
        sl, shape = self._slices[name]
        return self.flat(q, sl).reshape(shape)

    def at(self, q):
        """Interpolated :class:`ConfigTerms` at scalar ``q`` [rad] (views into one array)."""
        flat = self.flat(q)
        t = ConfigTerms()
        for name, (sl, shape) in self._slices.items():
            setattr(t, name, flat[sl].reshape(shape))
        return t

    def prefill(self, q_min, q_max):
        """Compute every node covering ``[q_min, q_max]`` ahead of a run."""
        k0, _ = self.grid.locate(q_min)
        k1, _ = self.grid.locate(q_max)
        for k in range(k0, k1 + 2):
            self.node(k)


def frame_pairs(mech):
    """Rotation pairs of the co-rotated frame: ``(ix, iy, angle_dof)`` per node, shape (m, 3).

    ``ix, iy`` are the independent elastic DOFs of a node's two translations
    (nodes whose translations are both independent, once per shared pin) and
    ``angle_dof`` the full DOF of that node's ERLS angle (its link's angle).
    """
    rows, seen = [], set()
    for node in range(mech.n_nodes):
        ix, iy = mech.dofmap[3 * node], mech.dofmap[3 * node + 1]
        if ix >= 0 and iy >= 0 and (ix, iy) not in seen:
            seen.add((ix, iy))
            rows.append((ix, iy, 3 * node + 2))
    return np.array(rows, dtype=np.int64).reshape(-1, 3)


class CoRotation:
    """``R(q)``: rotates each node's translation pair of a state by its link angle.

    Parameters
    ----------
    pairs : ndarray of int, shape (m, 3)
        From :func:`frame_pairs`.
    n : int
        Generalized coordinates; velocities at ``[0, n)``, positions at ``[n, 2n)``.
    """

    def __init__(self, pairs, n):
        self.n = int(n)
        self.ix = np.concatenate([pairs[:, 0], n + pairs[:, 0]])
        self.iy = np.concatenate([pairs[:, 1], n + pairs[:, 1]])
        self.angle_dofs = pairs[:, 2]

    def apply(self, v, angles, inverse=False):
        """``R v`` (or ``R^T v``) for a state-shaped vector or the rows of a matrix."""
        c = np.tile(np.cos(angles), 2)
        s = np.tile(np.sin(angles), 2)
        if inverse:
            s = -s
        if v.ndim == 2:
            c, s = c[:, None], s[:, None]
        out = v.copy()
        vx, vy = v[self.ix], v[self.iy]
        out[self.ix] = c * vx + s * vy
        out[self.iy] = c * vy - s * vx
        return out

    def conjugate(self, P, angles):
        """``R P R^T`` of a square matrix."""
        return self.apply(self.apply(P, angles).T, angles).T


class PropagatorTable(_NodeTable):
    """Co-rotated propagators ``R h phi_1(h J) R^T`` per node, Catmull-Rom in between.

    Parameters
    ----------
    jacobian : callable
        ``q -> (Fx, Fv)`` of the system whose step this is.
    terms : TermTable
        Gives the grid and the link angles at ``q`` (from ``r``).
    rotation : CoRotation
    dt : float
        Step [s].
    """

    what = "propagator table"

    def __init__(self, jacobian, terms, rotation, dt):
        super().__init__(terms.grid)
        self.jacobian = jacobian
        self.terms = terms
        self.rotation = rotation
        self.dt = float(dt)
        sl = terms._slices["r"][0]
        self._angle_slice = np.arange(sl.start, sl.stop)[rotation.angle_dofs]

    def angles(self, q):
        return self.terms.flat(q, self._angle_slice)

    def _compute(self, q):
        P = phi1_step(self.jacobian(q)[0], self.dt)
        return self.rotation.conjugate(P, self.angles(q))

    def apply(self, q, f):
        """``P(q) f``: the step increment of the exponential integrator."""
        k, t = self.grid.locate(q)
        angles = self.angles(q)
        g = self.rotation.apply(f, angles)
        t2, t3 = t * t, t * t * t
        y = (0.5 * (-t + 2 * t2 - t3) * (self.node(k - 1) @ g)
             + 0.5 * (2 - 5 * t2 + 3 * t3) * (self.node(k) @ g)
             + 0.5 * (t + 4 * t2 - 3 * t3) * (self.node(k + 1) @ g)
             + 0.5 * (t3 - t2) * (self.node(k + 2) @ g))
        return self.rotation.apply(y, angles, inverse=True)

    def prefill(self, q_min, q_max):
        k0, _ = self.grid.locate(q_min)
        k1, _ = self.grid.locate(q_max)
        for k in range(k0 - 1, k1 + 3):
            self.node(k)
