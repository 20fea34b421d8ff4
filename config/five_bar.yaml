# A planar five-bar with two motors (a closed chain with two free coordinates): cranks at the
# ground pins A and E, two arms meeting at the end effector C. Links with the section of
# Table 1 of Gasparetto (2001). Units: SI.
# ERLS: each crank's rotation at its motor is zeroed, so q1 and q2 are the shaft angles.
# `flexmech modes`, `linearize` and `simulate --inputs` take it, and the plant steps it with
# the exact step (0.38 ms per 1 ms step with the stops: 2.7x real time).
mechanism:
  name: five_bar
  material: {EJ: 20.142, EA: 6.714e+6, mu: 0.272}
  joints:
    A: {ground: [0.0, 0.0], state: left_joint}
    B: {guess: [0.0, 0.2], state: left_elbow_joint}      # left arm relative to the left crank
    # right arm relative to the left arm; its stops keep the arms 0.2 rad from collinear: the
    # boundary of the five-bar's workspace, where the motors' angles stop fixing the linkage
    # (the direct-kinematics singularity: outside the model's ERLS, as it is the machine's).
    # A pure spring: a rate term reads the arm tips' vibration here, and fed energy in.
    C: {guess: [0.1, 0.4], state: effector_joint, stop: {lower: -2.94, upper: -0.2, stiffness: 1.0e+3, damping: 0.0}}
    D: {guess: [0.2, 0.2]}
    E: {ground: [0.2, 0.0], state: right_joint}
  links:
    - {name: left_crank,  from: A, to: B, length: 0.2,       elements: 2}
    - {name: left_arm,    from: B, to: C, length: 0.2236068, elements: 2}
    - {name: right_arm,   from: C, to: D, length: 0.2236068, elements: 2}
    - {name: right_crank, from: D, to: E, length: 0.2,       elements: 2}
  free_coordinates:
    - {name: q1, link: left_crank}
    - {name: q2, link: right_crank}
  reference_q: [1.5707963, -1.5707963]
  erls_zero:
    - {link: left_crank,  end: start, component: theta}
    - {link: right_crank, end: end,   component: theta}
  point_masses:
    - {joint: C, mass: 0.05}                       # end effector [kg]
  rotary_inertias:
    - {link: left_crank,  end: start, inertia: 4.0e-4}
    - {link: right_crank, end: end,   inertia: 4.0e-4}
  inputs:
    - {name: left, link: left_crank, end: start}
    - {name: right, link: right_crank, end: end}
  gravity: {enabled: false, g: 9.81}
  damping: {alpha: 0.0, beta: 0.0}
