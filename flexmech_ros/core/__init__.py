"""The physics core of flexmech_ros: numpy and scipy (numba for the compiled step), never rclpy.

One concept per module: ``beam`` (the element), ``mechanism`` (links, nodes, DOF
numbering, strict YAML), ``kinematics`` (ERLS position, S, dS/dq), ``dynamics`` (the
non-linear model, eqs. 29-31 and 35-36), ``linearization`` (eqs. 37-47, ZOH),
``tables`` (tabulated configuration terms and co-rotated propagators), ``systems``
(the System protocol and its kinds), ``integration`` (exponential integrator, Radau
reference), ``atlas`` (regular ERLS charts over the configuration curve), ``simulator``
(stepping a system or an atlas to a time), ``kernels`` (the compiled step), ``sensors`` and
``sampling`` (a rig's encoders, strain gauges, accelerometers), ``drive`` (motor drives),
``modal``, ``pid``,
``lqg`` (reduced models, LQR, Kalman, gain schedule), ``plant`` (drive behaviour and
deadlines), ``experiments`` (E1-E6, R), ``driven`` (any mechanism under a table of torques),
``metrics``, ``errors``. The names below are the public API::

    from flexmech_ros.core import load_mechanism, FlexibleModel, linearize, Plant
"""

from .atlas import Atlas, Chart, build_atlas
from .beam import BeamElement
from .driven import InputTable, simulate_inputs
from .drive import Drives
from .dynamics import ConfigTerms, FlexibleModel
from .errors import (AssemblyError, ConfigurationError, FlexmechError, IntegrationError,
                     NonFiniteError, OutOfRangeError, SingularERLSError)
from .experiments import EXPERIMENTS, SimulationResult, get_experiment, simulate
from .integration import ExponentialIntegrator, reference_solution
from .kinematics import ErlsKinematics, ErlsState
from .linearization import LinearModel, discretize_zoh, linearize, static_equilibrium
from .lqg import (LqgController, LqgDesign, LqgWeights, ReducedModel, Schedule, closed_loop_poles,
                  design_lqg, design_schedule, frequency_response_error, kalman_gain, load_design,
                  lqr_gain, reduce_model, save_design)
from .mechanism import Mechanism, default_config_path, load_description, load_mechanism
from .metrics import normalised_difference, step_metrics
from .modal import Modes, modal_analysis
from .pid import MotorPids, Pid
from .plant import CommandRejected, DeadlineClock, JointReadout, Plant
from .sensors import Reading, SensorSuite
from .simulator import Simulator
from .stops import EndStops
from .systems import ClosedLoop, LinearSystem, NonlinearSystem, System

__all__ = [
    "AssemblyError", "Atlas", "BeamElement", "Chart", "ClosedLoop", "CommandRejected",
    "ConfigTerms", "ConfigurationError", "DeadlineClock", "Drives", "EndStops", "Reading", "SensorSuite", "EXPERIMENTS", "ErlsKinematics",
    "ErlsState", "ExponentialIntegrator", "FlexibleModel", "FlexmechError", "InputTable",
    "IntegrationError", "JointReadout", "LinearModel", "LinearSystem", "LqgController", "LqgDesign",
    "LqgWeights", "Mechanism", "Modes", "MotorPids", "ReducedModel", "Schedule", "closed_loop_poles", "design_lqg",
    "design_schedule", "frequency_response_error", "kalman_gain", "load_design", "lqr_gain",
    "reduce_model", "save_design",
    "NonFiniteError", "NonlinearSystem", "OutOfRangeError", "Pid", "Plant", "SimulationResult",
    "Simulator", "SingularERLSError", "System", "build_atlas", "default_config_path",
    "discretize_zoh", "get_experiment", "linearize", "load_description", "load_mechanism",
    "modal_analysis", "normalised_difference", "reference_solution", "simulate",
    "simulate_inputs", "static_equilibrium", "step_metrics",
]
