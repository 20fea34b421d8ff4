r"""Time integration: a fixed-step exponential integrator and an accurate reference.

Why an exponential integrator
-----------------------------
The elastic modes of the four-bar lie between ~35 Hz and several kHz (axial
modes), so explicit Runge-Kutta needs steps far below 0.1 ms and second-order
implicit schemes (Newmark, HHT) need ~0.05 ms to keep the phase of the
100-300 Hz modes within 1 % over half a second. An exponential step

.. math::
    \mathbf a = \mathbf x_k + h\,\varphi_1(h\mathbf J)\,\mathbf f(\mathbf x_k, \mathbf v_k),
    \qquad \varphi_1(z) = (e^z - 1)/z

is exact for a linear system with a zero-order-hold input, so it integrates
every elastic mode without phase error whatever its frequency. ``J`` is the
rest-state Jacobian at ``q`` (:meth:`FlexibleModel.jacobian_at_rest`); what it
misses (velocity-quadratic and Coriolis terms, the drift of the
configuration-dependent matrices over the step) is the remainder
``N = f - J x``. A second stage (ETD2RK, Cox and Matthews) corrects for its change:

.. math::
    \mathbf x_{k+1} = \mathbf a + h\varphi_2(h\mathbf J)\,
    \big(\mathbf f(\mathbf a) - e^{h\mathbf J}\mathbf f(\mathbf x_k)\big),\qquad
    \varphi_2(z) = (e^z - 1 - z)/z^2

(``f(a) - e^{hJ} f(x)`` is ``N(a) - N(x)`` because ``a - x = h phi_1 f(x)``), which makes
the rigid motion second order: a crank turning at 5 rad/s keeps its kinetic energy to 4e-5
of the Radau solution's over 0.3 s, against 1.4e-3 for the one-stage step. ``phi_2`` matters
on the stiff modes: the Heun weight ``phi_1 / 2`` in its place over-corrects them by
``omega h / 2`` and diverged at 10 rad/s.

Both stages run in the co-rotated elastic coordinates of
:class:`~flexmech_ros.core.tables.CoRotation`, where the stiff axial directions do
not turn with the mechanism; ``e^{hJ}`` and ``h phi_1(hJ)`` are tabulated per grid
node in that frame and interpolated (:class:`~flexmech_ros.core.tables.PropagatorTable`),
which keeps the undamped step stable at any mesh. Inputs are held over a step; the
runner splits steps at input breakpoints (with the exact matrices at ``q`` for the
short step) so that a switching torque switches at its exact time.

Several free coordinates: the exact step
----------------------------------------
A mechanism of several free coordinates has no table: each step takes ``e^{hJ}``,
``h phi_1``, ``h phi_2`` of the rest Jacobian at its own configuration, through the modes
(:class:`Modes`), with the terms from compiled kernels, in world coordinates. There the stiff
axial directions turn with the links during the step, and the change of their stiffness goes
to the explicit second stage: undamped, the two-link arm spinning freely diverged beyond
15-20 rad/s at 1 ms (a turn of 0.015-0.02 rad per step) and beyond 80-100 rad/s at 0.5 ms;
with 4 elements per link beyond 20-30 rad/s and 30-45 rad/s. So a step is split into parts in
which no link turns by more than :data:`EXACT_TURN` (0.01 rad): 45 rad/s then holds its energy
to 1e-3 over 1 s (tested). Frames turning with the links during the step, as the tabulated
step's, were measured too: second order as well, but 15 times further from a 0.05 ms
solution on the arm under torque pulses (2.96e-2 rad at 1 ms against 2.0e-3).

The systems are in :mod:`flexmech_ros.core.systems`.
"""

import math

import numpy as np

from . import kernels
from .errors import IntegrationError, require_finite
from .linearization import PHI_DEGREE, PHI_THETA, phi1_step
from .systems import NonlinearSystem
from .tables import PropagatorTable


#: The exact step (several free coordinates) splits a step so that no link turns by more than
#: this [rad] in one part, in at most :data:`EXACT_MAX_PARTS` parts (module notes).
EXACT_TURN, EXACT_MAX_PARTS = 0.01, 32


class ExponentialIntegrator:
    """Fixed-step exponential Rosenbrock-Euler integrator (see module notes).

    Parameters
    ----------
    system : System
    dt : float
        Step [s].
    max_state : float
        A state whose 2-norm exceeds this counts as diverged.
    propagators : PropagatorTable, optional
        Share (or reload) a table of this system's propagators at this ``dt``.
    compiled : bool
        Step a tabulated :class:`~flexmech_ros.core.systems.NonlinearSystem` with the compiled
        kernel of :mod:`flexmech_ros.core.kernels` (the same arithmetic, 20-40x faster) when
        numba is installed and the model has no geometric stiffening (the kernel does not
        compute it: such a model takes the Python step); False: always the Python step.
    """

    def __init__(self, system, dt, max_state=1e3, propagators=None, compiled=True):
        if not (dt > 0 and np.isfinite(dt)):
            raise ValueError(f"dt must be a finite positive step [s], got {dt}")
        self.system = system
        self.dt = float(dt)
        self.max_state = max_state
        self._max2 = max_state * max_state
        self._zoh = {}
        #: A system whose terms are exact at every call (several free coordinates): the
        #: propagators come from its exact rest Jacobian at every step (see :meth:`_exact_step`).
        self._exact = bool(getattr(system, "exact", False))
        #: Sub-steps the exact step added for fast rigid turns (:data:`EXACT_TURN`).
        self.sub_steps = 0
        if self._exact and compiled:
            system.model.compile()
        if system.table is None:
            self.propagators = None
        else:
            self.propagators = propagators or PropagatorTable(
                system.jacobian, system.table, system.rotation, self.dt)
        self._compiled = self._zoh_kernel = None
        if compiled and isinstance(system, NonlinearSystem) and system.table is not None \
                and not system.model.geometric and kernels.available():
            self._compiled = kernels.CompiledStep(system, self.propagators, max_state)
        elif compiled and system.table is None and not self._exact and kernels.available("zoh"):
            self._zoh_kernel = kernels.zoh_step

    def prefill(self, q_min, q_max):
        """Compute the propagators (and terms) for ``q`` in ``[q_min, q_max]`` ahead of time."""
        if self._exact:
            return
        if self.propagators is None:
            self._discrete(None)
            return
        self.system.table.prefill(q_min, q_max)
        self.propagators.prefill(q_min, q_max)

    def step(self, x, v, h=None):
        """One step of length ``h`` (default ``dt``) with the input ``v`` held.

        Raises
        ------
        IntegrationError
            If the new state is not finite or exceeds ``max_state``.
        OutOfRangeError
            If ``q`` left the tables of a frozen chart.
        """
        if self._exact:
            return self._exact_step(x, v, self.dt if h is None else h)
        if self.propagators is None:                       # constant Jacobian: exact ZOH
            Ad, Bd, cd = self._discrete(h)
            if self._zoh_kernel is not None:
                x_new = np.empty_like(x)
                v = np.asarray(v, dtype=float)
                if self._zoh_kernel(Ad, Bd, cd, x, v, self._max2, x_new):
                    return x_new
                return self._checked(x_new, x)             # raises with the message
            x_new = Ad @ x
            x_new += Bd @ v
            x_new += cd
            return self._checked(x_new, x)
        if self._compiled is not None and (h is None or h == self.dt):
            x_new = self._compiled.step(x, v)
            if x_new is not None:
                return x_new
            # the Python step fills the cells it needs; then the compiled step again, so that
            # a step gives the same state whether its cells were filled before or not (a
            # simulate run from kept tables is the run that filled them, to the bit)
            x_py = self._tabulated_step(x, v, h)
            x_new = self._compiled.step(x, v)
            return x_py if x_new is None else x_new
        return self._tabulated_step(x, v, h)

    def _tabulated_step(self, x, v, h):
        """The step on the tables in Python (filling the cells it needs)."""
        system, rot, props = self.system, self.system.rotation, self.propagators
        qi = system.q_index
        f = system.rhs(x, v)
        q = x[qi]
        angles, d1, d2 = system.table.angle_jet(q)
        xt, ft = rot.to_frame(x, f, angles, d1, d2)
        if h is None or h == self.dt:
            pf, ef = props.predict(q, ft)
            correct = lambda d: props.correct(q, d)        # noqa: E731
        else:                                              # a split step (input breakpoint): exact
            P, E, Q = props.matrices(q, h)
            pf, ef = P @ ft, E @ ft
            correct = Q.__matmul__
        at = self._checked(xt + pf, x)                     # stage 1: exponential Euler
        angles, d1, d2 = system.table.angle_jet(at[qi])
        a = rot.from_frame(at, angles, d1)
        _, fta = rot.to_frame(a, system.rhs(a, v), angles, d1, d2)
        # stage 2 (ETD2RK): the change of the non-linear remainder over the step, with h phi_2;
        # N(a) - N(x) = f(a) - f(x) - J (a - x) = f(a) - e^{hJ} f(x) since a - x = P f(x).
        xt_new = self._checked(at + correct(fta - ef), x)
        angles, d1, _ = system.table.angle_jet(xt_new[qi])
        return self._checked(rot.from_frame(xt_new, angles, d1), x)

    def _exact_step(self, x, v, h):
        """ETD2RK with ``e^{hJ}``, ``h phi_1``, ``h phi_2`` of the rest Jacobian at this step's
        configuration through its modes (:class:`Modes`), in world coordinates: no table, any
        number of free coordinates. In sub-steps of at most :data:`EXACT_TURN` [rad] of the
        fastest link's rigid turn (see the module notes)."""
        model = self.system.model
        st = model.kin.solve(x[model.q_slice])
        turn = float(np.abs(st.dphi @ x[model.n_u:model.n]).max()) * h
        parts = min(EXACT_MAX_PARTS, max(1, math.ceil(turn / EXACT_TURN)))
        self.sub_steps += parts - 1
        for _ in range(parts):
            x = self._exact_part(x, v, h / parts)
        return x

    def _exact_part(self, x, v, h):
        system = self.system
        model = system.model
        t = system.terms(x[model.q_slice])
        f = model.rhs_from_terms(t, x, v)
        modes = Modes(t, model.n_u, h)
        a, ef, out = np.empty_like(x), np.empty_like(x), np.empty_like(x)
        kernels.modal_predict(modes.Phi, modes.G, modes.blocks, x, f, a, ef)
        fa = system.rhs(self._checked(a, x), v)
        kernels.modal_correct(modes.Phi, modes.G, modes.blocks, a, fa, ef, out)
        return self._checked(out, x)

    def _discrete(self, h):
        """Exact ZOH matrices of an affine system: ``x+ = Ad x + Bd v + cd``."""
        h = self.dt if h is None else h
        d = self._zoh.get(h)
        if d is None:
            Fx, Fv, c = self.system.affine()
            P = phi1_step(Fx, h)
            d = (np.eye(Fx.shape[0]) + P @ Fx, P @ Fv, P @ c)
            self._zoh[h] = d
        return d

    def _checked(self, x_new, x):
        # one dot product: NaN or infinity anywhere makes it NaN or infinite
        if not x_new @ x_new <= self._max2:
            q = x[self.system.model.q_slice] if self._exact else [x[self.system.q_index]]
            raise IntegrationError(
                f"integration diverged: the state left the finite range |x| <= {self.max_state:g} "
                f"(q = {', '.join(f'{a:.6g}' for a in q)} rad before the step)")
        return x_new


class Modes:
    r"""``e^{hJ}``, ``h phi_1(hJ)``, ``h phi_2(hJ)`` of the rest Jacobian at one configuration,
    applied through its modes.

    At rest (``ud = qd = 0``, ``u = 0``, no input) the Jacobian of :meth:`FlexibleModel.rhs` is
    that of ``M_r xi'' + C xi' + K xi = 0`` on ``xi = (u, q)``, with ``K = diag(P^T K P, 0)``
    (an ERLS motion strains nothing) and ``C = [D, 0]``; gravity adds a configuration
    stiffness on ``q`` (:meth:`FlexibleModel.jacobian_at_rest`), of pendulum frequencies, left
    to the second stage with the rest of the remainder. The modes ``K phi = omega^2 M_r phi``,
    ``Phi^T M_r Phi = I`` (Cholesky of ``M_r`` and a symmetric eigenproblem), turn it into
    independent 2 x 2 blocks ``[[-c_i, -omega_i^2], [1, 0]]`` on ``(eta_dot_i, eta_i)``, ``c_i``
    the diagonal of ``Phi^T C Phi`` (its off-diagonal part, a mass-proportional coupling
    ``alpha``, also goes to the second stage; stiffness-proportional damping is diagonal), whose
    phi functions are those of :func:`~flexmech_ros.core.linearization.exponential_phis` on
    each block (:func:`~flexmech_ros.core.kernels.modal_phis`). Without damping, or with
    stiffness-proportional damping only, and without gravity, the three matrices are those of
    the Jacobian to rounding (tested), at a tenth of the cost: a symmetric eigenproblem of size
    ``n`` instead of products of size ``2 n``.
    """

    def __init__(self, t, n_u, h):
        n = t.Mr.shape[0]
        self.n = n
        self.Phi, self.G, self.blocks = np.empty((n, n)), np.empty((n, n)), np.empty((n, 3, 2, 2))
        if not kernels.modal_basis(t.Mr, np.ascontiguousarray(t.K[:n_u]), t.D, float(h), PHI_DEGREE,
                                   PHI_THETA, self.Phi, self.G, self.blocks):
            raise IntegrationError("the reduced mass matrix is not positive definite here")

    def matrices(self):
        """``(E, P, Q)`` as matrices of the state's size (for checks: the step applies them
        through the modes)."""
        n2 = 2 * self.n
        out = np.zeros((3, n2, n2))
        for k in range(3):
            for i in range(n2):
                e = np.zeros(n2)
                e[i] = 1.0
                col = np.zeros(n2)
                kernels._modal_apply(self.Phi, self.G, self.blocks, k, e, col)
                out[k, :, i] = col
        return tuple(out)


def reference_solution(system, x0, schedule, t_end, *, rtol=1e-7, atol_velocity=1e-7,
                       atol_position=1e-10, out_dt=1e-3):
    """Accurate solution with an implicit Radau IIA (order 5) solver, restarted at breakpoints.

    An independent check of the fixed-step integrator: variable step, error
    controlled (``rtol``; absolute tolerances [m/s, rad/s] on velocities and
    [m, rad] on positions), L-stable on the stiff axial modes. Newton uses
    the rest-state Jacobian of the nearest grid node.

    Parameters
    ----------
    system : any system
    x0 : ndarray, shape (n_state,)
    schedule : callable ``t -> (v, next_breakpoint)``
        Piecewise-constant input and the time at which it next changes.
    t_end : float
        Final time [s].
    out_dt : float
        Output spacing [s].

    Returns
    -------
    t : ndarray, shape (m,)
    X : ndarray, shape (m, n_state)
    """
    import scipy.integrate        # here: its import (0.35 s) is not a cost of the fixed step

    x0 = require_finite("initial state", x0)
    n_out = int(round(t_end / out_dt)) + 1
    t_out = np.arange(n_out) * out_dt
    X = np.empty((n_out, system.n_state))
    half = (system.n_state // 2)
    atol = np.full(system.n_state, atol_position)
    atol[:half] = atol_velocity
    grid = getattr(system, "grid_step", None) or 0.01
    cache = {}

    def jac(_t, y):
        i = int(round(y[system.q_index] / grid))
        if i not in cache:
            cache[i] = system.jacobian(i * grid)[0]
        return cache[i]

    t, x = 0.0, x0.copy()
    X[0] = x0
    k = 1
    while t < t_end - 1e-12:
        v, t_next = schedule(t)
        t_seg = min(t_next, t_end)
        sol = scipy.integrate.solve_ivp(lambda _t, y: system.rhs(y, v), (t, t_seg), x, method="Radau",
                                        rtol=rtol, atol=atol, jac=jac, dense_output=True)
        if not sol.success:
            raise IntegrationError(f"reference solver failed at t={t:.6g} s: {sol.message}")
        while k < n_out and t_out[k] <= t_seg + 1e-12:
            X[k] = sol.sol(t_out[k])
            k += 1
        t, x = t_seg, sol.y[:, -1]
    return t_out, X
