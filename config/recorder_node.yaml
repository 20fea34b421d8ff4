# Parameters of recorder_node: rosbag2 directory recorder
# ros2 run flexmech_ros recorder_node --ros-args --params-file config/recorder_node.yaml
recorder_node:
  ros__parameters:
    output: "run"                      # bag directory (must not exist, or be empty); a string
    topics: ["joint_states", "ground_truth/joint_states", "ground_truth/erls", "ground_truth/elastic_displacements", "sensors/encoders", "sensors/strain", "effort_controller/commands", "pid_controller_node/controller_state", "crank_setpoint", "setpoints", "sensors/accel/*", "robot_description", "/diagnostics"] # topics to record (relative names resolve in the recorder's namespace; '<prefix>/*': every topic under it); a list of strings
    split_size_mb: 0.0                 # start a new file of the bag past this size [MB] (0: never); a number, >= 0 and <= 1e+06
    chunk_size_kb: 64                  # zstd chunk size [kB]; smaller loses less on SIGKILL; an integer, >= 1 and <= 65536
    flush_period: 0.2                  # how often complete chunks are flushed to the OS [s]; a number, > 0 and <= 60
    qos_depth: 5000                    # subscription history depth (a backlog after a stall must fit: 10 s at 500 Hz); an integer, >= 1 and <= 100000
