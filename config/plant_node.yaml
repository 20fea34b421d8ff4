# Parameters of plant_node (ros2 run flexmech_ros plant_node --ros-args --params-file config/plant_node.yaml)
plant_node:
  ros__parameters:
    physics_dt: 0.001          # [s]
    publish_rate: 500.0        # /joint_states [Hz] (physics stays at 1 kHz)
    elastic_rate: 0.0          # /elastic_displacements [Hz], divides publish_rate (0: the same)
    marker_rate: 30.0          # /mechanism_markers [Hz]
    diagnostics_rate: 1.0      # /diagnostics [Hz]
    model: nonlinear           # or linear (linearized about initial_q)
    mechanism_config: ""       # empty: the paper's four-bar (config/fourbar.yaml)
    elements: [0]              # beam elements per link; [0]: the mesh of the mechanism YAML
    gravity: false
    rayleigh_alpha: 0.0        # [1/s]
    rayleigh_beta: 0.0         # [s]
    initial_q: 0.0             # [rad]
    torque_limit: 2.0          # [N m]
    command_timeout: 0.1       # [s]
    qos_depth: 1000
    qos_reliability: reliable
    publish_clock: false
    real_time_factor: 1.0
    deflection_scale: 100.0
    frame_id: world
