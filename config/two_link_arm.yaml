# A two-link flexible serial arm turning in a horizontal plane: a shoulder motor at the ground
# pin A drives the upper arm, an elbow motor at B (its body on the upper arm, its shaft on the
# forearm) drives the forearm relative to the upper arm. Links with the section of Table 1 of
# Gasparetto (2001) (steel, 6 mm x 6 mm). Units: SI.
# ERLS: each link's rotation at its motor is zeroed, so q1 and q2 are the absolute angles of
# the two motor shafts' links. Two free coordinates: `flexmech modes`, `linearize` and
# `simulate --inputs` take it; the plant steps it with the exact step (0.22 ms per 1 ms step,
# 4.6x real time).
mechanism:
  name: two_link_flexible_arm
  material: {EJ: 20.142, EA: 6.714e+6, mu: 0.272}
  joints:
    A: {ground: [0.0, 0.0], state: shoulder_joint}   # shoulder encoder: the upper arm's angle
    B: {guess: [0.4, 0.0], state: elbow_joint}       # elbow encoder: forearm relative to upper arm
    T: {guess: [0.7, 0.0]}                           # free tip (payload)
  links:
    - {name: upper_arm, from: A, to: B, length: 0.40, elements: 2}
    - {name: forearm,   from: B, to: T, length: 0.30, elements: 2}
  free_coordinates:
    - {name: q1, link: upper_arm}
    - {name: q2, link: forearm}
  reference_q: [0.0, 0.0]
  erls_zero:
    - {link: upper_arm, end: start, component: theta}
    - {link: forearm,   end: start, component: theta}
  point_masses:
    - {joint: B, mass: 0.15}                         # elbow motor [kg]
    - {joint: T, mass: 0.05}                         # payload [kg]
  rotary_inertias:
    - {link: upper_arm, end: start, inertia: 2.0e-3} # shoulder rotor + hub [kg m^2]
    - {link: forearm,   end: start, inertia: 2.0e-4} # elbow rotor [kg m^2]
  inputs:
    - {name: shoulder, link: upper_arm, end: start}
    - {name: elbow, link: forearm, end: start, reaction: {link: upper_arm, end: end}}
  gravity: {enabled: false, g: 9.81}
  damping: {alpha: 0.0, beta: 0.0}
