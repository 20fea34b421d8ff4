"""flexmech_ros: a real-time flexible four-bar plant for ROS 2 (Gasparetto 2001).

``flexmech_ros.core`` is the physics (numpy/scipy only, never rclpy);
``flexmech_ros.nodes`` are the thin rclpy nodes; ``flexmech_ros.cli`` is the
``flexmech`` command line.
"""

__version__ = "0.1.0"
