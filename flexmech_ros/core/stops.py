r"""Mechanical end stops: a stiff, damped, one-sided contact at a joint.

A measured joint of the YAML (one with a ``state`` name) may carry
``stop: {lower, upper, stiffness, damping}``: its angle, in the convention of
``joint_states`` (a ground pin: its link's absolute angle; a pin between links: the
second link's angle relative to the first, both including the pin nodes' elastic rotation),
is limited to ``[lower, upper]`` [rad].

The law (Kelvin-Voigt, one-sided, never pulling)
-------------------------------------------------
With the penetration :math:`\delta` past a limit (``theta - upper`` or ``lower - theta``,
positive inside the stop) and its rate :math:`\dot\delta`,

.. math::
    \lambda = \max(0,\ k\,\delta + c\,\dot\delta)\quad (\delta > 0),\qquad \lambda = 0\ \text{otherwise},

and the torque :math:`\lambda` pushes the joint back out of the stop: a torque pair at a
pin between links (on both links, opposite) or a torque on the link at a ground pin, whose
generalized force is :math:`\mathbf W^T \mathbf c\,\lambda` with :math:`\mathbf c` the column
of ``Mechanism.stop_matrix`` (the joint angle's gradient in the nodal coordinates). The
``max`` lets the joint leave the stop freely: a contact never holds it back.

Applied implicitly over each step
---------------------------------
A stiff contact is far faster than the fixed step (``k = 1e4 N m/rad`` on the paper's rocker
pin, whose own inertia is 2e-4 kg m^2: about 1 kHz), so a contact torque computed at the
start of a step and held over it would feed energy into the contact and diverge. Each step
therefore first runs without the stops; where that step ends inside a stop (or starts
there), the torques :math:`\tau` are solved so that the law holds *at the end of the step*
(backward Euler in the contact, the integrator's exact step for everything else). The end
state's angles and rates are affine in the held torques to first order,
:math:`\theta = \theta_0 + A\tau`, :math:`\dot\theta = \dot\theta_0 + B\tau`, with the
columns of :math:`A, B` measured by one further step per stop in contact (a unit torque),
so for the stops in contact, with signs :math:`s` (+1 upper, -1 lower) and
:math:`\tau = -s\lambda`,

.. math::
    \big(I + \mathrm{diag}(s)(K A + C B)\,\mathrm{diag}(s)\big)\lambda
    = s\circ\big(K(\theta_0 - \theta_{lim}) + C\dot\theta_0\big),

and a stop whose :math:`\lambda` comes out negative leaves the set (complementarity). The
step is then run once more with the solved torques. This is unconditionally stable for any
stiffness: as :math:`k \to \infty` the stop holds the angle at its limit at every step's
end. Backward Euler damps a contact faster than the step (the sampled rebound is softer
than the law's continuous rebound, :math:`e^{-\zeta\pi/\sqrt{1-\zeta^2}}` of the impact speed
with :math:`\zeta = c/(2\sqrt{kJ})`); a contact slower than the step follows the law.
A contact step costs two to three steps. Defaults: ``stiffness`` 1e4 N m/rad, ``damping``
10 N m s/rad.
"""

import numpy as np

#: Default contact law [N m/rad], [N m s/rad].
DEFAULT_STIFFNESS, DEFAULT_DAMPING = 1.0e4, 10.0


class EndStops:
    """The end stops of a mechanism: their laws and the torques they apply.

    Parameters
    ----------
    mech : Mechanism
    """

    def __init__(self, mech):
        self.specs = list(mech.end_stops)
        self.names = [s.name for s in self.specs]
        self.n_in = mech.n_in
        self._C = np.ascontiguousarray(mech.stop_matrix.T)          # (n_stops, n_full)
        self._offset = np.array([s.offset for s in self.specs])
        self.lower = np.array([s.lower for s in self.specs])
        self.upper = np.array([s.upper for s in self.specs])
        self._mid = 0.5 * (self.lower + self.upper)
        self.stiffness = np.array([DEFAULT_STIFFNESS if s.stiffness is None else s.stiffness
                                   for s in self.specs])
        self.damping = np.array([DEFAULT_DAMPING if s.damping is None else s.damping for s in self.specs])
        #: Torque of each stop over the last step [N m] (0: not in contact).
        self.torque = np.zeros(len(self.specs))
        #: Steps that had a stop in contact.
        self.contact_steps = 0
        #: ``(state, angles)`` of the last step's end when it had no contact: the next step
        #: starts from that very state object (its angles are not computed again).
        self._last = None

    @classmethod
    def of(cls, mech):
        """The stops of ``mech``, or None when it has none."""
        return cls(mech) if mech.n_stops else None

    def angles(self, system, x):
        """Each stop's joint angle [rad] (near its range) and rate [rad/s] at the state ``x`` of
        ``system`` (from its deformed nodal positions and velocities, ``nodal_state``)."""
        b, b_dot, _ = system.nodal_state(x)
        theta = self._C @ b + self._offset
        theta = self._mid + np.remainder(theta - self._mid + np.pi, 2 * np.pi) - np.pi
        return theta, self._C @ b_dot

    def law(self, theta, rate):
        """The law's torques [N m] at angles ``theta`` and rates ``rate`` (the module's ``lambda``
        with its sign: positive pushes the angle up)."""
        up, lo = theta - self.upper, self.lower - theta
        tau = np.where(up > 0, -np.maximum(0.0, self.stiffness * up + self.damping * rate), 0.0)
        return tau + np.where(lo > 0, np.maximum(0.0, self.stiffness * lo - self.damping * rate), 0.0)

    def step(self, integrator, system, x, v, h=None):
        """One step of ``integrator`` from ``x`` with the motors' inputs ``v`` and the stops'
        torques solved implicitly (module notes); returns ``(x_new, v_full)``."""
        v = np.asarray(v, dtype=float)
        n_s = len(self.specs)
        v0 = np.concatenate([v, np.zeros(n_s)])
        x0 = integrator.step(x, v0, h)
        theta0, rate0 = self.angles(system, x0)
        last, self._last = self._last, None
        start = last[1] if last is not None and last[0] is x else self.angles(system, x)[0]
        inside = (theta0 > self.upper) | (theta0 < self.lower) | (start > self.upper) | (start < self.lower)
        if not inside.any():
            self.torque = np.zeros(n_s)
            self._last = (x0, theta0)
            return x0, v0
        self.contact_steps += 1
        active = np.flatnonzero(inside)
        sens_a, sens_b = np.zeros((n_s, n_s)), np.zeros((n_s, n_s))
        for j in active:                         # the end state's response to a unit torque
            vj = v0.copy()
            vj[self.n_in + j] = 1.0
            th, ra = self.angles(system, integrator.step(x, vj, h))
            sens_a[:, j], sens_b[:, j] = th - theta0, ra - rate0
        lam = np.zeros(n_s)
        sign = np.where(theta0 > self._mid, 1.0, -1.0)
        limit = np.where(sign > 0, self.upper, self.lower)
        for _ in range(n_s):                     # drop the stops that would pull
            a = active
            s, k, c = sign[a], self.stiffness[a], self.damping[a]
            M = np.eye(len(a)) + s[:, None] * (k[:, None] * sens_a[np.ix_(a, a)]
                                               + c[:, None] * sens_b[np.ix_(a, a)]) * s[None, :]
            rhs = s * (k * (theta0[a] - limit[a]) + c * rate0[a])
            lam_a = np.linalg.solve(M, rhs)
            if (lam_a >= 0).all():
                break
            active = a[lam_a >= 0]
            if not active.size:
                lam_a = np.zeros(0)
                break
        lam[:] = 0.0
        lam[active] = lam_a
        tau = -sign * lam
        self.torque = tau
        if not active.size:
            return x0, v0
        v_full = np.concatenate([v, tau])
        return integrator.step(x, v_full, h), v_full

    def reset(self):
        self.torque = np.zeros(len(self.specs))
        self._last = None
