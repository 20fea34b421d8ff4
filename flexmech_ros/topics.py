"""The plant's topic contract: names (relative: a namespace moves them all) and types.

One place for every node, the recorder, the analysis of bags and the test bench.

Measurable, as on a rig:

- ``joint_states``: the measured joints as the drives report them, at ``publish_rate``:
  with the ideal sensors (the default) every joint named in the mechanism YAML, exactly;
  with a rig's sensors the joints that have an encoder, from the encoder's latest reading;
  effort = the motor torque;
- ``sensors/encoders``, ``sensors/strain``, ``sensors/accel/<name>``: each sensor's readings
  at its own rate, stamped at the sampling instant, published after the transport delay.

Not measurable on a rig (the simulator's exact state, for judging a controller):
``ground_truth/joint_states`` (every joint, exact; effort = the torque the joint receives),
``ground_truth/erls`` (the ERLS coordinates, ``<link>_erls``),
``ground_truth/elastic_displacements`` (``node<i>_s_x/_s_y/_theta`` and their rates).

Set-points of a scenario (for the controller under test): ``crank_setpoint``
(``std_msgs/Float64`` [rad]) on a mechanism with one motor; ``setpoints``
(``std_msgs/Float64MultiArray``) with several: one per motor, in the command's order (the
YAML's inputs), its layout's one dimension labelled with the motors' joint names joined by
commas (:func:`setpoint_layout`).
"""

COMMANDS = "effort_controller/commands"
JOINT_STATES = "joint_states"
GT_JOINTS = "ground_truth/joint_states"
GT_ERLS = "ground_truth/erls"
GT_ELASTIC = "ground_truth/elastic_displacements"
ENCODERS = "sensors/encoders"
STRAIN = "sensors/strain"
ACCEL_PREFIX = "sensors/accel/"
SETPOINT = "crank_setpoint"
SETPOINTS = "setpoints"
DIAGNOSTICS = "/diagnostics"
CLOCK = "/clock"

JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
#: Types of the plant's and controllers' topics (relative names, in any namespace).
TYPES = {
    JOINT_STATES: JOINT_STATE_TYPE,
    GT_JOINTS: JOINT_STATE_TYPE,
    GT_ERLS: JOINT_STATE_TYPE,
    GT_ELASTIC: JOINT_STATE_TYPE,
    ENCODERS: JOINT_STATE_TYPE,
    STRAIN: JOINT_STATE_TYPE,
    COMMANDS: "std_msgs/msg/Float64MultiArray",
    SETPOINT: "std_msgs/msg/Float64",
    SETPOINTS: "std_msgs/msg/Float64MultiArray",
    "pid_controller_node/controller_state": JOINT_STATE_TYPE,
    "robot_description": "std_msgs/msg/String",
    "mechanism_markers": "visualization_msgs/msg/MarkerArray",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    CLOCK: "rosgraph_msgs/msg/Clock",
}
IMU_TYPE = "sensor_msgs/msg/Imu"


def setpoint_layout(joints):
    """The ``std_msgs/MultiArrayLayout`` of ``setpoints`` for the motor joints ``joints``."""
    from std_msgs.msg import MultiArrayDimension, MultiArrayLayout

    n = len(joints)
    return MultiArrayLayout(dim=[MultiArrayDimension(label=",".join(joints), size=n, stride=n)])


def stamp_parts(t, epoch_ns=0):
    """``(sec, nanosec)`` of the ROS time stamp ``epoch_ns`` [ns] + ``t`` [s], ``t`` rounded to
    whole nanoseconds: stamps ``k dt`` apart are exactly ``dt`` apart in integers (a float sum
    with today's epoch, 1.8e9 s, resolves only 0.24 us)."""
    return divmod(int(epoch_ns) + round(t * 1e9), 1_000_000_000)
