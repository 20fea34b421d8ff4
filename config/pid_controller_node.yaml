# Parameters of pid_controller_node: the paper's gains (E3/E5; E4/E6 use ki: 1.0)
pid_controller_node:
  ros__parameters:
    kp: 10.0                   # [N m/rad]
    ki: 0.0                    # [N m/(rad s)]
    kd: 0.1                    # [N m s/rad]
    tau_ff: 0.0                # feed-forward (static holding torque with gravity) [N m]
    u_min: -2.0                # [N m]
    u_max: 2.0                 # [N m]
    derivative_filter_tc: 0.0  # [s]
    rate: 1000.0               # [Hz], trigger: timer
    trigger: measurement       # update on every joint state; or timer (own rate)
    feedback_joint: crank_erls # the paper's y = q; crank_joint = the shaft encoder
    setpoint: .nan             # NaN: hold the first measurement
    step_size: 0.0             # built-in profile [rad]
    step_time: 1.0             # [s] after the first measurement
    qos_depth: 100
    publish_state: false       # ~/controller_state (for the loop-latency benchmark)
