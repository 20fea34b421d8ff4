# Hold the crank at 0.2 rad against two short torque pulses on the motor input.
# The built-in PID (kp 5, kd 0.2 on q) measured: tracking max error 0.0097 rad, RMS 0.0026 rad,
# peak torque 0.058 N m, residual vibration 3.5e-6 m.
scenario:
  name: disturbance
  description: "hold at 0.2 rad, +-0.5 N m pulses of 10 ms at 1.0 s and 2.5 s"
  duration: 4.0                       # simulated time [s]
  plant:
    initial_q: 0.2                    # start at the set-point [rad]
  setpoints:
    crank_joint:
      initial: 0.2
  disturbances:
    - {type: torque_pulse, time: 1.0, duration: 0.01, torque: 0.5, input: tau}    # [s], [s], [N m]
    - {type: torque_pulse, time: 2.5, duration: 0.01, torque: -0.5, input: tau}
  criteria:
    tracking_max_error: {max: 0.05}   # [rad]
    tracking_rms_error: {max: 0.01}   # [rad]
    peak_torque: {max: 2.0}           # [N m]
    residual_vibration_rms: {point: {link: coupler, position: 0.264}, max: 2.0e-5}  # [m], from 2.51 s
