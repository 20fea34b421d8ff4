"""An independent rigid four-bar (Lagrange), written for the tests only.

Closed-form position analysis (circle intersection on the spec's branch),
kinetic energy T = 1/2 J(q) qd^2 of uniform bars, point masses at B and C and
rotary inertias at A and D; equation of motion J(q) qdd + 1/2 J'(q) qd^2 = tau.
"""

import math

import numpy as np
import scipy.integrate

L1, L2, L3 = 0.360, 0.528, 0.636
D = np.array([-0.332, 0.0])
MU, MB, MC, JA, JD = 0.272, 0.040, 0.040, 3.971e-4, 1.656e-4


def _positions(q):
    """B and C as floats ``(bx, by, cx, cy)``: the scalar arithmetic keeps the ODE solve fast."""
    bx, by = L1 * math.cos(q), L1 * math.sin(q)
    dx, dy = D[0] - bx, D[1] - by
    dist = math.hypot(dx, dy)
    a = (L2**2 - L3**2 + dist**2) / (2 * dist)
    h = math.sqrt(L2**2 - a**2)
    ex, ey = dx / dist, dy / dist
    return bx, by, bx + a * ex + h * ey, by + a * ey - h * ex      # right of B -> D: (ey, -ex)


def positions(q):
    """B, C [m] at crank angle q, C to the right of the directed line B -> D."""
    bx, by, cx, cy = _positions(q)
    return np.array([bx, by]), np.array([cx, cy])


def inertia(q, eps=1e-6):
    """Generalized inertia J(q) [kg m^2] from the kinetic energy."""
    b0x, b0y, c0x, c0y = _positions(q - eps)
    b1x, b1y, c1x, c1y = _positions(q + eps)
    bqx, bqy = (b1x - b0x) / (2 * eps), (b1y - b0y) / (2 * eps)
    cqx, cqy = (c1x - c0x) / (2 * eps), (c1y - c0y) / (2 * eps)
    dxg, dyg = D[0], D[1]
    w2 = (math.atan2(c1y - b1y, c1x - b1x) - math.atan2(c0y - b0y, c0x - b0x)) / (2 * eps)  # coupler
    w3 = (math.atan2(c1y - dyg, c1x - dxg) - math.atan2(c0y - dyg, c0x - dxg)) / (2 * eps)  # rocker
    m1, m2, m3 = MU * L1, MU * L2, MU * L3
    J = JA + m1 * L1**2 / 3
    mx, my = (bqx + cqx) / 2, (bqy + cqy) / 2
    J += m2 * (mx * mx + my * my) + m2 * L2**2 / 12 * w2**2
    J += m3 * L3**2 / 3 * w3**2 + JD * w3**2
    J += MB * (bqx * bqx + bqy * bqy) + MC * (cqx * cqx + cqy * cqy)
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
