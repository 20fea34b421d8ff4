#!/usr/bin/env python
"""Flexible four-bar of flexmech_ros experiment E1 (undamped, no gravity) in Exudyn.

Every link is a chain of planar ANCF cable elements (ObjectANCFCable2D: Euler-Bernoulli,
axial + bending, no rotary inertia of the section). The pins A, B, C, D join the end
nodes' positions only; the slopes (section rotations) of the two links meeting at a pin stay
independent. The lumped parts:

* point masses at B and C: a constant 4x4 mass matrix diag(m, m, 0, 0) on the end node's
  (x, y, x', y') coordinates (ObjectGenericODE2);
* rotary inertias at A (crank) and D (rocker), two ways (--inertia):
    rigid  a planar rigid body (NodeRigidBody2D + ObjectRigidBody2D, inertia J) rigidly
           attached to the beam's end node: ObjectJointGeneric between the body's
           MarkerBodyRigid and the ANCF node's MarkerNodeRigid (whose rotation is the slope's
           direction), constraining relative x, y and the rotation about z; the crank torque
           is a LoadCoordinate on the hub's angle coordinate;
    slope  the inertia J put on the end node's slope coordinates, mass matrix diag(0,0,J,J)
           (exact up to the axial strain of the slope, |r'| = 1 + eps); the torque is a
           LoadTorqueVector on the node's MarkerNodeRigid.

Input: crank torque +0.05 N m on [0, 0.1) s, -0.05 N m on [0.1, 0.2) s, then 0, held
constant over each step (set in a pre-step function at the step's midpoint time).

Output CSV (one row every --out-dt, interpolated from the sensors if the step does not
divide it): t, tau, q (absolute angle of the chord A->B of the crank), shaft_angle (rotation of
the crank's section at A), defl_coupler, defl_rocker (deflection of the midspan node from the
chord between the link's end pins, perpendicular to it, positive to the left of the chord
direction start->end), plus the positions of B, C and the two midspan nodes.

--restart solves each interval of constant torque separately (the solver restarts at 0.1 s and
0.2 s with consistent accelerations); without it, one run holds the torque through a pre-step
function. Environment: EXU_VERBOSE=<n> sets the solver's verboseMode; EXU_NO_PRESTEP=1 drops the
pre-step function (constant torque; only for measuring its cost).

Example (the settings of the comparison):
    python exudyn_fourbar.py --h 4e-5 --t-end 6 --restart --fast --solver sparse --out e1.csv
"""

import argparse
import math
import os
import sys
import time

T_START = time.perf_counter()

# -- the mechanism (SI units) ------------------------------------------------------------------
A = (0.0, 0.0)
D = (-0.332, 0.0)
L_CRANK, L_COUPLER, L_ROCKER = 0.360, 0.528, 0.636
EJ, EA, MU = 20.142, 6.714e6, 0.272
M_B = M_C = 0.040
J_A, J_D = 3.971e-4, 1.656e-4
PULSE = ((0.0, 0.1, 0.05), (0.1, 0.2, -0.05))


def torque(t):
    for t0, t1, tau in PULSE:
        if t0 <= t < t1:
            return tau
    return 0.0


def joint_c(b):
    """Position of C: the intersection of circles (B, L_coupler) and (D, L_rocker) on the +Y side."""
    dx, dy = D[0] - b[0], D[1] - b[1]
    d = math.hypot(dx, dy)
    a = (L_COUPLER ** 2 - L_ROCKER ** 2 + d * d) / (2 * d)
    h = math.sqrt(L_COUPLER ** 2 - a * a)
    ex, ey = dx / d, dy / d
    c1 = (b[0] + a * ex - h * ey, b[1] + a * ey + h * ex)
    c2 = (b[0] + a * ex + h * ey, b[1] + a * ey - h * ex)
    return c1 if c1[1] > 0 else c2


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--h", type=float, default=5e-5, help="fixed step [s]")
    p.add_argument("--t-end", type=float, default=6.0, help="simulated time [s]")
    p.add_argument("--elements", default="8,8,8", help="ANCF elements per link crank,coupler,rocker")
    p.add_argument("--out", required=True, help="output CSV")
    p.add_argument("--out-dt", type=float, default=1e-3, help="output spacing [s]")
    p.add_argument("--rho", type=float, default=0.9, help="spectral radius rho_inf of generalized-alpha")
    p.add_argument("--newton-tol", type=float, default=1e-6, help="Newton relative tolerance")
    p.add_argument("--abs-tol", type=float, default=1e-10, help="Newton absolute tolerance")
    p.add_argument("--residual-mode", type=int, default=0, choices=(0, 1),
                   help="Newton error measure: 0 residual, 1 increment (Exudyn newton.residualMode)")
    p.add_argument("--inertia", choices=("rigid", "slope"), default="rigid",
                   help="how the rotary inertias at A and D are attached (see module notes)")
    p.add_argument("--solver", choices=("dense", "sparse"), default="dense", help="linear solver")
    p.add_argument("--full-newton", action="store_true", help="full instead of modified Newton")
    p.add_argument("--fast", action="store_true", help="load exudynCPPfast (no range checks)")
    p.add_argument("--reduced-integration", type=int, default=0, choices=(0, 1, 2),
                   help="ObjectANCFCable2D.useReducedOrderIntegration (0: full Gauss order 9/5)")
    p.add_argument("--restart", action="store_true",
                   help="restart the solver at the torque's jumps (0.1 s, 0.2 s) instead of one run")
    p.add_argument("--gravity", type=float, default=0.0, help="gravity along -Y [m/s^2] (0: none, as E1)")
    p.add_argument("--free", action="store_true", help="no crank torque (the linkage moves under gravity alone)")
    p.add_argument("--pulse", action="append", default=None, metavar="T0,T1,TAU",
                   help="crank torque TAU [N m] on [T0, T1) s instead of E1's pulse (repeatable)")
    p.add_argument("--eigen", type=int, default=0,
                   help="print the lowest N natural frequencies at q = 0 (constrained eigenproblem)")
    return p.parse_args(argv)


def build(mbs, exu, eii, np, elements, inertia, reduced=0, gravity=0.0):
    """Add the four-bar to ``mbs``; return the handles needed for output and input.

    ``gravity`` [m/s^2] acts along -Y on the beams and the point masses at B and C (the hubs
    at A and D do not move)."""
    n_cr, n_co, n_ro = elements
    B = (A[0] + L_CRANK, A[1])
    C = joint_c(B)
    ground = mbs.AddNode(eii.NodePointGround(referenceCoordinates=[0.0, 0.0, 0.0]))
    g_x = mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=ground, coordinate=0))
    g_y = mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=ground, coordinate=1))

    def link(p0, p1, n_el):
        """A straight chain of ANCF cable elements from p0 to p1; returns its node list."""
        length = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
        ex, ey = (p1[0] - p0[0]) / length, (p1[1] - p0[1]) / length
        nodes = []
        for k in range(n_el + 1):
            s = length * k / n_el
            nodes.append(mbs.AddNode(eii.NodePoint2DSlope1(
                referenceCoordinates=[p0[0] + s * ex, p0[1] + s * ey, ex, ey])))
        for k in range(n_el):
            element = mbs.AddObject(eii.ObjectANCFCable2D(
                length=length / n_el, massPerLength=MU, bendingStiffness=EJ, axialStiffness=EA,
                nodeNumbers=[nodes[k], nodes[k + 1]], useReducedOrderIntegration=reduced))
            if gravity:
                mass = mbs.AddMarker(eii.MarkerBodyMass(bodyNumber=element))
                mbs.AddLoad(eii.LoadMassProportional(markerNumber=mass, loadVector=[0.0, -gravity, 0.0]))
        return nodes, math.atan2(ey, ex)

    crank, phi_cr = link(A, B, n_cr)
    coupler, phi_co = link(B, C, n_co)
    rocker, phi_ro = link(C, D, n_ro)

    def coord(node, i):
        return mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=node, coordinate=i))

    def pin_to_ground(node):
        for i, g in ((0, g_x), (1, g_y)):
            mbs.AddObject(eii.ObjectConnectorCoordinate(markerNumbers=[g, coord(node, i)]))

    def pin(node_a, node_b):
        for i in (0, 1):
            mbs.AddObject(eii.ObjectConnectorCoordinate(markerNumbers=[coord(node_a, i), coord(node_b, i)]))

    pin_to_ground(crank[0])          # A
    pin(crank[-1], coupler[0])       # B
    pin(coupler[-1], rocker[0])      # C
    pin_to_ground(rocker[-1])        # D

    for node, m in ((crank[-1], M_B), (coupler[-1], M_C)):
        mbs.AddObject(eii.ObjectGenericODE2(nodeNumbers=[node], massMatrix=np.diag([m, m, 0.0, 0.0])))
        if gravity:
            position = mbs.AddMarker(eii.MarkerNodePosition(nodeNumber=node))
            mbs.AddLoad(eii.LoadForceVector(markerNumber=position, loadVector=[0.0, -m * gravity, 0.0]))

    def rotary(node, J, pos, phi0):
        """Rotary inertia J on the section of ``node``; returns (marker, kind) the torque acts on."""
        section = mbs.AddMarker(eii.MarkerNodeRigid(nodeNumber=node))
        if inertia == "slope":
            mbs.AddObject(eii.ObjectGenericODE2(nodeNumbers=[node], massMatrix=np.diag([0.0, 0.0, J, J])))
            return section, "torque"
        # rigid hub: a planar rigid body at the pivot, rigidly attached to the end section
        # (relative x, y and rotation about z constrained); its own mass is irrelevant since
        # the pivot does not move, but must be > 0 for a regular mass matrix
        hub = mbs.AddNode(eii.NodeRigidBody2D(referenceCoordinates=[pos[0], pos[1], phi0]))
        body = mbs.AddObject(eii.ObjectRigidBody2D(nodeNumber=hub, mass=1e-3, inertia=J))
        m_body = mbs.AddMarker(eii.MarkerBodyRigid(bodyNumber=body))
        mbs.AddObject(eii.ObjectJointGeneric(markerNumbers=[m_body, section], constrainedAxes=[1, 1, 0, 0, 0, 1]))
        return coord(hub, 2), "coordinate"

    m_torque, kind = rotary(crank[0], J_A, A, phi_cr)
    rotary(rocker[-1], J_D, D, phi_ro)
    if kind == "coordinate":
        load = mbs.AddLoad(eii.LoadCoordinate(markerNumber=m_torque, load=torque(0.0)))
        set_torque = lambda m, tau: m.SetLoadParameter(load, "load", tau)  # noqa: E731
    else:
        load = mbs.AddLoad(eii.LoadTorqueVector(markerNumber=m_torque, loadVector=[0.0, 0.0, torque(0.0)]))
        set_torque = lambda m, tau: m.SetLoadParameter(load, "loadVector", [0.0, 0.0, tau])  # noqa: E731

    def sensor(node, kind):
        return mbs.AddSensor(eii.SensorNode(nodeNumber=node, storeInternal=True, writeToFile=False,
                                            outputVariableType=kind))

    P = exu.OutputVariableType.Position
    sensors = {
        "B": sensor(crank[-1], P), "C": sensor(coupler[-1], P), "D": sensor(rocker[-1], P),
        "A": sensor(crank[0], P),
        "midBC": sensor(coupler[n_co // 2], P), "midCD": sensor(rocker[n_ro // 2], P),
        "slopeA": sensor(crank[0], exu.OutputVariableType.Coordinates),
    }
    n_ode2 = mbs.systemData.NumberOfNodes()
    return {"set_torque": set_torque, "sensors": sensors, "crank0": crank[0], "n_nodes": n_ode2,
            "n_cr": n_cr, "n_co": n_co, "n_ro": n_ro}


def main(argv=None):
    args = parse_args(argv)
    if args.fast:
        sys.exudynFast = True
    import numpy as np
    import exudyn as exu
    import exudyn.itemInterface as eii
    t_import = time.perf_counter() - T_START

    elements = tuple(int(e) for e in args.elements.split(","))
    if len(elements) != 3 or any(e < 2 or e % 2 for e in elements):
        raise SystemExit("--elements needs three even numbers (a node at each midspan)")
    n_steps = int(round(args.t_end / args.h))
    if abs(n_steps * args.h - args.t_end) > 1e-9 * args.t_end:
        raise SystemExit("--h must divide --t-end")

    SC = exu.SystemContainer()
    mbs = SC.AddSystem()
    global PULSE
    if args.free:
        PULSE = ()
    elif args.pulse:
        PULSE = tuple(tuple(float(v) for v in p.split(",")) for p in args.pulse)
    parts = build(mbs, exu, eii, np, elements, args.inertia, args.reduced_integration, args.gravity)
    half_h = 0.5 * args.h
    current = [torque(0.0)]

    def pre_step(mbs_, t):              # t is the END of the coming step: hold tau(step midpoint)
        tau = torque(t - half_h)
        if tau != current[0]:
            parts["set_torque"](mbs_, tau)
            current[0] = tau
        return True

    if not os.environ.get("EXU_NO_PRESTEP"):
        mbs.SetPreStepUserFunction(pre_step)
    mbs.Assemble()

    s = exu.SimulationSettings()
    ti = s.timeIntegration
    ti.numberOfSteps = n_steps
    ti.endTime = args.t_end
    ti.adaptiveStep = False               # fixed step
    ti.automaticStepSize = False
    ti.verboseMode = int(os.environ.get("EXU_VERBOSE", "0"))
    ti.generalizedAlpha.spectralRadius = args.rho
    ti.generalizedAlpha.useIndex2Constraints = False     # index 3 (the default; index 2 is refused here)
    ti.generalizedAlpha.computeInitialAccelerations = True
    ti.newton.relativeTolerance = args.newton_tol
    ti.newton.useModifiedNewton = not args.full_newton
    ti.newton.absoluteTolerance = args.abs_tol
    ti.newton.residualMode = args.residual_mode
    s.solution.file.write = False
    s.solution.sensors.writePeriod = args.out_dt
    s.show.statistics = False
    s.show.computationTime = False
    s.linearSolver.solverType = (exu.LinearSolverType.EigenSparse if args.solver == "sparse"
                                 else exu.LinearSolverType.EXUdense)

    if args.eigen:
        freqs = eigenfrequencies(mbs, exu, np, args.eigen)
        print("natural frequencies at q=0 [Hz]:", " ".join(f"{f:.3f}" for f in freqs))

    t0 = time.perf_counter()
    if not args.restart:
        ok = mbs.SolveDynamic(s, solverType=exu.DynamicSolverType.GeneralizedAlpha)
        data = {k: mbs.GetSensorStoredData(v) for k, v in parts["sensors"].items()}
    else:
        # one solver run per interval of constant torque; each restart recomputes consistent
        # initial accelerations, so the jump of the torque does not leave the generalized-alpha
        # acceleration variables lagging behind
        mbs.SetPreStepUserFunction(0)
        cuts = sorted({0.0, args.t_end} | {t for seg in PULSE for t in seg[:2] if 0 < t < args.t_end})
        chunks, ok = {k: [] for k in parts["sensors"]}, True
        for t_a, t_b in zip(cuts[:-1], cuts[1:]):
            parts["set_torque"](mbs, torque(0.5 * (t_a + t_b)))
            ti.startTime, ti.endTime = t_a, t_b
            ti.numberOfSteps = int(round((t_b - t_a) / args.h))
            ok = mbs.SolveDynamic(s, solverType=exu.DynamicSolverType.GeneralizedAlpha,
                                  updateInitialValues=True) and ok
            for k, v in parts["sensors"].items():
                d = mbs.GetSensorStoredData(v)
                chunks[k].append(d if not chunks[k] else d[d[:, 0] > t_a + 0.5 * args.h])
        data = {k: np.vstack(v) for k, v in chunks.items()}
    t_solve = time.perf_counter() - t0
    if not ok:
        print("SolveDynamic reported failure", file=sys.stderr)

    t_s = data["B"][:, 0]
    t_out = np.arange(int(round(args.t_end / args.out_dt)) + 1) * args.out_dt
    t_out = t_out[t_out <= t_s[-1] + 1e-12]
    exact = len(t_s) == len(t_out) and np.max(np.abs(t_s - t_out)) < 1e-3 * args.h

    def at(key, col):
        y = data[key][:, col]
        return y if exact else np.interp(t_out, t_s, y)

    bx, by = at("B", 1), at("B", 2)
    ax, ay = at("A", 1), at("A", 2)
    cx, cy = at("C", 1), at("C", 2)
    dx, dy = at("D", 1), at("D", 2)
    q = np.unwrap(np.arctan2(by - ay, bx - ax))
    sx = 1.0 + at("slopeA", 3)            # crank's reference slope at A is (1, 0)
    sy = at("slopeA", 4)
    shaft = np.unwrap(np.arctan2(sy, sx))

    def deflection(p0x, p0y, p1x, p1y, mx, my):
        ex, ey = p1x - p0x, p1y - p0y
        n = np.hypot(ex, ey)
        return (ex * (my - p0y) - ey * (mx - p0x)) / n

    mbcx, mbcy = at("midBC", 1), at("midBC", 2)
    mcdx, mcdy = at("midCD", 1), at("midCD", 2)
    d_co = deflection(bx, by, cx, cy, mbcx, mbcy)
    d_ro = deflection(cx, cy, dx, dy, mcdx, mcdy)
    tau = np.array([torque(t) for t in t_out])        # the torque acting from t on
    cols = ["t", "tau", "q", "shaft_angle", "defl_coupler", "defl_rocker", "B_x", "B_y", "C_x", "C_y",
            "midBC_x", "midBC_y", "midCD_x", "midCD_y"]
    out = np.column_stack([t_out, tau, q, shaft, d_co, d_ro, bx, by, cx, cy, mbcx, mbcy, mcdx, mcdy])
    np.savetxt(args.out, out, delimiter=",", header=",".join(cols), comments="", fmt="%.12g")
    n_ode2 = len(mbs.systemData.GetODE2Coordinates())
    n_ae = len(mbs.systemData.GetAECoordinates())
    print(f"exudyn {exu.GetVersionString()} elements={elements} h={args.h:g} rho={args.rho:g} "
          f"inertia={args.inertia} solver={args.solver} newton={'full' if args.full_newton else 'modified'} "
          f"tol={args.newton_tol:g}/{args.abs_tol:g} mode={args.residual_mode} restart={args.restart} reduced={args.reduced_integration} fast={args.fast}: {n_ode2} ODE2 + {n_ae} AE coordinates, "
          f"{n_steps} steps; import {t_import:.3f} s, solve {t_solve:.3f} s "
          f"({1e6 * t_solve / n_steps:.1f} us/step); sensors on grid: {exact}; "
          f"total in-process {time.perf_counter() - T_START:.3f} s -> {args.out}")
    return 0 if ok else 1


def eigenfrequencies(mbs, exu, np, n):
    """Lowest ``n`` non-zero natural frequencies [Hz] of the constrained linearised system at q=0."""
    try:
        import scipy  # noqa: F401
    except ImportError:
        print("(scipy missing: no eigenvalues)")
        return []
    s = exu.SimulationSettings()
    values, _ = mbs.ComputeODE2Eigenvalues(simulationSettings=s, useSparseSolver=False,
                                           numberOfEigenvalues=0, constrainedCoordinates=[],
                                           convert2Frequencies=False, useAbsoluteValues=True,
                                           computeComplexEigenvalues=False)
    omega2 = np.sort(np.asarray(values).real)
    f = np.sqrt(np.clip(omega2, 0, None)) / (2 * np.pi)
    f = f[f > 1e-3]                       # drop the rigid-body mode of the four-bar
    return f[:n]


if __name__ == "__main__":
    sys.exit(main())
