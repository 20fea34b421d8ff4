# Parameters of plant_node: the flexible mechanism as a ROS 2 device
# ros2 run flexmech_ros plant_node --ros-args --params-file config/plant_node.yaml
plant_node:
  ros__parameters:
    physics_dt: 0.001                  # physics step [s]; a number, >= 1e-05 and <= 0.01
    publish_rate: 500.0                # rate of joint_states and ground_truth/joint_states, /erls [Hz] (<= 1/physics_dt); a number, > 0 and <= 100000
    elastic_rate: 0.0                  # ground_truth/elastic_displacements rate [Hz], a divisor of publish_rate (0: publish_rate); a number, >= 0 and <= 100000
    marker_rate: 30.0                  # mechanism_markers and /tf rate [Hz] (0: off); a number, >= 0 and <= 1000 (settable at runtime)
    diagnostics_rate: 1.0              # /diagnostics rate [Hz]; a number, > 0 and <= 100
    model: "nonlinear"                 # 'nonlinear' or 'linear' (linearized about initial_q); a string, one of 'nonlinear', 'linear'
    mechanism_config: ""               # mechanism YAML; empty: the paper's four-bar; a string
    elements: [0]                      # beam elements per link, in YAML order ([0]: the mesh of the YAML); a list of integers
    gravity: false                     # gravity along -Y; a boolean
    damping_ratio: 0.01                # structural damping: modal damping ratio of the first two elastic modes [-] (Rayleigh fit); 0: rayleigh_alpha/beta (the paper: undamped); a number, >= 0 and < 1
    rayleigh_alpha: 0.0                # Rayleigh damping alpha [1/s] (with damping_ratio 0); a number, >= 0 and <= 1e+06
    rayleigh_beta: 0.0                 # Rayleigh damping beta [s] (with damping_ratio 0); a number, >= 0 and <= 1
    initial_q: 0.0                     # ERLS coordinate at start and after reset [rad]; a number, >= -1000 and <= 1000
    torque_limit: 2.0                  # torque saturation of every input [N m]; a number, > 0 and <= 1e+06 (settable at runtime)
    command_timeout: 0.1               # watchdog: zero torque after this long without a command [s]; a number, > 0 and <= 1e+06 (settable at runtime)
    fault_max_rate: 200.0              # fault: a joint rate beyond this [rad/s]; a number, > 0 and <= 1e+06
    fault_max_deflection: 0.05         # fault: an elastic displacement beyond this [m]; a number, > 0 and <= 10
    start_paused: false                # hold the mechanism at rest (time running) until ~/start is called; a boolean
    state_history: 3000                # history depth of the state publishers (reliable: a subscriber stalled this many publications loses nothing); an integer, >= 1 and <= 100000
    command_depth: 5                   # history depth of the command subscription (best effort, keep last); an integer, >= 1 and <= 1000
    publish_clock: false               # publish /clock with simulated time (other nodes: use_sim_time); a boolean
    real_time_factor: 1.0              # simulated seconds per wall second (!= 1 only with publish_clock); a number, > 0 and <= 1000
    overload_policy: "stretch"         # when the machine cannot keep up: 'stretch' (at most max_burst steps per wake-up; simulated time drops what lags beyond max_lag) or 'catch_up' (every missed step, at once); a string, one of 'stretch', 'catch_up'
    max_burst: 3                       # stretch: most steps integrated back to back after a late wake-up; an integer, >= 1 and <= 1000
    max_lag: 0.05                      # stretch: simulated time behind wall time beyond this [s] is dropped; a number, > 0 and <= 10
    deflection_scale: 100.0            # scale of the elastic deflection in the markers [-]; a number, >= 0 and <= 1e+06 (settable at runtime)
    frame_prefix: "<namespace>"        # prefix of the TF, URDF and marker frames ('<namespace>': the node's namespace, e.g. 'r1/' under /r1); a string
    sensors: ""                        # the rig's sensors: '' (ideal: the joints measured exactly), 'rig' (config/rig.yaml) or a YAML file with a 'sensors:' section; a string
    drive: ""                          # the motor drives: '' (ideal torque sources), 'rig' (config/rig.yaml) or a YAML file with a 'drive:' section; a string
    stiffness_scale: 1.0               # factor on every link's EJ and EA (model uncertainty; 1: the YAML's); a number, > 0 and <= 100
    sensor_seed: 0                     # seed of the sensors' noise; an integer, >= 0 and <= 1e+09
    payload_joint: ""                  # joint carrying a payload point mass ('': none); a string
    payload_mass: 0.0                  # payload point mass [kg] at payload_joint; a number, >= 0 and <= 1000
    scenario: ""                       # scenario YAML whose events the plant plays on simulated time: set-points (crank_setpoint for one motor, setpoints for several), torque pulses, sensor faults ('': none); a string
    lockstep: false                    # deterministic lockstep: simulated time advances only when the controller has answered each joint_states message (one command per message) or lockstep_timeout passed; stamps are simulated time, /clock is published; a boolean
    lockstep_timeout: 1.0              # lockstep: wall time to wait for the controller's answer [s] (then the step goes on, counted); a number, > 0 and <= 60
    start_wait: 3.0                    # lockstep or a scenario: wall time [s] the first step waits at most for a subscriber on every published topic and a publisher of the commands; a number, >= 0 and <= 600
    lockstep_answers: joint_states     # lockstep: the measurement the controller answers with one command each: 'joint_states' or 'sensors/encoders' (needs encoders configured: the rig's sensors); one of 'joint_states', 'sensors/encoders'
