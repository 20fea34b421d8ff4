# Sensors of a rig for the flexible four-bar of Gasparetto (2001) (config/fourbar.yaml), read
# by flexmech_ros.core.sensors.SensorSuite.from_yaml. Units: SI (m, s, rad, V). Every rate
# must give a whole number of physics steps per sample (1 kHz on the plant's 1 ms step).
# Positions are measured from the link's start joint (its `from` in fourbar.yaml). The gauges
# sit sqrt(3 EJ / EA) = 3.0 mm off the neutral axis by default: the 6 mm square steel bar.
sensors:
  encoders:
    - joint: crank_joint        # on the motor shaft; the reading carries the joint's name
      counts_per_rev: 4096      # 1024-line optical encoder, x4 quadrature decoding
      rate: 1000.0              # drive's position-loop sample [Hz]
      velocity_window: 8        # counts differenced over 8 ms: 0.19 rad/s per count
      delay: 0.001              # one fieldbus cycle [s]

  strain_gauges:                # 350 ohm foil gauges, quarter bridges, 24-bit bridge input
    - name: crank_root_gauge
      link: crank
      position: 0.020           # 20 mm out of the hub clamp [m]
      gauge_factor: 2.1         # constantan foil
      bridge: {excitation: 5.0, type: quarter}   # 2.625 V per strain: 2.6 uV per microstrain
      rate: 1000.0
      noise: 2.6e-6             # [V] about 1 microstrain rms at the amplifier input
      quantization: 1.5e-8      # [V] 24 bits over +-125 mV (+-25 mV/V at 5 V)
      delay: 0.002              # group delay of the delta-sigma ADC's digital filter [s]
    - name: coupler_mid_gauge
      link: coupler
      position: 0.264           # midspan [m]
      gauge_factor: 2.1
      bridge: {excitation: 5.0, type: quarter}
      rate: 1000.0
      noise: 2.6e-6
      quantization: 1.5e-8
      delay: 0.002
    - name: rocker_mid_gauge
      link: rocker
      position: 0.318           # midspan [m]
      gauge_factor: 2.1
      bridge: {excitation: 5.0, type: quarter}
      rate: 1000.0
      noise: 2.6e-6
      quantization: 1.5e-8
      delay: 0.002

  accelerometers:               # MEMS IMUs glued on the links, +-16 g, 1 kHz output data rate
    - name: coupler_imu
      link: coupler
      position: 0.264           # midspan [m]
      rate: 1000.0
      noise: 0.05               # [m/s^2] rms per axis at this bandwidth
      bias: [0.02, -0.03]       # residual zero-g offset after calibration [m/s^2]
      quantization: 0.01        # [m/s^2]
      delay: 0.001              # on-chip low-pass group delay [s]
      gyro: {noise: 0.004, quantization: 0.001}   # [rad/s]: 0.01 dps/sqrt(Hz), +-2000 dps
    - name: rocker_imu
      link: rocker
      position: 0.318           # midspan [m]
      rate: 1000.0
      noise: 0.05
      bias: [-0.01, 0.02]
      quantization: 0.01
      delay: 0.001
      gyro: {noise: 0.004, quantization: 0.001}

# The crank's drive (flexmech_ros.core.drive): a brushless servo motor on the crank shaft with
# a current-controlled amplifier. The command stays a torque [N m].
drive:
  torque_constant: 0.1          # [N m/A]
  current_limit: 25.0           # [A]: 2.5 N m peak
  current_time_constant: 0.0003 # [s] current loop, about 530 Hz bandwidth
  coulomb_friction: 0.01        # [N m] bearings and seals
  viscous_friction: 2.0e-5      # [N m s/rad]
  command_delay: 0.001          # [s] one fieldbus cycle
