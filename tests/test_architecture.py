"""The physics core and the model CLI never import rclpy."""

import subprocess
import sys


def test_core_and_cli_do_not_import_rclpy():
    code = ("import sys, flexmech_ros.core.experiments, flexmech_ros.core.modal, flexmech_ros.core.pid, "
            "flexmech_ros.cli.commands; assert 'rclpy' not in sys.modules, 'rclpy imported'")
    subprocess.run([sys.executable, "-c", code], check=True)
