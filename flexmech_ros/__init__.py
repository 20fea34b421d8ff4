"""flexmech_ros: real-time flexible-link mechanism plants for ROS 2 (Gasparetto 2001).

``flexmech_ros.core`` is the physics (numpy/scipy only, never rclpy);
``flexmech_ros.nodes`` are the thin rclpy nodes; ``flexmech_ros.cli`` is the
``flexmech`` command line.
"""

import os

# The model's matrices are small (tens to a few hundred rows): a multi-threaded BLAS only adds
# overhead there (building the crank-rocker's tables took 15.9 s with OpenBLAS's default threads,
# 2.9 s with one). Takes effect when numpy has not been imported yet; the user's setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
