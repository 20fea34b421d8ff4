"""The real-time plant without ROS: motor-drive behaviour, deadlines, measurements.

:class:`Plant` wraps the model and the fixed-step integrator with what a real
drive does: it holds the last torque command, saturates it at the torque
limit, zeroes it when commands stop (watchdog), rejects malformed commands,
and latches a fault (overspeed of the linkage, overdeflection, a configuration no
chart resolves) instead of stopping: time goes on, the state is held at rest
with zero torque and the reason is kept until :meth:`Plant.reset`, as a real
drive keeps reporting its encoders while faulted. :class:`DeadlineClock`
gives absolute deadlines and says how many steps are due. The ROS node only
moves data between these and messages.

The model's range
-----------------
The model is linear elasticity about the ERLS. A linkage driven or dropped through a toggle at
speed leaves that range: a geometrically exact code (Exudyn, ANCF cables) gives the paper's
four-bar, slammed into its crank toggle by 2 N m held for 0.3 s, vibrations of 20-33 mm at the
midspans, where this model, at any step, gains energy it was not given and diverges. The plant
then goes on as the machine would, with what the model cannot follow taken out and counted
(:attr:`Plant.model_limit_events`, :attr:`Plant.model_limit`; the node's ``/diagnostics`` warn):

* **Passivity.** Every :data:`ENERGY_CHECK_STEPS` steps (and before an overspeed or
  overdeflection fault), the mechanism's energy (kinetic, elastic, gravitational) may exceed that
  of the last check plus the work its inputs (motors, disturbances, end stops) did since by at
  most :data:`ENERGY_TOLERANCE` of its kinetic and elastic energy plus :data:`ENERGY_FLOOR` of
  their recent peak. A gain beyond that is the model's: it is removed by scaling the velocities
  and the elastic displacements by one factor (the rigid configuration kept; before a fault,
  the elastic state is zeroed and the rigid rate scaled).
* **A diverged step** is taken again from its start with the elastic state zeroed (the rigid
  motion kept; in parts if that fails).
* **The end of the linkage's range.** A step that cannot assemble the linkage even so, or
  meets a singular ERLS (a five-bar's arms driven past collinear, where the motors' angles stop
  fixing the linkage: :data:`KINEMATIC_LIMITS`), or diverges from the rigid state too while
  that state's rigid motion would leave the range within the step (the ERLS velocities grow
  without bound on the way), halts it where the step began, its rates and elastic state
  zeroed: a locked linkage's impact, inelastic. The next steps move it on, or hold it there
  while its motors push on. So does a rigid retry that leaves the charts' tables even in parts
  (a four-bar at speed near its crank's toggle, where the charts change). A step that
  diverges from the rigid state within the range (a torque far beyond the linkage's: its
  rates past any bound) is a fault.

On the paper's path neither happens (tested: E1's pulse, the PID's step and its hold against
gravity, the loop-growth study, the four-bar's crank saturated against a rocker stop). The
overspeed fault is on the linkage's rigid rates; a node's vibration is the energy balance's.
"""

import math
import time

import numpy as np

from . import kernels
from .drive import Drives
from .dynamics import FlexibleModel
from .errors import (AssemblyError, ConfigurationError, FlexmechError, IntegrationError, OutOfRangeError,
                     SingularERLSError, require_positive)
from .integration import ExponentialIntegrator
from .systems import LinearSystem, NonlinearSystem
from .linearization import linearize, static_equilibrium
from .mechanism import Mechanism, load_mechanism, read_yaml, with_overrides
from .atlas import Atlas
from .modal import rayleigh_for_damping
from .simulator import Simulator
from .stops import EndStops
from .tables import TermTable


#: Structural damping of the plant node by default: a modal damping ratio of 1 % at the first
#: two elastic modes, what built rigs with bolted steel links show (0.5-2 %).
DEFAULT_DAMPING_RATIO = 0.01


class DeadlineClock:
    """Absolute deadlines ``start + k * period`` on a monotonic clock.

    Parameters
    ----------
    period : float
        Wall-clock period of one step [s] (``dt / real_time_factor``).
    clock : callable
        Monotonic time source [s], ``time.perf_counter`` by default.
    """

    def __init__(self, period, clock=time.perf_counter):
        self.period = require_positive("step period [s]", period)
        self.clock = clock
        self.start = clock()
        self.done = 0

    def due(self, now=None):
        """Steps whose deadline has passed and that have not run yet."""
        now = self.clock() if now is None else now
        return max(0, int((now - self.start) / self.period) - self.done)

    def next_deadline(self):
        """Wall time [s] at which the next step becomes due."""
        return self.start + (self.done + 1) * self.period

    def lag(self, now=None):
        """How far simulated time is behind wall time [s] (>= 0 when behind)."""
        now = self.clock() if now is None else now
        return now - (self.start + self.done * self.period)

    def advance(self, n=1):
        self.done += n


class Pacer:
    """How many steps to integrate now: absolute deadlines and an overload policy.

    ``catch_up`` integrates every step whose deadline has passed, at once. ``stretch``
    integrates at most ``max_burst`` steps per period (a short stall is caught up at up to
    ``max_burst`` times real time, and a controller never meets a longer batch of stale
    steps) and drops the steps that lag more than ``max_lag`` behind: simulated time
    stretches (:attr:`stretched_steps`).

    Parameters
    ----------
    period : float
        Wall-clock period of a step [s].
    policy : {'stretch', 'catch_up'}
    max_burst : int
    max_lag : float
        [s], at least ``max_burst`` periods.
    clock : callable
        Monotonic time source [s].
    """

    def __init__(self, period, policy="stretch", max_burst=3, max_lag=0.05, clock=time.perf_counter):
        if policy not in ("stretch", "catch_up"):
            raise ConfigurationError(f"overload policy must be 'stretch' or 'catch_up', got {policy!r}")
        self.deadlines = DeadlineClock(period, clock)
        self.period, self.policy, self.max_burst = self.deadlines.period, policy, int(max_burst)
        self.max_lag_steps = int(round(max_lag / self.period))
        if self.max_burst < 1 or self.max_lag_steps < self.max_burst:
            raise ConfigurationError(f"max_burst must be >= 1 and max_lag >= max_burst periods, got "
                                     f"{max_burst}, {max_lag} s (period {self.period:g} s)")
        self.stretched_steps = 0
        self.late_wakeups = 0
        self.caught_up_steps = 0
        self.max_lag = 0.0
        self._not_before = -math.inf

    def take(self):
        """Steps to integrate now (0: wait until :meth:`next_wake`); call :meth:`done` after them."""
        now = self.deadlines.clock()
        if now < self._not_before:
            return 0
        due = self.deadlines.due(now)
        if due <= 1:
            return due
        self.late_wakeups += 1
        self.max_lag = max(self.max_lag, self.deadlines.lag(now))
        if self.policy == "stretch":
            excess = due - self.max_lag_steps
            if excess > 0:                    # never integrated: simulated time stretches
                self.deadlines.start += excess * self.period
                self.stretched_steps += excess
                due -= excess
            due = min(due, self.max_burst)
            self._not_before = now + self.period     # one burst per period at most
        self.caught_up_steps += due - 1
        return due

    def done(self, n):
        self.deadlines.advance(n)

    def next_wake(self):
        """Wall time [s] of the next step that may run."""
        return max(self.deadlines.next_deadline(), self._not_before)


class JointReadout:
    """The measured joints of a mechanism from its nodal state, like encoders: continuous over turns.

    A ground pin reads its link's absolute angle pointing away from the pin; a pin between
    links the angle of the second link listed at it relative to the first (see
    :meth:`Mechanism._parse_joint_states`). Call :meth:`read` often (every step): a reading
    takes the turn nearest to the previous one. A plant reads it compiled
    (:func:`~flexmech_ros.core.kernels.read_state`, the same arithmetic) on ``ri``, ``rf`` and
    ``fresh``, the state both share.
    """

    def __init__(self, mech):
        js = mech.joint_states
        self.names = [j[0] for j in js]
        a = np.array([3 * a + 2 for _, a, _, _ in js], dtype=int)
        b = np.array([3 * b + 2 if b is not None else 3 * a + 2 for _, a, b, _ in js], dtype=int)
        rel = np.array([b is not None for _, _, b, _ in js], dtype=bool)
        off = np.array([off for *_, off in js], dtype=float)
        self._shaft = ~rel & (off == 0)
        # every joint as one product (rows e_b - e_a between links, e_a at a ground pin)
        rows = np.arange(len(a))
        self._gather = np.zeros((len(rows), mech.n_full))
        self._gather[rows, a] = np.where(rel, -1.0, 1.0)
        self._gather[rows[rel], b[rel]] = 1.0
        self._offset = np.where(rel, 0.0, off)
        #: The same for :func:`~flexmech_ros.core.kernels.read_state`: per joint its DOFs (the
        #: second -1 at a ground pin) and whether it is a motor shaft; the offsets and the
        #: previous angles.
        self.ri = np.ascontiguousarray(np.column_stack([a, np.where(rel, b, -1), self._shaft]),
                                       dtype=np.int64).reshape(len(a), 3)
        self.rf = np.zeros((2, len(a)))
        self.rf[0] = self._offset
        self.reset()

    def reset(self):
        #: No reading since the reset: the next one starts the turns.
        self.fresh = True

    def read(self, b, rate):
        """Joint angles [rad] and rates [rad/s] from nodal positions ``b`` and velocities ``rate``."""
        raw = self._gather.dot(b) + self._offset
        if self.fresh:
            pos = np.remainder(raw + np.pi, 2 * np.pi) - np.pi
            pos[self._shaft] = raw[self._shaft]         # a motor shaft starts at its own angle
            self.fresh = False
        else:
            prev = self.rf[1]
            pos = prev + np.remainder(raw - prev + np.pi, 2 * np.pi) - np.pi
        self.rf[1] = pos
        return pos, self._gather.dot(rate)

    def rates(self, rate):
        """The joints' rates [rad/s] of nodal velocities ``rate`` (after a first :meth:`read`)."""
        return self._gather.dot(rate)


#: Steps between two checks of the energy balance (see :meth:`Plant._balance`).
ENERGY_CHECK_STEPS = 10
#: Energy a check lets the mechanism gain beyond its inputs' work, relative to its kinetic and
#: elastic energy (the fixed step's energy swings by 3 % within a crank-rocker's turn at
#: 10-12 rad/s; a toggle passed beyond the model's range gains 10 % within 4 ms).
ENERGY_TOLERANCE = 0.03
#: Fraction of the recent peak of the kinetic and elastic energy a check lets pass too (a PID
#: holding the four-bar near rest: the model's energy error is 5 % of 1e-5 J, after a step of
#: 1e-3 J).
ENERGY_FLOOR = 1e-3
#: Time constant [s] of the decay of that peak.
ENERGY_SCALE_TIME = 2.0
#: Time constant [s] of a budget's approach to a lower energy (the fixed step's energy swings by
#: 3 % both ways within a crank-rocker's turn at 10-12 rad/s, 0.55 s).
BUDGET_RELAX_TIME = 0.5
#: What a step meets at the end of the linkage's range, where the motors' angles stop fixing it
#: (the loop does not close, or the ERLS choice is singular): the linkage halts there.
KINEMATIC_LIMITS = (AssemblyError, SingularERLSError)
#: A step from the rigid state (:meth:`Plant._integrate`) that fails is taken again in this
#: many parts, with a change of chart allowed between them.
RIGID_SPLIT = 4


class CommandRejected(FlexmechError, ValueError):
    """A torque command was malformed (wrong length, NaN or infinite)."""


class Plant:
    """A flexible mechanism (the paper's four-bar by default) as a motor-driven plant, stepped at a
    fixed ``dt``.

    Parameters
    ----------
    model_kind : {'nonlinear', 'linear'}
        The linear model is linearized about ``initial_q``.
    config : str, optional
        Mechanism YAML (the paper's four-bar by default).
    mechanism : Mechanism or dict, optional
        The mechanism itself (or its description), instead of ``config``.
    prebuild : bool
        Tabulate every chart over the whole configuration space before the first step
        (read from / written to the disk cache, :mod:`flexmech_ros.core.cache`) and freeze
        the tables, so that stepping never computes a table node. Without it the tables
        fill as the configuration visits new angles (slow steps there).
    progress : callable, optional
        ``progress(done, total)`` while the tables are built.
    elements : sequence of int, optional
    gravity : bool, optional
        Switch gravity on or off; None (default): the mechanism's own setting (its YAML's).
    alpha, beta : float, optional
        Rayleigh damping [1/s], [s]; None (default): the mechanism's own.
    dt : float
        Physics step [s].
    initial_q : float
        Crank angle at start and after a reset [rad]; with gravity the plant
        starts in the static deflection of that configuration.
    torque_limit : float
        Saturation of every input torque [N m].
    command_timeout : float
        Without a command for this long (simulated time) [s] the torque drops to zero.
    damping_ratio : float
        Structural damping as a modal damping ratio [-] of the first two elastic modes at
        ``initial_q`` (Rayleigh alpha, beta fitted to it, see
        :func:`~flexmech_ros.core.modal.rayleigh_for_damping`); 0 keeps ``alpha``, ``beta``.
    fault_max_rate : float
        Overspeed fault: a joint or ERLS rate beyond this [rad/s].
    fault_max_deflection : float
        Overdeflection fault: an elastic nodal displacement beyond this [m] (far outside the
        small-deformation model).
    sensors : dict or str, optional
        The sensors of a rig (:mod:`flexmech_ros.core.sensors`): the ``sensors:`` section of a
        YAML, or the YAML's path. Without them the plant measures its joints exactly.
    drive : dict or str, optional
        The motor drives (:mod:`flexmech_ros.core.drive`): the ``drive:`` section or the YAML's
        path. Without them every input is an ideal torque source.
    payload : dict, optional
        ``{'joint': name, 'mass': kg}``: a point mass added at a joint.
    stiffness_scale : float
        Factor on every link's EJ and EA (a model uncertainty; 1: the YAML's).
    seed : int
        Seed of the sensors' noise (:meth:`restart` restarts the streams; :meth:`reset` lets
        them go on).
    """

    def __init__(self, *, model_kind="nonlinear", config=None, mechanism=None, elements=None,
                 gravity=None, alpha=None, beta=None, dt=1e-3, initial_q=0.0, torque_limit=2.0,
                 command_timeout=0.1, damping_ratio=0.0, fault_max_rate=200.0, fault_max_deflection=0.05,
                 prebuild=True, progress=None, sensors=None, drive=None, payload=None, seed=0,
                 stiffness_scale=1.0):
        if model_kind not in ("nonlinear", "linear"):
            raise ConfigurationError(f"model must be 'nonlinear' or 'linear', got {model_kind!r}")
        self.dt = require_positive("physics step dt [s]", dt)
        if self.dt > 0.01:
            raise ConfigurationError(f"physics step dt must be <= 0.01 s, got {dt}")
        self.set_limits(torque_limit=torque_limit, command_timeout=command_timeout)
        if not math.isfinite(float(initial_q)):
            raise ConfigurationError(f"initial_q must be finite [rad], got {initial_q}")
        if mechanism is not None and config is not None:
            raise ConfigurationError("give a mechanism or a config file, not both")
        self.fault_max_rate = require_positive("fault_max_rate [rad/s]", fault_max_rate)
        self.fault_max_deflection = require_positive("fault_max_deflection [m]", fault_max_deflection)
        #: Steps where the model left its range (the module notes), and the last one's reason.
        self.model_limit_events = 0
        self.model_limit = ""
        self._redone = False
        zeta = float(damping_ratio)
        if not 0.0 <= zeta < 1.0:
            raise ConfigurationError(f"damping_ratio must be in [0, 1), got {damping_ratio}")
        if zeta > 0 and (alpha or beta):
            raise ConfigurationError("give damping_ratio or Rayleigh alpha/beta, not both")
        if mechanism is not None:
            desc = mechanism.description if isinstance(mechanism, Mechanism) else mechanism
        else:
            desc = load_mechanism(config).description
        desc = with_overrides(desc, payload=payload,
                              stiffness_scale=None if stiffness_scale == 1.0 else stiffness_scale)
        mech = Mechanism(with_overrides(desc, elements=elements, gravity=gravity))
        #: Several free coordinates: no chart atlas, no table: the exact step (its terms and
        #: modes at every step, compiled).
        self._several = mech.n_q != 1
        check_several_coordinates(mech, model_kind, initial_q, sensors, drive)
        q0 = mech.reference_q.copy() if self._several else np.array([float(initial_q)])
        if zeta > 0:
            alpha, beta = rayleigh_for_damping(mech, q0, zeta)
        mech = Mechanism(with_overrides(desc, elements=elements, gravity=gravity, alpha=alpha, beta=beta))
        self.model = FlexibleModel(mech)
        self.mech = mech
        self.model_kind = model_kind
        self.initial_q = float(initial_q)
        u_e, _ = static_equilibrium(self.model, q0)
        self.x0 = self.model.rest_state(q0, u_e if mech.gravity_on else None)
        self.atlas = None
        integrator = self.tables = None
        if self._several:
            system = NonlinearSystem(self.model)
            integrator = ExponentialIntegrator(system, self.dt)
            self.table = None
        elif model_kind == "linear":
            system = LinearSystem(linearize(self.model, q0))
            self.table = TermTable(self.model)
        else:
            # Charts over the whole configuration curve: the plant passes the singularities
            # of the YAML chart (and the linkage's toggles) by changing chart.
            self.atlas = Atlas.of(mech, self.dt)
            if not self.atlas.charts[0].contains(self.initial_q):
                c = self.atlas.charts[0]
                raise ConfigurationError(
                    f"initial_q = {self.initial_q} rad is outside the regular range "
                    f"[{c.q_lo:.3f}, {c.q_hi:.3f}] rad of the mechanism's own ERLS chart")
            self.model = self.atlas.charts[0].model
            system = self.atlas
            self.table = self.atlas.systems[0].table
        self.sim = Simulator(system, self.x0, self.dt, integrator=integrator)
        if self.atlas is not None and prebuild:
            self.tables = self.atlas.build(progress)
        elif not self._several:
            self.sim.integrator.prefill(self.initial_q - 0.05, self.initial_q + 0.05)
        if mech.n_stops:
            if model_kind == "linear":
                raise ConfigurationError("end stops need the non-linear model")
            self.sim.stops = EndStops.of(mech)
        kernels.available("nodal")                 # read every step: loaded before the first
        n, nu = self.model.n, self.model.n_u
        self._n, self._nu = n, nu
        self._q_angle_dof = 3 * mech.link_nodes[mech.q_links[0]][0] + 2
        #: Names of the measured joints (YAML ``state``) and of the ERLS coordinates (virtual).
        self.readout = JointReadout(mech)
        self.joint_names = self.readout.names
        self.erls_names = [f"{mech.links[l].name}_erls" for l in mech.q_links]
        js = mech.joint_states
        #: Input applied at each measured joint (the joint-state effort), shape (n_joints, n_in).
        self.joint_inputs = np.array([[1.0 if mech.input_nodes[k] in (a, b) else 0.0
                                       for k in range(mech.n_in)] for _, a, b, _ in js]).reshape(
                                           len(js), mech.n_in)
        #: The nodal DOFs (with their signs) each of the model's inputs (motors, then stops)
        #: turns: for their work (a few scalars: faster than a product of small arrays).
        self._load_terms = [[(int(d), float(col[d])) for d in np.flatnonzero(col)]
                            for col in mech.load_matrix.T]
        self.drives = Drives(_section(drive, "drive"), mech.input_names, self.dt)
        self._B = mech.input_matrix
        if not self.drives.ideal:
            self._step_inertia = self._joint_step_inertia()
            self._drive_args = np.ascontiguousarray(self._step_inertia, dtype=float)
            #: The nodal DOF of each input's rate when ``B`` selects it (``B.T @ b_dot`` is then
            #: that entry, its zero positive), else None: the product.
            cols = [np.flatnonzero(self._B[:, k]) for k in range(mech.n_in)]
            self._rate_dofs = dofs = np.array([c[0] for c in cols], dtype=np.int64) if all(
                len(c) == 1 and self._B[c[0], k] == 1.0 for k, c in enumerate(cols)) else None
            #: The drives' step from the command and the nodal rates, when ``B`` selects them.
            self._drive_step = None if dofs is None else self.drives.stepper(dofs, self._drive_args)
        self.sensors = None
        sensor_config = _section(sensors, "sensors")
        if sensor_config:
            from .sensors import SensorSuite

            self.sensors = SensorSuite(sensor_config, mech, self.dt, seed=seed)
        self.seed = seed
        #: What the sensors released at the steps' ends so far, oldest first (Readings; what the
        #: compiled reads released waits in the suite: :meth:`take_readings`,
        #: :meth:`take_released`).
        self._released = []
        #: Within a step: its number, for the reads that sample the sensors; and the last
        #: such read's ``(step, status)`` (:meth:`_read`).
        self._sense_k = self._spec = None
        self.disturbance = _frozen(np.zeros(mech.n_in))
        self._inputs_of = (None, None, None)
        self.t = 0.0
        self.steps = 0
        self.reset()

    def _joint_step_inertia(self):
        """Each input's step inertia at rest at ``initial_q``: ``dt`` over the change of the
        input joint's rate in one step under a unit torque [kg m^2] (for the drives' friction)."""
        out = np.empty(self.mech.n_in)
        for k in range(self.mech.n_in):
            v = np.zeros(self.model.n_in)          # the motors' inputs, then the stops' (off)
            v[k] = 1.0
            x = self.sim.integrator.step(self.x0.copy(), v)
            model = self.atlas.charts[0].model if self.atlas is not None else self.model
            S = self.table.slope(x[model.n + model.n_u], "r")
            bd = S * x[model.n_u] + model.P @ x[:model.n_u]
            out[k] = self.dt / (self._B[:, k] @ bd)
        return out

    def set_disturbance(self, torque):
        """External torque [N m] on each input's joint (a load, a push), held until changed;
        not part of the drive's reported effort."""
        v = np.array(torque, dtype=float).reshape(-1)        # a copy: the caller's may change
        if v.shape != (self.mech.n_in,) or not np.all(np.isfinite(v)):
            raise ConfigurationError(f"disturbance must be {self.mech.n_in} finite torque(s) [N m], got {torque!r}")
        self.disturbance = _frozen(v)

    def set_limits(self, *, torque_limit, command_timeout):
        """Validate and set the drive limits (usable while running)."""
        self.torque_limit = require_positive("torque_limit [N m]", torque_limit)
        self.command_timeout = require_positive("command_timeout [s]", command_timeout)
        if hasattr(self, "commanded"):
            self._saturate()

    # -- commands ----------------------------------------------------------------------------
    def check_command(self, values):
        """The torques of a command (a list of float), or :class:`CommandRejected` with the reason."""
        try:
            vals = [float(v) for v in values]
        except (TypeError, ValueError):
            raise CommandRejected(f"command must be a sequence of numbers, got {values!r}") from None
        if len(vals) != self.mech.n_in:
            raise CommandRejected(
                f"command must hold {self.mech.n_in} value(s), one torque [N m] per input "
                f"({', '.join(self.mech.input_names)}), got {len(vals)}")
        if not all(math.isfinite(v) for v in vals):
            raise CommandRejected(f"command must be finite, got {vals}")
        return vals

    def command(self, values):
        """Accept a torque command (one value [N m] per input, in YAML order) at the current time.

        Raises
        ------
        CommandRejected
            With the reason; the previous command stays in force.
        """
        self.commanded = np.array(self.check_command(values))
        self._saturate()
        self.last_command_t = self.t
        self.commands_accepted += 1
        if self.watchdog_active:
            self.watchdog_active = False

    def applied_torque(self):
        """Torques the drives apply now: held command, watchdog, saturation [N m], shape (n_in,)."""
        if self.t - self.last_command_t > self.command_timeout:
            if not self.watchdog_active:
                self.watchdog_active = True
                self.watchdog_trips += 1
            return np.zeros(self.mech.n_in)
        return self._saturated

    def _saturate(self):
        """The command within the torque limit, for :meth:`applied_torque`: a new array at each
        command or limit, so a torque handed out for earlier steps never changes."""
        lim = self.torque_limit
        self._saturated = np.array([min(max(v, -lim), lim) for v in self.commanded.tolist()])

    # -- stepping ----------------------------------------------------------------------------
    @property
    def x(self):
        """State of the current chart ``[ud, qd, u, q]``."""
        return self.sim.x

    @property
    def status(self):
        """``'faulted'``, ``'paused'``, ``'watchdog'`` (no command: zero torque) or ``'running'``."""
        if self.error is not None:
            return "faulted"
        if self.paused:
            return "paused"
        return "watchdog" if self.watchdog_active else "running"

    def reset(self):
        """Back to rest at ``initial_q`` with zero torque; clears a latched fault. Time goes on."""
        self.sim.set_state(self.x0, chart=0)
        if self._several:                # the kinematics start again from the reference branch
            self.model.kin.reset()
        n_in = self.mech.n_in
        self.commanded = np.zeros(n_in)
        self._saturate()
        self.last_command_t = self.t
        self.watchdog_active = False
        self.watchdog_trips = getattr(self, "watchdog_trips", 0)
        self.commands_accepted = getattr(self, "commands_accepted", 0)
        self.faults = getattr(self, "faults", 0)
        self.paused = getattr(self, "paused", False)
        self.error = None
        self.tau = np.zeros(n_in)
        self._latched = np.zeros(n_in)
        self.drives.reset()
        if self.sim.stops is not None:
            self.sim.stops.reset()
        self.readout.reset()
        self._read()
        self._redone = False
        self._watch_restart()
        if self.sensors is not None:
            self.sensors.reset(self.kinematics())

    def restart(self, seed=None):
        """As built: time 0, at rest at ``initial_q``, no latched fault, no disturbance, no sensor
        fault, the sensors' noise restarted from ``seed`` (None: the construction's). For a new
        offline run on the same plant (the node's :meth:`reset` keeps time going)."""
        self.t, self.steps = 0.0, 0
        self.disturbance = _frozen(np.zeros(self.mech.n_in))
        self.reset()
        self._released = []
        if self.sensors is not None:
            for name in self.sensors.names:
                self.sensors.set_fault(name, None)
            self.sensors.reset(self.kinematics(), seed=self.seed if seed is None else seed)
            self.sensors.take()           # what the last run released and no one took

    def pause(self):
        """Hold the mechanism where it is (velocities zeroed, the deflection kept), torque zero;
        time goes on (see :meth:`resume`)."""
        self.paused = True
        self._hold()

    def resume(self):
        """Leave :meth:`pause`: the watchdog counts from now."""
        self.paused = False
        self.last_command_t = self.t

    def _chart_model(self):
        return self.model if self.atlas is None else self.atlas.charts[self.sim.chart].model

    def _hold(self):
        x = self.sim.x.copy()
        x[:self._chart_model().n] = 0.0
        self.sim.set_state(x, chart=self.sim.chart)
        self.tau = np.zeros(self.mech.n_in)
        self._latched = np.zeros(self.mech.n_in)
        self.drives.reset()
        self._read()

    def _fault(self, reason):
        self.error = f"fault at t = {self.t:.4f} s: {reason}"
        self.faults += 1
        self._hold()

    def step(self, torque=None):
        """Advance one ``dt``; returns True when the mechanism was integrated.

        A command takes effect at the first step boundary after it arrived, as
        on a drive with a fixed current-loop period: the step over
        ``[t, t + dt]`` applies the torque latched at ``t`` (the previous call),
        and latches the command known now for the next step. ``torque`` [N m]
        overrides that for this step (to replay a recorded run): one value per input (a number
        for a single input), checked as a command (:class:`CommandRejected` before anything
        changes), not saturated.
        Faulted or paused, time advances with the state held at rest and zero torque
        (returns False); a fault (:attr:`error`) stays latched until :meth:`reset`.
        """
        override = None if torque is None else np.array(self.check_command(
            torque if np.ndim(torque) else [torque]))         # a number: the one input's
        held = self.error is not None or self.paused
        if not held:
            if override is not None:
                self.tau = override
            elif self.drives.ideal:
                self.tau = self._latched
            elif self._drive_step is not None:
                self.tau = self._drive_step(self._latched, self._kin[1])
            else:
                self.tau = self.drives.step(self._latched, self._B.T @ self._kin[1], self._drive_args)
            self._latched = self.applied_torque()
            x_before, chart_before = self.sim.x.copy(), self.sim.chart
            reason = self._integrate(x_before, chart_before)
            if reason is not None:
                self._fault(reason)
                held = True
        self.steps += 1
        self.t = self.steps * self.dt
        if self.sensors is not None:
            self._sense_k = self.steps           # the reads from here on sample the sensors
        if not held:
            try:
                self._read()
                watched = self._energy_ref is not None
                if watched:
                    self._count_work()
                if watched and self._redone:
                    self._balance(rigid=True)
                    self._watch_restart(keep_peak=True)
                self._redone = False
                reason = self._limit_violation()
                if reason and watched and self._balance(rigid=True):   # the model's, not the inputs'
                    reason = self._limit_violation()
                elif watched and self._energy_count >= ENERGY_CHECK_STEPS:
                    self._balance()
            except Exception as exc:  # noqa: BLE001
                reason = f"{type(exc).__name__}: {exc}"
            if reason:
                self.sim.set_state(x_before, chart=chart_before)
                self._fault(reason)
                held = True
        if self.sensors is not None:
            spec, self._spec, self._sense_k = self._spec, None, None
            if spec is None or spec[0] != self.steps or spec[1] < 0:    # not sampled by the last read
                try:
                    self._released.extend(self._sense())
                except FlexmechError as exc:            # a sensor never stops the plant
                    self._fault(f"sensors: {exc}")
                    held = True
        return not held

    def _integrate(self, x_before, chart_before):
        """The step from ``x_before``; if it diverges, again from it with the elastic state
        zeroed (module notes). Returns None, or the reason of a fault (the state restored)."""
        v = self.tau + self.disturbance
        try:
            self.sim.step(v)
            return None
        except Exception as exc:  # noqa: BLE001 - any failure of a step is a fault, never an exit
            reason = str(exc) if isinstance(exc, FlexmechError) else f"{type(exc).__name__}: {exc}"
            self.sim.set_state(x_before, chart=chart_before)
            if isinstance(exc, IntegrationError):
                reason += f"; {self._deflection_before()}"
            if self._energy_ref is None or not isinstance(exc, FlexmechError):
                return reason
            at_limit = str(exc) if isinstance(exc, KINEMATIC_LIMITS) else None
            diverged = isinstance(exc, IntegrationError)
        rigid = self._rigid_state(x_before)          # in the chart of x_before: it is current
        self.model_limit_events += 1
        self.model_limit = f"t = {self.t:.4f} s: the step diverged ({reason}): stepped again with the elastic state zeroed"
        self._redone = True        # the balance checks and restarts after it, with the step's
        self._input_angles = self._angles(self._nodal(rigid, chart_before)[0])   # work from it
        failure, retries = None, (1, RIGID_SPLIT)
        if self.atlas is None:         # several coordinates: their range has an end
            if diverged:               # a rigid motion leaving it within the step: no retry
                at_limit = self._beyond_range(x_before)
            # no elastic state (halted at the end of its range, pushed on at every step): the
            # retry in one part would be this step again
            if np.array_equal(rigid, x_before):
                retries = () if at_limit else (RIGID_SPLIT,)
            elif diverged and at_limit:
                retries = ()
        for parts in retries:          # in parts, the chart may change between them
            self.sim.set_state(rigid, chart=chart_before)
            try:
                if self.atlas is not None:    # a state too deformed for another chart may have
                    chart, y = self.atlas.select(chart_before, rigid)     # held on to its end
                    self.sim.set_state(y, chart=chart)
                for _ in range(parts):
                    self.sim.step(v, None if parts == 1 else self.dt / parts)
                return None
            except Exception as exc:  # noqa: BLE001
                failure = exc
                if isinstance(exc, KINEMATIC_LIMITS):
                    at_limit = str(exc)
                    if self.atlas is None:    # no chart to change to between parts: not in parts
                        break
                elif isinstance(exc, OutOfRangeError) and self.atlas is not None and parts == retries[-1]:
                    # the rigid motion leaves the charts' tables even in parts: the end of what
                    # the model tabulates (an outside trial's four-bar at speed near its crank's
                    # toggle under random 2 N m torques; a latched fault before)
                    at_limit = str(exc)
        if at_limit:            # the end of the linkage's range: it halts there (module notes)
            rigid[:self._chart_model().n] = 0.0
            self.sim.set_state(rigid, chart=chart_before)
            self.model_limit = (f"t = {self.t:.4f} s: the step reached the end of the linkage's range "
                                f"({at_limit}): halted where the step began, its rates and elastic "
                                f"state zeroed")
            return None
        self.sim.set_state(x_before, chart=chart_before)
        return f"{reason}, and the step without the elastic state failed too: {failure}"

    def _beyond_range(self, x):
        """Why the rigid motion of ``x`` leaves, within one step, the range where the linkage can
        be assembled (the dynamics diverge on the way: the ERLS velocities grow without bound
        towards the end of that range), or None. Several coordinates only (no atlas: its charts
        have no such end)."""
        m = self._chart_model()
        q, qd = x[m.n + m.n_u:], x[m.n_u:m.n]
        try:
            m.kin.solve(q + qd * self.dt)
        except KINEMATIC_LIMITS as exc:
            return f"its rigid motion leaves the range within the step: {exc}"
        finally:
            try:
                m.kin.solve(q)                   # the branch followed from the present state on
            except FlexmechError:
                pass
        return None

    # -- the model's range -------------------------------------------------------------------
    def _energy(self):
        """Kinetic, elastic and gravitational energy of the present state [J]."""
        return self.sim.system.energy(self.sim.x)

    def _watch_restart(self, keep_peak=False):
        """Start the energy balance from the present state (None: not watched)."""
        self._energy_ref = None
        if self.atlas is None and not self._several:              # the linear model: no need
            return
        kinetic, elastic, potential = self._energy()
        self._energy_ref = kinetic + elastic + potential
        self._work = self._work_rigid = 0.0
        self._input_angles = self._angles(self._kin[0])
        self._input_rigid = self._angles(self._kin[2])
        self._energy_count = 0
        if not keep_peak:
            self._peak, self._peak_t = kinetic + elastic, self.t

    def _angles(self, nodal):
        """The angle each of the model's inputs turns, from nodal positions."""
        return [sum(c * nodal[d] for d, c in terms) for terms in self._load_terms]

    def _count_work(self):
        """Add the inputs' work over the last step (held over it) to the energy balance: on the
        turn of the deformed nodes they act on, and on their rigid (ERLS) turn."""
        v = self._inputs().tolist()
        deformed, rigid = self._angles(self._kin[0]), self._angles(self._kin[2])
        for k, (a, b, a0, b0) in enumerate(zip(deformed, rigid, self._input_angles, self._input_rigid)):
            self._work += v[k] * math.remainder(a - a0, 2.0 * math.pi)    # charts may differ by 2 pi
            self._work_rigid += v[k] * math.remainder(b - b0, 2.0 * math.pi)
        self._input_angles, self._input_rigid = deformed, rigid
        self._energy_count += 1

    def _balance(self, rigid=False):
        """The energy balance (every :data:`ENERGY_CHECK_STEPS` steps, and before an overspeed
        or overdeflection fault): the mechanism's energy may exceed that of the last check plus
        its inputs' work since by at most :data:`ENERGY_TOLERANCE` of its kinetic and elastic
        energy, plus :data:`ENERGY_FLOOR` of their recent peak (decaying over
        :data:`ENERGY_SCALE_TIME`: near rest the model's own energy error is a larger part of a
        smaller energy). A mechanism is passive: a gain beyond that is the model's and is taken
        out (:meth:`_drop_energy`; ``rigid``: with the elastic state). The next check's reference
        is that budget, lowered towards a lower energy over :data:`BUDGET_RELAX_TIME` (the fixed
        step's energy swings by 3 % within a turn of a crank-rocker, both ways): a gain within the
        tolerance raises it only as the peak decays (over :data:`ENERGY_SCALE_TIME`), so the
        tolerance does not add up over checks, and a gain let pass at a high energy is not taken
        out seconds later at a low one (a PD holding the four-bar: 5.9e-7 J let pass in its step
        at 5e-4 J, taken out 6 s later as 17 % of 3.4e-6 J). Returns whether energy was taken
        out."""
        self._energy_count = 0
        kinetic, elastic, potential = self._energy()
        budget = self._energy_ref + self._work
        total = kinetic + elastic + potential
        gain = total - budget
        peak = max(min(kinetic + elastic, self._peak + max(self._work, 0.0)),
                   self._peak * math.exp(-(self.t - self._peak_t) / ENERGY_SCALE_TIME))
        allowed = ENERGY_TOLERANCE * (kinetic + elastic) + ENERGY_FLOOR * peak + 1e-12 * (abs(total) + 1.0)
        dropped = gain > allowed
        if dropped:    # the nodes' turn is the model's too then: the rigid work, if less, counts
            self._drop_energy(self._energy_ref + min(self._work, self._work_rigid), gain, rigid)
            self._watch_restart(keep_peak=True)
        else:          # a loss lowers the budget over BUDGET_RELAX_TIME: the step's error swings
            since = self.t - self._peak_t
            relax, fade = math.exp(-since / BUDGET_RELAX_TIME), math.exp(-since / ENERGY_SCALE_TIME)
            self._energy_ref = min(total, budget) + max(0.0, budget - total) * relax \
                + max(0.0, total - budget) * (1.0 - fade)
            self._work = self._work_rigid = 0.0
        self._peak, self._peak_t = peak, self.t
        return dropped

    def _drop_energy(self, budget, gain, rigid=False):
        """Bring the mechanism's energy down to ``budget`` [J] with the least change: the
        velocities and the elastic displacements scaled by one factor ``s`` (the rigid
        configuration kept; with ``rigid`` the elastic state zeroed first and the rigid rate
        scaled). Kinetic and elastic energy go with ``s^2``, the gravitational energy of the
        deflection with ``s``: ``s`` is the root in [0, 1] of that quadratic."""
        m = self._chart_model()
        x = self._rigid_state(self.sim.x) if rigid else self.sim.x.copy()
        self.sim.set_state(x, chart=self.sim.chart)
        kinetic, elastic, potential = self._energy()
        rest = self._rigid_state(x)
        rest[m.n_u:m.n] = 0.0
        self.sim.set_state(rest, chart=self.sim.chart)
        base = sum(self._energy())                       # the rigid configuration at rest
        moving, linear = kinetic + elastic, potential - base   # linear: gravity on the deflection
        disc = linear * linear + 4.0 * moving * (budget - base)
        scale = 0.0 if moving <= 0.0 or disc < 0.0 else \
            min(1.0, max(0.0, (-linear + math.sqrt(disc)) / (2.0 * moving)))
        x[:m.n] *= scale
        x[m.n:m.n + m.n_u] *= scale
        self.sim.set_state(x, chart=self.sim.chart)
        self._read()
        self.model_limit_events += 1
        what = "the elastic state zeroed, the rigid rate" if rigid else "velocities and deflection"
        self.model_limit = (f"t = {self.t:.4f} s: the energy grew by {gain:.3g} J more than the inputs' "
                            f"work since the last check: {what} scaled by {scale:.4g}")

    def _sense(self):
        """The sensors' readings at the end of the step: from the state in one compiled call
        (:meth:`~flexmech_ros.core.sensors.SensorSuite.sense`, nothing at a step where no sensor
        samples or releases), else from :meth:`kinematics`."""
        jet = self._jet
        if jet is None:                            # several coordinates: no table, no S
            b, bd, r = self._kin
            zero = np.zeros_like(r)
            jet, table = np.array((r, zero, zero, b, bd)), None
        else:
            table = None if self.atlas is None else self.atlas.systems[self.sim.chart].table.kernels
        out = self.sensors.sense(self.t, jet, self._pos, self._vel, self.sim.x, self._inputs(), table)
        return self.sensors.update(self.t, self.kinematics()) if out is None else out

    @property
    def motor_torque(self):
        """Torque each drive's motor gives over the last step [N m] (its reported effort: the
        applied torque before the joint's friction; the applied torque for an ideal source)."""
        return self.tau if self.drives.ideal else self.drives.motor_torque

    def _inputs(self):
        """The model's inputs over the last step: the motors' torques and disturbances, then the
        end stops' torques (not to change: without stops the sum is kept while the torque and
        the disturbance are the arrays it was made of, which never change)."""
        tau, disturbance = self.tau, self.disturbance
        if self.sim.stops is not None:
            return np.concatenate([tau + disturbance, self.sim.stops.torque])
        kept = self._inputs_of
        if kept[0] is not tau or kept[1] is not disturbance:
            kept = self._inputs_of = (tau, disturbance, tau + disturbance)
        return kept[2]

    @property
    def stop_torque(self):
        """Torque of each end stop over the last step [N m] (0: not in contact), in the order of
        ``mech.end_stops``."""
        return self.sim.stops.torque if self.sim.stops is not None else np.zeros(0)

    def take_readings(self):
        """The sensor readings released since the last call (:class:`~flexmech_ros.core.sensors.Reading`)."""
        if self.sensors is None:
            return []
        out, self._released = self._released, []
        return [r for e in out + self.sensors.take() for r in self.sensors.readings(e)]

    def take_released(self):
        """:meth:`take_readings` as :meth:`SensorSuite.items <flexmech_ros.core.sensors.SensorSuite.items>`
        gives them: ``(kind, stamp, names, values)``, no Reading made (the plant node's path)."""
        if self.sensors is None:
            return []
        out, self._released = self._released, []
        return [item for e in out for item in self.sensors.items(e)] + self.sensors.take_items()

    def _read(self):
        """Read the state: its nodal kinematics and the joints, in one compiled call
        (:func:`~flexmech_ros.core.kernels.read_state`) when the chart's table can, else numpy.
        Within a step of a plant with sensors (from the time's increment on) the same call
        samples the sensors (:meth:`SensorSuite.read_sense`), as the step's end would (every
        change of the state after it reads it again and samples again, the first sample
        undone); the step's end releases them. A chart without a compiled table, the linear
        model and geometric stiffening sample at the step's end (:meth:`_sense`)."""
        x, k = self.x, self._sense_k
        redo = self._spec is not None and self._spec[0] == k     # the step is read again
        tk = self._term_kernels()
        tables = None if tk is None else tk.read_tables()
        if tables is not None:
            jet, pv = np.empty((5, self.mech.n_full)), np.empty((2, len(self.joint_names)))
            readout = self.readout
            if k is not None and not tk.geometric and self.atlas is not None and self.sensors.compiled:
                status = self.sensors.read_sense(k, redo, x, tables, readout, jet, pv,   # sense_tables
                                                 self._inputs())
                read = status != kernels.SENSE_NO_CELL
                self._spec, redo = ((k, status) if read else None), redo and not read
            else:
                read = kernels.read_state(x, *tables, readout.ri, readout.rf, readout.fresh, jet,
                                          pv) == kernels.OK
            if read:
                readout.fresh = False
                self._jet, self._kin, self._pos, self._vel = jet, (jet[3], jet[4], jet[0]), pv[0], pv[1]
        else:
            read = False
        if redo:                                   # sampled by a read this one replaces
            self.sensors.undo()
            self._spec = None
        if not read:
            jet = self._jet = self._nodal_jet(x)
            self._kin = self.sim.system.nodal_state(x) if jet is None else (jet[3], jet[4], jet[0])
            self._pos, self._vel = self.readout.read(*self._kin[:2])

    def _term_kernels(self):
        """The compiled evaluations on the present chart's term table, or None (no table)."""
        if self.atlas is not None:
            return self.atlas.systems[self.sim.chart].table.kernels
        return None if self._several else self.table.kernels

    def _deflection_before(self):
        """The state before a diverged step, for its fault's reason."""
        m, x = self._chart_model(), self.sim.x
        U = m.P @ x[m.n:m.n + m.n_u]
        d = float(np.max(np.hypot(U[0::3], U[1::3])))
        return (f"before it the largest elastic displacement was {d:.3g} m and the fastest joint "
                f"turned at {float(np.max(np.abs(self._vel))):.3g} rad/s")

    def _rigid_state(self, x):
        """``x`` with its elastic state zeroed (the rigid motion kept)."""
        m = self._chart_model()
        out = x.copy()
        out[:m.n_u] = 0.0
        out[m.n:m.n + m.n_u] = 0.0
        return out

    def _limit_violation(self):
        m, x = self._chart_model(), self.sim.x
        # no entry exceeds the 2-norm of its vector, nor a nodal translation the 2-norm of u:
        # within half of each limit (room for rounding) the checks below cannot fail
        u, qd = x[m.n:m.n + m.n_u], x[m.n_u:m.n]
        if self._vel.dot(self._vel) + qd.dot(qd) <= 0.25 * self.fault_max_rate ** 2 \
                and u.dot(u) <= 0.25 * self.fault_max_deflection ** 2:
            return None
        rates = np.concatenate([self._vel, qd])
        if not np.all(np.abs(rates) <= self.fault_max_rate):
            # the linkage's speed: the joints' rates in the rigid motion (the elastic part of a
            # node's rotation rate, its vibration, is the energy balance's: see _balance)
            rigid = np.concatenate([self.readout.rates(self._nodal(self._rigid_state(x))[1]), qd])
            if not np.all(np.abs(rigid) <= self.fault_max_rate):
                return (f"overspeed: a joint turned at {np.nanmax(np.abs(rigid)):.4g} rad/s "
                        f"(fault_max_rate {self.fault_max_rate:g} rad/s)")
        U = m.P @ u
        d = np.hypot(U[0::3], U[1::3])          # nodal translations (not the rotations)
        if not np.all(d <= self.fault_max_deflection):
            return (f"overdeflection: an elastic displacement reached {np.nanmax(d):.4g} m "
                    f"(fault_max_deflection {self.fault_max_deflection:g} m)")
        return None

    # -- measurements ------------------------------------------------------------------------
    @property
    def q(self):
        """ERLS free coordinate of the mechanism's own chart [rad] (in another chart: the rigid
        angle of the same link); the first of several (:attr:`erls`)."""
        if self.atlas is None or self.sim.chart == 0:
            return float(self.x[self._n + self._nu])
        return float(self._nodal()[2][self._q_angle_dof])

    @property
    def qd(self):
        """Its rate [rad/s]."""
        if self.atlas is None or self.sim.chart == 0:
            return float(self.x[self._nu])
        chart = self.atlas.charts[self.sim.chart]
        m = chart.model
        S = self.atlas.systems[self.sim.chart].table.slope(self.x[m.n + m.n_u], "r")
        return float(S[self._q_angle_dof] * self.x[m.n_u])

    @property
    def erls(self):
        """The ERLS coordinates [rad] and their rates [rad/s] (:attr:`erls_names`), shape (n_q,) each."""
        if self._several:
            n, nu = self._n, self._nu
            return self.x[n + nu:].copy(), self.x[nu:n].copy()
        return np.array([self.q]), np.array([self.qd])

    def _nodal(self, x=None, chart=None):
        """``(b, b_dot, r)``: deformed nodal positions and velocities, ERLS positions (of the
        present state, or of ``x`` in ``chart``)."""
        x = self.x if x is None else x
        jet = self._nodal_jet(x, chart)
        return self.sim.system.nodal_state(x) if jet is None else (jet[3], jet[4], jet[0])

    def _nodal_jet(self, x, chart=None):
        """Rows ``r``, ``S``, ``dS/dq``, ``b``, ``b_dot`` of the state ``x`` (in ``chart``) from the
        term table (:meth:`~flexmech_ros.core.tables.TermTable.nodal`); None with several free
        coordinates (no table)."""
        if self.atlas is not None:
            return self.atlas.systems[self.sim.chart if chart is None else chart].table.nodal(x)
        return None if self._several else self.table.nodal(x)

    def kinematics(self, accelerations=None):
        """The nodal kinematics the sensors read: ``r``, ``u``, ``b``, ``bd``, ``bdd`` (full nodal
        vectors, world frame, node by node ``[s_x, s_y, theta]``: ERLS positions, elastic
        displacements, deformed positions, their velocities and accelerations) and the joints'
        ``joint_position``, ``joint_velocity``.

        ``bdd`` is the acceleration at the end of the last step under that step's torque (it
        costs one evaluation of the model); by default it is computed when the sensors hold an
        accelerometer.
        """
        b, bd, r = self._kin
        out = {"r": r, "u": b - r, "b": b, "bd": bd, "joint_position": self._pos,
               "joint_velocity": self._vel}
        if accelerations is None:
            accelerations = self.sensors is not None and bool(self.sensors.accelerometers)
        if accelerations:
            x, v = self.x, self._inputs()
            if self.atlas is None:
                table, x_dot = self.table, self.sim.system.rhs(x, v)
            else:
                system = self.atlas.systems[self.sim.chart]
                table = system.table
                x_dot = table.kernels.rhs(x, v)           # compiled, or None: the numpy rhs
                if x_dot is None:
                    x_dot = system.rhs(x, v)
            out["bdd"] = table.nodal(x, x_dot)[5]
        return out

    def measurements(self):
        """Joint angles [rad], rates [rad/s], elastic displacements and rates, node positions.

        Returns
        -------
        dict with ``joint_position``, ``joint_velocity`` (the measured joints of
        :attr:`joint_names`: a ground pin gives its link's absolute angle
        pointing away from the pin, a pin between links the relative angle;
        continuous over turns, like a multi-turn encoder), ``erls_position``,
        ``erls_velocity`` (the ERLS coordinates, :attr:`erls_names`), ``u``,
        ``ud`` (shape (n_full,), world frame, node by node), ``r`` and ``b``
        (ERLS and deformed nodal positions, shape (n_full,)).
        """
        b, _, r = self._kin
        model = self._chart_model()
        n, nu = model.n, model.n_u
        U, Ud = model.P @ self.x[n:n + nu], model.P @ self.x[:nu]
        erls, erls_rate = self.erls
        return {"joint_position": self._pos.copy(), "joint_velocity": self._vel.copy(),
                "erls_position": erls, "erls_velocity": erls_rate,
                "u": U, "ud": Ud, "r": r, "b": b}


def check_several_coordinates(mech, model_kind, initial_q, sensors, drive):
    """What the plant of a mechanism with several free coordinates does not take, refused
    (:class:`ConfigurationError`); nothing for one coordinate."""
    if mech.n_q == 1:
        return
    what = None
    if model_kind != "nonlinear":
        what = "the linear model (`flexmech linearize` gives it)"
    elif float(initial_q) != 0.0:
        what = (f"initial_q (one coordinate; it starts at the YAML's reference_q "
                f"{mech.reference_q.tolist()})")
    elif sensors or drive:
        what = "a rig's sensors and drives"
    if what is not None:
        raise ConfigurationError(f"{mech.name} has {mech.n_q} free coordinates: its plant does not "
                                 f"take {what}")


def _frozen(a):
    """``a``, read-only (held as it is: the plant keeps sums of it)."""
    a.flags.writeable = False
    return a


def _section(spec, key):
    """A configuration section: ``spec`` itself (a dict), or the ``key:`` section of the YAML at ``spec``."""
    if spec is None or isinstance(spec, dict):
        return spec
    doc = read_yaml(spec, f"{key} file")
    if not isinstance(doc, dict) or key not in doc:
        raise ConfigurationError(f"{key} file {spec!r} has no top-level '{key}:' section")
    return doc[key]
