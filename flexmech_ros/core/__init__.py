"""The physics core of flexmech_ros: numpy and scipy only, never rclpy.

One concept per module: ``beam`` (the element), ``mechanism`` (links, nodes, DOF
numbering, YAML), ``kinematics`` (ERLS position, S, dS/dq), ``dynamics`` (the
non-linear model, eqs. 29-31 and 35-36), ``linearization`` (eqs. 37-47, ZOH),
``tables`` (tabulated configuration terms and co-rotated propagators), ``systems``
(the System protocol and its kinds), ``integration`` (exponential integrator, Radau
reference), ``atlas`` (regular ERLS charts over the configuration curve), ``simulator``
(stepping a system or an atlas to a time), ``modal``, ``pid``, ``plant`` (drive behaviour and
deadlines), ``experiments`` (E1-E6, R), ``metrics``, ``errors``.
"""
