r"""Dynamical systems the integrators advance: one interface, three kinds.

Every system follows the :class:`System` protocol: ``x_dot = rhs(x, v)``
with a state of ``n_state`` entries, ``n_in`` inputs, the free coordinate at
``x[q_index]``, and ``jacobian(q) -> (Fx, Fv)`` at rest at ``q``. A system
whose Jacobian depends on ``q`` has a ``table`` (:class:`TermTable`, which
also fixes its grid) and a ``rotation`` (:class:`CoRotation`, the
co-rotated frame of its propagators); a system whose Jacobian is constant has
``table = None`` and an exact affine form ``affine() -> (Fx, Fv, c)``.
"""

from typing import Optional, Protocol, runtime_checkable

import numpy as np

from .tables import CoRotation, TermTable, frame_pairs


@runtime_checkable
class System(Protocol):
    """What an integrator needs of a system."""

    n_state: int
    n_in: int
    q_index: int
    table: Optional[TermTable]

    def rhs(self, x, v):
        """``x_dot``, shape (n_state,), for the state ``x`` and the held input ``v``."""

    def jacobian(self, q):
        """``(Fx, Fv)``: the Jacobian at rest at ``q``, shapes (n_state, n_state), (n_state, n_in)."""


class NonlinearSystem:
    """The non-linear model with tabulated configuration terms (the real-time path).

    Parameters
    ----------
    model : FlexibleModel
    table : TermTable or Grid or float
        The term table, or the grid (or spacing [rad]) of a new one.
    exact : bool
        Evaluate the terms exactly at every call instead of from the table
        (slow; for mechanisms with several free coordinates and for checks).
    """

    def __init__(self, model, table=0.01, exact=False):
        self.model = model
        self.n_state = model.n_state
        self.n_in = model.n_in
        self.q_index = model.n + model.n_u
        self.exact = exact or model.n_q != 1
        if self.exact:
            self.table = None
        else:
            self.table = table if isinstance(table, TermTable) else TermTable(model, table)
            cols = self.table._columns
            self._z = np.zeros(self.table.force_width)
            self._z[0] = 1.0
            self._iv = cols["c"].start
            self._ik, self._ig, self._id = cols["K"], cols["Gy"], cols["D"]
        self.rotation = CoRotation(frame_pairs(model.mech), model.n, model.n_u)

    @property
    def grid_step(self):
        return self.table.dq if self.table is not None else 0.01

    def terms(self, q):
        return self.model.terms(np.atleast_1d(q)) if self.exact else self.table.at(q)

    def rhs(self, x, v):
        if self.exact:
            return self.model.rhs_from_terms(self.model.terms(x[self.model.q_slice]), x, v)
        # eq. (31) as one product with the tabulated force matrix (see FORCE_FIELDS)
        n, nu = self.model.n, self.model.n_u
        Minv, F = self.table.split(self.table.flat(x[self.q_index]))
        z = self._z
        z[1:self._iv] = v
        qd = x[nu]
        z[self._iv] = -qd * qd
        np.negative(x[n:n + nu], out=z[self._ik])
        np.multiply(x[:nu], -2.0 * qd, out=z[self._ig])
        np.negative(x[:nu], out=z[self._id])
        out = np.empty(2 * n)
        force = F @ z
        if self.model.geometric:
            q = x[self.q_index]
            force += self.model.geometric_force(self.table.field(q, "r"), self.table.slope(q, "r")[:, None],
                                                x[n:n + nu])
        out[:n] = Minv @ force
        out[n:] = x[:n]
        return out

    def nodal_state(self, x):
        """``(b, b_dot, r)``: deformed nodal positions and velocities, ERLS positions (shape
        (n_full,) each)."""
        if not self.exact:
            kin = self.table.nodal(x)
            return kin[3], kin[4], kin[0]
        m = self.model
        st = m.kin.solve(x[m.q_slice])
        return st.r + m.P @ x[m.n:m.n + m.n_u], st.S @ x[m.n_u:m.n] + m.P @ x[:m.n_u], st.r

    def energy(self, x):
        """``(T, U_e, U_g)`` [J] of the state ``x`` (:meth:`FlexibleModel.energy`)."""
        return self.model.energy(self.terms(x[self.model.q_slice] if self.exact else x[self.q_index]), x)

    def jacobian(self, q):
        """The Jacobian at a rest state at ``q`` (from the term table's nodes when tabulated)."""
        if self.table is not None:
            return self.table.rest_jacobian(float(np.ravel(q)[0]))
        return self.model.jacobian_at_rest(np.atleast_1d(q))


class LinearSystem:
    """A :class:`LinearModel` in absolute coordinates: ``f = F (x - x_e) + G (v - v_e)``."""

    table = None
    rotation = None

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
    followed by ``int e dt``; the input is ``[q_ref]``. ``sensor`` (a
    :class:`ChartSensor`) measures ``y`` in a chart whose ``q`` is another link's angle.
    """

    def __init__(self, plant, *, kp, ki, kd, tau_ff=0.0, feedback="q", model=None, sensor=None):
        self.plant = plant
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.tau_ff = float(tau_ff)
        self.n_state = plant.n_state + 1
        self.n_in = 1
        self.q_index = plant.q_index
        self.table = plant.table
        self.rotation = plant.rotation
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
        self.sensor = sensor

    def measure(self, xp):
        """``(y, y_dot)`` of the plant state ``xp``."""
        if self.sensor is not None:
            return self.sensor.measure(xp)
        return self.cy @ xp, self.cyd @ xp

    @property
    def grid_step(self):
        return getattr(self.plant, "grid_step", None)

    def torque(self, x, q_ref):
        return self._law(x, q_ref)[0]

    def _law(self, x, q_ref):
        """``(tau, e)``: the PID torque and the error of the state ``x``."""
        y, y_dot = self.measure(x[:-1])
        e = q_ref - y
        return self.tau_ff + self.kp * e + self.ki * x[-1] - self.kd * y_dot, e

    def rhs(self, x, v):
        tau, e = self._law(x, v[0])
        return np.append(self.plant.rhs(x[:-1], np.array([tau])), e)

    def jacobian(self, q):
        Fx, Fv = self.plant.jacobian(q)
        n = self.n_state
        J = np.zeros((n, n))
        cy, cyd = (self.cy, self.cyd) if self.sensor is None else self.sensor.gradient(q)
        k = -self.kp * cy - self.kd * cyd
        J[:-1, :-1] = Fx + np.outer(Fv[:, 0], k)
        J[:-1, -1] = Fv[:, 0] * self.ki
        J[-1, :-1] = -cy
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


class ChartSensor:
    """The paper's loop measurement in any chart of an atlas: the crank's rigid angle (its ERLS
    angle at the crank's input node, ``feedback='q'``) or the shaft angle (plus that node's
    elastic rotation, ``'shaft'``), from the chart's table, wrapped into ``(-pi, pi]`` (the
    four-bar's crank never turns fully; each chart's table may hold the angle a turn apart).

    Parameters
    ----------
    system : NonlinearSystem
        A chart's system (its table gives ``r(q)`` and ``S(q)``).
    node : int
        The crank's input node.
    feedback : {'q', 'shaft'}
    """

    def __init__(self, system, node, feedback="q"):
        self.system, self.table = system, system.table
        model = system.model
        self.n, self.nu = model.n, model.n_u
        self.dof = 3 * int(node) + 2
        theta = model.mech.dofmap[self.dof] if feedback == "shaft" else -1
        self.theta = int(theta)                          # -1: the chart zeroes that rotation

    def measure(self, xp):
        q, qd = xp[self.n + self.nu], xp[self.nu]
        y = self.table.field(q, "r")[self.dof]
        y_dot = self.table.slope(q, "r")[self.dof] * qd
        if self.theta >= 0:
            y, y_dot = y + xp[self.n + self.theta], y_dot + xp[self.theta]
        return float(np.remainder(y + np.pi, 2 * np.pi) - np.pi), float(y_dot)

    def gradient(self, q):
        """``(dy/dx, dy_dot/dx)`` at rest at ``q``, shape (n_state,) each."""
        cy, cyd = np.zeros(2 * self.n), np.zeros(2 * self.n)
        s = self.table.slope(float(q), "r")[self.dof]
        cy[self.n + self.nu], cyd[self.nu] = s, s
        if self.theta >= 0:
            cy[self.n + self.theta], cyd[self.theta] = 1.0, 1.0
        return cy, cyd
