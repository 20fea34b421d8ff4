# A 0.3 rad step of the crank at 0.5 s, judged as a step response.
# Bounds are loose first guesses: to be checked against measured runs.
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
  criteria:                           # to be checked against measured runs
    rise_time: {max: 0.5}             # [s]
    overshoot: {max: 25.0}            # [% of the step]
    settling_time: {max: 2.5}         # [s]
    steady_state_error: {max: 0.005}  # [rad]
    iae: {max: 0.3}                   # [rad s]
    peak_torque: {max: 2.0}           # [N m] (plant_node torque_limit)
    residual_vibration_rms: {point: {link: coupler, position: 0.264}, from: 2.0, max: 1.0e-3}
