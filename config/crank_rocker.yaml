# A Grashof crank-rocker (0.15 + 0.50 <= 0.45 + 0.40): the crank turns fully, the rocker swings.
# Links with the section of Table 1 of Gasparetto (2001); lumped parts as on the paper's rig.
# ERLS: the crank's rotation at the motor is zeroed, so q is the shaft angle and the chart is
# regular over the whole turn (one periodic table). The paper's choice, {joint: C, component: x},
# also works: it is singular near the rocker's toggles and the plant changes chart there.
# Units: SI.
mechanism:
  name: grashof_crank_rocker
  material: {EJ: 20.142, EA: 6.714e6, mu: 0.272}
  joints:
    A: {ground: [0.0, 0.0], state: crank_joint}
    B: {guess: [0.15, 0.0], state: coupler_joint}
    C: {guess: [0.385714, 0.383326]}
    D: {ground: [0.5, 0.0], state: rocker_joint}
  links:
    - {name: crank,   from: A, to: B, length: 0.15, elements: 2}
    - {name: coupler, from: B, to: C, length: 0.45, elements: 2}
    - {name: rocker,  from: C, to: D, length: 0.40, elements: 2}
  free_coordinates:
    - {name: q, link: crank}
  reference_q: [0.0]
  erls_zero:
    - {link: crank, end: start, component: theta}
  point_masses:
    - {joint: B, mass: 0.040}
    - {joint: C, mass: 0.040}
  rotary_inertias:
    - {link: crank,  end: start, inertia: 3.971e-4}
    - {link: rocker, end: end,   inertia: 1.656e-4}
  inputs:
    - {name: tau, link: crank, end: start}
  gravity: {enabled: false, g: 9.81}
  damping: {alpha: 0.0, beta: 0.0}
