# A 0.3 rad step of the crank at 0.5 s, judged as a step response.
# The built-in PID (kp 5, kd 0.2 on q, flexmech_ros.bench.offline:PidController) measured, offline
# and in lockstep alike: rise 0.117 s, overshoot 48.6 % (fails), settling 1.50 s, steady-state
# error 6e-6 rad, IAE 0.080 rad s, peak torque 1.51 N m, residual vibration 1.1e-7 m.
scenario:
  name: step
  description: "0.3 rad crank step at 0.5 s"
  duration: 4.0                       # simulated time [s]
  plant:
    damping_ratio: 0.01
  setpoints:
    crank_joint:
      initial: 0.0
      segments:
        - {type: step, time: 0.5, value: 0.3}
  criteria:
    rise_time: {max: 0.5}             # [s]
    overshoot: {max: 25.0}            # [% of the step]
    settling_time: {max: 2.5}         # [s]
    steady_state_error: {max: 0.005}  # [rad]
    iae: {max: 0.3}                   # [rad s]
    peak_torque: {max: 2.0}           # [N m] (plant_node torque_limit)
    residual_vibration_rms: {point: {link: coupler, position: 0.264}, from: 2.0, max: 1.0e-6}  # [m]
