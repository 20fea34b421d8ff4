"""ament_python package flexmech_ros: builds with colcon and installs with pip."""

import glob

from setuptools import find_packages, setup

PACKAGE = "flexmech_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob.glob("config/*.yaml") + glob.glob("config/*.xml")),
        (f"share/{PACKAGE}/config/scenarios", glob.glob("config/scenarios/*.yaml")),
    ],
    install_requires=["setuptools", "numpy", "scipy", "pyyaml", "numba"],
    extras_require={
        "ros": ["ros-jazzy-rclpy[fastrtps]", "ros-jazzy-common-interfaces", "mcap",
                "rosbags", "zstandard"],
        "plots": ["matplotlib"],
        "sweep": ["dask[distributed]"],
        "test": ["pytest", "pytest-xdist", "rosbags", "ros-jazzy-rclpy[fastrtps]", "ros-jazzy-common-interfaces",
                 "mcap", "zstandard", "matplotlib", "colcon-core", "colcon-ros",
                 "colcon-python-setup-py", "yourdfpy", "dask[distributed]"],
    },
    zip_safe=True,
    maintainer="flexmech_ros developers",
    description="Real-time flexible four-bar plant for ROS 2 (Gasparetto 2001).",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "flexmech = flexmech_ros.cli.main:main",
            "plant_node = flexmech_ros.nodes.plant_node:main",
            "pid_controller_node = flexmech_ros.nodes.pid_controller_node:main",
            "lqg_controller_node = flexmech_ros.nodes.lqg_controller_node:main",
            "recorder_node = flexmech_ros.nodes.recorder_node:main",
        ],
        # the fixture flexmech_scenario in any project that installs this package
        "pytest11": ["flexmech = flexmech_ros.testing"],
    },
)
