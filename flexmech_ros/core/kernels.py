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
accelerations), the sensors' step (:func:`sense_kin`, :func:`sense_state`: true values,
noise, quantization, counts, queues, faults and release of every sensor that samples, in one
call, :mod:`~flexmech_ros.core.sensors`), and a plant's read of its state after each step
(:func:`read_state`: the nodal kinematics and the joints' angles and rates; :func:`read_sense`:
the same and the sensors' step on it, which the plant can undo when the step changes the state
again). :func:`drive_step` is the motor drives' step, compiled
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
def _accelerations(jet, qd, qdd, x_dot, dofmap, out):
    """``b_ddot = S q_ddot + dS/dq q_dot^2 + P u_ddot`` into ``out`` from the rows ``S``,
    ``dS/dq`` of ``jet`` (:func:`nodal_kinematics`) and the state derivative ``x_dot``."""
    for i in range(out.shape[0]):
        d = dofmap[i]
        udd = 0.0
        if d >= 0:
            udd = x_dot[d]
        out[i] = jet[1, i] * qdd + jet[2, i] * qd * qd + udd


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
    qd = x[nu]
    for i in range(out.shape[1]):
        d = dofmap[i]
        u, ud = 0.0, 0.0
        if d >= 0:
            u, ud = x[n + d], x[d]
        out[3, i] = out[0, i] + u
        out[4, i] = out[1, i] * qd + ud
    if out.shape[0] > 5:
        _accelerations(out, qd, x_dot[nu], x_dot, dofmap, out[5])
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


# -- the sensors' step: sampling, errors, queueing and release in one call --------------------
# The tables live in one integer and one float buffer (:func:`sense_layout`), read by offset:
# the kernels make no views of them (but two slices of the scratch) and allocate nothing but
# the state derivative's, so that
# the step's machine code stays small (a plant's step runs it between Python's bytecodes, whose
# working set evicts it from the instruction cache every step: in the plant's loop a kernel
# costs what its code size makes it, several times its cost in a loop of its own).
#: Statuses of :func:`sense_kin` and :func:`sense_state` below 0 (>= 0: the records released).
#: Before any change of state: a group due to sample has used its block of noise
#: (:data:`SENSE_REFILL`), a group's queue is full (:data:`SENSE_FULL`), the cell of ``q`` is
#: not filled (:data:`SENSE_NO_CELL`), the released records may not fit in what is left of the
#: release buffers (:data:`SENSE_SPILL`: take them). ``SENSE_NONFINITE - g``: group ``g``
#: sampled a non-finite value (the groups before it sampled, nothing was released).
SENSE_REFILL, SENSE_FULL, SENSE_NO_CELL, SENSE_SPILL, SENSE_NONFINITE = -1, -2, -3, -4, -5
#: Columns of the group table ``gi`` (G, 14): kind, steps per sample, steps of delay, first
#: channel row, channels, width, first noise column, counting encoders; then the state:
#: noise rows drawn, queue head and length, a value sampled since the reset, samples since
#: the reset (encoders), a fault set.
(G_KIND, G_EVERY, G_LAG, G_C0, G_N, G_WIDTH, G_NOISE, G_COUNTED, G_DRAWN, G_HEAD, G_COUNT,
 G_LAST, G_I, G_FAULTED) = range(14)
#: Columns of the channel table ``ci`` (N, 3): index of its true value (encoders: the joint),
#: fault mode, velocity window (encoders).
C_TRUTH, C_MODE, C_WINDOW = range(3)
#: Rows of the channel floats ``cf`` (N, 7, 3): bias, sigma, quantization, fault offset, last
#: sampled value (its faults applied), the sample being taken, ``(angle0, resolution, window
#: time)`` (encoders).
F_BIAS, F_SIGMA, F_QUANT, F_OFFSET, F_LAST, F_SAMPLE, F_ENC = range(7)
_F_DEAD, _F_STUCK = 1, 2          # as sampling.FAULTS
#: Entries of ``misc`` (4,): the next step to call (-1 after a reset: :func:`sense_next`), the
#: records and the values in the release buffers, the last step called at (-1: none since the
#: reset).
M_NEXT, M_NREC, M_NVAL, M_STEP = range(4)
NEVER = 2 ** 62                   # the next step to call of a suite without sensors

#: The header of the sensors' integer buffer (its first :data:`SENSE_HEADER` entries): groups,
#: channels, gauges, accelerometers, width of the encoders' count rings, noise columns, queue
#: slots, noise rows, release records and values the buffers hold, the mechanism's nodal DOFs;
#: then where each section of :func:`sense_layout` starts (the integers' in the integer buffer,
#: the floats' in the float buffer).
(H_GROUPS, H_CHANNELS, H_GAUGES, H_ACCELS, H_RING, H_COLS, H_SLOTS, H_BLOCK, H_RECORDS, H_VALUES,
 H_NFULL) = range(11)
(O_GI, O_MISC, O_FSTEP, O_CI, O_GDOFS, O_ADOFS, O_RECS, O_IUNDO, O_CF, O_HISTORY, O_FVAL, O_GW,
 O_AW, O_GRAVITY, O_NOISE, O_VALUES, O_SCRATCH, O_FUNDO) = range(11, 29)
SENSE_HEADER = 29


def sense_layout(header):
    """The sections of the sensors' integer and float buffers, in order: two lists of ``(name,
    shape)`` (the integers after the header), as the offsets ``O_...`` of the header name them.

    Integers: the group table ``gi``, ``misc`` (:data:`M_NEXT` ...), the queues' sample steps
    ``fstep`` (slots, groups), the channel table ``ci``, the gauges' and the accelerometers'
    element DOFs, the release records ``recs`` (``[step, kind, group, offset in values,
    step released]``).
    Floats: the channel floats ``cf``, the encoders' count rings ``history``, the queues' values
    ``fval``, the gauges' and accelerometers' weights, gravity in the element frame, the noise
    blocks, the released ``values``, a scratch of the true values (gauges, then accelerometers
    by three) and of ``u``, ``b_ddot``. Each buffer ends with its ``undo`` section: a copy of
    what a step changes, its first sections (:func:`sense_undo`).
    """
    G, N, NG, NA, H, COLS, C, B, R, V, NF = (int(v) for v in header[:O_GI])
    ints = [("gi", (G, 14)), ("misc", (4,)), ("fstep", (C, G)), ("ci", (N, 3)),
            ("gdofs", (NG, 6)), ("adofs", (NA, 6)), ("recs", (R, 5)),
            ("int_undo", (G * 14 + 4 + C * G,))]
    floats = [("cf", (N, 7, 3)), ("history", (N, H)), ("fval", (C, N, 3)),
              ("gweights", (NG, 3, 6)), ("aweights", (NA, 3, 4, 18)), ("gravity", (2, 2)),
              ("noise", (B, COLS)), ("values", (V,)), ("scratch", (NG + 3 * NA + 2 * NF,)),
              ("float_undo", (N * 21 + N * H + C * N * 3,))]
    return ints, floats


def sense_header(sizes):
    """The integer buffer's header from the sizes (its first entries, up to ``H_NFULL``): the
    sizes and the offsets of :func:`sense_layout`'s sections; and the buffers' lengths."""
    ints, floats = sense_layout(sizes)
    starts, total = [], [SENSE_HEADER, 0]
    for b, sections in enumerate((ints, floats)):
        for _, shape in sections:
            starts.append(total[b])
            total[b] += math.prod(shape)
    return [int(v) for v in sizes[:O_GI]] + starts, total


@_jit
def _move(buf, i, j, n, forth):
    """``buf[j:j + n] = buf[i:i + n]`` (``forth``), or back."""
    if not forth:
        i, j = j, i
    for m in range(n):
        buf[j + m] = buf[i + m]


@_jit
def sense_undo(ib, fb, save):
    """Copy what a sensors' step changes (the integers ``gi``, ``misc``, ``fstep``; the floats
    ``cf``, ``history``, ``fval``) into the buffers' ``undo`` sections (``save``), or back."""
    G, N, H, C = ib[H_GROUPS], ib[H_CHANNELS], ib[H_RING], ib[H_SLOTS]
    _move(ib, ib[O_GI], ib[O_IUNDO], G * 14 + 4 + C * G, save)
    _move(fb, ib[O_CF], ib[O_FUNDO], N * 21 + N * H + C * N * 3, save)


@_jit
def sense_next(k, ib):
    """The next step to call the sensors at; after a reset (``misc`` says -1), the first step
    from ``k`` on at which a group samples, kept in ``misc``."""
    m = ib[O_MISC]
    nxt = ib[m + M_NEXT]
    if nxt < 0:
        nxt = NEVER
        for g in range(ib[H_GROUPS]):
            e = ib[ib[O_GI] + 14 * g + G_EVERY]
            first = (k + e - 1) // e * e
            if first < nxt:
                nxt = first
        ib[m + M_NEXT] = nxt
    return nxt


@_jit
def _sense_check(k, ib):
    """The kinds that sample at step ``k`` (bit ``kind`` set), or a status that stops the step
    before any change: :data:`SENSE_REFILL`, :data:`SENSE_FULL`, :data:`SENSE_SPILL`."""
    G, C, o = ib[H_GROUPS], ib[H_SLOTS], ib[O_GI]
    need = 0
    for g in range(G):
        b = o + 14 * g
        if k % ib[b + G_EVERY] == 0:
            if ib[b + G_DRAWN] >= ib[H_BLOCK]:
                return SENSE_REFILL
            if ib[b + G_COUNT] >= C:
                return SENSE_FULL
            need |= 1 << ib[b + G_KIND]
    m = ib[O_MISC]                        # room for every queued sample released at once
    if ib[m + M_NREC] + G * C > ib[H_RECORDS] or \
            ib[m + M_NVAL] + C * ib[H_CHANNELS] * 3 > ib[H_VALUES]:
        return SENSE_SPILL
    return need


@_jit
def _direction(r, ib, d):
    """``(cos, sin)`` of the ERLS angle of the element whose DOFs start at ``ib[d]``."""
    dx = r[ib[d + 3]] - r[ib[d]]
    dy = r[ib[d + 4]] - r[ib[d + 1]]
    h = math.hypot(dx, dy)
    return dx / h, dy / h


@_jit
def _strain_truth(r, u, ib, fb):
    """Every gauge's ``[cos, sin, 1] @ weights @ u_e`` into the scratch (see
    :meth:`SensorSuite._strain_truth`)."""
    od, ow, ot = ib[O_GDOFS], ib[O_GW], ib[O_SCRATCH]
    for i in range(ib[H_GAUGES]):
        d, w = od + 6 * i, ow + 18 * i
        c, s = _direction(r, ib, d)
        acc = 0.0
        for j in range(6):
            acc += (c * fb[w + j] + s * fb[w + 6 + j] + fb[w + 12 + j]) * u[ib[d + j]]
        fb[ot + i] = acc


@_jit
def _accel_truth(r, u, bdd, bd, ib, fb):
    """Every accelerometer's ``[a_x, a_y, omega_z]`` into the scratch, after the gauges' (see
    :meth:`SensorSuite._accel_truth`; its weights (n_a, 3, 4, 18) act on ``[u_e, bdd_e,
    bd_e]``)."""
    od, ow, og = ib[O_ADOFS], ib[O_AW], ib[O_GRAVITY]
    ot = ib[O_SCRATCH] + ib[H_GAUGES]
    for i in range(ib[H_ACCELS]):
        d, w = od + 6 * i, ow + 216 * i
        c, s = _direction(r, ib, d)
        q0 = q1 = q2 = q3 = 0.0
        for j in range(18):
            src = u if j < 6 else (bdd if j < 12 else bd)
            e = src[ib[d + j % 6]]
            q0 += (c * fb[w + j] + s * fb[w + 72 + j] + fb[w + 144 + j]) * e
            q1 += (c * fb[w + 18 + j] + s * fb[w + 90 + j] + fb[w + 162 + j]) * e
            q2 += (c * fb[w + 36 + j] + s * fb[w + 108 + j] + fb[w + 180 + j]) * e
            q3 += (c * fb[w + 54 + j] + s * fb[w + 126 + j] + fb[w + 198 + j]) * e
        fx = q0 - (c * fb[og] + s * fb[og + 2])
        fy = q1 - (c * fb[og + 1] + s * fb[og + 3])
        cw, sw = math.cos(q2), math.sin(q2)
        fb[ot + 3 * i] = cw * fx + sw * fy
        fb[ot + 3 * i + 1] = cw * fy - sw * fx
        fb[ot + 3 * i + 2] = q3


@_jit
def _sense_rest(k, pos, vel, ib, fb):
    """Sample the groups due at ``k`` from the true values (encoders: ``pos``, ``vel`` at their
    joint; gauges and accelerometers: the scratch), queue the samples, release the due ones
    (faults applied) in (stamp, group) order into the release buffers, channel by channel, one
    record ``(step, kind, group, offset in values, k)`` each; ``misc``: the next step at which a
    group samples or a sample is due, the released records and values, ``k``. Returns the
    records released, or ``SENSE_NONFINITE - g``."""
    G, N, H, COLS, C = ib[H_GROUPS], ib[H_CHANNELS], ib[H_RING], ib[H_COLS], ib[H_SLOTS]
    o_gi, o_ci, o_fs, om = ib[O_GI], ib[O_CI], ib[O_FSTEP], ib[O_MISC]
    o_cf, o_h, o_fv, o_t = ib[O_CF], ib[O_HISTORY], ib[O_FVAL], ib[O_SCRATCH]
    o_a = o_t + ib[H_GAUGES]
    ib[om + M_NEXT] = 0
    ib[om + M_STEP] = k
    for g in range(G):
        b = o_gi + 14 * g
        if k % ib[b + G_EVERY] != 0:
            continue
        kind, c0, n, w = ib[b + G_KIND], ib[b + G_C0], ib[b + G_N], ib[b + G_WIDTH]
        row = ib[b + G_DRAWN]
        ib[b + G_DRAWN] = row + 1
        o_n = ib[O_NOISE] + row * COLS + ib[b + G_NOISE]
        for c in range(c0, c0 + n):
            t, cb = ib[o_ci + 3 * c + C_TRUTH], o_cf + 21 * c
            for j in range(w):
                if kind == 0:
                    tv = pos[t] if j == 0 else vel[t]
                elif kind == 1:
                    tv = fb[o_t + t]
                else:
                    tv = fb[o_a + 3 * t + j]
                v = tv + fb[cb + 3 * F_BIAS + j] + fb[cb + 3 * F_SIGMA + j] * fb[o_n + (c - c0) * w + j]
                q = fb[cb + 3 * F_QUANT + j]
                fb[cb + 3 * F_SAMPLE + j] = q * np.rint(v / q) if q > 0.0 else v
        if ib[b + G_COUNTED] != 0:
            i = ib[b + G_I] + 1
            ib[b + G_I] = i
            for c in range(c0, c0 + n):
                cb, hb = o_cf + 21 * c, o_h + H * c
                a0, res, span = fb[cb + 3 * F_ENC], fb[cb + 3 * F_ENC + 1], fb[cb + 3 * F_ENC + 2]
                counts = np.floor((fb[cb + 3 * F_SAMPLE] - a0) / res)     # a float: NaN stays NaN
                fb[hb + i % H] = counts
                fb[cb + 3 * F_SAMPLE] = a0 + counts * res
                fb[cb + 3 * F_SAMPLE + 1] = (counts - fb[hb + (i - ib[o_ci + 3 * c + C_WINDOW]) % H]) \
                    * res / span
        for c in range(c0, c0 + n):
            for j in range(w):
                if not math.isfinite(fb[o_cf + 21 * c + 3 * F_SAMPLE + j]):
                    return SENSE_NONFINITE - g
        # the faults act on what is sampled from their instant on (a sample still in the
        # transport delay when one is set was taken before it)
        faulted, has_last = ib[b + G_FAULTED] != 0, ib[b + G_LAST] != 0
        slot = (ib[b + G_HEAD] + ib[b + G_COUNT]) % C
        for c in range(c0, c0 + n):
            mode, cb = ib[o_ci + 3 * c + C_MODE], o_cf + 21 * c
            for j in range(w):
                v = fb[cb + 3 * F_SAMPLE + j]
                if faulted:
                    v = v + fb[cb + 3 * F_OFFSET + j]
                    if mode == _F_DEAD:
                        v = 0.0
                    elif mode == _F_STUCK and has_last:
                        v = fb[cb + 3 * F_LAST + j]
                fb[cb + 3 * F_LAST + j] = v
                fb[o_fv + 3 * (slot * N + c) + j] = v
        ib[b + G_LAST] = 1
        ib[o_fs + slot * G + g] = k
        ib[b + G_COUNT] += 1
    n_rec, n_val = ib[om + M_NREC], ib[om + M_NVAL]
    o_r, o_v = ib[O_RECS] + 5 * n_rec, ib[O_VALUES]
    first_rec = n_rec
    while True:
        best, bs = -1, 0
        for g in range(G):
            b = o_gi + 14 * g
            if ib[b + G_COUNT] > 0:
                s = ib[o_fs + ib[b + G_HEAD] * G + g]
                if s + ib[b + G_LAG] <= k and (best < 0 or s < bs):
                    best, bs = g, s
        if best < 0:
            break
        g, b = best, o_gi + 14 * best
        h, c0, n, w = ib[b + G_HEAD], ib[b + G_C0], ib[b + G_N], ib[b + G_WIDTH]
        ib[o_r], ib[o_r + 1], ib[o_r + 2], ib[o_r + 3], ib[o_r + 4] = bs, ib[b + G_KIND], g, n_val, k
        o_r += 5
        for c in range(c0, c0 + n):
            for j in range(w):
                fb[o_v + n_val] = fb[o_fv + 3 * (h * N + c) + j]
                n_val += 1
        n_rec += 1
        ib[b + G_HEAD] = (h + 1) % C
        ib[b + G_COUNT] -= 1
    ib[om + M_NREC], ib[om + M_NVAL] = n_rec, n_val
    nxt = k + 1
    first = True
    for g in range(G):
        b = o_gi + 14 * g
        e = ib[b + G_EVERY]
        cand = (k // e + 1) * e
        if ib[b + G_COUNT] > 0:
            due = ib[o_fs + ib[b + G_HEAD] * G + g] + ib[b + G_LAG]
            if due < cand:
                cand = due
        if first or cand < nxt:
            nxt, first = cand, False
    ib[om + M_NEXT] = nxt
    return n_rec - first_rec


@_jit
def sense_kin(k, r, u, bd, bdd, pos, vel, ibuf, fbuf):
    """The sensors' step ``k`` from the kinematics ``r``, ``u``, ``bd``, ``bdd``, ``pos``, ``vel``
    (see :meth:`SensorSuite.update`) and their buffers (:func:`sense_layout`): true values of
    the kinds that sample, then :func:`_sense_rest`."""
    need = _sense_check(k, ibuf)
    if need < 0:
        return need
    if need & 2:
        _strain_truth(r, u, ibuf, fbuf)
    if need & 4:
        _accel_truth(r, u, bdd, bd, ibuf, fbuf)
    return _sense_rest(k, pos, vel, ibuf, fbuf)


@_jit
def sense_state(k, jet, pos, vel, x, v, values, slopes, filled, grid, dims, dofmap, ibuf, fbuf):
    """:func:`sense_kin` from the plant's state and its nodal kinematics ``jet`` (shape (5,
    n_full), rows ``r``, ``S``, ``dS/dq``, ``b``, ``b_dot``, as :func:`nodal_kinematics` gives
    them): ``u = b - r``, and, when an accelerometer samples, ``b_ddot = S q_ddot + dS/dq
    q_dot^2 + P u_ddot`` from the state derivative under the model's inputs ``v``
    (:func:`state_derivative` on the term table, the arithmetic of :func:`nodal_kinematics`);
    :data:`SENSE_NO_CELL` when its cell is not filled."""
    need = _sense_check(k, ibuf)
    if need < 0:
        return need
    if need & 6:
        nf = jet.shape[1]
        o = ibuf[O_SCRATCH] + ibuf[H_GAUGES] + 3 * ibuf[H_ACCELS]
        u, r = fbuf[o:o + nf], jet[0]
        for i in range(nf):
            u[i] = jet[3, i] - r[i]
        if need & 4:
            n = dims[4]
            x_dot = np.empty(2 * n)
            if state_derivative(x, v, values, slopes, filled, grid, dims, x_dot) != OK:
                return SENSE_NO_CELL
            bdd = fbuf[o + nf:o + 2 * nf]
            _accelerations(jet, x[dims[5]], x_dot[dims[5]], x_dot, dofmap, bdd)
            _accel_truth(r, u, bdd, jet[4], ibuf, fbuf)
        if need & 2:
            _strain_truth(r, u, ibuf, fbuf)
    return _sense_rest(k, pos, vel, ibuf, fbuf)


@_jit_exact
def _readout(b, bd, ri, rf, fresh, pos, vel):
    """:meth:`~flexmech_ros.core.plant.JointReadout.read` in its arithmetic: joint ``j`` reads
    ``b[ri[j, 1]] - b[ri[j, 0]]`` between links, ``b[ri[j, 0]]`` at a ground pin (``ri[j, 1] <
    0``), plus its offset ``rf[0, j]``; the turn nearest the previous angle ``rf[1, j]`` (which
    it updates), or ``fresh``: in ``[-pi, pi)``, a motor shaft (``ri[j, 2]``) its own angle."""
    for j in range(ri.shape[0]):
        ia, ib = ri[j, 0], ri[j, 1]
        if ib >= 0:
            raw = (b[ib] - b[ia]) + rf[0, j]
            vel[j] = (bd[ib] - bd[ia]) + 0.0
        else:
            raw = b[ia] + rf[0, j]
            vel[j] = bd[ia] + 0.0
        if fresh:
            p = raw if ri[j, 2] != 0 else np.remainder(raw + np.pi, 2 * np.pi) - np.pi
        else:
            prev = rf[1, j]
            p = prev + np.remainder(raw - prev + np.pi, 2 * np.pi) - np.pi
        pos[j] = p
        rf[1, j] = p


@_jit
def read_state(x, values, slopes, filled, grid, dims, dofmap, ri, rf, fresh, jet, pv):
    """What a plant reads of its state every step, in one call: the nodal kinematics
    (:func:`nodal_kinematics`, rows ``r``, ``S``, ``dS/dq``, ``b``, ``b_dot`` into ``jet``) and
    the joints' angles and rates into the rows of ``pv`` (:func:`_readout`). Returns
    :data:`OK`, or 1 (nothing changed) when the cell of ``q`` is not filled."""
    if nodal_kinematics(x, x, values, slopes, filled, grid, dims, dofmap, jet) != OK:
        return 1
    _readout(jet[3], jet[4], ri, rf, fresh, pv[0], pv[1])
    return OK


@_jit
def read_sense(x, values, slopes, filled, grid, dims, dofmap, ri, rf, fresh, jet, pv, k, v, ibuf,
               fbuf, redo):
    """:func:`read_state`, then the sensors' step ``k`` on what it read (:func:`sense_state`,
    ``v`` the model's inputs), after keeping what that changes (:func:`sense_undo`; ``redo``:
    first put back what the last call changed, the step being read again). Returns
    :data:`SENSE_NO_CELL` (nothing changed) when the cell of ``q`` is not filled; else as
    :func:`sense_state`, with nothing of the sensors changed on a negative status, and 0
    without a call when nothing samples or is due at ``k`` (``misc``: the next step to call,
    later)."""
    if read_state(x, values, slopes, filled, grid, dims, dofmap, ri, rf, fresh, jet, pv) != OK:
        return SENSE_NO_CELL
    if redo:
        sense_undo(ibuf, fbuf, False)
    sense_undo(ibuf, fbuf, True)
    if k < sense_next(k, ibuf):
        ibuf[ibuf[O_MISC] + M_STEP] = k
        return 0
    status = sense_state(k, jet, pv[0], pv[1], x, v, values, slopes, filled, grid, dims, dofmap,
                         ibuf, fbuf)
    if status < 0:
        sense_undo(ibuf, fbuf, False)
    return status


# -- the exact configuration terms: ERLS kinematics and the reduced matrices --------------------
@_jit_exact
def _lu_factor(A, piv):
    """LU with partial pivoting of ``A`` in place (``piv`` the row swaps); False when a pivot
    is exactly zero (numpy's ``solve`` raises there)."""
    n = A.shape[0]
    for k in range(n):
        p = k
        big = abs(A[k, k])
        for i in range(k + 1, n):
            if abs(A[i, k]) > big:
                big = abs(A[i, k])
                p = i
        piv[k] = p
        if big == 0.0:
            return False
        if p != k:
            for j in range(n):
                A[k, j], A[p, j] = A[p, j], A[k, j]
        for i in range(k + 1, n):
            f = A[i, k] / A[k, k]
            A[i, k] = f
            if f != 0.0:
                for j in range(k + 1, n):
                    A[i, j] -= f * A[k, j]
    return True


@_jit_exact
def _lu_solve(A, piv, B):
    """Overwrite ``B`` (n, m) with ``A^-1 B`` from :func:`_lu_factor`'s factors."""
    n, m = B.shape
    for k in range(n):
        p = piv[k]
        if p != k:
            for j in range(m):
                B[k, j], B[p, j] = B[p, j], B[k, j]
    for i in range(n):
        for k in range(i):
            f = A[i, k]
            if f != 0.0:
                for j in range(m):
                    B[i, j] -= f * B[k, j]
    for i in range(n - 1, -1, -1):
        for k in range(i + 1, n):
            f = A[i, k]
            if f != 0.0:
                for j in range(m):
                    B[i, j] -= f * B[k, j]
        for j in range(m):
            B[i, j] /= A[i, i]


@_jit_exact
def _loop_jacobian(z, J0, ccos, csin, J):
    J[:, :] = J0
    for l in range(ccos.shape[1]):
        c, s = math.cos(z[3 * l + 2]), math.sin(z[3 * l + 2])
        for i in range(ccos.shape[0]):
            J[i, 3 * l + 2] = csin[i, l] * c - ccos[i, l] * s


@_jit_exact
def erls_newton(z0, q, J0, ccos, csin, offset, q_dofs, tol, max_iter, z):
    """Newton on the loop equations from ``z0`` at ``q`` (``ErlsKinematics._newton``); the
    solution goes to ``z``. False when it does not converge within ``max_iter`` or meets an
    exactly singular loop Jacobian (the numpy path then raises the error)."""
    n_z, n_rows, n_links = z0.shape[0], ccos.shape[0], ccos.shape[1]
    z[:] = z0
    res = np.empty((n_z, 1))
    J = np.empty((n_z, n_z))
    piv = np.empty(n_z, np.int64)
    cs = np.empty(n_links)
    sn = np.empty(n_links)
    for _ in range(max_iter):
        for l in range(n_links):
            cs[l], sn[l] = math.cos(z[3 * l + 2]), math.sin(z[3 * l + 2])
        worst = 0.0
        for i in range(n_rows):
            acc = -offset[i]
            for j in range(n_z):
                acc += J0[i, j] * z[j]
            for l in range(n_links):
                acc += ccos[i, l] * cs[l] + csin[i, l] * sn[l]
            res[i, 0] = acc
            worst = max(worst, abs(acc))
        for k in range(q_dofs.shape[0]):
            d = z[q_dofs[k]] - q[k]
            res[n_rows + k, 0] = d
            worst = max(worst, abs(d))
        if worst < tol:
            return True
        _loop_jacobian(z, J0, ccos, csin, J)
        if not _lu_factor(J, piv):
            return False
        _lu_solve(J, piv, res)
        for j in range(n_z):
            z[j] -= res[j, 0]
            if not math.isfinite(z[j]):
                return False
    return False


@_jit_exact
def erls_state(z, J0, ccos, csin, n_q, ends, arms, node_l, node_s, el_link, zero_dofs, dz, ddz, r, S,
               dS, phi, dphi, check):
    """Velocity and acceleration analysis at the assembled ``z`` (``ErlsKinematics._state``):
    ``dz``, ``ddz`` (n_z, n_q[, n_q]) and the nodal ``r``, ``S``, ``dS``, the element angles
    ``phi`` and ``dphi``, into the arrays given; ``check = (smallest singular value of S0,
    max|S|)``, ``S0`` the rows of ``S`` at ``zero_dofs``. ``ends[e] = (row, link)`` of each
    loop end, ``arms[e] = (sign, arm length)``. False when the loop Jacobian is exactly
    singular."""
    n_z, n_rows = z.shape[0], ccos.shape[0]
    J = np.empty((n_z, n_z))
    piv = np.empty(n_z, np.int64)
    _loop_jacobian(z, J0, ccos, csin, J)
    if not _lu_factor(J, piv):
        return False
    dz[:, :] = 0.0
    for k in range(n_q):
        dz[n_rows + k, k] = 1.0
    _lu_solve(J, piv, dz)
    g = np.zeros((n_z, n_q * n_q))
    for e in range(ends.shape[0]):
        row, l = ends[e, 0], ends[e, 1]
        p = z[3 * l + 2]
        cx, cy = arms[e, 0] * arms[e, 1] * math.cos(p), arms[e, 0] * arms[e, 1] * math.sin(p)
        for j in range(n_q):
            for k in range(n_q):
                o = dz[3 * l + 2, j] * dz[3 * l + 2, k]
                g[row, j * n_q + k] += cx * o          # -(-gamma): the right-hand side
                g[row + 1, j * n_q + k] += cy * o
    _lu_solve(J, piv, g)
    for i in range(n_z):
        for jk in range(n_q * n_q):
            ddz[i, jk // n_q, jk % n_q] = g[i, jk]
    for nd in range(node_l.shape[0]):
        l, s = node_l[nd], node_s[nd]
        p = z[3 * l + 2]
        c, sn = math.cos(p), math.sin(p)
        r[3 * nd], r[3 * nd + 1], r[3 * nd + 2] = z[3 * l] + s * c, z[3 * l + 1] + s * sn, p
        for j in range(n_q):
            dp = dz[3 * l + 2, j]
            S[3 * nd, j] = dz[3 * l, j] - s * sn * dp
            S[3 * nd + 1, j] = dz[3 * l + 1, j] + s * c * dp
            S[3 * nd + 2, j] = dp
            for k in range(n_q):
                ddp = ddz[3 * l + 2, j, k]
                o = dp * dz[3 * l + 2, k]
                dS[3 * nd, j, k] = ddz[3 * l, j, k] - s * sn * ddp - s * c * o
                dS[3 * nd + 1, j, k] = ddz[3 * l + 1, j, k] + s * c * ddp - s * sn * o
                dS[3 * nd + 2, j, k] = ddp
    for e in range(el_link.shape[0]):
        phi[e] = z[3 * el_link[e] + 2]
        for j in range(n_q):
            dphi[e, j] = dz[3 * el_link[e] + 2, j]
    gram = np.zeros((n_q, n_q))
    for d in zero_dofs:
        for j in range(n_q):
            for k in range(n_q):
                gram[j, k] += S[d, j] * S[d, k]
    check[0] = math.sqrt(max(np.linalg.eigvalsh(gram)[0], 0.0))
    check[1] = np.abs(S).max() if S.shape[0] else 0.0
    return True


@_jit_exact
def _rotate_add(A, scale, c, s, dofs, out, B):
    """``out[dofs, dofs] += scale T^T A T`` with ``T`` the element rotation by (c, s) (its two
    2 x 2 blocks ``[[c, s], [-s, c]]`` on the nodes' translations); ``B`` (6, 6) scratch."""
    for i in range(6):                                  # B = A T
        for a in (0, 3):
            x, y = A[i, a], A[i, a + 1]
            B[i, a], B[i, a + 1], B[i, a + 2] = c * x - s * y, s * x + c * y, A[i, a + 2]
    for a in (0, 3):                                    # T^T B, added
        for j in range(6):
            x, y = B[a, j], B[a + 1, j]
            out[dofs[a], dofs[j]] += scale * (c * x - s * y)
            out[dofs[a + 1], dofs[j]] += scale * (s * x + c * y)
            out[dofs[a + 2], dofs[j]] += scale * B[a + 2, j]


@_jit_exact
def _project(X, S, dofmap, nu, out):
    """``out = W^T X``, ``W = [P, S]``: the P rows gather by ``dofmap``."""
    out[:, :] = 0.0
    nf, m = X.shape
    for i in range(nf):
        d = dofmap[i]
        if d >= 0:
            for j in range(m):
                out[d, j] += X[i, j]
    for k in range(S.shape[1]):
        for i in range(nf):
            sk = S[i, k]
            if sk != 0.0:
                for j in range(m):
                    out[nu + k, j] += sk * X[i, j]


@_jit_exact
def _times_p(X, dofmap, nu, out):
    """``out = X P``."""
    out[:, :] = 0.0
    for j in range(X.shape[1]):
        d = dofmap[j]
        if d >= 0:
            for i in range(X.shape[0]):
                out[i, d] += X[i, j]


@_jit_exact
def config_terms(phi, dphi, S, dS, Ml, Kl, Gl, edofs, lumped, dofmap, load, gravity, alpha, beta,
                 Mr, Minv, g, B, c, Gy, D, K, Mg):
    """The reduced matrices of ``FlexibleModel.terms`` at one ERLS state, into the arrays given;
    ``dS`` of shape (n_full, n_q^2). False when ``Mr = W^T M W`` is not positive definite
    (``Minv`` is then not computed: numpy's inverse takes over)."""
    nf, n_q = S.shape
    n = Mr.shape[0]
    nu = n - n_q
    Mf = np.zeros((nf, nf))
    Kf = np.zeros((nf, nf))
    Gf = np.zeros((n_q, nf, nf))
    scratch = np.empty((6, 6))
    for e in range(phi.shape[0]):
        ce, se = math.cos(phi[e]), math.sin(phi[e])
        dofs = edofs[e]
        _rotate_add(Ml[e], 1.0, ce, se, dofs, Mf, scratch)
        _rotate_add(Kl[e], 1.0, ce, se, dofs, Kf, scratch)
        for k in range(n_q):
            _rotate_add(Gl[e], dphi[e, k], ce, se, dofs, Gf[k], scratch)
    for i in range(nf):
        Mf[i, i] += lumped[i]
    MW = np.empty((nf, n))                              # M W
    _times_p(Mf, dofmap, nu, MW[:, :nu])
    X = np.zeros((nf, n_q * n_q + 1 + n_q))             # M S, M dS, M g
    for i in range(nf):
        for j in range(nf):
            m = Mf[i, j]
            if m != 0.0:
                for k in range(n_q):
                    X[i, k] += m * S[j, k]
                for k in range(n_q * n_q):
                    X[i, n_q + k] += m * dS[j, k]
                X[i, n_q + n_q * n_q] += m * gravity[j]
    for i in range(nf):
        for k in range(n_q):
            MW[i, nu + k] = X[i, k]
        Mg[i] = X[i, n_q + n_q * n_q]
    _project(MW, S, dofmap, nu, Mr)
    out = np.empty((n, X.shape[1]))
    _project(X, S, dofmap, nu, out)
    for i in range(n):
        g[i] = out[i, n_q + n_q * n_q]
        for k in range(n_q * n_q):
            c[i, k] = out[i, n_q + k]
    _project(load, S, dofmap, nu, B)
    KP = np.empty((nf, nu))
    _times_p(Kf, dofmap, nu, KP)
    _project(KP, S, dofmap, nu, K)
    for i in range(nf):                                 # (alpha M + beta K) P
        for j in range(nu):
            KP[i, j] = alpha * MW[i, j] + beta * KP[i, j]
    _project(KP, S, dofmap, nu, D)
    part = np.empty((n, nu))
    for k in range(n_q):
        _times_p(Gf[k], dofmap, nu, KP)
        _project(KP, S, dofmap, nu, part)
        Gy[:, k * nu:(k + 1) * nu] = part
    return _spd_inverse(Mr, Minv)


@_jit_exact
def _cholesky(A, L):
    """Lower Cholesky factor of ``A`` into ``L``; False when ``A`` is not positive definite."""
    n = A.shape[0]
    L[:, :] = 0.0
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        L[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            acc = A[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / L[j, j]
    return True


@_jit_exact
def _lower_inverse(L, Li):
    n = L.shape[0]
    Li[:, :] = 0.0
    for j in range(n):
        Li[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            acc = 0.0
            for k in range(j, i):
                acc -= L[i, k] * Li[k, j]
            Li[i, j] = acc / L[i, i]


@_jit_exact
def _spd_inverse(A, out):
    """``out = A^-1`` of a symmetric positive definite ``A``; False when it is not one."""
    n = A.shape[0]
    L, Li = np.empty((n, n)), np.empty((n, n))
    if not _cholesky(A, L):
        return False
    _lower_inverse(L, Li)
    for i in range(n):
        for j in range(i + 1):
            acc = 0.0
            for k in range(i, n):
                acc += Li[k, i] * Li[k, j]
            out[i, j] = acc
            out[j, i] = acc
    return True


@_jit_exact
def modal_basis(Mr, Kuu, D, h, degree, theta, Phi, G, blocks):
    """The modes of :class:`~flexmech_ros.core.integration.Modes`: ``Phi`` (``M_r``-orthonormal,
    ``K phi = omega^2 M_r phi``), ``G = Phi^-1`` and each mode's phi functions (:func:`modal_phis`,
    damping the diagonal of ``Phi^T [D, 0] Phi``). False when ``Mr`` is not positive definite."""
    n, nu = Mr.shape[0], Kuu.shape[0]
    L, Li = np.empty((n, n)), np.empty((n, n))
    if not _cholesky(Mr, L):
        return False
    _lower_inverse(L, Li)
    Lu = np.ascontiguousarray(Li[:, :nu])
    Ks = 0.5 * (Kuu + Kuu.T)
    A = Lu @ Ks @ Lu.T
    w2, Y = np.linalg.eigh(A)
    Phi[:, :] = Li.T @ Y
    G[:, :] = Y.T @ L.T
    DPhi = D @ np.ascontiguousarray(Phi[:nu])
    c = np.empty(n)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += Phi[j, i] * DPhi[j, i]
        c[i] = acc
        w2[i] = max(w2[i], 0.0)
    modal_phis(w2, c, h, degree, theta, blocks)
    return True


@_jit_exact
def _mul2(a, b, out):
    a00, a01, a10, a11 = a[0, 0], a[0, 1], a[1, 0], a[1, 1]
    b00, b01, b10, b11 = b[0, 0], b[0, 1], b[1, 0], b[1, 1]
    out[0, 0], out[0, 1] = a00 * b00 + a01 * b10, a00 * b01 + a01 * b11
    out[1, 0], out[1, 1] = a10 * b00 + a11 * b10, a10 * b01 + a11 * b11


@_jit_exact
def modal_phis(w2, c, h, degree, theta, out):
    """``e^{hA}``, ``h phi_1(hA)``, ``h phi_2(hA)`` of each mode's ``A = [[-c, -w2], [1, 0]]``
    (on ``(eta_dot, eta)``) into ``out[i, 0..2]``: :func:`~flexmech_ros.core.linearization.
    exponential_phis` on the 2 x 2 blocks (the same balancing, Taylor degree and doublings)."""
    t2, e, p1, p2 = np.empty((2, 2)), np.empty((2, 2)), np.empty((2, 2)), np.empty((2, 2))
    z = np.empty((2, 2))
    for i in range(w2.shape[0]):
        sig = math.sqrt(w2[i]) if w2[i] > 1.0 else 1.0
        z[0, 0], z[0, 1], z[1, 0], z[1, 1] = -h * c[i], -h * w2[i] / sig, h * sig, 0.0
        norm = max(abs(z[0, 0]) + abs(z[1, 0]), abs(z[0, 1]))
        s = int(math.ceil(math.log2(norm / theta))) if norm > theta else 0
        scale = 0.5 ** s
        for a in range(2):
            for b in range(2):
                z[a, b] *= scale
        f = 1.0
        for k in range(2, degree + 3):
            f *= k
        p2[0, 0], p2[0, 1], p2[1, 0], p2[1, 1] = 1.0 / f, 0.0, 0.0, 1.0 / f
        for k in range(degree - 1, -1, -1):
            f /= k + 3
            _mul2(z, p2, t2)
            p2[0, 0], p2[0, 1], p2[1, 0], p2[1, 1] = t2[0, 0] + 1.0 / f, t2[0, 1], t2[1, 0], t2[1, 1] + 1.0 / f
        _mul2(z, p2, p1)
        p1[0, 0] += 1.0
        p1[1, 1] += 1.0
        _mul2(z, p1, e)
        e[0, 0] += 1.0
        e[1, 1] += 1.0
        for _ in range(s):
            _mul2(e, p2, t2)
            for a in range(2):
                for b in range(2):
                    p2[a, b] = (t2[a, b] + p1[a, b] + p2[a, b]) * 0.25
            _mul2(e, p1, t2)
            for a in range(2):
                for b in range(2):
                    p1[a, b] = (t2[a, b] + p1[a, b]) * 0.5
            _mul2(e, e, t2)
            e[:, :] = t2
        for m, mat, w in ((0, e, 1.0), (1, p1, h), (2, p2, h)):
            out[i, m, 0, 0], out[i, m, 1, 1] = w * mat[0, 0], w * mat[1, 1]
            out[i, m, 0, 1], out[i, m, 1, 0] = w * mat[0, 1] * sig, w * mat[1, 0] / sig


@_jit_exact
def _modal_apply(Phi, G, blocks, k, y, out):
    """``out += Phi_2 B_k Phi_2^-1 y`` (``Phi_2 = diag(Phi, Phi)``, ``B_k`` the modes' k-th phi
    function): one of ``e^{hJ}``, ``h phi_1``, ``h phi_2`` on a state-shaped vector."""
    n = Phi.shape[0]
    m1, m0 = G @ y[:n], G @ y[n:]
    d1, d0 = np.empty(n), np.empty(n)
    for i in range(n):
        b = blocks[i, k]
        d1[i] = b[0, 0] * m1[i] + b[0, 1] * m0[i]
        d0[i] = b[1, 0] * m1[i] + b[1, 1] * m0[i]
    out[:n] += Phi @ d1
    out[n:] += Phi @ d0


@_jit_exact
def modal_predict(Phi, G, blocks, x, f, a, ef):
    """Stage 1 of the modal ETD2RK step: ``a = x + h phi_1 f``, ``ef = e^{hJ} f``."""
    a[:] = x
    _modal_apply(Phi, G, blocks, 1, f, a)
    ef[:] = 0.0
    _modal_apply(Phi, G, blocks, 0, f, ef)


@_jit_exact
def modal_correct(Phi, G, blocks, a, fa, ef, out):
    """Stage 2: ``out = a + h phi_2 (f(a) - e^{hJ} f)``."""
    out[:] = a
    _modal_apply(Phi, G, blocks, 2, fa - ef, out)


@_jit_exact
def exact_rhs(Minv, g, B, c, K, Gy, D, x, v, out):
    """``x_dot`` of eq. (31) from exact terms (``FlexibleModel.rhs_from_terms``, without
    geometric stiffening): any number of free coordinates."""
    n, nu = Minv.shape[0], K.shape[1]
    n_q = n - nu
    force = g + B @ v
    for i in range(n):
        acc = 0.0
        for j in range(nu):
            acc += K[i, j] * x[n + j] + D[i, j] * x[j]
        for j in range(n_q):
            qj = x[nu + j]
            for k in range(n_q):
                acc += c[i, j * n_q + k] * qj * x[nu + k]
            for k in range(nu):
                acc += 2.0 * qj * Gy[i, j * nu + k] * x[k]
        force[i] -= acc
    out[:n] = Minv @ force
    out[n:] = x[:n]


# -- the motor drives' step ------------------------------------------------------------------
#: Columns of the drives' parameters (n_in, 9): torque constant, current limit, mean and end
#: factors of the current's decay over a step, viscous and Coulomb friction, command delay
#: [steps], physics step [s], the joint's step inertia [kg m^2].
D_KT, D_IMAX, D_MEAN, D_DECAY, D_VISCOUS, D_COULOMB, D_DELAY, D_H, D_INERTIA = range(9)


@_jit_exact
def drive_step(command, rate, dofs, params, state, k, out):
    """One step of every drive (see :mod:`~flexmech_ros.core.drive`): the ``command`` (n_in,)
    into row ``k mod`` of the delay line (the rows of ``state`` but its last, the currents),
    then per input the delayed current reference, the exact current loop (the current
    updated), the motor torque and the friction at the joint's rate: ``rate[dofs[j]] + 0.0``
    (the nodal rates and the DOF ``B`` selects), or ``rate[j]`` when ``dofs`` is empty; its
    step inertia ``params[j, D_INERTIA]``. Rows of ``out`` (3, n_in): the torque on the joints,
    the motor torques, the frictions. Python's ``min``/``max`` as comparisons, in their order."""
    n_line = state.shape[0] - 1
    for j in range(command.shape[0]):
        state[k % n_line, j] = command[j]
    for j in range(command.shape[0]):
        kt, i_max, mean, decay = params[j, D_KT], params[j, D_IMAX], params[j, D_MEAN], \
            params[j, D_DECAY]
        b, fc, d, h = params[j, D_VISCOUS], params[j, D_COULOMB], int(params[j, D_DELAY]), \
            params[j, D_H]
        delayed = state[(k - d) % n_line, j] if k >= d else 0.0
        i_ref = delayed / kt
        lo = -i_max
        if lo > i_ref:                     # max(i_ref, -i_max)
            i_ref = lo
        if i_max < i_ref:                  # min(., i_max)
            i_ref = i_max
        i = state[n_line, j]
        state[n_line, j] = i_ref + (i - i_ref) * decay
        tau_m = kt * (i_ref + (i - i_ref) * mean)
        w = rate[dofs[j]] + 0.0 if dofs.shape[0] > 0 else rate[j]
        stop = params[j, D_INERTIA] * w / h + tau_m - b * w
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
    read_state(np.zeros(2), *_dummy_cell(), np.zeros(1, np.int64), np.zeros((1, 3), np.int64),
               np.zeros((2, 1)), True, np.zeros((5, 1)), np.zeros((2, 1)))


def _dummy_cell():
    one = np.zeros((1, 1, 1))
    return (one[0], one[0].astype(np.float32), np.zeros(1, np.uint8), np.array([0.0, 0.01]),
            np.zeros(13, np.int64))


def _warm_sensors():
    i8, cell, vec = np.int64, _dummy_cell(), np.zeros(1)
    state_derivative(np.zeros(2), np.zeros(1), *cell, np.zeros(2))
    header, (n_int, n_float) = sense_header([0, 0, 0, 0, 1, 0, 1, 1, 0, 0, 1])   # misc only
    ibuf, fbuf = np.zeros(n_int, i8), np.zeros(n_float)
    ibuf[:SENSE_HEADER] = header
    sense_next(1, ibuf)
    sense_kin(1, vec, vec, vec, vec, vec, vec, ibuf, fbuf)
    sense_state(1, np.zeros((5, 1)), vec, vec, np.zeros(2), vec, *cell, np.zeros(1, i8), ibuf, fbuf)
    read_sense(np.zeros(2), *cell, np.zeros(1, i8), np.zeros((1, 3), i8), np.zeros((2, 1)), True,
               np.zeros((5, 1)), np.zeros((2, 1)), 1, vec, ibuf, fbuf, False)


def _warm_drive():
    vec = np.zeros(1)
    drive_step(vec, vec, np.zeros(0, np.int64), np.ones((1, 9)), np.zeros((2, 1)), 0,
               np.zeros((3, 1)))


def _warm_terms():
    f8, i8 = np.float64, np.int64
    one, none2 = np.ones((1, 1)), np.zeros((0, 0))
    erls_newton(np.zeros(1), np.zeros(1), one, none2, none2, np.zeros(1), np.zeros(1, i8), 1e-14, 1,
                np.zeros(1))
    ends, no_el = np.zeros((0, 2), i8), np.zeros(0, i8)
    erls_state(np.zeros(1), one, none2, none2, 1, ends, np.zeros((0, 2)), no_el, np.zeros(0), no_el,
               no_el, np.zeros((1, 1)), np.zeros((1, 1, 1)), np.zeros(0), np.zeros((0, 1)),
               np.zeros((0, 1, 1)), np.zeros(0), np.zeros((0, 1)), np.zeros(2))
    el = np.zeros((0, 6, 6))
    config_terms(np.zeros(0), np.zeros((0, 1)), np.zeros((0, 1)), np.zeros((0, 1)), el, el, el,
                 np.zeros((0, 6), i8), np.zeros(0), no_el, np.zeros((0, 1)), np.zeros(0), 0.0, 0.0,
                 one.copy(), np.zeros((1, 1)), np.zeros(1), np.zeros((1, 1)), np.zeros((1, 1)),
                 np.zeros((1, 0)), np.zeros((1, 0)), np.zeros((1, 0)), np.zeros(0, f8))
    blocks, vec2 = np.zeros((1, 3, 2, 2)), np.zeros(2)
    modal_basis(one.copy(), one.copy(), one.copy(), 1e-3, 12, 0.5, one.copy(), one.copy(), blocks)
    modal_predict(one, one, blocks, vec2, vec2, np.zeros(2), np.zeros(2))
    modal_correct(one, one, blocks, vec2, vec2, vec2, np.zeros(2))
    exact_rhs(one, np.zeros(1), one, one, np.zeros((1, 0)), np.zeros((1, 0)), np.zeros((1, 0)), vec2,
              np.zeros(1), np.zeros(2))


#: Compile (or load) each group's kernels for the argument types of the tables, sensors and
#: drives, on dummies: a plant's first step must not wait for the compiler.
_WARM_UP = {"step": _warm_step, "zoh": _warm_zoh, "nodal": _warm_nodal, "sensors": _warm_sensors,
            "drive": _warm_drive, "terms": _warm_terms}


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
        self._read_tables = (None, None)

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

    def read_tables(self):
        """The table arguments of :func:`read_state` (values, slopes, filled, grid, dims,
        dofmap), or None (not compiled, nothing filled)."""
        b = self._stores()
        if b is None:
            return None
        if self._read_tables[0] is not b:
            self._read_tables = (b, (b[0], b[1], b[2], self.grid, self.dims, self.dofmap))
        return self._read_tables[1]

    def sense_tables(self):
        """The table arguments of :func:`sense_state` and :func:`read_sense` (those of
        :meth:`read_tables`), or None (as there, or geometric stiffening: no state derivative)."""
        return None if self.geometric else self.read_tables()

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
