# The step of step.yaml with a 0.05 kg mass added at joint B (crank-coupler pin).
# The built-in PID (kp 5, kd 0.2 on q) measured: rise 0.116 s, overshoot 51.4 % (fails), settling
# 1.86 s, steady-state error 1.1e-4 rad, peak torque 1.51 N m, residual vibration 9.1e-8 m.
scenario:
  name: payload
  description: "0.3 rad crank step at 0.5 s with 0.05 kg at joint B"
  duration: 4.0                       # simulated time [s]
  plant:
    damping_ratio: 0.01
  payload: {joint: B, mass: 0.05}     # [kg]
  setpoints:
    crank_joint:
      segments:
        - {type: step, time: 0.5, value: 0.3}
  criteria:
    rise_time: {max: 0.6}             # [s]
    overshoot: {max: 30.0}            # [% of the step]
    settling_time: {max: 3.0}         # [s]
    steady_state_error: {max: 0.005}  # [rad]
    peak_torque: {max: 2.0}           # [N m]
    residual_vibration_rms: {point: {link: coupler, position: 0.264}, from: 2.0, max: 1.0e-6}  # [m]
