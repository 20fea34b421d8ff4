r"""Two free coordinates in the fast path: a serial chain on one ground pin (a two-link arm).

A table over two free coordinates at the 0.01 rad of the one-coordinate path would not fit
(15 800 nodes a turn squared), and a coarser one does not keep the undamped step stable (the
co-rotated propagators of stiff axial modes change on a scale of hundredths of a radian). A
serial chain turning in a horizontal plane about its one ground pin has a symmetry that
removes one coordinate: turning the whole chain by ``alpha`` about the pin maps solutions to
solutions. With ``g_alpha`` the map (the world-frame translations of ``u``, ``u_dot``
turned by ``alpha``, every absolute link angle ``q_k`` plus ``alpha``, rates and rotations
unchanged),

.. math::
    \mathbf f(g_\alpha \mathbf x, \mathbf v) = g_\alpha \mathbf f(\mathbf x, \mathbf v),

so the right-hand side at any state is the turned right-hand side at the state turned back
to ``q_1 = 0``: it needs the configuration terms only along the line ``q = (0, s)``,
``s = q_2 - q_1`` (the elbow's relative angle), one periodic table of the
one-coordinate path (:class:`~flexmech_ros.core.tables.TermTable`). The co-rotated frame of
the integrator (node translations along their link) is invariant under ``g_alpha``, so the
propagators depend on ``s`` only too (:class:`~flexmech_ros.core.tables.PropagatorTable`,
from the exact rest Jacobian at ``(0, s)``).

The step is ETD2RK (:class:`~flexmech_ros.core.integration.ExponentialIntegrator`) with the
pairs turned by their links' angles at the start of the step, held over it: in that fixed
frame ``e^{hJ}``, ``h phi_1``, ``h phi_2`` at ``(0, s)`` are those of the exact rest Jacobian
at the arm's own configuration, so the step is the table-free exact step of the five-bar and
of :func:`~flexmech_ros.core.driven.simulate_inputs` with interpolated propagators (angles to
1.7e-7 rad, elastic states to 7e-5 of their peak over 0.5 s of swings through 0.45 rad:
tested), at a ninth of its cost. Measured and dropped:

- frames that turn with the links *during* the step (as the one-coordinate step's do): under
  torque pulses through 0.45 rad their angles were 6e-2 rad off the 0.25 ms solution against
  2.4e-3 for the held frame, and a free swing's energy drifted 4.3 % in 4.7 s against 2.0 %.
  They are steadier in fast free spin (at 15 rad/s undamped the held frame diverges after
  0.6 s, where the plant's energy check takes the step again without the elastic state; the
  turning frames' energy wanders within 7 %), and on the crank-rocker at 12 rad/s held frames
  made the energy grow 6-fold in 4 s: the one-coordinate step keeps its turning frames;
- the frame held at each link's mid-step angle: 2.5 times closer to the 0.25 ms solution in
  open loop (9.7e-4 rad), but under a PD with a 3 ms delay (2 ms sampling) it blew up to
  112 rad/s within 12 s where the exact step and this one settle (peak 9.3 rad/s).

What has the symmetry: two links, both angles free coordinates, exactly one ground pin,
gravity off, the ERLS fixed by rotations only (a zeroed translation component is not turned
with the chain). Anything else takes the table-free exact step (:func:`two_coordinate_stepper`):
the five-bar (a closed chain with two ground pins) has no such symmetry.
"""

import cmath
import math
import time

import numpy as np

from .errors import ConfigurationError, IntegrationError
from .linearization import exponential_phis
from .tables import CoRotation, Grid, PropagatorTable, TermTable, frame_pairs


def chain_reason(mech):
    """Why ``mech`` is not a rotation-invariant two-link chain (None when it is one)."""
    grounds = [j for j, spec in mech.joints.items() if "ground" in spec]
    if mech.n_q != 2 or len(mech.links) != 2:
        return f"it has {len(mech.links)} links and {mech.n_q} free coordinates (the fast path takes 2 and 2)"
    if len(grounds) != 1:
        return f"it has {len(grounds)} ground pins (a serial chain has one)"
    if mech.gravity_on:
        return "gravity is on (it breaks the symmetry under turning the chain about its ground pin)"
    if any(d % 3 != 2 for d in mech.erls_zero_dofs):
        return "its ERLS zeroes a translation (only rotations turn with the chain)"
    if mech.geometric_stiffening:
        return "geometric stiffening is on (not in the two-coordinate step yet)"
    ground_links = {mech.node_link[n] for n in mech.joint_nodes[grounds[0]]}
    if len(ground_links) != 1:
        return "more than one link meets at the ground pin"
    return None


def two_coordinate_stepper(model, dt, prebuild=True, progress=None):
    """``(system, integrator, build)`` that step a mechanism of several free coordinates: a
    :func:`chain_reason`-free chain on :class:`ChainSystem` and :class:`ChainIntegrator` (its
    tables built, or read from the disk cache, with ``prebuild``; else filled about the
    reference), anything else on the table-free exact step of
    :class:`~flexmech_ros.core.integration.ExponentialIntegrator`. ``build`` is the build's
    figures (:meth:`ChainIntegrator.build`), or None."""
    from .integration import ExponentialIntegrator
    from .systems import NonlinearSystem

    if chain_reason(model.mech) is not None:
        system = NonlinearSystem(model)
        return system, ExponentialIntegrator(system, dt), None
    system = ChainSystem(model)
    integrator = ChainIntegrator(system, dt)
    if prebuild:
        return system, integrator, integrator.build(progress)
    s0 = float(system.line.mech.reference_q[0])
    integrator.prefill(s0 - 0.05, s0 + 0.05)
    return system, integrator, None


class _LineMechanism:
    """The mechanism seen by a one-coordinate table along the line ``q = (0, s)``."""

    def __init__(self, mech, s_ref):
        self._mech = mech
        self.reference_q = np.array([s_ref])

    def __getattr__(self, name):
        return getattr(self._mech, name)


class _LineKinematics:
    def __init__(self, model, point):
        self._model, self._point = model, point

    def solve(self, s):
        return self._model.kin.solve(self._point(float(np.ravel(s)[0])))


class LineModel:
    """A two-coordinate :class:`FlexibleModel` restricted to ``q = (0, s)``, for :class:`TermTable`:
    the terms there, with ``S`` the derivative along ``s`` (the elbow's column)."""

    n_q = 1
    geometric = False

    def __init__(self, model, k_ground, k_other):
        self.model = model
        self.n, self.n_u, self.n_in = model.n, model.n_u, model.n_in
        self._k0, self._k1 = k_ground, k_other
        ref = model.mech.reference_q
        self.mech = _LineMechanism(model.mech, float(ref[k_other] - ref[k_ground]))
        self.kin = _LineKinematics(model, self.point)

    def point(self, s):
        q = np.zeros(2)
        q[self._k1] = s
        return q

    def terms(self, s):
        t = self.model.terms(self.point(float(np.ravel(s)[0])))
        t.S = t.S[:, [self._k1]]
        return t


class _AngleView:
    """What :class:`PropagatorTable` asks of a term table: its grid and the pair angles at ``s``."""

    def __init__(self, grid, angles):
        self.grid, self._angles = grid, angles

    def angle_jet(self, s):
        return (self._angles(s),)


class ChainSystem:
    """A rotation-invariant two-link chain: the right-hand side from one table over ``s``.

    Parameters
    ----------
    model : FlexibleModel
        Of a mechanism for which :func:`chain_reason` is None.
    dq : float
        Table spacing [rad].
    """

    def __init__(self, model, dq=0.01):
        reason = chain_reason(model.mech)
        if reason:
            raise ConfigurationError(f"{model.mech.name} is not a two-link chain for the fast path: {reason}")
        mech = model.mech
        ground = next(j for j, spec in mech.joints.items() if "ground" in spec)
        self._pivot = complex(*mech.joints[ground]["ground"])
        k0 = mech.q_links.index(mech.node_link[mech.joint_nodes[ground][0]])
        self.k0, self.k1 = k0, 1 - k0
        self.line = LineModel(model, self.k0, self.k1)
        s_ref = float(self.line.mech.reference_q[0])
        self.table = TermTable(self.line, Grid.periodic(dq, q0=s_ref))
        self.table.kernels = None      # they read one coordinate's force columns, not these
        self.grid_step = self.table.dq
        self.model = model
        self.n_state, self.n_in = model.n_state, model.n_in
        self.q_index = model.n + model.n_u + self.k0
        pairs = frame_pairs(mech)
        self.rotation = CoRotation(pairs, model.n, model.n_u)
        self._pairs = np.ascontiguousarray(pairs[:, :2])
        #: The free coordinate whose link carries each co-rotation pair.
        self.pair_q = np.array([mech.q_links.index(mech.node_link[d // 3]) for d in pairs[:, 2]])
        nu = model.n_u
        self._z = np.zeros(self.table.force_width)
        self._z[0] = 1.0
        cols = self.table._columns
        self._cols = (cols["B"], cols["c"], cols["K"], cols["Gy"], cols["D"])
        self._nu = nu

    # -- the symmetry ------------------------------------------------------------------------
    def _turn(self, v, angle):
        """Turn the pairs of an elastic vector (length n_u) by ``angle`` [rad], in place."""
        v[self._pairs] = (v[self._pairs].view(np.complex128)[:, 0] * cmath.exp(1j * angle)).view(
            np.float64).reshape(-1, 2)

    def coordinate(self, x):
        """``s``: the relative angle ``q_other - q_ground`` of the state."""
        q = x[self.model.n + self.model.n_u:]
        return float(q[self.k1] - q[self.k0])

    def rhs(self, x, v):
        n, nu = self.model.n, self._nu
        alpha = x[self.q_index]
        back = self.rotation.turned(x, cmath.exp(-1j * alpha))    # turned back to q_1 = 0
        ud, u = back[:nu], back[n:n + nu]
        qd = x[nu:n]
        Minv, F = self.table.split(self.table.flat(self.coordinate(x)))
        z = self._z
        cB, cc, cK, cG, cD = self._cols
        z[cB] = v
        z[cc] = -(qd[:, None] * qd).ravel()
        z[cK] = -u
        z[cG] = (-2.0 * qd[:, None] * ud).ravel()
        z[cD] = -ud
        out = np.empty(2 * n)
        out[:n] = Minv @ (F @ z)
        self._turn(out[:nu], alpha)
        out[n:] = x[:n]
        return out

    def jacobian(self, q):
        return self.model.jacobian_at_rest(np.atleast_1d(q))

    def pair_angles(self, s):
        """Co-rotation angles at ``q = (0, s)``."""
        return self.line.point(s)[self.pair_q]

    def energy(self, x):
        """``(T, U_e, U_g)`` [J] of ``x``: the model's energy at the state turned back to
        ``q_1 = 0`` (invariant under the turn), with the tabulated terms at its ``s``."""
        back = self.rotation.turned(x, cmath.exp(-1j * x[self.q_index]))
        return self.model.energy(self.table.at(self.coordinate(x)), back)

    # -- nodal state -------------------------------------------------------------------------
    def nodal_state(self, x):
        """``(b, b_dot, r)``: deformed nodal positions and velocities, ERLS positions."""
        model = self.model
        n, nu = model.n, model.n_u
        alpha, s = x[self.q_index], self.coordinate(x)
        qd = x[nu:n]
        r_line, dr_line = self.table.jet(s, "r")[:2]
        turn = complex(math.cos(alpha), math.sin(alpha))
        pivot = self._pivot
        r = r_line.copy()
        p = (r_line[0::3] + 1j * r_line[1::3] - pivot) * turn        # from the pivot, turned
        r[0::3], r[1::3] = p.real + pivot.real, p.imag + pivot.imag
        r[2::3] += alpha
        d = (dr_line[0::3] + 1j * dr_line[1::3]) * turn               # d r / d q_other, turned
        rate = np.empty_like(r)                    # turning the whole chain, and the elbow
        v = 1j * p * qd[self.k0] + d * (qd[self.k1] - qd[self.k0])
        rate[0::3], rate[1::3] = v.real, v.imag
        rate[2::3] = qd[self.k0] + dr_line[2::3] * (qd[self.k1] - qd[self.k0])
        return r + model.P @ x[n:n + nu], rate + model.P @ x[:nu], r


class ChainIntegrator:
    """The ETD2RK step of :class:`ExponentialIntegrator` for a :class:`ChainSystem`: each pair
    turned by its link's angle at the start of the step, held over it (module notes); the
    propagators read at the step's ``s``.
    """

    def __init__(self, system, dt, max_state=1e3):
        if not (dt > 0 and np.isfinite(dt)):
            raise ValueError(f"dt must be a finite positive step [s], got {dt}")
        self.system, self.dt = system, float(dt)
        self._max2 = max_state * max_state
        self.max_state = max_state
        view = _AngleView(system.table.grid, system.pair_angles)
        self.propagators = PropagatorTable(lambda s: system.jacobian(system.line.point(s)), view,
                                           system.rotation, self.dt)

    def prefill(self, q_min, q_max):
        """Tabulate the nodes covering ``s`` in ``[q_min, q_max]`` ahead of a run."""
        self.system.table.prefill(q_min, q_max)
        self.propagators.prefill(q_min, q_max)

    def build(self, progress=None, cache=True):
        """Tabulate the whole turn of ``s`` (the term and propagator tables), read from or
        written to :mod:`~flexmech_ros.core.cache` with ``cache``; ``progress(1, 1)`` when done.

        Returns
        -------
        dict
            As :meth:`~flexmech_ros.core.atlas.Atlas.build`'s.
        """
        from . import cache as disk

        t0 = time.perf_counter()
        key = disk.cache_key("chain", self.system.model.mech.description, self.dt,
                             self.system.table.grid.key()) if cache else None
        cached = disk.build_tables(key, (self.system.table, self.propagators))
        if progress is not None:
            progress(1, 1)
        return {"seconds": time.perf_counter() - t0, "charts": 1, "nodes": len(self.system.table),
                "cached": int(cached), "workers": 0}

    def step(self, x, v, h=None):
        system, rot, props = self.system, self.system.rotation, self.propagators
        s = system.coordinate(x)
        # the frame of the step: each pair turned by its link's angle at the start, held over
        # the step (module notes)
        back = np.exp(-1j * x[system.model.n + system.model.n_u:][system.pair_q])
        ahead = back.conj()
        f = system.rhs(x, v)
        xt, ft = rot.turned(x, back), rot.turned(f, back)
        if h is None or h == self.dt:
            pf, ef = props.predict(s, ft)
            correct = lambda d: props.correct(s, d)       # noqa: E731
        else:                                             # a split step (input breakpoint): exact
            E, P, Q = exponential_phis(system.jacobian(system.line.point(s))[0], h)
            P, E, Q = (rot.conjugate(M, system.pair_angles(s)) for M in (P, E, Q))
            pf, ef = P @ ft, E @ ft
            correct = Q.__matmul__
        at = self._checked(xt + pf, x)
        fta = rot.turned(system.rhs(rot.turned(at, ahead), v), back)
        xt_new = self._checked(at + correct(fta - ef), x)
        return self._checked(rot.turned(xt_new, ahead), x)

    def _checked(self, x_new, x):
        if not x_new @ x_new <= self._max2:
            raise IntegrationError(
                f"integration diverged: the state left the finite range |x| <= {self.max_state:g} "
                f"(q = {np.round(x[self.system.model.n + self.system.model.n_u:], 6).tolist()} rad "
                "before the step)")
        return x_new
