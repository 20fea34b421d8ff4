"""The ROS commands of ``flexmech``: demo, ros-bench, bag-plot."""


def add_parsers(sub):
    """Register the ROS subcommands (filled in with the ROS package)."""
    return sub
