# The flexible four-bar of Gasparetto (2001), Table 1, in the conventions of
# docs/mechanisms.md. Units: SI (m, kg, N, rad).
mechanism:
  name: gasparetto2001_fourbar
  material:                      # defaults of every link
    EJ: 20.142                   # flexural stiffness [N m^2]
    EA: 6.714e6                  # axial stiffness [N] (spec convention: E = EJ / J)
    mu: 0.272                    # distributed mass [kg/m]
  joints:
    A: {ground: [0.0, 0.0], state: crank_joint}     # crank pivot (the motor shaft)
    B: {guess: [0.360, 0.0], state: coupler_joint}  # guesses at reference_q pick the branch
    C: {guess: [0.104832, 0.462248]}
    D: {ground: [-0.332, 0.0], state: rocker_joint} # rocker pivot
  links:                         # nodes are numbered link by link, start to end
    - {name: crank,   from: A, to: B, length: 0.360, elements: 1}
    - {name: coupler, from: B, to: C, length: 0.528, elements: 2}
    - {name: rocker,  from: C, to: D, length: 0.636, elements: 2}
  free_coordinates:              # absolute ERLS angle of a link, counter-clockwise from +X
    - {name: q, link: crank}
  reference_q: [0.0]
  erls_zero:                     # elastic DOFs forced to zero to define the ERLS (eq. 15)
    - {joint: C, component: x}
  point_masses:
    - {joint: B, mass: 0.040}
    - {joint: C, mass: 0.040}
  rotary_inertias:
    - {link: crank,  end: start, inertia: 3.971e-4}   # joint A, motor side (node 1)
    - {link: rocker, end: end,   inertia: 1.656e-4}   # joint D (node 8)
  inputs:
    - {name: tau, link: crank, end: start}            # crank torque on node 1 [N m]
  gravity: {enabled: false, g: 9.81}                  # along -Y when enabled
  damping: {alpha: 0.0, beta: 0.0}                    # Rayleigh, eq. (29); paper gives none
