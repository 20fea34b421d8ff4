"""The physics core of flexmech_ros: numpy and scipy only, never rclpy.

One concept per module: ``beam`` (the element), ``mechanism`` (links, nodes, DOF
numbering, YAML), ``kinematics`` (ERLS position, S, dS/dq), ``dynamics`` (the
non-linear model, eqs. 29-31 and 35-36), ``linearization`` (eqs. 37-47, ZOH),
``tables`` (tabulated configuration terms), ``integration`` (exponential
integrator, Radau reference), ``modal``, ``pid``, ``plant`` (drive behaviour and
deadlines), ``experiments`` (E1-E6, R), ``metrics``, ``errors``.
"""
