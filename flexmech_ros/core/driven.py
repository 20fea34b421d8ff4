"""Any mechanism driven open loop by a table of input torques: ``flexmech simulate --inputs``.

The table (CSV) has a column ``t`` [s] and one column per input of the mechanism, named as in
the YAML; each row's torques [N m] hold from its time until the next row's (piecewise
constant; the steps split at those times exactly), the last row's until the end.
"""

import csv
import math

import numpy as np

from .atlas import Atlas
from .dynamics import FlexibleModel
from .errors import ConfigurationError
from .integration import ExponentialIntegrator
from .plant import JointReadout
from .simulator import Simulator
from .stops import EndStops
from .systems import NonlinearSystem


class InputTable:
    """Piecewise-constant inputs: ``times`` (m,) [s] strictly increasing from 0, ``values`` (m, n_in)."""

    def __init__(self, times, values, names):
        self.times = np.asarray(times, dtype=float)
        self.values = np.asarray(values, dtype=float).reshape(len(self.times), -1)
        self.names = list(names)

    @classmethod
    def from_csv(cls, path, input_names):
        """Read and validate a CSV; errors name the file, the row or column and what is expected."""
        try:
            with open(path, newline="", encoding="utf-8") as fh:
                rows = list(csv.reader(fh))
        except OSError as exc:
            raise ConfigurationError(f"cannot read inputs {path}: {exc}") from None
        if not rows:
            raise ConfigurationError(f"{path}: empty; expected a header 't,{','.join(input_names)}'")
        header = [h.strip() for h in rows[0]]
        expected = ["t"] + list(input_names)
        if sorted(header) != sorted(expected) or len(header) != len(expected):
            raise ConfigurationError(
                f"{path}: columns {header}, expected exactly {expected} (t and one per input)")
        order = [header.index(name) for name in expected]
        data = []
        for i, row in enumerate(rows[1:], start=2):
            if not row or all(not c.strip() for c in row):
                continue
            try:
                vals = [float(row[j]) for j in order]
            except (ValueError, IndexError):
                raise ConfigurationError(f"{path}, row {i}: expected {len(expected)} numbers, "
                                         f"got {row}") from None
            if not all(math.isfinite(v) for v in vals):
                raise ConfigurationError(f"{path}, row {i}: values must be finite, got {row}")
            data.append(vals)
        if not data:
            raise ConfigurationError(f"{path}: no rows after the header")
        data = np.array(data)
        t = data[:, 0]
        if t[0] != 0.0 or np.any(np.diff(t) <= 0):
            raise ConfigurationError(f"{path}: column t must start at 0 and increase strictly, got "
                                     f"{t[:5].tolist()}...")
        return cls(t, data[:, 1:], input_names)

    def schedule(self, t):
        """``(v, next_breakpoint)`` at time ``t`` [s]."""
        k = int(np.searchsorted(self.times, t, side="right")) - 1
        nxt = self.times[k + 1] if k + 1 < len(self.times) else math.inf
        return self.values[max(k, 0)], nxt


def simulate_inputs(mech, inputs, *, t_end, dt=1e-3, out_dt=1e-3, energy=False, progress=None):
    """Drive ``mech`` (at rest at its reference configuration) with ``inputs`` to ``t_end`` [s].

    Returns
    -------
    columns : list of str
        ``t``, each measured joint and ``<joint>_rate``, each input, ``q_<name>`` (the ERLS
        coordinate of the mechanism's own chart: the rigid angle of its link), then
        ``node<i>_s_x, _s_y, _theta`` (elastic displacements, world frame), and with ``energy``
        ``kinetic, elastic, potential, total`` [J].
    data : ndarray, shape (rows, len(columns))
    """
    if not (t_end > 0 and math.isfinite(t_end)):
        raise ConfigurationError(f"t_end must be a positive duration [s], got {t_end}")
    readout = JointReadout(mech)
    columns = (["t"] + [c for n in readout.names for c in (n, f"{n}_rate")] + list(mech.input_names)
               + [f"q_{n}" for n in mech.q_names]
               + [f"node{i + 1}_{c}" for i in range(mech.n_nodes) for c in ("s_x", "s_y", "theta")])
    if energy:
        columns += ["kinetic", "elastic", "potential", "total"]
    rows = []
    every = max(1, int(round(out_dt / dt)))
    if mech.n_q != 1:
        return columns, _simulate_several(mech, inputs, readout, rows, every, t_end=t_end, dt=dt,
                                        energy=energy, progress=progress)
    atlas = Atlas.of(mech, dt)
    model0 = atlas.charts[0].model
    q_dof = 3 * mech.link_nodes[mech.q_links[0]][0] + 2

    def sample(sim, v):
        b, rate, r = atlas.nodal_state(sim.chart, sim.x)
        if sim.steps % every:
            readout.read(b, rate)                       # keep the encoders counting turns
            return
        pos, vel = readout.read(b, rate)
        chart = atlas.charts[sim.chart]
        m = chart.model
        row = [sim.t] + [w for pv in zip(pos, vel) for w in pv] + list(v) + [r[q_dof]]
        row += (m.P @ sim.x[m.n:m.n + m.n_u]).tolist()
        if energy:
            e = m.energy(atlas.systems[sim.chart].table.at(sim.x[m.n + m.n_u]), sim.x)
            row += list(e) + [sum(e)]
        rows.append(row)

    sim = Simulator(atlas, model0.rest_state(mech.reference_q), dt,
                    stops=EndStops.of(mech))
    sim.advance_to(t_end, inputs.schedule, on_sample=sample, progress=progress)
    return columns, np.array(rows)


def _simulate_several(mech, inputs, readout, rows, every, *, t_end, dt, energy, progress):
    """:func:`simulate_inputs` for several free coordinates, with the plant's step of them
    (the exact step of :class:`~flexmech_ros.core.integration.ExponentialIntegrator`)."""
    model = FlexibleModel(mech)
    n, nu, P = model.n, model.n_u, model.P
    system = NonlinearSystem(model)
    integrator = ExponentialIntegrator(system, dt)

    def sample(sim, v):
        x = sim.x
        b, rate, _ = system.nodal_state(x)
        pos, vel = readout.read(b, rate)
        if sim.steps % every:
            return
        row = [sim.t] + [w for pv in zip(pos, vel) for w in pv] + list(v) + list(x[model.q_slice])
        row += (P @ x[n:n + nu]).tolist()
        if energy:
            e = system.energy(x)
            row += list(e) + [sum(e)]
        rows.append(row)

    sim = Simulator(system, model.rest_state(mech.reference_q), dt, integrator=integrator,
                    stops=EndStops.of(mech))
    sim.advance_to(t_end, inputs.schedule, on_sample=sample, progress=progress)
    return np.array(rows)
