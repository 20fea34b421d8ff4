"""The controller test bench: scenario files and the metrics that judge a run.

Plain numpy and pyyaml (never rclpy). ``scenario`` reads and validates a scenario YAML
(``config/scenarios/``) and evaluates its set-point profile and disturbances; ``metrics``
defines the figures of merit, the list of metrics criteria may bound and their verdict::

    from flexmech_ros.bench import Setpoints, load_scenario, step_response
"""

from .metrics import (METRICS, Criterion, Metric, Result, evaluate, reach_time,
                      residual_vibration, step_response, torque_usage, tracking)
from .scenario import SCHEMA, Scenario, Setpoints, load_scenario, resolve_path

__all__ = ["METRICS", "SCHEMA", "Criterion", "Metric", "Result", "Scenario", "Setpoints",
           "evaluate", "load_scenario", "reach_time", "residual_vibration", "resolve_path",
           "step_response", "torque_usage", "tracking"]
