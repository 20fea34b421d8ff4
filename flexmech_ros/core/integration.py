r"""Time integration: a fixed-step exponential integrator and an accurate reference.

Why an exponential integrator
-----------------------------
The elastic modes of the four-bar lie between ~35 Hz and several kHz (axial
modes), so explicit Runge-Kutta needs steps far below 0.1 ms and second-order
implicit schemes (Newmark, HHT) need ~0.05 ms to keep the phase of the
100-300 Hz modes within 1 % over half a second. The exponential
Rosenbrock-Euler step

.. math::
    \mathbf x_{k+1} = \mathbf x_k + h\,\varphi_1(h\mathbf J)\,\mathbf f(\mathbf x_k, \mathbf v_k),
    \qquad \varphi_1(z) = (e^z - 1)/z

is exact for a linear system with a zero-order-hold input, so it integrates
every elastic mode without phase error whatever its frequency; the
non-linear remainder (velocity-quadratic and Coriolis terms, the drift of the
configuration-dependent matrices within a step) is small and smooth. ``J`` is
the rest-state Jacobian at ``q`` (:meth:`FlexibleModel.jacobian_at_rest`);
``h phi_1(h J)`` is computed once per node of a grid in ``q`` and linearly
interpolated (which cancels the first-order mismatch between ``J(q)`` and
the node values). Inputs are held over a step; the runner splits steps at
input breakpoints so that a switching torque switches at its exact time.

Systems
-------
A *system* has ``n_state``, ``q_index`` (position of ``q`` in the state),
``grid_step`` (``None`` when ``J`` is constant), ``rhs(x, v)`` and
``jacobian(q)``: :class:`NonlinearSystem`, :class:`LinearSystem`, and
:class:`ClosedLoop` (either, with a continuous-time PID in the loop).
"""

import numpy as np
import scipy.integrate
import scipy.linalg

from .errors import IntegrationError, require_finite
from .tables import TermTable


def phi1_step(J, h):
    """``h phi_1(h J)`` of a square matrix, via the exponential of an augmented matrix."""
    n = J.shape[0]
    aug = np.zeros((2 * n, 2 * n))
    aug[:n, :n] = J * h
    aug[:n, n:] = np.eye(n) * h
    return scipy.linalg.expm(aug)[:n, n:]


class NonlinearSystem:
    """The non-linear model with tabulated configuration terms (the real-time path).

    Parameters
    ----------
    model : FlexibleModel
    table_dq : float
        Spacing of the term and propagator grid in ``q`` [rad].
    exact : bool
        Evaluate the terms exactly at every call instead of from the table
        (slow; used by the reference solver).
    """

    def __init__(self, model, table_dq=0.01, exact=False):
        self.model = model
        self.n_state = model.n_state
        self.n_in = model.n_in
        self.q_index = model.n + model.n_u
        self.grid_step = table_dq
        self.exact = exact or model.n_q != 1
        self.table = None if self.exact else TermTable(model, table_dq)

    def terms(self, q):
        return self.model.terms([q]) if self.exact else self.table.at(q)

    def rhs(self, x, v):
        return self.model.rhs_from_terms(self.terms(x[self.q_index]), x, v)

    def jacobian(self, q):
        return self.model.jacobian_at_rest([q])


class LinearSystem:
    """A :class:`LinearModel` in absolute coordinates: ``f = F (x - x_e) + G (v - v_e)``."""

    grid_step = None

    def __init__(self, lin):
        self.lin = lin
        self.n_state = lin.F.shape[0]
        self.n_in = lin.G.shape[1]
        self.q_index = lin.q_index

    def rhs(self, x, v):
        return self.lin.F @ (x - self.lin.x_e) + self.lin.G @ (np.asarray(v) - self.lin.v_e)

    def jacobian(self, q):
        return self.lin.F, self.lin.G

    def affine(self):
        """``(Fx, Fv, c)`` with ``f(x, v) = Fx x + Fv v + c`` exactly."""
        return self.lin.F, self.lin.G, -(self.lin.F @ self.lin.x_e + self.lin.G @ self.lin.v_e)


class ClosedLoop:
    r"""A system under a continuous-time PID on the crank (the paper's loop).

    .. math::
        \tau = \tau_{ff} + K_p e + K_i \int e\,dt - K_d \dot y,\qquad e = q_{ref} - y

    with ``y = q`` (``feedback='q'``, the paper) or the shaft angle
    ``y = q + theta_1`` (``feedback='shaft'``). The state is the plant's
    followed by ``int e dt``; the input is ``[q_ref]``.
    """

    def __init__(self, plant, *, kp, ki, kd, tau_ff=0.0, feedback="q", model=None):
        self.plant = plant
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.tau_ff = float(tau_ff)
        self.n_state = plant.n_state + 1
        self.n_in = 1
        self.q_index = plant.q_index
        self.grid_step = plant.grid_step
        n_half = plant.n_state // 2
        self.cy = np.zeros(plant.n_state)
        self.cy[plant.q_index] = 1.0
        if feedback == "shaft":
            mech = model.mech
            theta = mech.dofmap[3 * mech.input_nodes[0] + 2]
            self.cy[n_half + theta] = 1.0
        elif feedback != "q":
            raise ValueError(f"feedback must be 'q' or 'shaft', got {feedback!r}")
        self.cyd = np.roll(self.cy, -n_half)            # the same DOFs, velocity part
        self.feedback = feedback

    def torque(self, x, q_ref):
        xp = x[:-1]
        e = q_ref - self.cy @ xp
        return self.tau_ff + self.kp * e + self.ki * x[-1] - self.kd * (self.cyd @ xp)

    def rhs(self, x, v):
        q_ref = v[0]
        tau = self.torque(x, q_ref)
        dx = self.plant.rhs(x[:-1], np.array([tau]))
        return np.append(dx, q_ref - self.cy @ x[:-1])

    def jacobian(self, q):
        Fx, Fv = self.plant.jacobian(q)
        n = self.n_state
        J = np.zeros((n, n))
        k = -self.kp * self.cy - self.kd * self.cyd
        J[:-1, :-1] = Fx + np.outer(Fv[:, 0], k)
        J[:-1, -1] = Fv[:, 0] * self.ki
        J[-1, :-1] = -self.cy
        Jv = np.zeros((n, 1))
        Jv[:-1, 0] = Fv[:, 0] * self.kp
        Jv[-1, 0] = 1.0
        return J, Jv

    def affine(self):
        """Affine form ``(Fx, Fv, c)`` of the loop around a linear plant."""
        _, Fv, c = self.plant.affine()
        J, Jv = self.jacobian(0.0)
        c_aug = np.append(c + Fv[:, 0] * self.tau_ff, 0.0)
        return J, Jv, c_aug


class ExponentialIntegrator:
    """Fixed-step exponential Rosenbrock-Euler integrator (see module notes).

    Parameters
    ----------
    system : NonlinearSystem, LinearSystem or ClosedLoop
    dt : float
        Step [s].
    max_state : float
        A state whose 2-norm exceeds this counts as diverged.
    """

    def __init__(self, system, dt, max_state=1e3):
        if not (dt > 0 and np.isfinite(dt)):
            raise ValueError(f"dt must be a finite positive step [s], got {dt}")
        self.system = system
        self.dt = float(dt)
        self.max_state = max_state
        self._P = {}
        self._cells = {}
        self._zoh = None
        self._max2 = max_state * max_state

    def propagator(self, i, h=None):
        """``h phi_1(h J)`` at grid node ``i`` (``J`` constant: ``i`` is ignored)."""
        h = self.dt if h is None else h
        key = (None if self.system.grid_step is None else i, h)
        P = self._P.get(key)
        if P is None:
            q = 0.0 if self.system.grid_step is None else i * self.system.grid_step
            P = phi1_step(self.system.jacobian(q)[0], h)
            if h == self.dt:
                self._P[key] = P
        return P

    def _cell(self, i):
        """Propagators of both ends of grid cell ``i`` stacked, shape (2 n_state, n_state)."""
        c = self._cells.get(i)
        if c is None:
            c = np.vstack([self.propagator(i), self.propagator(i + 1)])
            self._cells[i] = c
        return c

    def prefill(self, q_min, q_max):
        """Compute the propagators (and terms) for ``q`` in ``[q_min, q_max]`` ahead of time."""
        gs = self.system.grid_step
        if gs is None:
            self.propagator(0)
            return
        table = getattr(getattr(self.system, "plant", self.system), "table", None)
        for i in range(int(np.floor(q_min / gs)), int(np.floor(q_max / gs)) + 1):
            self._cell(i)
            if table is not None:
                table.cell(i)

    def step(self, x, v, h=None):
        """One step of length ``h`` (default ``dt``) with the input ``v`` held.

        Raises
        ------
        IntegrationError
            If the new state is not finite or exceeds ``max_state``.
        """
        if h is None and self._zoh is not None:            # affine system, default step
            Ad, Bd, cd = self._zoh
            x_new = Ad @ x
            x_new += Bd @ v
            x_new += cd
            if not x_new @ x_new <= self._max2:
                self._checked(x_new, x)
            return x_new
        gs = self.system.grid_step
        if gs is None and hasattr(self.system, "affine"):
            Ad, Bd, cd = self._discrete(h)
            if h is None:
                self._zoh = (Ad, Bd, cd)
            x_new = Ad @ x
            x_new += Bd @ v
            x_new += cd
            return self._checked(x_new, x)
        f = self.system.rhs(x, v)
        if gs is None:
            x_new = x + self.propagator(0, h) @ f
        elif h is not None and h != self.dt:
            s = x[self.system.q_index] / gs
            i = int(s // 1.0)
            w = s - i
            x_new = x + (1.0 - w) * (self.propagator(i, h) @ f) + w * (self.propagator(i + 1, h) @ f)
        else:
            s = x[self.system.q_index] / gs
            i = int(s // 1.0)
            pf = self._cell(i) @ f
            n = f.shape[0]
            x_new = x + pf[:n] + (s - i) * (pf[n:] - pf[:n])
        return self._checked(x_new, x)

    def _discrete(self, h):
        """Exact ZOH matrices of an affine system: ``x+ = Ad x + Bd v + cd``."""
        key = ("zoh", self.dt if h is None else h)
        d = self._P.get(key)
        if d is None:
            Fx, Fv, c = self.system.affine()
            P = self.propagator(0, h)
            d = (np.eye(Fx.shape[0]) + P @ Fx, P @ Fv, P @ c)
            self._P[key] = d
        return d

    def _checked(self, x_new, x):
        # one dot product: NaN or infinity anywhere makes it NaN or infinite
        if not x_new @ x_new <= self._max2:
            raise IntegrationError(
                f"integration diverged: the state left the finite range |x| <= {self.max_state:g} "
                f"(q = {x[self.system.q_index]:.6g} rad before the step)")
        return x_new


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
    x0 = require_finite("initial state", x0)
    n_out = int(round(t_end / out_dt)) + 1
    t_out = np.arange(n_out) * out_dt
    X = np.empty((n_out, system.n_state))
    half = (system.n_state // 2)
    atol = np.full(system.n_state, atol_position)
    atol[:half] = atol_velocity
    grid = system.grid_step or 0.01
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
