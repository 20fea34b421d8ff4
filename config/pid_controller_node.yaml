# Parameters of pid_controller_node: PID on the crank (defaults from flexmech loop-analysis; the paper's E3/E5 gains: kp 10, kd 0.1)
# ros2 run flexmech_ros pid_controller_node --ros-args --params-file config/pid_controller_node.yaml
pid_controller_node:
  ros__parameters:
    kp: 5.0                            # proportional gain [N m/rad] (the paper: 10); a number or a list of numbers (one per motor), >= 0 and <= 1e+06 (settable at runtime)
    ki: 0.0                            # integral gain [N m/(rad s)]; a number or a list of numbers (one per motor), >= 0 and <= 1e+06 (settable at runtime)
    kd: 0.2                            # derivative gain (on the measurement) [N m s/rad] (the paper: 0.1); a number or a list of numbers (one per motor), >= 0 and <= 1e+06 (settable at runtime)
    tau_ff: 0.0                        # feed-forward torque, e.g. the static holding torque [N m]; a number or a list of numbers (one per motor), >= -1e+06 and <= 1e+06 (settable at runtime)
    u_min: -2.0                        # lower output limit [N m]; a number or a list of numbers (one per motor), >= -1e+06 and <= 1e+06 (settable at runtime)
    u_max: 2.0                         # upper output limit [N m]; a number or a list of numbers (one per motor), >= -1e+06 and <= 1e+06 (settable at runtime)
    derivative_filter_tc: 0.0          # first-order filter time constant of the derivative [s]; a number or a list of numbers (one per motor), >= 0 and <= 10 (settable at runtime)
    rate: 1000.0                       # update rate with trigger 'timer' [Hz]; a number, > 0 and <= 10000
    trigger: measurement               # 'measurement' (every measurement, at the plant's rate) or 'timer' (own rate); a string, one of 'measurement', 'timer'
    feedback_joint: crank_erls         # measured joint of each motor, in the command's order: an ERLS coordinate '<link>_erls' from ground_truth/erls (crank_erls: the paper's y = q), or a joint of joint_states (crank_joint: the shaft encoder, y = q + theta_1); not both kinds; a string or a list of strings (one per motor)
    setpoint: .nan                     # set-point [rad] (a restarted controller goes back to it); NaN: hold the first measurement; a number or a list of numbers (one per motor)
    step_size: 0.0                     # built-in profile: set-point step [rad] (0: none); a number or a list of numbers (one per motor), >= -1000 and <= 1000
    step_time: 1.0                     # built-in profile: step time after the first measurement [s]; a number, >= 0 and <= 1e+06
    qos_depth: 3000                    # history depth of the command publisher (a recorder stalled 6 s at 500 Hz loses nothing, as of the plant's topics); an integer, >= 1 and <= 100000
    publish_state: false               # publish ~/controller_state (the loop-latency benchmark needs it); a boolean
