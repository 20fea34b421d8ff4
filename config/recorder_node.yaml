# Parameters of recorder_node
recorder_node:
  ros__parameters:
    output: run.mcap
    topics: ["/joint_states", "/elastic_displacements", "/effort_controller/commands",
             "/pid_controller_node/controller_state", "/crank_setpoint", "/diagnostics"]
    split_size_mb: 0.0
    chunk_size_kb: 64
    flush_period: 0.2
    qos_depth: 1000
    qos_reliability: reliable
