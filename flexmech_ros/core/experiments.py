"""The paper's experiments E1-E6 and R (docs/mechanisms.md) and their runner.

Every run starts at rest in the static equilibrium of its operating point
``q_e`` (``u_e``, ``tau_e``; both zero without gravity) and records, every
1 ms, the columns of :data:`COLUMNS`.
"""

import dataclasses
import math

import numpy as np

from .dynamics import FlexibleModel
from .errors import ConfigurationError
from .integration import ExponentialIntegrator, reference_solution
from .linearization import linearize, static_equilibrium
from .mechanism import load_mechanism
from .simulator import Simulator
from .atlas import Atlas, LoopAtlas
from .systems import ChartSensor, ClosedLoop, LinearSystem, NonlinearSystem

#: Torque pulse P of the spec: (start [s], end [s], torque [N m]).
PULSE = ((0.0, 0.1, 0.05), (0.1, 0.2, -0.05))
#: Step amplitudes of experiment R [rad].
R_AMPLITUDES = tuple(round(0.1 * k, 1) for k in range(1, 13))
#: Output spacing of every recorded run [s].
OUTPUT_DT = 1e-3

COLUMNS = ("t", "tau", "q", "shaft_angle", "rocker_angle", "B_x", "B_y", "C_x", "C_y",
           "midBC_x", "midBC_y", "midCD_x", "midCD_y",
           "s_midBC_x", "s_midBC_y", "s_midCD_x", "s_midCD_y")


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One named experiment of the spec.

    Attributes
    ----------
    id : str
    loop : str            'open' (torque pulse) or 'closed' (PID set-point step).
    gravity : bool
    q_e : float           operating point [rad].
    kp, ki, kd : float    PID gains [N m/rad], [N m/(rad s)], [N m s/rad].
    step : float          set-point step [rad] (closed loop).
    t_end : float         default duration [s].
    figure : str          figure of the paper.
    """

    id: str
    loop: str
    gravity: bool
    q_e: float
    kp: float = 0.0
    ki: float = 0.0
    kd: float = 0.0
    step: float = 0.0
    t_end: float = 1.0
    figure: str = ""

    @property
    def description(self):
        g = "with gravity" if self.gravity else "without gravity"
        if self.loop == "open":
            torque = "tau_e + P" if self.gravity else "P"
            return f"open loop, {g}, q_e = {self.q_e} rad, torque {torque}"
        return (f"PID Kp={self.kp:g} Ki={self.ki:g} Kd={self.kd:g}, {g}, q_e = {self.q_e} rad, "
                f"set-point step {self.step:g} rad")


EXPERIMENTS = {
    "E1": Experiment("E1", "open", False, 0.0, t_end=1.0, figure="4, 5"),
    "E2": Experiment("E2", "open", True, 0.78, t_end=1.0, figure="6"),
    "E3": Experiment("E3", "closed", False, 0.0, 10.0, 0.0, 0.1, 0.02, 2.0, "7"),
    "E4": Experiment("E4", "closed", False, 0.78, 10.0, 1.0, 0.1, 0.02, 2.0, "8"),
    "E5": Experiment("E5", "closed", True, 0.0, 10.0, 0.0, 0.1, 0.02, 2.0, "9"),
    "E6": Experiment("E6", "closed", True, 0.78, 10.0, 1.0, 0.1, 0.02, 2.0, "10"),
}


def r_experiment(q_e, gravity, amplitude, t_end=6.0):
    """One run of experiment R: the E4/E6 PID, a set-point step of ``amplitude`` [rad]."""
    return Experiment(f"R(q_e={q_e:g},{'g' if gravity else 'nog'},{amplitude:g})", "closed",
                      bool(gravity), float(q_e), 10.0, 1.0, 0.1, float(amplitude), t_end,
                      "section 5.2")


def get_experiment(name):
    """The experiment called ``name`` (E1..E6), with a clear error otherwise."""
    key = str(name).upper()
    if key not in EXPERIMENTS:
        raise ConfigurationError(
            f"unknown experiment {name!r}: expected one of {', '.join(EXPERIMENTS)} "
            "(R is run by 'flexmech reproduce')")
    return EXPERIMENTS[key]


def pulse_torque(t):
    """Torque of the pulse P at time ``t`` [s] and its next breakpoint."""
    for t0, t1, tau in PULSE:
        if t0 <= t < t1:
            return tau, t1
    return 0.0, np.inf


class FourBarOutputs:
    """Measured quantities of the four-bar (CSV columns) from a plant state."""

    def __init__(self, model):
        mech = model.mech
        self.model = model
        self.n, self.nu = model.n, model.n_u
        names = {link.name: link for link in mech.links}
        for required in ("coupler", "rocker"):
            if required not in names:
                raise ConfigurationError(f"the four-bar outputs need a link named {required!r}")
        self.node_B = mech.joint_nodes["B"][0]
        self.node_C = mech.joint_nodes["C"][0]
        self.node_mid_bc = mech.midspan_node("coupler")
        self.node_mid_cd = mech.midspan_node("rocker")
        self.node_D = mech.link_nodes[names["rocker"].index][-1]
        self.node_A = mech.input_nodes[0]
        #: The full DOFs a row reads, in its order: the crank's and the rocker's angle, x and y
        #: of B, C and the midspans of BC and CD.
        self.dofs = np.array([3 * self.node_A + 2, 3 * self.node_D + 2]
                             + [3 * n + c for n in (self.node_B, self.node_C, self.node_mid_bc,
                                                    self.node_mid_cd) for c in (0, 1)])
        self._P = model.P[self.dofs]

    def row(self, x, r, tau, q=None):
        """One CSV row (without ``t``) from state ``x`` and the ERLS positions ``r`` of
        :attr:`dofs` (``q``: the crank angle, when the state's own coordinate is another link's)."""
        q = x[self.n + self.nu] if q is None else q
        U = self._P @ x[self.n:self.n + self.nu]
        b = r + U
        rocker = math.remainder(b[1] + math.pi, 2 * math.pi)
        return [tau, q, b[0], rocker, *b[2:].tolist(), *U[6:].tolist()]


#: Energy columns [J] added by ``simulate(..., energy=True)`` (``flexmech simulate --energy``).
ENERGY_COLUMNS = ("kinetic", "elastic", "potential", "total")


class SimulationResult:
    """Recorded run: ``data[:, k]`` is column ``columns[k]``, one row every 1 ms."""

    def __init__(self, experiment, model_kind, data, x_final, tau_e, columns=COLUMNS):
        self.experiment = experiment
        self.model_kind = model_kind
        self.data = data
        self.x_final = x_final
        self.tau_e = tau_e
        self.columns = tuple(columns)

    def __getitem__(self, name):
        return self.data[:, self.columns.index(name)]

    def to_csv(self, path):
        write_csv(path, self.columns, self.data)


def write_csv(path, columns, data):
    """A run as CSV: one header line, then one row per sample."""
    np.savetxt(path, data, delimiter=",", header=",".join(columns), comments="", fmt="%.10g")


def build(experiment, *, model_kind="nonlinear", feedback="q", elements=None, config=None,
          alpha=None, beta=None, table_dq=0.01, stiffness_scale=None, cache=None):
    """Model, system and initial state of an experiment.

    ``cache`` (a dict) keeps models and their term tables between runs of the
    same mechanism, so a series of runs fills each table once.

    Returns
    -------
    dict with ``model``, ``system``, ``x0``, ``tau_e``, ``schedule``.
    """
    if model_kind not in ("nonlinear", "linear"):
        raise ConfigurationError(f"model must be 'nonlinear' or 'linear', got {model_kind!r}")
    if feedback not in ("q", "shaft"):
        raise ConfigurationError(f"feedback must be 'q' or 'shaft', got {feedback!r}")
    key = (config, tuple(elements or ()), experiment.gravity, alpha, beta, stiffness_scale, table_dq)
    cache = {} if cache is None else cache
    if key not in cache:
        mech = load_mechanism(config, elements=elements, gravity=experiment.gravity, alpha=alpha,
                              beta=beta, stiffness_scale=stiffness_scale)
        if mech.n_stops:
            raise ConfigurationError(
                f"the experiments E1-E6 and R run the paper's model without end stops; {mech.name} has "
                f"stops at {', '.join(st.joint for st in mech.end_stops)} (the plant and "
                "`simulate --inputs` apply them)")
        model = FlexibleModel(mech)
        cache[key] = (model, NonlinearSystem(model, table=table_dq))
    model, nonlinear = cache[key]
    q_e = np.array([experiment.q_e])
    if model_kind == "linear":
        lin = linearize(model, q_e)
        plant = LinearSystem(lin)
        u_e, tau_e = lin.x_e[model.n:model.n + model.n_u], lin.v_e
    else:
        plant = nonlinear
        u_e, tau_e = static_equilibrium(model, q_e)
    x0 = model.rest_state(q_e, u_e)
    tau_e = float(tau_e[0])
    if experiment.loop == "open":
        system = plant

        def schedule(t):
            tau, nxt = pulse_torque(t)
            return np.array([tau_e + tau]), nxt
    else:
        system = ClosedLoop(plant, kp=experiment.kp, ki=experiment.ki, kd=experiment.kd,
                            tau_ff=tau_e, feedback=feedback, model=model)
        x0 = np.append(x0, 0.0)
        q_ref = np.array([experiment.q_e + experiment.step])

        def schedule(t):
            return q_ref, np.inf
    return {"model": model, "system": system, "x0": x0, "tau_e": tau_e, "schedule": schedule}


def run_fixed_step(integrator, x0, schedule, t_end, on_sample, out_dt=OUTPUT_DT, progress=None):
    """Step ``integrator`` to ``t_end`` with a :class:`Simulator` (steps split at input breakpoints).

    ``on_sample(t, x, v)`` is called at t = 0 and every ``out_dt``.
    """
    sim = Simulator(integrator.system, x0, integrator.dt, integrator=integrator)
    return sim.advance_to(t_end, schedule, on_sample=lambda s, v: on_sample(s.t, s.x, v),
                          out_dt=out_dt, progress=progress)


def simulate(experiment, *, model_kind="nonlinear", feedback="q", elements=None, dt=1e-3,
             t_end=None, config=None, alpha=None, beta=None, reference=False, progress=None,
             stiffness_scale=None, cache=None, energy=False, charts=False, reference_rtol=1e-7):
    """Run an experiment and record the CSV columns every 1 ms (and :data:`ENERGY_COLUMNS`).

    Parameters
    ----------
    experiment : Experiment or str
    model_kind : {'nonlinear', 'linear'}
    feedback : {'q', 'shaft'}
        What the PID measures (closed loop).
    dt : float
        Fixed step of the exponential integrator [s]; must divide 1 ms.
    reference : bool
        Solve with the accurate Radau reference instead (error-controlled, variable step).
    reference_rtol : float
        Its relative tolerance.
    charts : bool
        Non-linear model on the fixed step: over the chart atlas of the mechanism
        (:class:`~flexmech_ros.core.atlas.Atlas`, the plant's), so that the run passes the ERLS
        singularities and the linkage's toggles instead of stopping there; the PID measures the
        crank in every chart (:class:`~flexmech_ros.core.systems.ChartSensor`). Energy columns
        are not offered then.

    Returns
    -------
    SimulationResult
    """
    if isinstance(experiment, str):
        experiment = get_experiment(experiment)
    t_end = experiment.t_end if t_end is None else float(t_end)
    if not (t_end > 0 and np.isfinite(t_end)):
        raise ConfigurationError(f"t_end must be a positive duration [s], got {t_end}")
    parts = build(experiment, model_kind=model_kind, feedback=feedback, elements=elements,
                  config=config, alpha=alpha, beta=beta, stiffness_scale=stiffness_scale, cache=cache)
    if charts and model_kind == "nonlinear" and not reference:
        if energy:
            raise ConfigurationError("energy columns are not offered for a run over the chart atlas")
        return _simulate_over_charts(experiment, parts, dt=dt, t_end=t_end, feedback=feedback,
                                     cache=cache, progress=progress)
    model, system, schedule = parts["model"], parts["system"], parts["schedule"]
    outputs = FourBarOutputs(model)
    n_plant = model.n_state
    table = system.table

    dofs = outputs.dofs
    if table is None:                      # the linear model: its positions are linear in q too
        st_e = model.kin.solve([experiment.q_e])
        r_e, S_e = st_e.r[dofs].copy(), st_e.S[dofs, 0].copy()
    else:
        r_entries = table._slices["r"][0].start + dofs

    def positions(q):
        return table.flat(q, r_entries) if table is not None else r_e + S_e * (q - experiment.q_e)

    rows = []

    def on_sample(t, x, v):
        tau = system.torque(x, v[0]) if experiment.loop == "closed" else v[0]
        q = x[model.n + model.n_u]
        row = [t] + outputs.row(x[:n_plant], positions(q), tau)
        if energy:
            e = model.energy(table.at(q) if table is not None else model.terms([q]), x[:n_plant])
            row += list(e) + [sum(e)]
        rows.append(row)

    if reference:
        t_out, X = reference_solution(system, parts["x0"], schedule, t_end, rtol=reference_rtol)
        for t, x in zip(t_out, X):
            on_sample(t, x, schedule(t)[0])
        x_final = X[-1]
    else:
        integ = ExponentialIntegrator(system, dt)
        with _kept_tables(experiment, parts, integ, feedback, dt):
            x_final = run_fixed_step(integ, parts["x0"], schedule, t_end, on_sample, progress=progress)
    columns = COLUMNS + (ENERGY_COLUMNS if energy else ())
    return SimulationResult(experiment, model_kind, np.array(rows), x_final, parts["tau_e"],
                            columns)


def _kept_tables(experiment, parts, integ, feedback, dt):
    """The run's term and propagator tables, the nodes an earlier run of the same case filled
    read from the disk cache and the new ones stored back (:class:`~.cache.kept_tables`): a
    repeated ``simulate`` computes no node it has. None of them for the linear model."""
    from . import cache as disk

    table, props = parts["system"].table, integ.propagators
    key = None if table is None or props is None else disk.cache_key(
        "simulate-tables", parts["model"].mech.description, dataclasses.asdict(experiment), feedback,
        parts["tau_e"], dt, table.grid.key())
    return disk.kept_tables(key, (table, props))


def _simulate_over_charts(experiment, parts, *, dt, t_end, feedback, cache, progress):
    """:func:`simulate` of the non-linear model over the chart atlas (see its ``charts``)."""
    model, schedule = parts["model"], parts["schedule"]
    mech = model.mech
    key = ("atlas", id(model), dt)
    cache = {} if cache is None else cache
    if key not in cache:
        cache[key] = Atlas.of(mech, dt)
    atlas = cache[key]
    node = mech.input_nodes[0]
    closed = experiment.loop == "closed"
    if closed:
        system = LoopAtlas(atlas, lambda i, s: ClosedLoop(
            s, kp=experiment.kp, ki=experiment.ki, kd=experiment.kd, tau_ff=parts["tau_e"],
            sensor=ChartSensor(s, node, feedback)))
    else:
        system = atlas
    outputs = [FourBarOutputs(c.model) for c in atlas.charts]
    rows = []

    def on_sample(sim, v):
        c = sim.chart
        m = atlas.charts[c].model
        q = sim.x[m.n + m.n_u]
        r = atlas.systems[c].table.field(q, "r")
        crank = float(np.remainder(r[3 * node + 2] + np.pi, 2 * np.pi) - np.pi)
        tau = system.systems[c].torque(sim.x, v[0]) if closed else v[0]
        rows.append([sim.t] + outputs[c].row(sim.x[:m.n_state], r[outputs[c].dofs], tau, q=crank))

    sim = Simulator(system, parts["x0"], dt)
    x_final = sim.advance_to(t_end, schedule, on_sample=on_sample, out_dt=OUTPUT_DT,
                             progress=progress)
    return SimulationResult(experiment, "nonlinear", np.array(rows), x_final, parts["tau_e"], COLUMNS)
