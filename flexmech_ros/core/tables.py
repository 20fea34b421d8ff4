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
* :class:`PropagatorTable`: the matrix functions of the step (``h phi_1(hJ)``,
  ``e^{hJ}``, ``h phi_2(hJ)``) are tabulated
  in the *co-rotated* frame, where each node's translations are expressed
  along its link, ``Pt(q) = R(q) P(q) R(q)^T`` (which hardly changes with
  ``q``), and interpolated with a Catmull-Rom cubic of the four nearest nodes. A plain linear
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

from . import kernels
from .dynamics import FORCE_FIELDS, ConfigTerms
from .errors import ConfigurationError, OutOfRangeError, SingularERLSError
from .linearization import exponential_phis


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

    def __init__(self, dq, k_lo=None, k_hi=None, q0=0.0, n_period=None):
        if not 1e-4 <= dq <= 0.1:
            raise ConfigurationError(f"table spacing dq must be in [1e-4, 0.1] rad, got {dq}")
        if n_period is None and (k_lo is None or k_hi is None or k_hi < k_lo):
            raise ConfigurationError(f"a non-periodic grid needs nodes k_lo <= k_hi, got {k_lo}, {k_hi}")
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
        k = round(s)
        if abs(s - k) > 1e-9:                  # on a node (to rounding) it is that node's cell
            k = math.floor(s)
        return k, max(0.0, s - k)

    def wrap(self, k):
        return k % self.n_period if self.n_period is not None else k

    def contains(self, k):
        return self.n_period is not None or self.k_lo <= k <= self.k_hi

    def node_q(self, k):
        return self.q0 + k * self.dq

    def key(self):
        """What identifies the grid (for cache keys)."""
        return [round(self.dq, 15), round(self.q0, 15), self.k_lo, self.k_hi, self.n_period]

class _NodeTable:
    """Values per grid node, each computed once by ``_compute(q)`` when first needed.

    ``_compute`` returns a tuple of arrays; each goes into a contiguous store
    (one slot per node, allocated at the first node and committed to memory
    page by page as nodes are filled), so that the nodes of a cell are one
    array view. A periodic grid keeps ghost copies of its first and last nodes.
    """

    what = "table"
    #: Nodes needed before and after the cell ``[q_k, q_k+1]``.
    before, after = 0, 1

    def __init__(self, grid):
        self.grid = grid
        g = grid
        if g.n_period is not None:
            self._n_slots = g.n_period + self.before + self.after + 1
        else:
            self._n_slots = g.k_hi - g.k_lo + 1
        self._stores = None
        self._filled = bytearray(self._n_slots)
        self.frozen = False

    def _compute(self, q):
        raise NotImplementedError

    def _slot(self, k):
        g = self.grid
        if g.n_period is not None:
            return k % g.n_period + self.before
        return k - g.k_lo

    def _fill(self, k):
        g = self.grid
        if self.frozen:
            raise OutOfRangeError(
                f"q = {g.node_q(k):.4f} rad is not tabulated in this chart's {self.what}, which is "
                "frozen (nothing is computed while stepping)")
        if g.n_period is None and not g.k_lo <= k <= g.k_hi:
            raise OutOfRangeError(
                f"q = {g.node_q(k):.4f} rad is outside the {self.what} of this chart "
                f"(nodes {g.k_lo}..{g.k_hi}, dq = {g.dq:.5g} rad)")
        if g.n_period is not None:
            k = k % g.n_period                 # the node of the base turn
        self._store(k, self._compute(g.node_q(k)))

    def _store(self, k, values):
        """Put node ``k``'s values (of the base turn of a periodic grid) into its slot(s)."""
        g = self.grid
        if self._stores is None:
            self._stores = [np.empty((self._n_slots,) + v.shape, dtype=v.dtype) for v in values]
        s0 = self._slot(k)
        slots = [(s0, 0)]
        if g.n_period is not None:             # ghosts: the same node one turn later / earlier
            slots += [(s, turns) for s, turns in ((s0 + g.n_period, 1), (s0 - g.n_period, -1))
                      if 0 <= s < self._n_slots]
        for s, turns in slots:
            for store, v in zip(self._stores, self._turned(values, turns)):
                store[s] = v
            self._filled[s] = 1

    def _turned(self, values, turns):
        """Node values as seen ``turns`` periods later (angles that wind grow by 2 pi each)."""
        return values

    def block(self, k, store=None):
        """Views of the nodes ``k - before .. k + after`` (filled as needed): of every store, or of
        store number ``store``."""
        s0 = self._slot(k) - self.before
        n = self.before + self.after + 1
        if s0 < 0 or s0 + n > self._n_slots:
            g = self.grid
            raise OutOfRangeError(
                f"q = {g.node_q(k):.4f} rad is outside the {self.what} of this chart "
                f"(nodes {g.k_lo}..{g.k_hi}, dq = {g.dq:.5g} rad)")
        filled = self._filled
        for j in range(n):
            if not filled[s0 + j]:
                self._fill(k - self.before + j)
        if store is not None:
            return self._stores[store][s0:s0 + n]
        return [st[s0:s0 + n] for st in self._stores]

    def __len__(self):
        return sum(self._filled)

    def nodes(self):
        """Every node of the grid (one period of a periodic grid)."""
        g = self.grid
        return range(g.n_period) if g.n_period is not None else range(g.k_lo, g.k_hi + 1)

    def build(self):
        """Compute every node, then :meth:`freeze`."""
        for k in self.nodes():
            s = self._slot(k)
            if not self._filled[s]:
                self._fill(k)
        self.freeze()

    def freeze(self):
        """From now on a node that is not there is an error, never computed."""
        self.frozen = True

    def arrays(self):
        """The stores and the fill mask, for :mod:`flexmech_ros.core.cache`."""
        out = {f"store{i}": st for i, st in enumerate(self._stores or [])}
        out["filled"] = np.frombuffer(bytes(self._filled), dtype=np.uint8)
        return out

    def restore(self, arrays):
        """Take the stores of :meth:`arrays` (same grid and shapes), then :meth:`freeze`."""
        self._stores = [arrays[f"store{i}"] for i in range(len(arrays) - 1)]
        self._filled = bytearray(arrays["filled"].tobytes())
        self.freeze()

    def filled_arrays(self):
        """The filled slots (``slots``) and their values in each store: :meth:`arrays` of a
        table filled in part, without its empty slots."""
        slots = np.flatnonzero(np.frombuffer(bytes(self._filled), dtype=np.uint8))
        out = {f"store{i}": st[slots] for i, st in enumerate(self._stores or [])}
        out["slots"] = slots
        return out

    def restore_filled(self, arrays):
        """Put the slots of :meth:`filled_arrays` (same grid and shapes) into this table; the
        others are filled as needed."""
        slots, n = arrays["slots"], len(arrays) - 1
        if self._stores is None:
            self._stores = [np.empty((self._n_slots,) + arrays[f"store{i}"].shape[1:],
                                     dtype=arrays[f"store{i}"].dtype) for i in range(n)]
        for i in range(n):
            self._stores[i][slots] = arrays[f"store{i}"]
        for s in slots.tolist():
            self._filled[s] = 1


#: Cubic Hermite basis on [0, 1] for (value a, dq*slope a, value b, dq*slope b), by power of t.
_HERMITE = np.array([[1.0, 0.0, -3.0, 2.0], [0.0, 1.0, -2.0, 1.0],
                     [0.0, 0.0, 3.0, -2.0], [0.0, 0.0, -1.0, 1.0]])


def _hermite_weights(t, derivative=0):
    """Weights of (a, dq a', b, dq b') giving the value (or d^k/dt^k) at ``t``."""
    if derivative == 0:
        powers = np.array([1.0, t, t * t, t * t * t])
    elif derivative == 1:
        powers = np.array([0.0, 1.0, 2 * t, 3 * t * t])
    else:
        powers = np.array([0.0, 0.0, 2.0, 6 * t])
    return _HERMITE @ powers


def _jet_weights(t, dq):
    """Weights of (b - a, dq a', dq b') giving the value at ``t`` minus ``a`` and its first two
    ``q``-derivatives, shape (3, 3). The ``1/dq`` and ``1/dq^2`` of the derivatives multiply the
    difference of the node values, not the values: their rounding stays that of the slopes."""
    t2, t3, dq2 = t * t, t * t * t, dq * dq
    return np.array([[3 * t2 - 2 * t3, t3 - 2 * t2 + t, t3 - t2],
                     [(6 * t - 6 * t2) / dq, (3 * t2 - 4 * t + 1) / dq, (3 * t2 - 2 * t) / dq],
                     [(6 - 12 * t) / dq2, (6 * t - 4) / dq2, (6 * t - 2) / dq2]])


class TermTable(_NodeTable):
    """Cubic-Hermite table of :class:`ConfigTerms` over ``q`` (one free coordinate).

    Parameters
    ----------
    model : FlexibleModel
    grid : Grid or float
        Nodes, or a spacing [rad] for a grid over ``reference_q +- (pi + 0.2)``.
    fd_step : float
        Step of the central differences giving the node derivatives [rad]
        (``r`` uses its exact derivative ``S``).
    """

    what = "term table"

    def __init__(self, model, grid=0.01, fd_step=1e-5):
        if model.n_q != 1:
            raise ConfigurationError("the term table supports mechanisms with one free coordinate")
        if not isinstance(grid, Grid):
            q_ref = float(model.mech.reference_q[0])
            span = int(math.ceil((math.pi + 0.2) / grid))
            base = int(round(q_ref / grid))
            grid = Grid(grid, base - span, base + span)
        super().__init__(grid)
        self.model = model
        self.dq = self.grid.dq
        self.fd_step = float(fd_step)
        probe = model.terms(model.mech.reference_q)
        n = model.n
        # Flat layout: Minv (n, n), the force matrix F = [g | B | c | K | Gy | D] (n, m) row-major,
        # r, Mg; F makes the generalized force one product (see NonlinearSystem.rhs).
        self._columns, col = {}, 0
        for name in FORCE_FIELDS:
            width = getattr(probe, name).reshape(n, -1).shape[1]
            self._columns[name] = slice(col, col + width)
            col += width
        self.force_width = col
        self._slices = {"Minv": (slice(0, n * n), (n, n)),
                        "F": (slice(n * n, n * n + n * col), (n, col))}
        start = n * n + n * col
        for name in ("r", "Mg"):
            size = getattr(probe, name).size
            self._slices[name] = (slice(start, start + size), (size,))
            start += size
        self.size = start
        sl = self._slices["r"][0]
        self._zeroed = np.arange(sl.start, sl.stop)[model.mech.erls_zero_dofs]
        self._s0_sign = np.sign(probe.S[model.mech.erls_zero_dofs, 0])
        #: Flat indices of the link angles of the co-rotation pairs (kept in a small store too).
        self.angle_index = np.arange(sl.start, sl.stop)[frame_pairs(model.mech)[:, 2]]
        self._winding = np.zeros(self.size)
        if self.grid.n_period is not None:    # angles of links that turn with q grow 2 pi a turn
            q0 = self.grid.q0
            r0 = model.kin.solve([q0]).r
            r1 = model.kin.solve([q0 + 2 * math.pi]).r
            model.kin.solve([q0])
            turns = np.zeros_like(r0)
            turns[2::3] = np.round((r1[2::3] - r0[2::3]) / (2 * math.pi))
            self._winding[sl] = 2 * math.pi * turns
        #: The compiled evaluations on this table (:meth:`nodal`).
        self.kernels = kernels.TermKernels(self)

    def _flatten(self, t):
        n = self.model.n
        F = np.hstack([getattr(t, name).reshape(n, -1) for name in FORCE_FIELDS])
        return np.concatenate([t.Minv.ravel(), F.ravel(), t.r, t.Mg])

    def _compute(self, q):
        h = self.fd_step
        t0 = self.model.terms([q])
        plus = self._flatten(self.model.terms([q + h]))
        minus = self._flatten(self.model.terms([q - h]))
        deriv = (plus - minus) / (2.0 * h)
        deriv[self._slices["r"][0]] = t0.S[:, 0]
        self._check_chart(deriv[self._zeroed], q)
        return self._node_values(self._flatten(t0), deriv * self.dq)

    def build(self):
        """Compute every node, then :meth:`freeze`.

        A fresh table takes its node slopes from its neighbours' values (the fourth-order
        central stencil, one-sided at the ends of a bounded grid; the exact ``S`` for ``r``):
        one model evaluation per node instead of the three of a lazily filled node. The
        stencil's error, ``dq^4 f^(5) / 30``, is below the cubic Hermite interpolation's own
        (``dq^4 f^(4) / 384`` times ``dq``) at any smooth term (tested against the lazy fill).
        """
        ks = list(self.nodes())
        if any(self._filled) or len(ks) < 5:
            return super().build()
        g, dq = self.grid, self.dq
        values, exact = [], []
        for k in ks:
            t = self.model.terms([g.node_q(k)])
            values.append(self._flatten(t))
            exact.append(t.S[:, 0])
        f = np.array(values)
        m = len(ks)
        if g.n_period is not None:             # neighbours across the seam, one turn apart
            ext = np.concatenate([f[-2:] - self._winding, f, f[:2] + self._winding])
            d = (ext[:-4] - 8.0 * ext[1:-3] + 8.0 * ext[3:-1] - ext[4:]) / 12.0
        else:
            d = np.empty_like(f)
            d[2:m - 2] = (f[:m - 4] - 8.0 * f[1:m - 3] + 8.0 * f[3:m - 1] - f[4:]) / 12.0
            ends = np.array([[-25.0, 48.0, -36.0, 16.0, -3.0], [-3.0, -10.0, 18.0, -6.0, 1.0]]) / 12.0
            d[0], d[1] = ends[0] @ f[:5], ends[1] @ f[:5]
            d[m - 1], d[m - 2] = -(ends[0] @ f[::-1][:5]), -(ends[1] @ f[::-1][:5])
        d[:, self._slices["r"][0]] = np.array(exact) * dq     # dq * slope, as stored
        for j, k in enumerate(ks):
            self._check_chart(exact[j][self.model.mech.erls_zero_dofs], g.node_q(k))
            self._store(k, self._node_values(f[j], d[j]))
        self.freeze()

    def _check_chart(self, s0, q):
        if np.any(np.sign(s0) != self._s0_sign):
            raise SingularERLSError(
                f"the ERLS chart is singular between its reference q = "
                f"{float(self.model.mech.reference_q[0]):.4f} rad and q = {q:.4f} rad: S0 changes sign "
                f"({self._s0_sign.tolist()} -> {np.sign(s0).tolist()})")

    def _node_values(self, value, slope):
        # dq * slope in float32: its rounding (6e-8 of a term that is O(dq) of the value) is
        # below the interpolation error, and the tables are a quarter smaller
        angles = np.stack([value[self.angle_index], slope[self.angle_index]])
        return value, slope.astype(np.float32), angles

    def _turned(self, values, turns):
        if not turns:
            return values
        value, slope, angles = values[0].copy(), values[1], values[2].copy()
        value += turns * self._winding
        angles[0] += turns * self._winding[self.angle_index]
        return value, slope, angles

    def _locate(self, q):
        """The cell of ``q``; ``q`` on the last node of a bounded grid is the end of the cell before."""
        k, t = self.grid.locate(q)
        if self.grid.n_period is None and k == self.grid.k_hi and t < 1e-9:
            return k - 1, 1.0
        return k, t

    def _weights(self, q, derivative=0):
        k, t = self._locate(q)
        return k, _hermite_weights(t, derivative)

    def _combine(self, k, w, sl):
        values, slopes, _ = self.block(k)                     # (2, size) each: nodes k, k + 1
        return w[0::2] @ values[:, sl] + w[1::2] @ slopes[:, sl]

    def flat(self, q, sl=slice(None)):
        """Interpolated flat term vector (or its slice ``sl``) at scalar ``q`` [rad]."""
        k, w = self._weights(q)
        return self._combine(k, w, sl)

    def slope(self, q, name):
        """``d/dq`` of the interpolated term ``name`` at scalar ``q`` (for ``r``: ``S``)."""
        sl, shape = self._slices[name]
        k, w = self._weights(q, 1)
        return (self._combine(k, w, sl) / self.dq).reshape(shape)

    def angle_jet(self, q):
        """Link angles of the co-rotation pairs [rad] and their first two ``q``-derivatives."""
        k, t = self._locate(q)
        cell = self.block(k, store=2).reshape(4, -1)
        t2, t3 = t * t, t * t * t
        dq, dq2 = self.dq, self.dq * self.dq
        W = np.array([[2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, 3 * t2 - 2 * t3, t3 - t2],
                      [(6 * t2 - 6 * t) / dq, (3 * t2 - 4 * t + 1) / dq, (6 * t - 6 * t2) / dq,
                       (3 * t2 - 2 * t) / dq],
                      [(12 * t - 6) / dq2, (6 * t - 4) / dq2, (6 - 12 * t) / dq2, (6 * t - 2) / dq2]])
        return W @ cell

    def jet(self, q, name):
        """The interpolated flat term ``name`` at scalar ``q`` [rad] and its first two
        ``q``-derivatives (those of the cubic Hermite interpolant), shape (3, size): one cell."""
        sl = self._slices[name][0]
        k, t = self._locate(q)
        values, slopes, _ = self.block(k)
        a = values[0, sl]
        out = _jet_weights(t, self.dq) @ np.stack([values[1, sl] - a, slopes[0, sl],
                                                   slopes[1, sl]])
        out[0] += a
        return out

    def nodal(self, x, x_dot=None):
        r"""Nodal kinematics of the state ``x = [u_dot, q_dot, u, q]`` from one cell of the table.

        .. math::
            \mathbf b = \mathbf r + \mathbf P\mathbf u,\qquad
            \dot{\mathbf b} = \mathbf S\dot q + \mathbf P\dot{\mathbf u},\qquad
            \ddot{\mathbf b} = \mathbf S\ddot q + \frac{d\mathbf S}{dq}\dot q^2
            + \mathbf P\ddot{\mathbf u}

        (eqs. (1), (10)-(13)), with ``S = dr/dq`` and ``dS/dq`` the derivatives of the
        interpolated ``r``. Compiled (:class:`~flexmech_ros.core.kernels.TermKernels`) when the
        kernels are and the cell is filled; numpy otherwise (the two agree to rounding).

        Parameters
        ----------
        x : ndarray, shape (2 n,)
            The state (entries beyond it, a controller's, are ignored).
        x_dot : ndarray, shape (2 n,), optional
            Its derivative, for ``b_ddot``.

        Returns
        -------
        ndarray, shape (5, n_full) or, with ``x_dot``, (6, n_full)
            Rows ``r``, ``S``, ``dS/dq``, ``b``, ``b_dot`` (and ``b_ddot``), node by node
            ``[s_x, s_y, theta]``: [m, rad], per rad (and rad^2) of ``q``, per s (and s^2).
        """
        out = self.kernels.nodal(x, x_dot)
        if out is not None:
            return out
        n, nu, P = self.model.n, self.model.n_u, self.model.P
        r, S, dS = self.jet(x[n + nu], "r")
        rows = [r, S, dS, r + P @ x[n:n + nu], S * x[nu] + P @ x[:nu]]
        if x_dot is not None:
            rows.append(S * x_dot[nu] + dS * x[nu] * x[nu] + P @ x_dot[:nu])
        return np.array(rows)

    def rest_jacobian(self, q):
        """The model's Jacobian at a rest state (:meth:`FlexibleModel.jacobian_at_rest` with
        ``u = 0``, ``v = 0``) from the table: there the ``q``-column is ``d(M_r^-1 g)/dq``.

        At a node this costs no evaluation of the model beyond the node's own (the slopes are
        the node's central differences): the propagator table reuses the term table's nodes.
        """
        t = self.at(q)
        n, nu = self.model.n, self.model.n_u
        dMinv = self.slope(q, "Minv")
        dg = self.slope(q, "F")[:, self._columns["g"]][:, 0]
        Fx = np.zeros((2 * n, 2 * n))
        Fx[:n, :nu] = -t.Minv @ t.D
        Fx[:n, n:n + nu] = -t.Minv @ t.K
        Fx[:n, n + nu] = dMinv @ t.g + t.Minv @ dg
        Fx[n:, :n] = np.eye(n)
        Fv = np.zeros((2 * n, t.B.shape[1]))
        Fv[:n] = t.Minv @ t.B
        return Fx, Fv

    def field(self, q, name):
        """One interpolated term ``name`` at ``q``."""
        sl, shape = self._slices[name]
        return self.flat(q, sl).reshape(shape)

    def split(self, flat):
        """``(Minv, F)`` views of a flat term vector."""
        (a, sa), (b, sb) = self._slices["Minv"], self._slices["F"]
        return flat[a].reshape(sa), flat[b].reshape(sb)

    def at(self, q):
        """Interpolated :class:`ConfigTerms` at scalar ``q`` [rad] (views into one array)."""
        flat = self.flat(q)
        t = ConfigTerms()
        t.Minv, F = self.split(flat)
        for name, cols in self._columns.items():
            setattr(t, name, F[:, cols])
        t.g = t.g[:, 0]
        for name in ("r", "Mg"):
            setattr(t, name, flat[self._slices[name][0]])
        if self.model.geometric:                   # the geometric force projects with S too
            t.S = self.slope(q, "r")[:, None]
        return t

    def prefill(self, q_min, q_max):
        """Compute every node covering ``[q_min, q_max]`` ahead of a run."""
        k0, _ = self.grid.locate(q_min)
        k1, _ = self.grid.locate(q_max)
        for k in range(k0, k1 + 1):
            self.block(k)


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
    r"""The co-rotated elastic coordinates of the integrator: node translations along their links.

    For each rotation pair (a node's ``s_x, s_y`` as the complex number
    :math:`u = s_x + i s_y`) with link angle :math:`\varphi(q)`,
    :math:`\tilde u = e^{-i\varphi} u` and

    .. math::
        \dot{\tilde u} = e^{-i\varphi}\dot u - i\,\omega\,\tilde u,\qquad
        \ddot{\tilde u} = e^{-i\varphi}\ddot u - i(2\omega e^{-i\varphi}\dot u + \kappa\tilde u)
        - \omega^2\tilde u

    with :math:`\omega = \varphi'\dot q` and :math:`\kappa = \varphi'\ddot q + \varphi''\dot q^2`.
    Rotations, free coordinates and unpaired translations are unchanged.

    Parameters
    ----------
    pairs : ndarray of int, shape (m, 3)
        From :func:`frame_pairs`.
    n : int
        Generalized coordinates; velocities at ``[0, n)``, positions at ``[n, 2n)``.
    n_u : int
        Elastic coordinates: ``q_dot`` is at ``n_u``.
    """

    def __init__(self, pairs, n, n_u):
        self.qd_index = int(n_u)
        self.vel = np.ascontiguousarray(pairs[:, :2])
        self.pos = self.vel + n
        self.angle_dofs = pairs[:, 2]
        self.m = len(pairs)

    @staticmethod
    def _get(x, idx):
        return x[idx].view(np.complex128)[:, 0]

    def _put(self, x, idx, z):
        x[idx] = z.view(np.float64).reshape(self.m, 2)

    def conjugate(self, P, angles):
        """``R P R^T`` of a square matrix (``R``: the rotation of every pair)."""
        R = np.eye(P.shape[0])
        c, s = np.cos(angles), np.sin(angles)
        for idx in (self.vel, self.pos):
            ix, iy = idx[:, 0], idx[:, 1]
            R[ix, ix], R[ix, iy], R[iy, ix], R[iy, iy] = c, s, -s, c
        return R @ P @ R.T

    def to_frame(self, x, f, angles, d1, d2):
        """Co-rotated state and its rate: ``(x_tilde, f_tilde)`` from the world-frame ``x``, ``f``.

        ``angles, d1, d2`` are the pair angles and their first two ``q``-derivatives.
        """
        e = np.exp(-1j * angles)
        qd, qdd = x[self.qd_index], f[self.qd_index]
        ut = e * self._get(x, self.pos)
        wt = e * self._get(x, self.vel)
        w = qd * d1
        vt = wt - 1j * w * ut
        at = e * self._get(f, self.vel) - 1j * (2 * w * wt + (qdd * d1 + qd * qd * d2) * ut) - w * w * ut
        xt, ft = x.copy(), f.copy()
        self._put(xt, self.pos, ut)
        self._put(xt, self.vel, vt)
        self._put(ft, self.pos, vt)
        self._put(ft, self.vel, at)
        return xt, ft

    def from_frame(self, xt, angles, d1):
        """World-frame state from the co-rotated one (angles and ``d1`` at its own ``q``)."""
        e = np.exp(1j * angles)
        w = xt[self.qd_index] * d1
        ut = self._get(xt, self.pos)
        x = xt.copy()
        self._put(x, self.pos, e * ut)
        self._put(x, self.vel, e * (self._get(xt, self.vel) + 1j * w * ut))
        return x


class PropagatorTable(_NodeTable):
    """Co-rotated ``h phi_1(hJ)``, ``e^{hJ}``, ``h phi_2(hJ)`` per node, Catmull-Rom in between.

    The integrator's two stages need ``P f`` and ``E f``, then ``Q d`` for a small
    difference ``d``. ``E`` and ``Q`` enter only the second stage's correction
    ``Q (f(a) - E f)``, which is small, and are stored in float32 (the products are summed in
    float64); ``P`` is float64.

    Parameters
    ----------
    jacobian : callable
        ``q -> (Fx, Fv)`` of the system whose step this is.
    terms : TermTable
        Gives the grid and the link angles at ``q``.
    rotation : CoRotation
    dt : float
        Step [s].
    """

    what = "propagator table"
    before, after = 1, 2

    def __init__(self, jacobian, terms, rotation, dt):
        super().__init__(terms.grid)
        self.jacobian = jacobian
        self.terms = terms
        self.rotation = rotation
        self.dt = float(dt)

    def matrices(self, q, h):
        """Co-rotated ``(P, E, Q)`` at ``q`` for a step ``h``, computed exactly."""
        angles = self.terms.angle_jet(q)[0]
        E, P, Q = exponential_phis(self.jacobian(q)[0], h)
        return tuple(self.rotation.conjugate(M, angles) for M in (P, E, Q))

    def _compute(self, q):
        P, E, Q = self.matrices(q, self.dt)
        return P, E.astype(np.float32), Q.astype(np.float32)

    def _weights(self, q):
        k, t = self.grid.locate(q)
        t2, t3 = t * t, t * t * t
        return k, np.array([0.5 * (-t + 2 * t2 - t3), 0.5 * (2 - 5 * t2 + 3 * t3),
                            0.5 * (t + 4 * t2 - 3 * t3), 0.5 * (t3 - t2)])

    def _apply(self, k, w, store, g):
        M = self.block(k, store=store)                          # (4, n, n); Q in float32
        return w @ (M.reshape(-1, M.shape[2]) @ g).reshape(4, -1)      # summed in float64

    def predict(self, q, g):
        """``(P g, E g)`` at ``q`` for ``g`` in the co-rotated frame."""
        k, w = self._weights(q)
        return self._apply(k, w, 0, g), self._apply(k, w, 1, g)

    def correct(self, q, d):
        """``Q d`` at ``q``."""
        k, w = self._weights(q)
        return self._apply(k, w, 2, d)

    def prefill(self, q_min, q_max):
        k0, _ = self.grid.locate(q_min)
        k1, _ = self.grid.locate(q_max)
        for k in range(k0, k1 + 1):
            self.block(k)
