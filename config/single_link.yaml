# A single flexible link on a motor hub with a tip mass: the classic rotating flexible beam.
# The beam has the section of Table 1 of Gasparetto (2001) (steel, 6 mm x 6 mm). Units: SI.
mechanism:
  name: single_flexible_link
  material: {EJ: 20.142, EA: 6.714e6, mu: 0.272}
  joints:
    A: {ground: [0.0, 0.0], state: hub_joint}      # motor hub (the encoder reads this)
    T: {guess: [0.6, 0.0]}                         # free tip
  links:
    - {name: link, from: A, to: T, length: 0.6, elements: 8}
  free_coordinates:
    - {name: q, link: link}
  reference_q: [0.0]
  erls_zero:                                       # clamped-hub ERLS: q is the hub angle
    - {link: link, end: start, component: theta}
  point_masses:
    - {joint: T, mass: 0.05}                       # tip payload [kg]
  rotary_inertias:
    - {link: link, end: start, inertia: 2.0e-3}    # motor rotor + hub [kg m^2]
  inputs:
    - {name: tau, link: link, end: start}
  gravity: {enabled: false, g: 9.81}               # the beam turns in the horizontal plane
  damping: {alpha: 0.0, beta: 0.0}
