# Ramps out and back, then a 0.5-3 Hz sine sweep about 0.1 rad: judged by the tracking error.
# The built-in PID (kp 5, kd 0.2 on q) measured: tracking RMS error 0.041 rad and max error
# 0.129 rad (both fail: a PD lags a ramp), peak torque 0.62 N m, no saturation, residual
# vibration peak 2.4e-6 m.
scenario:
  name: tracking
  description: "ramps and a 0.5-3 Hz sine sweep of the crank"
  duration: 12.0                      # simulated time [s]
  setpoints:
    crank_joint:
      initial: 0.0
      segments:
        - {type: ramp, start: 0.5, end: 2.5, value: 0.3}    # 0.15 rad/s
        - {type: ramp, start: 3.0, end: 4.0, value: 0.1}    # back at 0.2 rad/s
        - {type: sine_sweep, start: 5.0, end: 11.0, amplitude: 0.05, f0: 0.5, f1: 3.0}
  criteria:
    tracking_rms_error: {max: 0.03}   # [rad]
    tracking_max_error: {max: 0.08}   # [rad]
    peak_torque: {max: 2.0}           # [N m]
    time_in_saturation: {max: 0.2}    # [s]
    residual_vibration_peak: {point: {link: coupler, position: 0.264}, max: 1.0e-5}  # [m]
