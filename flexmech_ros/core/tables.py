"""Tabulated configuration-dependent terms for the real-time step.

The exact :meth:`FlexibleModel.terms` costs a few hundred microseconds (ERLS
Newton solve, element rotations, assembly, inversion). The terms are smooth
in ``q`` away from ERLS singularities, so the fixed-step integrator reads them
from a table over a uniform grid in ``q``, filled lazily as ``q`` visits new
cells, with cubic Hermite interpolation (values and ``q``-derivatives at the
grid nodes). The interpolation error is ``O(dq^4)``: with the default
``dq = 0.01 rad`` the relative error of every term is below 1e-8 (checked in
``tests/test_tables.py``).
"""

import numpy as np

from .dynamics import TERM_FIELDS, ConfigTerms
from .errors import ConfigurationError, SingularERLSError


class TermTable:
    """Lazily filled cubic-Hermite table of :class:`ConfigTerms` over ``q``.

    Parameters
    ----------
    model : FlexibleModel
    dq : float
        Grid spacing [rad].
    fd_step : float
        Step of the central differences giving the node derivatives [rad]
        (``r`` uses its exact derivative ``S``).
    """

    def __init__(self, model, dq=0.01, fd_step=1e-5):
        if model.n_q != 1:
            raise ConfigurationError("the term table supports mechanisms with one free coordinate")
        if not 1e-4 <= dq <= 0.1:
            raise ConfigurationError(f"table spacing dq must be in [1e-4, 0.1] rad, got {dq}")
        self.model = model
        self.dq = float(dq)
        self.fd_step = float(fd_step)
        probe = model.terms(model.mech.reference_q)
        self._slices, start = {}, 0
        for name in TERM_FIELDS:
            arr = getattr(probe, name)
            self._slices[name] = (slice(start, start + arr.size), arr.shape)
            start += arr.size
        self.size = start
        self._nodes = {}
        self._cells = {}
        self._zeroed = np.array(model.mech.erls_zero_dofs)

    def _flatten(self, t):
        return np.concatenate([getattr(t, name).ravel() for name in TERM_FIELDS])

    def node(self, i):
        """``(values, derivatives)`` at grid node ``i`` (``q = i dq``), computed once."""
        hit = self._nodes.get(i)
        if hit is not None:
            return hit
        q, h = i * self.dq, self.fd_step
        t0 = self.model.terms([q])
        plus = self._flatten(self.model.terms([q + h]))
        minus = self._flatten(self.model.terms([q - h]))
        deriv = (plus - minus) / (2.0 * h)
        deriv[self._slices["r"][0]] = t0.S[:, 0]
        hit = (self._flatten(t0), deriv)
        self._nodes[i] = hit
        return hit

    def cell(self, i):
        """Power-basis coefficients ``C`` (shape (4, size)) of the Hermite cubic on cell ``i``."""
        C = self._cells.get(i)
        if C is None:
            v0, d0 = self.node(i)
            v1, d1 = self.node(i + 1)
            sl = self._slices["r"][0]
            s0, s1 = d0[sl][self._zeroed], d1[sl][self._zeroed]
            if np.any(s0 * s1 <= 0):
                raise SingularERLSError(
                    f"the ERLS is singular between q = {i * self.dq:.4f} and {(i + 1) * self.dq:.4f} rad: "
                    f"S0 changes sign ({s0.tolist()} -> {s1.tolist()})")
            d0, d1 = d0 * self.dq, d1 * self.dq
            C = np.array([v0, d0, 3.0 * (v1 - v0) - 2.0 * d0 - d1, 2.0 * (v0 - v1) + d0 + d1])
            self._cells[i] = C
        return C

    def flat(self, q):
        """Interpolated flat term vector at scalar ``q`` [rad]."""
        s = q / self.dq
        i = int(s // 1.0)
        t = s - i
        return np.array([1.0, t, t * t, t * t * t]) @ self.cell(i)

    def slope(self, q, name):
        """``d/dq`` of the interpolated term ``name`` at scalar ``q`` (for ``r``: ``S``)."""
        s = q / self.dq
        i = int(s // 1.0)
        t = s - i
        sl, shape = self._slices[name]
        C = self.cell(i)[:, sl]
        return ((C[1] + 2.0 * t * C[2] + 3.0 * t * t * C[3]) / self.dq).reshape(shape)

    def at(self, q):
        """Interpolated :class:`ConfigTerms` at scalar ``q`` [rad] (views into one array)."""
        flat = self.flat(q)
        t = ConfigTerms()
        for name, (sl, shape) in self._slices.items():
            setattr(t, name, flat[sl].reshape(shape))
        return t

    def prefill(self, q_min, q_max):
        """Compute every node covering ``[q_min, q_max]`` ahead of a real-time run."""
        for i in range(int(np.floor(q_min / self.dq)), int(np.floor(q_max / self.dq)) + 2):
            self.node(i)
