# Parameters of lqg_controller_node: gain-scheduled LQG vibration control (weights: core/lqg.py LqgWeights)
# ros2 run flexmech_ros lqg_controller_node --ros-args --params-file config/lqg_controller_node.yaml
lqg_controller_node:
  ros__parameters:
    design_file: ""                    # LQG design (.npz of 'flexmech design-lqg'); empty: design at start-up from the parameters below; a string
    mechanism_config: ""               # design model: mechanism YAML (empty: the paper's four-bar); a string
    design_elements: [0]               # design model: beam elements per link ([0]: the YAML's mesh); a list of integers
    damping_ratio: 0.01                # design model: modal damping ratio of the first two elastic modes (the plant's default); a number, > 0 and < 1
    q_min: -1.5                        # schedule: first operating point [rad]; a number, >= -10 and <= 10
    q_max: 1.5                         # schedule: last operating point [rad]; a number, >= -10 and <= 10
    q_step: 0.25                       # schedule: spacing of the operating points [rad]; a number, >= 0.01 and <= 10
    modes: 4                           # elastic modes of the reduced design model; an integer, >= 1 and <= 50
    reduction: balanced                # model reduction; a string, one of 'balanced', 'modal'
    rate: 500.0                        # design rate [Hz]: the rate of the measurements (the plant's publish_rate); a number, >= 1 and <= 10000
    delay: 0.002                       # loop delay of the design [s]: measurement sampled -> its torque applied (over ROS 2-3 ms); a number, >= 0 and <= 1
    weight_angle: 0.003                # LQR: shaft-angle error worth one unit of cost [rad]; a number, > 0 and <= 1e+06
    weight_rate: 1.0                   # LQR: shaft rate worth one unit [rad/s]; a number, > 0 and <= 1e+06
    weight_vibration: 1.0e-06          # LQR: displacement of each performance point (s_x, s_y of the midspans) worth one unit [m]; a number, > 0 and <= 1e+06
    weight_integral: 0.1               # LQR: integral of the shaft-angle error worth one unit [rad s]; a number, > 0 and <= 1e+06
    weight_torque: 0.5                 # LQR: torque worth one unit [N m]; a number, > 0 and <= 1e+06
    weight_torque_rate: 0.01           # LQR: change of the torque from one sample to the next worth one unit [N m]; a number, > 0 and <= 1e+06
    weight_torque_noise: 0.02          # Kalman: torque disturbance, standard deviation per sample [N m]; a number, > 0 and <= 1e+06
    weight_state_noise: 0.001          # Kalman: process noise on every reduced state, relative to the torque's effect [-]; a number, > 0 and <= 1e+06
    weight_encoder_noise: 0.001        # Kalman: shaft-angle measurement noise, standard deviation [rad]; a number, > 0 and <= 1e+06
    weight_displacement_noise: 2.0e-06 # Kalman: elastic-displacement measurement noise, standard deviation [m]; a number, > 0 and <= 1e+06
    u_min: -2.0                        # lower torque limit [N m]; a number, >= -1e+06 and <= 1e+06
    u_max: 2.0                         # upper torque limit [N m]; a number, >= -1e+06 and <= 1e+06
    feedback_joint: crank_joint        # the encoder: a joint of joint_states (the shaft angle); a string
    setpoint: .nan                     # set-point [rad]; NaN: hold the first measurement; a number
    step_size: 0.0                     # built-in profile: set-point step [rad] (0: none); a number, >= -1000 and <= 1000
    step_time: 1.0                     # built-in profile: step time after the first measurement [s]; a number, >= 0 and <= 1e+06
    measurement_timeout: 0.04          # no measurement for this long: ramp the torque to zero [s] (a loaded 2-core machine stalls 25-40 ms at times); a number, > 0 and <= 10
    ramp_time: 0.01                    # duration of that ramp [s]; a number, > 0 and <= 10
    resume_horizon: 0.5                # measurements back after a loss shorter than this [s]: the estimate is coasted through and control goes on; longer: restart from rest; a number, >= 0 and <= 60
    qos_depth: 3000                    # history depth of the command publisher (a recorder stalled 6 s at 500 Hz loses nothing, as of the plant's topics); an integer, >= 1 and <= 100000
