"""An independent rigid four-bar (Lagrange), written for the tests only.

Closed-form position analysis (circle intersection on the spec's branch),
kinetic energy T = 1/2 J(q) qd^2 of uniform bars, point masses at B and C and
rotary inertias at A and D; equation of motion J(q) qdd + 1/2 J'(q) qd^2 = tau.
"""

import numpy as np
import scipy.integrate

L1, L2, L3 = 0.360, 0.528, 0.636
D = np.array([-0.332, 0.0])
MU, MB, MC, JA, JD = 0.272, 0.040, 0.040, 3.971e-4, 1.656e-4


def positions(q):
    """B, C [m] at crank angle q, C to the right of the directed line B -> D."""
    B = L1 * np.array([np.cos(q), np.sin(q)])
    d = D - B
    dist = np.hypot(*d)
    a = (L2**2 - L3**2 + dist**2) / (2 * dist)
    h = np.sqrt(L2**2 - a**2)
    e = d / dist
    right = np.array([e[1], -e[0]])
    return B, B + a * e + h * right


def inertia(q, eps=1e-6):
    """Generalized inertia J(q) [kg m^2] from the kinetic energy."""
    B0, C0 = positions(q - eps)
    B1, C1 = positions(q + eps)
    Bq, Cq = (B1 - B0) / (2 * eps), (C1 - C0) / (2 * eps)
    B, C = positions(q)
    ang = lambda p: np.arctan2(p[1], p[0])
    w2 = (ang(C1 - B1) - ang(C0 - B0)) / (2 * eps)     # coupler angular rate per unit qd
    w3 = (ang(C1 - D) - ang(C0 - D)) / (2 * eps)       # rocker
    m1, m2, m3 = MU * L1, MU * L2, MU * L3
    J = JA + m1 * L1**2 / 3
    J += m2 * np.dot((Bq + Cq) / 2, (Bq + Cq) / 2) + m2 * L2**2 / 12 * w2**2
    J += m3 * L3**2 / 3 * w3**2 + JD * w3**2
    J += MB * Bq @ Bq + MC * Cq @ Cq
    return J


def simulate_pulse(t_out):
    """Crank angle q(t) [rad] under the pulse P from rest at q = 0."""
    def rhs(t, y, tau):
        q, qd = y
        dJ = (inertia(q + 1e-5) - inertia(q - 1e-5)) / 2e-5
        return [qd, (tau - 0.5 * dJ * qd**2) / inertia(q)]
    y, t0, out = [0.0, 0.0], 0.0, []
    for t1, tau in ((0.1, 0.05), (0.2, -0.05), (t_out[-1], 0.0)):
        sel = t_out[(t_out >= t0) & (t_out <= t1)]
        sol = scipy.integrate.solve_ivp(rhs, (t0, t1), y, args=(tau,), t_eval=sel, rtol=1e-11, atol=1e-13,
                                        method="DOP853", dense_output=True)
        out.append((sel, sol.sol(sel)[0]))
        y, t0 = sol.y[:, -1], t1
    q = np.empty_like(t_out)
    for sel, vals in out:
        q[np.searchsorted(t_out, sel)] = vals
    return q
