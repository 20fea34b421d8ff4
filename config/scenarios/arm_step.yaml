# Both joints of the two-link flexible arm (../two_link_arm.yaml: shoulder motor at ground,
# elbow motor between the links) stepped together at 0.5 s: the shoulder by 0.3 rad, the
# elbow by -0.3 rad. Two motors: the plant publishes the set-points on `setpoints`
# (std_msgs/Float64MultiArray, shoulder then elbow, the YAML's input order).
# The built-in PID, one per motor on the encoders (feedback_joint [shoulder_joint, elbow_joint],
# kp [0.3, 0.3], kd [0.1, 0.003], u_min/u_max -+0.5: the gains loop_analysis.joint_pd_radius
# ranks stable with 1-3 ms of delay), measured offline and in lockstep alike: rise 0.86 s,
# overshoot 29.8 %, settling 5.93 s (fails: this decoupled joint PD hardly damps the arm's
# swing), steady-state error 3.9e-3 rad, elbow IAE 0.22 rad s, peak shoulder torque 0.09 N m,
# residual vibration at the forearm's tip 4.1e-5 m rms.
#   .venv/bin/flexmech test-controller --scenario config/scenarios/arm_step.yaml --lockstep --out results/arm \
#     --controller ".venv/bin/pid_controller_node --ros-args -p feedback_joint:='[shoulder_joint, elbow_joint]' \
#       -p kp:='[0.3, 0.3]' -p kd:='[0.1, 0.003]' -p u_min:=-0.5 -p u_max:=0.5"
scenario:
  name: arm_step
  description: "two-link arm: shoulder +0.3 rad and elbow -0.3 rad steps at 0.5 s"
  duration: 8.0                       # simulated time [s]
  plant:
    mechanism_config: ../two_link_arm.yaml   # relative to this file
    damping_ratio: 0.01
    torque_limit: 0.5                 # [N m]: this light arm's range (the default 2 N m is the four-bar's)
  setpoints:
    shoulder_joint:
      initial: 0.0
      segments:
        - {type: step, time: 0.5, value: 0.3}
    elbow_joint:
      initial: 0.0
      segments:
        - {type: step, time: 0.5, value: -0.3}
  criteria:
    rise_time: {joint: shoulder_joint, max: 1.0}            # [s]
    overshoot: {joint: shoulder_joint, max: 35.0}           # [% of the step]
    settling_time: {joint: shoulder_joint, max: 4.0}        # [s]
    steady_state_error: {joint: shoulder_joint, max: 0.01}  # [rad]
    iae: {joint: elbow_joint, max: 0.5}                     # [rad s]
    peak_torque: {joint: shoulder_joint, max: 0.5}          # [N m]
    residual_vibration_rms: {point: {link: forearm, position: 0.30}, max: 1.0e-4}  # [m], the tip
