r"""An atlas of regular ERLS charts over the whole configuration space (one free coordinate).

A *chart* is one choice of the paper's ERLS: the link whose absolute angle is
the free coordinate ``q`` (eq. (10)), the elastic DOF zeroed to define the
ERLS (eq. (15)), and the assembly branch. A chart is singular where the loop
Jacobian with ``q`` held is (a toggle of its link: ``q`` cannot move there) or
where ``S0``, the sensitivity of the zeroed DOF, vanishes (the paper's
``s_x(C) = 0`` of the four-bar at q = -1.78 and 2.56 rad). A real linkage
passes all of these; so the simulator keeps the chart of the YAML file
wherever it is regular and changes to another one near its singularities
(coordinate partitioning), with hysteresis: each chart covers an arc of the
configuration curve that overlaps its neighbours, and a chart is left only
at the end of its arc.

Construction (mechanisms with one degree of freedom):

1. The rigid configuration curve is traced from the reference configuration
   by continuation: at every point the link angle that changes fastest along
   the curve (largest tangent component) drives a Newton corrector. The curve
   of a closed chain is a closed loop; a non-Grashof four-bar's loop holds both
   assembly branches, joined at the toggles of the crank.
2. Along it, each candidate chart is regular where its link angle moves at
   least ``REGULAR`` times as fast as the fastest link angle and, for a
   translation DOF zeroed, where that DOF moves at least ``REGULAR_ZERO``
   times as fast as the fastest node. Candidates: the YAML chart, then for every link
   (YAML's free link first) the *hub chart* zeroing that link's rotation at
   its grounded or first node, whose ``S0 = 1`` is never singular.
3. The curve is covered greedily: the YAML chart's regular arcs first, then
   each gap by the first candidate regular over it, on an arc extended by
   ``OVERLAP`` [rad] beyond the gap on both sides where the chart allows it
   (the overlap is the hysteresis).

Changing chart keeps the physical state: the deformed nodal positions
``b = r(q) + P u`` and velocities ``b_dot = S q_dot + P u_dot`` are the same in
both charts by construction (:meth:`Atlas.convert`); ``q``, ``u`` change form.
"""

import copy
import math

import numpy as np

from .dynamics import FlexibleModel
from .errors import AssemblyError, ConfigurationError
from .kinematics import ErlsKinematics
from .mechanism import Mechanism

#: Smallest rate of a chart's coordinate along the curve, relative to the fastest link angle.
REGULAR = 0.25
#: Smallest rate of a zeroed translation along the curve, relative to the fastest node.
REGULAR_ZERO = 0.25
#: How far [rad of the chart's coordinate] an arc reaches past the gap it covers.
OVERLAP = 0.15
#: Continuation step along the curve [rad of the driving link angle].
TRACE_STEP = 0.01
#: Smallest state of a mechanism whose charts are built in parallel by default: a worker costs
#: about 2 s (start-up, the atlas's models); measured cold, the paper's 1,2,2 mesh (32 states)
#: gains nothing (5.3 s either way), 4,4,4 (74 states) 25 s -> 17 s on 2 cores.
PARALLEL_STATES = 60


def _curve_tangent(kin, z):
    """Unit null vector of the loop Jacobian (without the drive rows), shape (3 n_links,)."""
    J = kin.jacobian(z)[:2 * kin.n_pairs]
    _, _, vt = np.linalg.svd(J)
    return vt[-1]


def _newton_fixed(kin, z, link, value, max_iter=30):
    """Close the loop with the angle of ``link`` held at ``value``."""
    n_rows = 2 * kin.n_pairs
    for _ in range(max_iter):
        res = kin.residual(z, np.zeros(kin.n_q))[:n_rows]
        res = np.append(res, z[3 * link + 2] - value)
        if np.max(np.abs(res)) < 1e-13:
            return z
        J = np.vstack([kin.jacobian(z)[:n_rows], np.eye(kin.n_z)[3 * link + 2]])
        z = z - np.linalg.lstsq(J, res, rcond=None)[0]
    raise AssemblyError(f"continuation of the configuration curve failed at link {link} angle {value:.4f}")


def _drive_jacobian(kin, z, drive):
    """The loop Jacobian at ``z`` with its drive row holding the angle ``drive`` (an index of ``z``):
    square, regular where that angle moves along the curve."""
    J = kin.jacobian(z)
    J[2 * kin.n_pairs:] = 0.0
    J[2 * kin.n_pairs, drive] = 1.0
    return J


def _trace_step(kin, z, drive, value, max_iter=30):
    """:func:`_newton_fixed` with the angle of index ``drive`` held at ``value``, and the unit tangent
    of the curve at the solution (up to sign): both from square solves, the curve's driving angle
    being the fastest (so regular); None when a solve fails (the caller takes the general path)."""
    n_rows = 2 * kin.n_pairs
    q0 = np.zeros(kin.n_q)
    try:
        for _ in range(max_iter):
            res = kin.residual(z, q0)
            res[n_rows] = z[drive] - value
            if np.max(np.abs(res)) < 1e-13:
                break
            z = z - np.linalg.solve(_drive_jacobian(kin, z, drive), res)
        else:
            return None
        e = np.zeros(kin.n_z)
        e[n_rows] = 1.0
        t = np.linalg.solve(_drive_jacobian(kin, z, drive), e)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(t)):
        return None
    return z, t / np.linalg.norm(t)


def trace_curve(mech, step=TRACE_STEP, max_points=20000):
    """Points ``z`` (shape (m, 3 n_links)) and unit tangents along the closed configuration curve.

    Starts at the reference configuration and walks in the direction in which
    the YAML free coordinate increases, until it comes back to the start.
    Each step predicts along the tangent and corrects by Newton with the fastest link angle
    held (square solves: the same points and tangents as :func:`_newton_fixed` and
    :func:`_curve_tangent` to rounding, at a third of their cost).
    """
    kin = ErlsKinematics(mech)
    if kin.n_q != 1:
        raise ConfigurationError("the chart atlas needs a mechanism with one free coordinate")
    _, z = kin._reference
    t = _curve_tangent(kin, z)
    ql = kin.q_links[0]
    if t[3 * ql + 2] < 0:
        t = -t
    angles = 3 * np.arange(len(mech.links)) + 2
    scale = float(np.mean([link.length for link in mech.links]))
    z0 = z.copy()
    points, tangents = [z.copy()], [t.copy()]
    left = False
    for _ in range(max_points):
        drive = angles[np.argmax(np.abs(t[angles]))]
        ds = step / abs(t[drive])
        z_pred = z + ds * t
        fast = _trace_step(kin, z_pred, drive, z_pred[drive])
        if fast is not None:
            z, t_new = fast
        else:
            z = _newton_fixed(kin, z_pred, drive // 3, z_pred[drive])
            t_new = _curve_tangent(kin, z)
        if t_new @ t < 0:
            t_new = -t_new
        t = t_new
        d = _config_distance(z, z0, mech, scale)
        if d > 5 * step:
            left = True
        elif left and d < 1.5 * step:
            break
        points.append(z.copy())
        tangents.append(t.copy())
    else:
        raise AssemblyError(f"the configuration curve did not close within {max_points} steps")
    return np.array(points), np.array(tangents), z0


def _config_distance(z, z0, mech, scale=None):
    """Distance of two rigid configurations: positions [m] / mean link length and angles mod 2 pi."""
    if scale is None:
        scale = np.mean([link.length for link in mech.links])
    d = z - z0
    d[2::3] = np.angle(np.exp(1j * d[2::3])) * scale
    return float(np.max(np.abs(d))) / scale


class ChartSpec:
    """A candidate chart: the link of ``q`` and the zeroed DOFs (by mechanism spec)."""

    def __init__(self, label, link_index, link_name, erls_zero, zero_is_rotation):
        self.label = label
        self.link = link_index
        self.link_name = link_name
        self.erls_zero = erls_zero
        self.zero_is_rotation = zero_is_rotation


def candidate_charts(mech):
    """The YAML chart, then one hub chart per link (YAML's free link first)."""
    primary_link = mech.q_links[0]
    desc_zero = mech.description.get("erls_zero")
    specs = [ChartSpec("yaml", primary_link, mech.links[primary_link].name, desc_zero,
                       all(mech.erls_zero_dofs[k] % 3 == 2 for k in range(mech.n_q)))]
    order = [primary_link] + [l.index for l in mech.links if l.index != primary_link]
    for l in order:
        link = mech.links[l]
        grounded = [e for e, j in (("start", link.start), ("end", link.end)) if "ground" in mech.joints[j]]
        end = grounded[0] if grounded else "start"
        zero = [{"link": link.name, "end": end, "component": "theta"}]
        if l == primary_link and desc_zero == zero:
            continue
        specs.append(ChartSpec(f"hub:{link.name}", l, link.name, zero, True))
    return specs


def _regular_mask(mech, spec, points, tangents):
    """Where ``spec`` is regular along the traced curve, shape (m,) of bool."""
    angles = 3 * np.arange(len(mech.links)) + 2
    rate = np.abs(tangents[:, 3 * spec.link + 2]) / np.max(np.abs(tangents[:, angles]), axis=1)
    ok = rate >= REGULAR
    if not spec.zero_is_rotation:
        kin = ErlsKinematics(Mechanism(_chart_description(mech, spec, None, None)))
        node_rates = _node_rates(kin, points, tangents)
        dofs = kin.erls_zero
        ok &= np.min(np.abs(node_rates[:, dofs]), axis=1) >= REGULAR_ZERO * np.max(np.abs(node_rates), axis=1)
    return ok


def _node_rates(kin, points, tangents):
    """Rates of the rigid nodal translations along the curve, shape (m, n_full) (rotations 0)."""
    l, s = kin.node_l, kin.node_s
    out = np.zeros((len(points), 3 * len(l)))
    phi = points[:, 3 * l + 2]
    dphi = tangents[:, 3 * l + 2]
    out[:, 0::3] = tangents[:, 3 * l] - s * np.sin(phi) * dphi
    out[:, 1::3] = tangents[:, 3 * l + 1] + s * np.cos(phi) * dphi
    return out


def _joint_positions(mech, z):
    pos = {}
    for link in mech.links:
        x, y, phi = z[3 * link.index:3 * link.index + 3]
        pos.setdefault(link.start, [float(x), float(y)])
        pos.setdefault(link.end, [float(x + link.length * math.cos(phi)),
                                  float(y + link.length * math.sin(phi))])
    return pos


def _chart_description(mech, spec, z, q):
    """The mechanism description of a chart: its free link, zeroed DOFs and branch (guesses at ``z``)."""
    desc = copy.deepcopy(mech.description)
    desc["free_coordinates"] = [{"name": mech.q_names[0], "link": spec.link_name}]
    desc["erls_zero"] = copy.deepcopy(spec.erls_zero)
    if z is not None:
        pos = _joint_positions(mech, z)
        for name, j in desc["joints"].items():
            if "ground" not in j:
                desc["joints"][name] = {"guess": pos[name]}
        desc["reference_q"] = [float(q)]
    return desc


def _arcs_of(mask):
    """Maximal runs of True in a cyclic mask: list of (start, length)."""
    m = len(mask)
    if mask.all():
        return [(0, m)]
    if not mask.any():
        return []
    start = int(np.flatnonzero(~mask)[0])
    runs, k = [], 0
    while k < m:
        i = (start + k) % m
        if mask[i]:
            j = k
            while j < m and mask[(start + j) % m]:
                j += 1
            runs.append(((start + k) % m, j - k))
            k = j
        else:
            k += 1
    return runs


class Chart:
    """One chart of the atlas: its model, term table range, and how to enter it.

    Attributes
    ----------
    index : int
    label : str
    model : FlexibleModel
    q_lo, q_hi : float
        Usable interval of ``q`` [rad] (``-inf, inf`` for a periodic chart).
    periodic : bool
    """

    def __init__(self, index, label, model, q_lo, q_hi, periodic):
        self.index = index
        self.label = label
        self.model = model
        self.q_lo, self.q_hi = q_lo, q_hi
        self.periodic = periodic

    def contains(self, q, margin=0.0):
        return self.periodic or self.q_lo + margin <= q <= self.q_hi - margin

    def describe(self):
        mech = self.model.mech
        zero = ", ".join(mech.dof_name(d) for d in mech.erls_zero_dofs)
        span = "periodic" if self.periodic else f"q in [{self.q_lo:.3f}, {self.q_hi:.3f}] rad"
        return f"chart {self.index} ({self.label}): q = angle of {mech.links[mech.q_links[0]].name}, " \
               f"{zero} = 0, {span}"


def _traced_curve(mech):
    """:func:`trace_curve`'s points and tangents, from the on-disk cache when there."""
    from . import cache as disk

    key = disk.cache_key("configuration-curve", mech.description, TRACE_STEP)
    hit = disk.load(key)
    if hit is not None and {"points", "tangents"} <= set(hit):
        return hit["points"], hit["tangents"]
    points, tangents, _ = trace_curve(mech)
    disk.save(key, {"points": points, "tangents": tangents})
    return points, tangents


def branch_configurations(mech, q):
    """The rigid configurations at the free coordinate ``q`` [rad], one per assembly branch.

    A configuration of a closed chain is ``(q, branch)``: the configuration curve crosses
    ``q`` once per branch (twice for a four-bar inside its range, once at a toggle). Branch 0 is
    the YAML's (the one continuation from the reference configuration reaches); the others
    follow in the order the curve meets them after it. Returns a list of ``z`` (link poses).
    """
    kin = ErlsKinematics(mech)
    points, _ = _traced_curve(mech)
    col = 3 * kin.q_links[0] + 2
    ang = points[:, col]
    m = len(points)
    found = []                                    # (curve index, z)
    for k in range(m):
        a = ang[k]
        d = math.remainder(ang[(k + 1) % m] - a, 2 * math.pi)   # the step along the curve
        t = math.remainder(q - a, 2 * math.pi)                  # q from a (the link may turn)
        if d == 0.0 or not 0.0 <= t / d < 1.0:
            continue
        z0 = points[k] + (t / d) * (points[(k + 1) % m] - points[k])
        z = _newton_fixed(kin, z0, kin.q_links[0], a + t)
        if all(_config_distance(z, zf, mech) > 1e-6 for _, zf in found):
            found.append((k, z))
    if not found:
        raise ConfigurationError(f"the mechanism cannot be assembled at q = {q:g} rad (outside its range)")
    try:
        own = kin.solve([q]).z
        first = min(range(len(found)), key=lambda i: _config_distance(found[i][1], own, mech))
    except AssemblyError:                         # beyond a toggle of the YAML branch
        first = 0
    order = [found[(first + i) % len(found)][1] for i in range(len(found))]
    return order


def mechanism_on_branch(mech, q, branch):
    """The mechanism (the YAML's ERLS) assembled on assembly branch ``branch`` at ``q``."""
    configs = branch_configurations(mech, q)
    if not 0 <= int(branch) < len(configs):
        raise ConfigurationError(f"q = {q:g} rad has {len(configs)} assembly configuration(s): branch must be "
                                 f"in 0..{len(configs) - 1}, got {branch}")
    if branch == 0:
        return mech
    spec = candidate_charts(mech)[0]
    return Mechanism(_chart_description(mech, spec, configs[int(branch)], q))


def _build_chart_into_cache(description, dt, dq, index):
    """Worker process of :meth:`Atlas.build`: tabulate chart ``index`` and store it on disk."""
    from . import cache as disk

    atlas = Atlas.of(Mechanism(description), dt, dq)
    disk.build_tables(atlas._key(index), (atlas.systems[index].table, atlas.integrators[index].propagators))
    return index


def build_atlas(mech):
    """The charts covering the configuration curve of ``mech``.

    Parameters
    ----------
    mech : Mechanism

    Returns
    -------
    list of Chart
        The first is the YAML chart on the reference branch.
    """
    points, tangents = _traced_curve(mech)
    specs = candidate_charts(mech)
    masks = [_regular_mask(mech, s, points, tangents) for s in specs]
    m = len(points)
    if not masks[0][0]:
        raise ConfigurationError(
            f"the mechanism's own chart is singular at its reference configuration "
            f"q = {mech.reference_q.tolist()} rad; choose another erls_zero or reference_q")
    covered = np.zeros(m, dtype=bool)
    owner = np.full(m, -1)                       # link of the chart covering each point
    chosen = []                                  # (spec index, point indices along the arc)
    for si, (spec, mask) in enumerate(zip(specs, masks)):
        for start, length in _arcs_of(mask):
            idx = [(start + k) % m for k in range(length)]
            if si == 0:
                pieces = [idx]
            else:
                pieces = _gap_pieces(idx, covered, owner, points, spec)
            for piece in pieces:
                chosen.append((si, piece))
            for piece in pieces:
                owner[piece] = np.where(covered[piece], owner[piece], spec.link)
                covered[piece] = True
        if covered.all():
            break
    if not covered.all():
        raise ConfigurationError("no chart of the atlas is regular on part of the configuration curve")
    chosen.sort(key=lambda c: 0 not in c[1])    # the chart of the reference configuration first
    return [_make_chart(k, mech, specs[si], idx, points) for k, (si, idx) in enumerate(chosen)]


def _gap_pieces(idx, covered, owner, points, spec):
    """Sub-arcs of arc ``idx`` over each run of uncovered points, reaching past each end of the run
    until both this chart's coordinate and the neighbouring chart's have moved ``OVERLAP``."""
    own = np.unwrap(points[idx, 3 * spec.link + 2])

    def far_enough(j, edge):
        nb = owner[idx[edge]]
        nb_ang = np.unwrap(points[idx, 3 * nb + 2])
        return abs(own[j] - own[edge]) >= OVERLAP and abs(nb_ang[j] - nb_ang[edge]) >= OVERLAP

    pieces, j = [], 0
    while j < len(idx):
        if covered[idx[j]]:
            j += 1
            continue
        lo = j
        while j < len(idx) and not covered[idx[j]]:
            j += 1
        hi = j - 1
        a, b = lo, hi
        while a > 0 and not far_enough(a, lo - 1 if lo > 0 else lo):
            a -= 1
        while b < len(idx) - 1 and not far_enough(b, hi + 1 if hi + 1 < len(idx) else hi):
            b += 1
        pieces.append(idx[a:b + 1])
    return pieces


def _make_chart(index, mech, spec, idx, points):
    ang = np.unwrap(points[idx, 3 * spec.link + 2])
    full_turn = len(idx) == len(points) and abs(ang[-1] - ang[0]) > 2 * math.pi - 5 * TRACE_STEP
    mid = idx[len(idx) // 2]
    if index == 0 and 0 in idx:
        mid = 0                                  # the YAML chart keeps the YAML reference
    q_mid = float(points[mid, 3 * spec.link + 2])
    desc = _chart_description(mech, spec, points[mid], q_mid)
    model = FlexibleModel(Mechanism(desc))
    if full_turn:
        return Chart(index, spec.label, model, -math.inf, math.inf, True)
    offset = q_mid - ang[idx.index(mid)]
    q_lo, q_hi = float(ang.min() + offset), float(ang.max() + offset)
    return Chart(index, spec.label, model, q_lo, q_hi, False)


class Atlas:
    """The charts of a mechanism with their systems and integrators, and the change of chart.

    Parameters
    ----------
    charts : list of Chart
    dt : float
        Step of the integrators [s].
    dq : float
        Table spacing [rad].
    """

    def __init__(self, charts, dt, dq=0.01, source=None):
        from .integration import ExponentialIntegrator
        from .systems import NonlinearSystem
        from .tables import Grid, TermTable

        self.charts = charts
        self.dt, self.dq = float(dt), float(dq)
        #: The mechanism description the charts were built from (:meth:`of`): what a worker
        #: process needs to build a chart's tables (:meth:`build`).
        self.source = source
        self.systems, self.integrators = [], []
        for c in charts:
            if c.periodic:
                grid = Grid.periodic(dq, q0=c.model.mech.reference_q[0])
            else:
                k_lo = int(math.ceil(c.q_lo / dq))
                k_hi = int(math.floor(c.q_hi / dq))
                if k_hi - k_lo < 4:
                    raise ConfigurationError(f"{c.describe()}: shorter than 4 table nodes")
                grid = Grid(dq, k_lo, k_hi)
                c.q_lo, c.q_hi = grid.node_q(k_lo + 1), grid.node_q(k_hi - 2)   # Catmull-Rom needs k-1..k+2
            system = NonlinearSystem(c.model, TermTable(c.model, grid))
            self.systems.append(system)
            self.integrators.append(ExponentialIntegrator(system, dt))
        self._scale = float(np.mean([link.length for link in charts[0].model.mech.links]))
        self.switches = 0

    @classmethod
    def of(cls, mech, dt, dq=0.01):
        """The atlas of ``mech`` (:func:`build_atlas`), able to build its tables in parallel."""
        return cls(build_atlas(mech), dt, dq, source=mech.description)

    def __len__(self):
        return len(self.charts)

    def _key(self, i):
        from . import cache as disk

        c = self.charts[i]
        return disk.cache_key("atlas-chart", c.model.mech.description, c.label, self.dt,
                              self.systems[i].table.grid.key())

    def _prebuild(self, missing, workers):
        """Build the charts ``missing`` into the disk cache in ``workers`` processes (spawned: no
        state of this process, rclpy included, is inherited). Whatever fails is left to the serial
        build."""
        import concurrent.futures
        import multiprocessing

        order = sorted(missing, key=lambda i: -len(list(self.systems[i].table.nodes())))
        try:
            with concurrent.futures.ProcessPoolExecutor(
                    max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
                jobs = [pool.submit(_build_chart_into_cache, self.source, self.dt, self.dq, i) for i in order]
                for job in concurrent.futures.as_completed(jobs):
                    job.exception()
        except (OSError, RuntimeError, concurrent.futures.process.BrokenProcessPool):
            pass

    def build(self, progress=None, cache=True, workers=None):
        """Tabulate every chart over its whole range, then freeze the tables.

        With ``cache``, tables are read from (and written to) :mod:`flexmech_ros.core.cache`;
        the charts not there are first built into it by ``workers`` processes at once (default:
        the cores this process may use, at most one per chart, for states of at least
        :data:`PARALLEL_STATES`; 1: here, one after the other).
        ``progress(done, total)`` is called after each chart.

        Returns
        -------
        dict
            ``{"seconds": wall time, "charts": charts, "nodes": tabulated nodes, "cached": charts
            read from disk, "workers": processes that built charts}``.
        """
        import os
        import time

        from . import cache as disk

        t0 = time.perf_counter()
        cached, nodes = 0, 0
        keys = [self._key(i) for i in range(len(self.charts))] if cache else [None] * len(self.charts)
        missing = [i for i, key in enumerate(keys) if cache and not disk.exists(key)]
        if workers is None and self.systems[0].n_state >= PARALLEL_STATES:
            workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        workers = 1 if workers is None else workers
        workers = min(int(workers), len(missing))
        if workers > 1 and self.source is not None:
            self._prebuild(missing, workers)
        else:
            workers = 0
        for i, (system, integ) in enumerate(zip(self.systems, self.integrators)):
            cached += disk.build_tables(keys[i], (system.table, integ.propagators))
            nodes += len(system.table)
            if progress is not None:
                progress(i + 1, len(self.charts))
        return {"seconds": time.perf_counter() - t0, "charts": len(self.charts), "nodes": nodes, "cached": cached,
                "workers": workers}

    # -- physical state ---------------------------------------------------------------------
    def nodal_state(self, chart, x):
        """Deformed nodal positions ``b``, velocities ``b_dot`` and ERLS positions ``r`` (shape
        (n_full,) each), from :meth:`TermTable.nodal`."""
        kin = self.systems[chart].table.nodal(x)        # any chart's system: a closed loop's too
        return kin[3], kin[4], kin[0]

    def convert(self, x, src, dst):
        """The state of chart ``src`` expressed in chart ``dst``, or None when it is not there.

        ``dst`` must hold the configuration (its interval and branch): the
        zeroed DOFs of ``dst`` are solved for ``q`` by Newton, and the rest of
        ``b - r(q)`` must then match the constraints of ``dst`` exactly.
        """
        b, bd, r_src = self.nodal_state(src, x)
        chart = self.charts[dst]
        model, table = chart.model, self.systems[dst].table
        mech = model.mech
        zeroed = np.array(mech.erls_zero_dofs)
        q = r_src[3 * mech.link_nodes[mech.q_links[0]][0] + 2]      # rigid angle of dst's link
        if not chart.periodic:                                         # the turn of dst's interval
            q += 2 * np.pi * np.round((0.5 * (chart.q_lo + chart.q_hi) - q) / (2 * np.pi))
        rotation = zeroed % 3 == 2
        for _ in range(20):
            if not chart.contains(q):
                return None
            g = table.field(q, "r")[zeroed] - b[zeroed]
            g[rotation] = np.remainder(g[rotation] + np.pi, 2 * np.pi) - np.pi
            s0 = table.slope(q, "r")[zeroed]
            dq = -g[0] / s0[0]
            q += dq
            if abs(dq) < 1e-14:
                break
        if not chart.contains(q):
            return None
        r = table.field(q, "r")
        S = table.slope(q, "r")
        e = b - r
        e[2::3] = np.remainder(e[2::3] + np.pi, 2 * np.pi) - np.pi   # charts may differ by 2 pi
        u = e[mech.independent_dofs]
        if np.max(np.abs(e - model.P @ u)) > 1e-9 * self._scale \
                or np.max(np.abs(np.delete(r - r_src, np.s_[2::3]))) > 0.05 * self._scale:
            return None                                   # another branch or the wrong arc
        qd = bd[zeroed[0]] / S[zeroed[0]]
        ud = (bd - S * qd)[mech.independent_dofs]
        out = np.empty_like(x)
        n, nu = model.n, model.n_u
        out[:nu], out[nu:n], out[n:n + nu], out[n + nu:n + nu + 1] = ud, qd, u, q
        out[n + nu + 1:] = x[n + nu + 1:]                 # states beyond the plant's (controllers)
        return out

    def select(self, chart, x, margin=0.02):
        """``(chart, x)``: the same state, in another chart when ``q`` nears the end of this one.

        "Near" is within ``margin`` [rad] plus two steps at the present rate; the chart then
        taken is the one with the most room left, and only if it has more than this one.
        """
        c = self.charts[chart]
        model = c.model
        q = x[model.n + model.n_u]
        margin = margin + 2.0 * abs(x[model.n_u]) * self.dt
        here = math.inf if c.periodic else min(q - c.q_lo, c.q_hi - q)
        if here > margin:
            return chart, x
        best = None
        for k, other in enumerate(self.charts):
            if k == chart:
                continue
            y = self.convert(x, chart, k)
            if y is None:
                continue
            qk = y[other.model.n + other.model.n_u]
            room = math.inf if other.periodic else min(qk - other.q_lo, other.q_hi - qk)
            if best is None or room > best[0]:
                best = (room, k, y)
        if best is None or best[0] <= here:
            if here >= 0:
                return chart, x                           # nothing better yet: stay while we can
            raise AssemblyError(
                f"no chart holds the configuration at q = {q:.5f} rad of {c.describe()}")
        self.switches += 1
        return best[1], best[2]


class LoopAtlas(Atlas):
    """An atlas whose charts' systems are closed loops around the charts' plants.

    ``make(i, system)`` returns the loop around chart ``i``'s system (its state: the plant's
    followed by the controller's, which :meth:`Atlas.convert` carries over a change of chart).
    """

    def __init__(self, atlas, make):
        from .integration import ExponentialIntegrator

        self.__dict__.update(atlas.__dict__)
        self.plant_atlas = atlas
        self.systems = [make(i, system) for i, system in enumerate(atlas.systems)]
        self.integrators = [ExponentialIntegrator(system, atlas.dt) for system in self.systems]
