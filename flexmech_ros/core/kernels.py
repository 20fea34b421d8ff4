r"""The compiled real-time step: :meth:`ExponentialIntegrator.step` of a tabulated
:class:`~flexmech_ros.core.systems.NonlinearSystem` as one numba function, and the per-step
evaluations around it.

The Python step (:mod:`flexmech_ros.core.integration`) makes about 170 small numpy calls
per step, so its cost (~200 us) hardly depends on the mesh. :func:`etd2rk_step` does the
same arithmetic in one compiled call on the same tables: the cubic Hermite terms, the
co-rotation, the Catmull-Rom propagators and the two ETD2RK stages. It is an accelerator,
not a second model: when a cell it needs is not filled yet, when ``q`` leaves the tables or
the state diverges, it returns a status and the Python step runs instead (it fills the
cell, or raises the error the user sees). ``tests/test_kernels.py`` holds the two steps
equal. :func:`zoh_step` is the exact step of a linear (affine) system, compiled the same way.

Around the step, each a few dozen numpy calls' work in one call, with the numpy path kept
beside it (taken when numba is absent or a cell is not filled; ``tests/test_fast_paths.py``
holds the two equal): the nodal kinematics and the state derivative on a term table
(:class:`TermKernels`, for :meth:`~flexmech_ros.core.tables.TermTable.nodal` and the plant's
accelerations), and the sensors' step (:func:`sense_kin`, :func:`sense_state`: true values,
noise, quantization, counts, queues, faults and release of every sensor that samples, in one
call, :mod:`~flexmech_ros.core.sensors`). :func:`drive_step` is the motor drives' step, compiled
without ``fastmath``: Python's float arithmetic bit for bit (:mod:`~flexmech_ros.core.drive`).

numba is imported, and the functions compiled (or loaded from numba's on-disk cache, next to
this file), when the first :class:`CompiledStep` or sensor suite is made: :func:`available`.
Without numba the Python step runs. The dot products may be reassociated (``fastmath``:
vectorized sums), so the two steps agree to rounding (1e-9 relative over 3000 steps), not
bit for bit; each is deterministic.
"""

import importlib.util
import math

import numpy as np

#: Status of :func:`etd2rk_step`: the new state is in ``out``.
OK = 0

_JITTED = []
_EXACT = set()
_STATE = {"compiled": False}
_WARM = {}


def _jit(fn):
    """Mark ``fn`` for compilation by :func:`available` (it runs as Python until then)."""
    _JITTED.append(fn.__name__)
    return fn


def _jit_exact(fn):
    """:func:`_jit` without ``fastmath``: IEEE arithmetic in the written order (no contraction
    to fused multiply-adds), as Python's floats compute it."""
    _JITTED.append(fn.__name__)
    _EXACT.add(fn.__name__)
    return fn


def available(group="step"):
    """Compile the kernels (once per process) and load ``group``'s (once: ``'step'``, the
    tabulated step; ``'zoh'``, the linear one; ``'nodal'``, the nodal kinematics a plant reads
    every step; ``'sensors'``; ``'drive'``) so that a first call does not wait for them; False
    when numba is not installed. A process loads only the groups it uses (a kernel costs
    about 0.06 s to load from numba's cache; a kernel of a group not loaded is loaded at its
    first call)."""
    if not _STATE["compiled"]:
        if importlib.util.find_spec("numba") is None:
            return False
        import numba

        flags = {"reassoc", "contract"}
        for name in _JITTED:                         # callees first: numba binds globals at compile
            fastmath = False if name in _EXACT else flags
            globals()[name] = numba.njit(cache=True, nogil=True, fastmath=fastmath)(globals()[name])
        _STATE["compiled"] = True
    if group not in _WARM:
        _WARM[group] = True
        _WARM_UP[group]()
    return True


@_jit
def _locate(q, q0, dq):
    s = (q - q0) / dq
    k = math.floor(s + 0.5)
    if abs(s - k) > 1e-9:
        k = math.floor(s)
    t = s - k
    if t < 0.0:
        t = 0.0
    return int(k), t


@_jit
def _term_weights(t):
    t2 = t * t
    t3 = t2 * t
    return (1.0 - 3.0 * t2 + 2.0 * t3, t - 2.0 * t2 + t3, 3.0 * t2 - 2.0 * t3, t3 - t2)


@_jit
def _cell_dot(values, slopes, s0, w, off, length, z):
    """Row ``values/slopes[off:off + length] @ z`` of the Hermite interpolant of the cell."""
    acc = 0.0
    for c in range(2):
        rv = values[s0 + c, off:off + length]           # slices: non-negative indices vectorize
        rs = slopes[s0 + c, off:off + length]
        sv = 0.0
        for j in range(length):
            sv += rv[j] * z[j]
        ss = 0.0
        for j in range(length):
            ss += rs[j] * z[j]
        acc += w[2 * c] * sv + w[2 * c + 1] * ss
    return acc


@_jit
def _rhs(x, v, s0, t, values, slopes, n, nu, n_in, cz, ck, cg, cd, width, z, fz, out):
    """``x_dot`` from the Hermite cell at slot ``s0`` (see NonlinearSystem.rhs)."""
    w = _term_weights(t)
    qd = x[nu]
    z[0] = 1.0
    for j in range(n_in):
        z[1 + j] = v[j]
    z[cz] = -qd * qd
    for j in range(nu):
        z[ck + j] = -x[n + j]
        z[cg + j] = -2.0 * qd * x[j]
        z[cd + j] = -x[j]
    base = n * n
    for i in range(n):
        fz[i] = _cell_dot(values, slopes, s0, w, base + i * width, width, z)
    for i in range(n):
        out[i] = _cell_dot(values, slopes, s0, w, i * n, n, fz)
    for i in range(n):
        out[n + i] = x[i]


@_jit
def _jet_weights(t, dq):
    """Weights of a cell's ``(b - a, dq a', dq b')`` giving the cubic Hermite interpolant at ``t``
    minus ``a`` and its first two ``q``-derivatives (as :func:`.tables._jet_weights`)."""
    t2 = t * t
    t3 = t2 * t
    dq2 = dq * dq
    return ((3 * t2 - 2 * t3, t3 - 2 * t2 + t, t3 - t2),
            ((6 * t - 6 * t2) / dq, (3 * t2 - 4 * t + 1) / dq, (3 * t2 - 2 * t) / dq),
            ((6 - 12 * t) / dq2, (6 * t - 4) / dq2, (6 * t - 2) / dq2))


@_jit
def _cell_jet(values, slopes, s0, t, dq, off, out):
    """Rows 0-2 of ``out`` (m columns): the interpolant of ``values/slopes[:, off:off + m]`` in the
    cell at slot ``s0`` and its first two ``q``-derivatives."""
    w0, w1, w2 = _jet_weights(t, dq)
    for j in range(out.shape[1]):
        a = values[s0, off + j]
        d = values[s0 + 1, off + j] - a
        da, db = slopes[s0, off + j], slopes[s0 + 1, off + j]
        out[0, j] = a + (w0[0] * d + w0[1] * da + w0[2] * db)
        out[1, j] = w1[0] * d + w1[1] * da + w1[2] * db
        out[2, j] = w2[0] * d + w2[1] * da + w2[2] * db


@_jit
def _angle_jet(s0, t, dq, angles_store, ang, d1, d2):
    t2 = t * t
    t3 = t2 * t
    w0 = (2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, 3 * t2 - 2 * t3, t3 - t2)
    w1 = ((6 * t2 - 6 * t) / dq, (3 * t2 - 4 * t + 1) / dq, (6 * t - 6 * t2) / dq, (3 * t2 - 2 * t) / dq)
    dq2 = dq * dq
    w2 = ((12 * t - 6) / dq2, (6 * t - 4) / dq2, (6 - 12 * t) / dq2, (6 * t - 2) / dq2)
    m = ang.shape[0]
    for p in range(m):
        a = 0.0
        b = 0.0
        c2 = 0.0
        for c in range(4):
            val = angles_store[s0 + c // 2, c % 2, p]
            a += w0[c] * val
            b += w1[c] * val
            c2 += w2[c] * val
        ang[p] = a
        d1[p] = b
        d2[p] = c2


@_jit
def _to_frame(x, f, ang, d1, d2, vel, n, nu, xt, ft):
    for i in range(x.shape[0]):
        xt[i] = x[i]
        ft[i] = f[i]
    qd = x[nu]
    qdd = f[nu]
    for p in range(vel.shape[0]):
        ix = vel[p, 0]
        iy = vel[p, 1]
        c = math.cos(ang[p])
        s = math.sin(ang[p])
        # e = c - i s; u = x + i y
        ux, uy = x[n + ix], x[n + iy]
        utx, uty = c * ux + s * uy, c * uy - s * ux
        wx, wy = x[ix], x[iy]
        wtx, wty = c * wx + s * wy, c * wy - s * wx
        w = qd * d1[p]
        vtx, vty = wtx + w * uty, wty - w * utx               # wt - i w ut
        fx, fy = f[ix], f[iy]
        efx, efy = c * fx + s * fy, c * fy - s * fx
        kap = qdd * d1[p] + qd * qd * d2[p]
        rx = 2 * w * wtx + kap * utx                          # r = 2 w wt + kappa ut
        ry = 2 * w * wty + kap * uty
        atx = efx + ry - w * w * utx                          # e f - i r - w^2 ut
        aty = efy - rx - w * w * uty
        xt[n + ix], xt[n + iy] = utx, uty
        xt[ix], xt[iy] = vtx, vty
        ft[n + ix], ft[n + iy] = vtx, vty
        ft[ix], ft[iy] = atx, aty


@_jit
def _from_frame(xt, ang, d1, vel, n, nu, x):
    for i in range(xt.shape[0]):
        x[i] = xt[i]
    w_rate = xt[nu]
    for p in range(vel.shape[0]):
        ix = vel[p, 0]
        iy = vel[p, 1]
        c = math.cos(ang[p])
        s = math.sin(ang[p])
        utx, uty = xt[n + ix], xt[n + iy]
        x[n + ix], x[n + iy] = c * utx - s * uty, s * utx + c * uty   # e^{i a} ut
        w = w_rate * d1[p]
        vx = xt[ix] - w * uty                                   # vt + i w ut
        vy = xt[iy] + w * utx
        x[ix], x[iy] = c * vx - s * vy, s * vx + c * vy


@_jit
def _catmull_rom(t):
    t2 = t * t
    t3 = t2 * t
    return (0.5 * (-t + 2 * t2 - t3), 0.5 * (2 - 5 * t2 + 3 * t3), 0.5 * (t + 4 * t2 - 3 * t3),
            0.5 * (t3 - t2))


@_jit
def _apply(store, s0, w, g, out):
    N = g.shape[0]
    for i in range(N):
        acc = 0.0
        for c in range(4):
            row = store[s0 + c, i]
            sub = 0.0
            for j in range(N):
                sub += row[j] * g[j]
            acc += w[c] * sub
        out[i] = acc


@_jit
def _term_cell(q, q0, dq, k_lo, k_hi, n_period, n_slots, filled):
    k, t = _locate(q, q0, dq)
    if n_period <= 0 and k == k_hi and t < 1e-9:
        k, t = k - 1, 1.0
    if n_period > 0:
        s0 = k % n_period
    else:
        s0 = k - k_lo
    if s0 < 0 or s0 + 2 > n_slots or filled[s0] == 0 or filled[s0 + 1] == 0:
        return -1, t
    return s0, t


@_jit
def _prop_cell(q, q0, dq, k_lo, n_period, n_slots, filled):
    k, t = _locate(q, q0, dq)
    if n_period > 0:
        s0 = k % n_period                     # slot k % n + 1 (one ghost before), minus before
    else:
        s0 = k - k_lo - 1
    if s0 < 0 or s0 + 4 > n_slots:
        return -1, t
    for j in range(4):
        if filled[s0 + j] == 0:
            return -1, t
    return s0, t


@_jit
def etd2rk_step(x, v, values, slopes, angles_store, t_filled, P, E, Q, p_filled, grid, dims, vel, max2, out):
    """One ETD2RK step of the tabulated non-linear system; the new state goes to ``out``.

    ``grid = (q0, dq)``, ``dims = (k_lo, k_hi, n_period or 0, n_slots_terms, n_slots_props, n,
    n_u, n_in, c_c, c_K, c_Gy, c_D, width)``. Returns :data:`OK`, or 1 when a cell is
    missing, ``q`` is off the tables or the state left ``|x|^2 <= max2`` (the caller
    then runs the Python step, which fills the cell or raises).
    """
    q0, dq = grid[0], grid[1]
    k_lo, k_hi, n_period, ns_t, ns_p = dims[0], dims[1], dims[2], dims[3], dims[4]
    n, nu, n_in, cz, ck, cg, cd, width = dims[5], dims[6], dims[7], dims[8], dims[9], dims[10], \
        dims[11], dims[12]
    N = 2 * n
    qi = n + nu
    m = vel.shape[0]
    z = np.empty(width)
    fz = np.empty(n)
    f = np.empty(N)
    xt = np.empty(N)
    ft = np.empty(N)
    pf = np.empty(N)
    ef = np.empty(N)
    a = np.empty(N)
    ang = np.empty(m)
    d1 = np.empty(m)
    d2 = np.empty(m)
    q = x[qi]
    s_t, t = _term_cell(q, q0, dq, k_lo, k_hi, n_period, ns_t, t_filled)
    s_p, tp = _prop_cell(q, q0, dq, k_lo, n_period, ns_p, p_filled)
    if s_t < 0 or s_p < 0:
        return 1
    _rhs(x, v, s_t, t, values, slopes, n, nu, n_in, cz, ck, cg, cd, width, z, fz, f)
    _angle_jet(s_t, t, dq, angles_store, ang, d1, d2)
    _to_frame(x, f, ang, d1, d2, vel, n, nu, xt, ft)
    wp = _catmull_rom(tp)
    _apply(P, s_p, wp, ft, pf)
    _apply(E, s_p, wp, ft, ef)
    at = xt
    sq = 0.0
    for i in range(N):
        at[i] = xt[i] + pf[i]
        sq += at[i] * at[i]
    if not sq <= max2:
        return 1
    s_a, ta = _term_cell(at[qi], q0, dq, k_lo, k_hi, n_period, ns_t, t_filled)
    if s_a < 0:
        return 1
    _angle_jet(s_a, ta, dq, angles_store, ang, d1, d2)
    _from_frame(at, ang, d1, vel, n, nu, a)
    _rhs(a, v, s_a, ta, values, slopes, n, nu, n_in, cz, ck, cg, cd, width, z, fz, f)
    fta = pf                                             # reuse: pf is no longer needed
    _to_frame(a, f, ang, d1, d2, vel, n, nu, ft, fta)
    for i in range(N):
        fta[i] -= ef[i]
    _apply(Q, s_p, wp, fta, ef)                          # ef <- Q (f(a)~ - E f~)
    sq = 0.0
    for i in range(N):
        at[i] += ef[i]
        sq += at[i] * at[i]
    if not sq <= max2:
        return 1
    s_n, tn = _term_cell(at[qi], q0, dq, k_lo, k_hi, n_period, ns_t, t_filled)
    if s_n < 0:
        return 1
    _angle_jet(s_n, tn, dq, angles_store, ang, d1, d2)
    _from_frame(at, ang, d1, vel, n, nu, out)
    sq = 0.0
    for i in range(N):
        sq += out[i] * out[i]
    if not sq <= max2:
        return 1
    return OK


@_jit
def zoh_step(Ad, Bd, cd, x, v, max2, out):
    """``out = Ad x + Bd v + cd`` (the exact step of an affine system); False when ``|out|^2``
    exceeds ``max2`` or is not finite."""
    n = x.shape[0]
    sq = 0.0
    for i in range(n):
        acc = cd[i]
        for j in range(n):
            acc += Ad[i, j] * x[j]
        for j in range(v.shape[0]):
            acc += Bd[i, j] * v[j]
        out[i] = acc
        sq += acc * acc
    return sq <= max2


@_jit
def nodal_kinematics(x, x_dot, values, slopes, filled, grid, dims, dofmap, out):
    """Nodal kinematics of the state ``x`` from its term table into the rows of ``out``.

    Rows ``r``, ``S``, ``dS/dq``, ``b``, ``b_dot`` and, when ``out`` has six rows, ``b_ddot`` from
    the state derivative ``x_dot`` (see :meth:`~flexmech_ros.core.tables.TermTable.nodal`).
    ``grid``, ``dims``: of :class:`TermKernels`; ``dofmap`` (n_full,): the independent elastic
    DOF of each nodal DOF, -1 for none (``P`` as an index). Returns :data:`OK`, or 1 when the
    cell of ``q`` is not filled or off the table.
    """
    n, nu = dims[4], dims[5]
    s0, t = _term_cell(x[n + nu], grid[0], grid[1], dims[0], dims[1], dims[2], dims[3], filled)
    if s0 < 0:
        return 1
    _cell_jet(values, slopes, s0, t, grid[1], dims[12], out)
    qd, qdd = x[nu], x_dot[nu]
    accelerations = out.shape[0] > 5
    for i in range(out.shape[1]):
        d = dofmap[i]
        u, ud, udd = 0.0, 0.0, 0.0
        if d >= 0:
            u, ud, udd = x[n + d], x[d], x_dot[d]
        out[3, i] = out[0, i] + u
        out[4, i] = out[1, i] * qd + ud
        if accelerations:
            out[5, i] = out[1, i] * qdd + out[2, i] * qd * qd + udd
    return OK


@_jit
def state_derivative(x, v, values, slopes, filled, grid, dims, out):
    """``x_dot`` of the tabulated non-linear system (:meth:`NonlinearSystem.rhs` without geometric
    stiffening) into ``out``; returns :data:`OK`, or 1 when the cell of ``q`` is not filled."""
    n, nu, width = dims[4], dims[5], dims[11]
    s0, t = _term_cell(x[n + nu], grid[0], grid[1], dims[0], dims[1], dims[2], dims[3], filled)
    if s0 < 0:
        return 1
    _rhs(x, v, s0, t, values, slopes, n, nu, dims[6], dims[7], dims[8], dims[9], dims[10], width,
         np.empty(width), np.empty(n), out)
    return OK


@_jit
def _direction(r, d):
    """``(cos, sin)`` of the ERLS angle of the element with the DOFs ``d`` (6,)."""
    dx = r[d[3]] - r[d[0]]
    dy = r[d[4]] - r[d[1]]
    h = math.hypot(dx, dy)
    return dx / h, dy / h


@_jit
def strain_truth(r, u, dofs, weights, out):
    """Every gauge's ``[cos, sin, 1] @ weights @ u_e`` into ``out`` (n_g, 1) (see
    :meth:`SensorSuite._strain_truth`)."""
    for i in range(dofs.shape[0]):
        d = dofs[i]
        c, s = _direction(r, d)
        acc = 0.0
        for j in range(6):
            acc += (c * weights[i, 0, j] + s * weights[i, 1, j] + weights[i, 2, j]) * u[d[j]]
        out[i, 0] = acc


@_jit
def accel_truth(r, u, bdd, bd, dofs, weights, gravity_local, out):
    """Every accelerometer's ``[a_x, a_y, omega_z]`` into ``out`` (n_a, 3) (see
    :meth:`SensorSuite._accel_truth`; ``weights`` (n_a, 3, 4, 18) act on
    ``[u_e, bdd_e, bd_e]``)."""
    for i in range(dofs.shape[0]):
        d = dofs[i]
        c, s = _direction(r, d)
        q0 = q1 = q2 = q3 = 0.0
        for j in range(18):
            src = u if j < 6 else (bdd if j < 12 else bd)
            e = src[d[j % 6]]
            q0 += (c * weights[i, 0, 0, j] + s * weights[i, 1, 0, j] + weights[i, 2, 0, j]) * e
            q1 += (c * weights[i, 0, 1, j] + s * weights[i, 1, 1, j] + weights[i, 2, 1, j]) * e
            q2 += (c * weights[i, 0, 2, j] + s * weights[i, 1, 2, j] + weights[i, 2, 2, j]) * e
            q3 += (c * weights[i, 0, 3, j] + s * weights[i, 1, 3, j] + weights[i, 2, 3, j]) * e
        fx = q0 - (c * gravity_local[0, 0] + s * gravity_local[1, 0])
        fy = q1 - (c * gravity_local[0, 1] + s * gravity_local[1, 1])
        cw, sw = math.cos(q2), math.sin(q2)
        out[i, 0] = cw * fx + sw * fy
        out[i, 1] = cw * fy - sw * fx
        out[i, 2] = q3


# -- the sensors' step: sampling, errors, queueing and release in one call --------------------
#: Statuses of :func:`sense_kin` and :func:`sense_state` below 0 (>= 0: the records written).
#: Before any change of state: a group due to sample has used its block of noise
#: (:data:`SENSE_REFILL`), a group's queue is full (:data:`SENSE_FULL`), the cell of ``q`` is
#: not filled (:data:`SENSE_NO_CELL`). ``SENSE_NONFINITE - g``: group ``g`` sampled a
#: non-finite value (the groups before it sampled, nothing was released).
SENSE_REFILL, SENSE_FULL, SENSE_NO_CELL, SENSE_NONFINITE = -1, -2, -3, -4
#: Columns of the group table ``gi`` (G, 14): kind, steps per sample, steps of delay, first
#: channel row, channels, width, first noise column, counting encoders; then the state:
#: noise rows drawn, queue head and length, a value released since the reset, samples since
#: the reset (encoders), a fault set.
(G_KIND, G_EVERY, G_LAG, G_C0, G_N, G_WIDTH, G_NOISE, G_COUNTED, G_DRAWN, G_HEAD, G_COUNT,
 G_LAST, G_I, G_FAULTED) = range(14)
#: Columns of the channel table ``ci`` (N, 3): index of its true value (encoders: the joint),
#: fault mode, velocity window (encoders).
C_TRUTH, C_MODE, C_WINDOW = range(3)
#: Rows of the channel floats ``cf`` (N, 7, 3): bias, sigma, quantization, fault offset, last
#: released value, the sample being taken, ``(angle0, resolution, window time)`` (encoders).
F_BIAS, F_SIGMA, F_QUANT, F_OFFSET, F_LAST, F_SAMPLE, F_ENC = range(7)
_F_DEAD, _F_STUCK = 1, 2          # as sampling.FAULTS


#: Entries of the header of the sensors' integer buffer (its first :data:`SENSE_HEADER`):
#: groups, channels, gauges, accelerometers, width of the encoders' count rings, noise
#: columns, queue slots, noise rows.
H_GROUPS, H_CHANNELS, H_GAUGES, H_ACCELS, H_RING, H_COLS, H_SLOTS, H_BLOCK = range(8)
SENSE_HEADER = 8


def sense_layout(header):
    """The arrays of the sensors' integer and float buffers, in order: two lists of ``(name,
    shape)`` (the integers after the header). :func:`_sense_unpack` reads them so.

    Integers: the group table ``gi``, the channel table ``ci``, the gauges' and the
    accelerometers' element DOFs, ``misc`` (the next step to call), the queues' sample steps
    ``fstep`` (slots, groups) and the release records ``recs``. Floats: the channel floats
    ``cf``, the encoders' count rings ``history``, the gauges' and accelerometers' weights,
    gravity in the element frame, the noise blocks, the queues' values ``fval``.
    """
    G, N, NG, NA, H, COLS, C, B = (int(v) for v in header[:SENSE_HEADER])
    ints = [("gi", (G, 14)), ("ci", (N, 3)), ("gdofs", (NG, 6)), ("adofs", (NA, 6)),
            ("misc", (1,)), ("fstep", (C, G)), ("recs", (C * G, 4))]
    floats = [("cf", (N, 7, 3)), ("history", (N, H)), ("gweights", (NG, 3, 6)),
              ("aweights", (NA, 3, 4, 18)), ("gravity", (2, 2)), ("noise", (B, COLS)),
              ("fval", (C, N, 3))]
    return ints, floats


@_jit
def _sense_unpack(ib, fb):
    """The arrays of :func:`sense_layout` as views of the buffers ``ib``, ``fb``."""
    G, N, NG, NA, H, COLS, C, B = ib[0], ib[1], ib[2], ib[3], ib[4], ib[5], ib[6], ib[7]
    o = SENSE_HEADER
    gi = ib[o:o + G * 14].reshape((G, 14))
    o += G * 14
    ci = ib[o:o + N * 3].reshape((N, 3))
    o += N * 3
    gdofs = ib[o:o + NG * 6].reshape((NG, 6))
    o += NG * 6
    adofs = ib[o:o + NA * 6].reshape((NA, 6))
    o += NA * 6
    misc = ib[o:o + 1]
    o += 1
    fstep = ib[o:o + C * G].reshape((C, G))
    o += C * G
    recs = ib[o:o + C * G * 4].reshape((C * G, 4))
    o = 0
    cf = fb[o:o + N * 21].reshape((N, 7, 3))
    o += N * 21
    history = fb[o:o + N * H].reshape((N, H))
    o += N * H
    gw = fb[o:o + NG * 18].reshape((NG, 3, 6))
    o += NG * 18
    aw = fb[o:o + NA * 216].reshape((NA, 3, 4, 18))
    o += NA * 216
    gravity = fb[o:o + 4].reshape((2, 2))
    o += 4
    noise = fb[o:o + B * COLS].reshape((B, COLS))
    o += B * COLS
    fval = fb[o:o + C * N * 3].reshape((C, N, 3))
    return gi, ci, gdofs, adofs, misc, fstep, recs, cf, history, gw, aw, gravity, noise, fval


@_jit
def _sense_check(k, gi, n_block, n_slots, need):
    """Which kinds sample at step ``k`` into ``need`` (3,), or a status that stops the step
    before any change: :data:`SENSE_REFILL`, :data:`SENSE_FULL`."""
    need[0] = need[1] = need[2] = 0
    for g in range(gi.shape[0]):
        if k % gi[g, G_EVERY] == 0:
            if gi[g, G_DRAWN] >= n_block:
                return SENSE_REFILL
            if gi[g, G_COUNT] >= n_slots:
                return SENSE_FULL
            need[gi[g, G_KIND]] = 1
    return 0


@_jit
def _sense_rest(k, pos, vel, gt, at, gi, ci, cf, history, noise, fval, fstep, out, recs, misc):
    """Sample the groups due at ``k`` from the true values (encoders: ``pos``, ``vel`` at their
    joint; gauges ``gt`` (n_g, 1); accelerometers ``at`` (n_a, 3)), queue the samples, release
    the due ones (faults applied) into ``out`` in (stamp, group) order, channel by channel,
    one record ``(step, kind, group, first index in out)`` each in ``recs``; ``misc[0]``: the
    next step at which a group samples or a sample is due. Returns the records, or
    ``SENSE_NONFINITE - g``."""
    n_slots = fval.shape[0]
    m = history.shape[1]
    n_groups = gi.shape[0]
    misc[0] = 0
    for g in range(n_groups):
        if k % gi[g, G_EVERY] != 0:
            continue
        kind, c0, n, w = gi[g, G_KIND], gi[g, G_C0], gi[g, G_N], gi[g, G_WIDTH]
        row, off = gi[g, G_DRAWN], gi[g, G_NOISE]
        gi[g, G_DRAWN] = row + 1
        for c in range(c0, c0 + n):
            t = ci[c, C_TRUTH]
            for j in range(w):
                if kind == 0:
                    tv = pos[t] if j == 0 else vel[t]
                elif kind == 1:
                    tv = gt[t, 0]
                else:
                    tv = at[t, j]
                v = tv + cf[c, F_BIAS, j] + cf[c, F_SIGMA, j] * noise[row, off + (c - c0) * w + j]
                q = cf[c, F_QUANT, j]
                cf[c, F_SAMPLE, j] = q * np.rint(v / q) if q > 0.0 else v
        if gi[g, G_COUNTED] != 0:
            i = gi[g, G_I] + 1
            gi[g, G_I] = i
            for c in range(c0, c0 + n):
                a0, res, span = cf[c, F_ENC, 0], cf[c, F_ENC, 1], cf[c, F_ENC, 2]
                counts = np.floor((cf[c, F_SAMPLE, 0] - a0) / res)     # a float: NaN stays NaN
                history[c, i % m] = counts
                cf[c, F_SAMPLE, 0] = a0 + counts * res
                cf[c, F_SAMPLE, 1] = (counts - history[c, (i - ci[c, C_WINDOW]) % m]) * res / span
        for c in range(c0, c0 + n):
            for j in range(w):
                if not math.isfinite(cf[c, F_SAMPLE, j]):
                    return SENSE_NONFINITE - g
        slot = (gi[g, G_HEAD] + gi[g, G_COUNT]) % n_slots
        for c in range(c0, c0 + n):
            for j in range(w):
                fval[slot, c, j] = cf[c, F_SAMPLE, j]
        fstep[slot, g] = k
        gi[g, G_COUNT] += 1
    n_rec = 0
    o = 0
    while True:
        best, bs = -1, 0
        for g in range(n_groups):
            if gi[g, G_COUNT] > 0:
                s = fstep[gi[g, G_HEAD], g]
                if s + gi[g, G_LAG] <= k and (best < 0 or s < bs):
                    best, bs = g, s
        if best < 0:
            break
        g = best
        h, c0, n, w = gi[g, G_HEAD], gi[g, G_C0], gi[g, G_N], gi[g, G_WIDTH]
        faulted, has_last = gi[g, G_FAULTED] != 0, gi[g, G_LAST] != 0
        recs[n_rec, 0], recs[n_rec, 1], recs[n_rec, 2], recs[n_rec, 3] = bs, gi[g, G_KIND], g, o
        for c in range(c0, c0 + n):
            mode = ci[c, C_MODE]
            for j in range(w):
                v = fval[h, c, j]
                if faulted:
                    v = v + cf[c, F_OFFSET, j]
                    if mode == _F_DEAD:
                        v = 0.0
                    elif mode == _F_STUCK and has_last:
                        v = cf[c, F_LAST, j]
                cf[c, F_LAST, j] = v
                out[o] = v
                o += 1
        gi[g, G_LAST] = 1
        n_rec += 1
        gi[g, G_HEAD] = (h + 1) % n_slots
        gi[g, G_COUNT] -= 1
    nxt = k + 1
    first = True
    for g in range(n_groups):
        e = gi[g, G_EVERY]
        cand = (k // e + 1) * e
        if gi[g, G_COUNT] > 0:
            due = fstep[gi[g, G_HEAD], g] + gi[g, G_LAG]
            if due < cand:
                cand = due
        if first or cand < nxt:
            nxt, first = cand, False
    misc[0] = nxt
    return n_rec


@_jit
def sense_kin(k, r, u, bd, bdd, pos, vel, ibuf, fbuf, out):
    """The sensors' step ``k`` from the kinematics ``r``, ``u``, ``bd``, ``bdd``, ``pos``, ``vel``
    (see :meth:`SensorSuite.update`) and their buffers (:func:`sense_layout`): true values of
    the kinds that sample (gauges as :func:`strain_truth`, accelerometers as
    :func:`accel_truth`), then :func:`_sense_rest`."""
    gi, ci, gdofs, adofs, misc, fstep, recs, cf, history, gw, aw, gravity, noise, fval = \
        _sense_unpack(ibuf, fbuf)
    need = np.zeros(3, np.int64)
    status = _sense_check(k, gi, noise.shape[0], fval.shape[0], need)
    if status < 0:
        return status
    gt = np.empty((gdofs.shape[0], 1))
    at = np.empty((adofs.shape[0], 3))
    if need[1] != 0:
        strain_truth(r, u, gdofs, gw, gt)
    if need[2] != 0:
        accel_truth(r, u, bdd, bd, adofs, aw, gravity, at)
    return _sense_rest(k, pos, vel, gt, at, gi, ci, cf, history, noise, fval, fstep, out, recs,
                       misc)


@_jit
def sense_state(k, r, b, bd, pos, vel, x, tau, disturbance, values, slopes, filled, grid, dims,
                dofmap, ibuf, fbuf, out):
    """:func:`sense_kin` from the plant's state: ``u = b - r``, and, when an accelerometer
    samples, ``bdd`` from the state derivative under ``tau + disturbance``
    (:func:`state_derivative`, :func:`nodal_kinematics` on the term table, as
    :meth:`~flexmech_ros.core.plant.Plant.kinematics`); :data:`SENSE_NO_CELL` when its cell is
    not filled."""
    gi, ci, gdofs, adofs, misc, fstep, recs, cf, history, gw, aw, gravity, noise, fval = \
        _sense_unpack(ibuf, fbuf)
    need = np.zeros(3, np.int64)
    status = _sense_check(k, gi, noise.shape[0], fval.shape[0], need)
    if status < 0:
        return status
    nf = r.shape[0]
    gt = np.empty((gdofs.shape[0], 1))
    at = np.empty((adofs.shape[0], 3))
    if need[1] != 0 or need[2] != 0:
        u = np.empty(nf)
        for i in range(nf):
            u[i] = b[i] - r[i]
        if need[2] != 0:
            v = np.empty(tau.shape[0])
            for i in range(tau.shape[0]):
                v[i] = tau[i] + disturbance[i]
            x_dot = np.empty(2 * dims[4])
            if state_derivative(x, v, values, slopes, filled, grid, dims, x_dot) != OK:
                return SENSE_NO_CELL
            jet = np.empty((6, nf))
            if nodal_kinematics(x, x_dot, values, slopes, filled, grid, dims, dofmap, jet) != OK:
                return SENSE_NO_CELL
            accel_truth(r, u, jet[5], bd, adofs, aw, gravity, at)
        if need[1] != 0:
            strain_truth(r, u, gdofs, gw, gt)
    return _sense_rest(k, pos, vel, gt, at, gi, ci, cf, history, noise, fval, fstep, out, recs,
                       misc)


# -- the motor drives' step ------------------------------------------------------------------
#: Columns of the drives' parameters (n_in, 8): torque constant, current limit, mean and end
#: factors of the current's decay over a step, viscous and Coulomb friction, command delay
#: [steps], physics step [s].
D_KT, D_IMAX, D_MEAN, D_DECAY, D_VISCOUS, D_COULOMB, D_DELAY, D_H = range(8)


@_jit_exact
def drive_step(command, rate, dofs, inertia, params, line, k, current, out):
    """One step of every drive (see :mod:`~flexmech_ros.core.drive`): the ``command`` (n_in,)
    into row ``k mod`` of the delay ``line``, then per input the delayed current reference,
    the exact current loop (``current`` updated), the motor torque and the friction at the
    joint's rate: ``rate[dofs[j]] + 0.0`` (the nodal rates and the DOF ``B`` selects), or
    ``rate[j]`` when ``dofs`` is empty. Rows of ``out`` (3, n_in): the torque on the joints,
    the motor torques, the frictions. Python's ``min``/``max`` as comparisons, in their order."""
    n_line = line.shape[0]
    for j in range(command.shape[0]):
        line[k % n_line, j] = command[j]
    for j in range(command.shape[0]):
        kt, i_max, mean, decay = params[j, D_KT], params[j, D_IMAX], params[j, D_MEAN], \
            params[j, D_DECAY]
        b, fc, d, h = params[j, D_VISCOUS], params[j, D_COULOMB], int(params[j, D_DELAY]), \
            params[j, D_H]
        delayed = line[(k - d) % n_line, j] if k >= d else 0.0
        i_ref = delayed / kt
        lo = -i_max
        if lo > i_ref:                     # max(i_ref, -i_max)
            i_ref = lo
        if i_max < i_ref:                  # min(., i_max)
            i_ref = i_max
        i = current[j]
        current[j] = i_ref + (i - i_ref) * decay
        tau_m = kt * (i_ref + (i - i_ref) * mean)
        w = rate[dofs[j]] + 0.0 if dofs.shape[0] > 0 else rate[j]
        stop = inertia[j] * w / h + tau_m - b * w
        lo = -fc
        if lo > stop:
            stop = lo
        if fc < stop:
            stop = fc
        friction = b * w + stop
        out[0, j] = tau_m - friction
        out[1, j] = tau_m
        out[2, j] = friction


def _warm_step():
    f8, i8 = np.float64, np.int64
    one, f4 = np.zeros((1, 1, 1)), np.float32
    etd2rk_step(np.zeros(2), np.zeros(1), one[0], one[0].astype(f4), one, np.zeros(1, np.uint8),
                one, one.astype(f4), one.astype(f4), np.zeros(1, np.uint8), np.array([0.0, 0.01], f8),
                np.zeros(13, i8), np.zeros((0, 2), i8), 1.0, np.zeros(2))


def _warm_zoh():
    zoh_step(np.zeros((1, 1)), np.zeros((1, 1)), np.zeros(1), np.zeros(1), np.zeros(1), 1.0, np.zeros(1))


def _warm_nodal():
    nodal_kinematics(np.zeros(2), np.zeros(2), *_dummy_cell(), np.zeros(1, np.int64), np.zeros((5, 1)))


def _dummy_cell():
    one = np.zeros((1, 1, 1))
    return (one[0], one[0].astype(np.float32), np.zeros(1, np.uint8), np.array([0.0, 0.01]),
            np.zeros(13, np.int64))


def _warm_sensors():
    i8, cell = np.int64, _dummy_cell()
    state_derivative(np.zeros(2), np.zeros(1), *cell, np.zeros(2))
    vec, none = np.zeros(1), np.zeros((0, 6), i8)
    strain_truth(vec, vec, none, np.zeros((0, 3, 6)), np.zeros((0, 1)))
    accel_truth(vec, vec, vec, vec, none, np.zeros((0, 3, 4, 18)), np.zeros((2, 2)),
                np.zeros((0, 3)))
    ibuf = np.zeros(SENSE_HEADER + 1, i8)         # no groups, no channels: misc only
    ibuf[H_BLOCK] = 1
    sense_kin(1, vec, vec, vec, vec, vec, vec, ibuf, np.zeros(4), np.zeros(0))
    sense_state(1, vec, vec, vec, vec, vec, np.zeros(2), vec, vec, *cell[:3], cell[3], cell[4],
                np.zeros(1, i8), ibuf, np.zeros(4), np.zeros(0))


def _warm_drive():
    vec = np.zeros(1)
    drive_step(vec, vec, np.zeros(0, np.int64), vec, np.ones((1, 8)), np.zeros((1, 1)), 0, vec,
               np.zeros((3, 1)))


#: Compile (or load) each group's kernels for the argument types of the tables, sensors and
#: drives, on dummies: a plant's first step must not wait for the compiler.
_WARM_UP = {"step": _warm_step, "zoh": _warm_zoh, "nodal": _warm_nodal, "sensors": _warm_sensors,
            "drive": _warm_drive}


class CompiledStep:
    """:func:`etd2rk_step` bound to a system's term and propagator tables.

    ``step(x, v)`` returns the new state, or None when the Python step must run (a cell to
    fill, ``q`` off the tables, divergence).
    """

    def __init__(self, system, propagators, max_state):
        self.system = system
        self.terms = system.table
        self.props = propagators
        self.max2 = float(max_state) ** 2
        rot = system.rotation
        model = system.model
        cols = self.terms._columns
        g = self.terms.grid
        self.vel = np.ascontiguousarray(rot.vel, dtype=np.int64)
        self.grid = np.array([g.q0, g.dq])
        self._head = [g.k_lo, g.k_hi, g.n_period or 0]
        self._tail = [model.n, model.n_u, model.n_in, cols["c"].start, cols["K"].start,
                      cols["Gy"].start, cols["D"].start, self.terms.force_width]
        self._bound = None
        #: Steps handed back to the Python step (cells to fill, off the tables, divergence).
        self.fallbacks = 0

    def _bind(self):
        t, p = self.terms, self.props
        if t._stores is None or p._stores is None:
            return False
        dims = np.array(self._head + [t._n_slots, p._n_slots] + self._tail, dtype=np.int64)
        stores = (*t._stores, *p._stores)
        if not all(s.flags.c_contiguous for s in stores):
            return False
        # the fill masks are views of the tables' bytearrays: cells filled later are seen
        self._bound = (stores, dims, np.frombuffer(t._filled, dtype=np.uint8),
                       np.frombuffer(p._filled, dtype=np.uint8), t._stores, p._stores)
        return True

    def step(self, x, v):
        """The new state, or None (the Python step must run)."""
        b = self._bound
        if b is None or b[4] is not self.terms._stores or b[5] is not self.props._stores:
            if not self._bind():
                self.fallbacks += 1
                return None
            b = self._bound
        (values, slopes, angles, P, E, Q), dims, tf, pf = b[:4]
        out = np.empty_like(x)
        status = etd2rk_step(x, np.asarray(v, dtype=float), values, slopes, angles, tf, P, E, Q, pf,
                             self.grid, dims, self.vel, self.max2, out)
        if status != OK:
            self.fallbacks += 1
            return None
        return out


class TermKernels:
    """The compiled evaluations on one :class:`~flexmech_ros.core.tables.TermTable`:
    :func:`nodal_kinematics` and :func:`state_derivative`.

    Each returns None, and the caller takes the numpy path, when the kernels are not compiled
    (:func:`available` has not run: this class never compiles), when the cell of ``q`` is not
    filled yet, or (:meth:`rhs`) when the model has geometric stiffening.
    """

    def __init__(self, table):
        self.table = table
        model, cols, g = table.model, table._columns, table.grid
        self.grid = np.array([g.q0, g.dq])
        #: ``(k_lo, k_hi, n_period or 0, n_slots, n, n_u, n_in, c_c, c_K, c_Gy, c_D, width,
        #: offset of r)``.
        self.dims = np.array([g.k_lo, g.k_hi, g.n_period or 0, table._n_slots, model.n, model.n_u,
                              model.n_in, cols["c"].start, cols["K"].start, cols["Gy"].start,
                              cols["D"].start, table.force_width, table._slices["r"][0].start],
                             dtype=np.int64)
        self.dofmap = np.ascontiguousarray(model.mech.dofmap, dtype=np.int64)
        self.geometric = model.geometric
        self.n_state = 2 * model.n
        self._bound = None

    def _stores(self):
        """``(values, slopes, filled)`` of the table, or None (not compiled, nothing filled)."""
        t, b = self.table, self._bound
        if not _STATE["compiled"] or t._stores is None:
            return None
        if b is None or b[3] is not t._stores:
            values, slopes = t._stores[:2]
            if not (values.flags.c_contiguous and slopes.flags.c_contiguous):
                return None
            # the fill mask is a view of the table's bytearray: cells filled later are seen
            b = self._bound = (values, slopes, np.frombuffer(t._filled, dtype=np.uint8), t._stores)
        return b

    def nodal(self, x, x_dot=None):
        """:func:`nodal_kinematics`: shape (5, n_full), or (6, n_full) with ``x_dot``; or None."""
        b = self._stores()
        if b is None:
            return None
        out = np.empty((5 if x_dot is None else 6, len(self.dofmap)))
        status = nodal_kinematics(x, x if x_dot is None else x_dot, b[0], b[1], b[2], self.grid,
                                  self.dims, self.dofmap, out)
        return out if status == OK else None

    def rhs(self, x, v):
        """:func:`state_derivative`: ``x_dot``, shape (2 n,); or None."""
        b = self._stores()
        if b is None or self.geometric:
            return None
        out = np.empty(self.n_state)
        status = state_derivative(x, np.asarray(v, dtype=float), b[0], b[1], b[2], self.grid,
                                  self.dims, out)
        return out if status == OK else None
