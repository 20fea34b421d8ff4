"""The controller test bench: scenarios, their metrics and verdicts, offline and over ROS.

``scenario`` reads and validates a scenario YAML (``config/scenarios/``) and evaluates its
set-point profile and disturbances; ``metrics`` defines the figures of merit and the metrics a
criterion may bound; ``judge`` measures a run (:class:`RunData`, from a bag or an offline run)
against a scenario; ``player`` plays a scenario's events on a plant on simulated time;
``offline`` runs a scenario with a controller class, without ROS; ``harness`` runs a
controller process through a scenario over ROS (``flexmech test-controller``); ``report``
writes the verdict; ``sweep`` runs an offline scenario over a parameter grid on Dask.
No module imports rclpy at import time::

    from flexmech_ros.bench import PidController, load_scenario, run_offline
"""

from .harness import ControllerError, RecordingError, run_controller
from .judge import RunData, judge, measure, run_from_bag, transverse_displacement
from .metrics import (METRICS, Criterion, Metric, Result, evaluate, reach_time,
                      residual_vibration, step_response, torque_usage, tracking)
from .offline import Measurements, PidController, controller_class, run_offline, scenario_plant
from .player import ScenarioPlayer
from .report import Report, write_report
from .scenario import SCHEMA, Scenario, Setpoints, load_scenario, resolve_path

__all__ = ["METRICS", "SCHEMA", "ControllerError", "Criterion", "Measurements", "Metric", "PidController",
           "RecordingError", "Report", "Result", "RunData", "Scenario", "ScenarioPlayer", "Setpoints",
           "controller_class", "evaluate", "judge", "load_scenario", "measure", "reach_time",
           "residual_vibration", "resolve_path", "run_from_bag", "run_offline", "scenario_plant",
           "step_response", "run_controller", "torque_usage", "tracking", "transverse_displacement",
           "write_report"]
