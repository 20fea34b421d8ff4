#!/usr/bin/env python
"""The two-link flexible arm of config/two_link_arm.yaml in Exudyn, for an independent check.

Run it with a Python that has Exudyn (it is not a dependency of flexmech_ros); it prints the
lowest natural frequencies at the straight configuration and writes the response to two torque
pulses as CSV. ``benchmarks/compare_arm.py`` runs it and flexmech_ros side by side.

The model (SI units, the values of config/two_link_arm.yaml, horizontal: no gravity):

* each link a chain of planar ANCF cable elements (ObjectANCFCable2D: Euler-Bernoulli, axial and
  bending, no rotary inertia of the section), upper arm A -> B (0.40 m), forearm B -> T (0.30 m);
* the shoulder pin A joins the upper arm's first node to the ground (positions only), the elbow
  pin B joins the upper arm's last node and the forearm's first node (positions only: the
  sections' rotations stay independent);
* the shoulder rotor (2e-3 kg m^2) a planar rigid body at A attached rigidly to the upper arm's
  first section (ObjectJointGeneric on x, y and the rotation), the shoulder torque on its angle;
* the elbow rotor (2e-4 kg m^2) a rigid body at B attached so to the forearm's first section,
  the elbow torque on its angle and its reaction (a torque vector) on the upper arm's last
  section; the rotor body's mass (1e-3 kg) is taken from the elbow motor's point mass at B
  (0.15 kg in all);
* the payload (0.05 kg) a point mass on the forearm's last node (a 4x4 mass matrix
  diag(m, m, 0, 0) on its coordinates).

Input: the shoulder and elbow torques of ``--pulse`` (each T0,T1,TAU_SHOULDER,TAU_ELBOW,
repeatable; default +0.05/+0.02 N m on [0, 0.1) s, then -0.05/-0.02 N m on [0.1, 0.2) s),
constant between their jumps, where the solver restarts. Output CSV: t, the shoulder angle (the
shoulder rotor's), the elbow angle (the elbow rotor's minus the upper arm's last section's),
the positions of B and T.

Example: python exudyn_arm.py --elements 8,8 --h 2e-5 --t-end 0.5 --eigen 6 --out arm.csv
"""

import argparse
import sys
import time

L_UPPER, L_FORE = 0.40, 0.30
EJ, EA, MU = 20.142, 6.714e6, 0.272
M_ELBOW, M_TIP = 0.15, 0.05
J_SHOULDER, J_ELBOW = 2.0e-3, 2.0e-4
M_HUB = 1e-3                     # the elbow rotor body's own mass [kg], part of M_ELBOW
PULSE = ((0.0, 0.1, 0.05, 0.02), (0.1, 0.2, -0.05, -0.02))


def torques(t, pulses):
    for t0, t1, tau_s, tau_e in pulses:
        if t0 <= t < t1:
            return tau_s, tau_e
    return 0.0, 0.0


def build(mbs, exu, eii, np, elements):
    """The arm in ``mbs``; returns the torque setter and the sensors."""
    ground = mbs.AddNode(eii.NodePointGround(referenceCoordinates=[0.0, 0.0, 0.0]))

    def coord(node, i):
        return mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=node, coordinate=i))

    def link(x0, length, n_el):
        nodes = [mbs.AddNode(eii.NodePoint2DSlope1(
            referenceCoordinates=[x0 + length * k / n_el, 0.0, 1.0, 0.0])) for k in range(n_el + 1)]
        for k in range(n_el):
            mbs.AddObject(eii.ObjectANCFCable2D(
                length=length / n_el, massPerLength=MU, bendingStiffness=EJ, axialStiffness=EA,
                nodeNumbers=[nodes[k], nodes[k + 1]]))
        return nodes

    upper = link(0.0, L_UPPER, elements[0])
    fore = link(L_UPPER, L_FORE, elements[1])
    for i in (0, 1):
        mbs.AddObject(eii.ObjectConnectorCoordinate(markerNumbers=[coord(ground, i), coord(upper[0], i)]))
        mbs.AddObject(eii.ObjectConnectorCoordinate(markerNumbers=[coord(upper[-1], i), coord(fore[0], i)]))
    for node, m in ((upper[-1], M_ELBOW - M_HUB), (fore[-1], M_TIP)):
        mbs.AddObject(eii.ObjectGenericODE2(nodeNumbers=[node], massMatrix=np.diag([m, m, 0.0, 0.0])))

    def hub(node, x, inertia, mass):
        """A rotor: a rigid body at ``x`` fixed to the section of ``node``; its angle marker."""
        h = mbs.AddNode(eii.NodeRigidBody2D(referenceCoordinates=[x, 0.0, 0.0]))
        body = mbs.AddObject(eii.ObjectRigidBody2D(nodeNumber=h, mass=mass, inertia=inertia))
        mbs.AddObject(eii.ObjectJointGeneric(
            markerNumbers=[mbs.AddMarker(eii.MarkerBodyRigid(bodyNumber=body)),
                           mbs.AddMarker(eii.MarkerNodeRigid(nodeNumber=node))],
            constrainedAxes=[1, 1, 0, 0, 0, 1]))
        return h, coord(h, 2)

    hub_s, m_shoulder = hub(upper[0], 0.0, J_SHOULDER, 1e-3)   # at the fixed pin: mass irrelevant
    hub_e, m_elbow = hub(fore[0], L_UPPER, J_ELBOW, M_HUB)
    load_s = mbs.AddLoad(eii.LoadCoordinate(markerNumber=m_shoulder, load=0.0))
    load_e = mbs.AddLoad(eii.LoadCoordinate(markerNumber=m_elbow, load=0.0))
    reaction = mbs.AddLoad(eii.LoadTorqueVector(
        markerNumber=mbs.AddMarker(eii.MarkerNodeRigid(nodeNumber=upper[-1])), loadVector=[0.0, 0.0, 0.0]))

    def set_torques(m, tau_s, tau_e):
        m.SetLoadParameter(load_s, "load", tau_s)
        m.SetLoadParameter(load_e, "load", tau_e)
        m.SetLoadParameter(reaction, "loadVector", [0.0, 0.0, -tau_e])

    def sensor(node, kind):
        return mbs.AddSensor(eii.SensorNode(nodeNumber=node, storeInternal=True, writeToFile=False,
                                            outputVariableType=kind))

    C = exu.OutputVariableType.Coordinates
    sensors = {"hub_s": sensor(hub_s, C), "hub_e": sensor(hub_e, C), "B": sensor(upper[-1], C),
               "T": sensor(fore[-1], C)}
    return set_torques, sensors


def eigenfrequencies(mbs, np, n):
    """The lowest ``n`` non-zero natural frequencies [Hz] of the linearised constrained system."""
    import exudyn as exu

    values, _ = mbs.ComputeODE2Eigenvalues(simulationSettings=exu.SimulationSettings(),
                                           useSparseSolver=False, numberOfEigenvalues=0,
                                           constrainedCoordinates=[], convert2Frequencies=False,
                                           useAbsoluteValues=True, computeComplexEigenvalues=False)
    f = np.sqrt(np.clip(np.sort(np.asarray(values).real), 0, None)) / (2 * np.pi)
    return f[f > 1e-2][:n]                  # the two rigid modes (free rotors) dropped


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--elements", default="8,8", help="ANCF elements per link: upper arm, forearm")
    p.add_argument("--h", type=float, default=2e-5, help="fixed step [s]")
    p.add_argument("--t-end", type=float, default=0.5, help="simulated time [s]")
    p.add_argument("--out-dt", type=float, default=1e-3, help="output spacing [s]")
    p.add_argument("--rho", type=float, default=0.9, help="rho_inf of generalized-alpha")
    p.add_argument("--pulse", action="append", metavar="T0,T1,TAU_S,TAU_E",
                   help="shoulder and elbow torques [N m] on [T0, T1) s (repeatable)")
    p.add_argument("--eigen", type=int, default=0, help="print the lowest N natural frequencies")
    p.add_argument("--out", help="output CSV (none: no time run)")
    args = p.parse_args(argv)
    import numpy as np
    import exudyn as exu
    import exudyn.itemInterface as eii

    elements = tuple(int(e) for e in args.elements.split(","))
    pulses = tuple(tuple(float(v) for v in s.split(",")) for s in args.pulse) if args.pulse else PULSE
    SC = exu.SystemContainer()
    mbs = SC.AddSystem()
    set_torques, sensors = build(mbs, exu, eii, np, elements)
    mbs.Assemble()
    if args.eigen:
        print("natural frequencies at q = (0, 0) [Hz]:",
              " ".join(f"{f:.4f}" for f in eigenfrequencies(mbs, np, args.eigen)))
    if not args.out:
        return 0
    s = exu.SimulationSettings()
    ti = s.timeIntegration
    ti.adaptiveStep = ti.automaticStepSize = False
    ti.verboseMode = 0
    ti.generalizedAlpha.spectralRadius = args.rho
    ti.generalizedAlpha.computeInitialAccelerations = True
    ti.newton.relativeTolerance, ti.newton.absoluteTolerance = 1e-6, 1e-10
    s.solution.file.write = False
    s.solution.sensors.writePeriod = args.out_dt
    s.show.statistics = s.show.computationTime = False
    cuts = sorted({0.0, args.t_end} | {t for seg in pulses for t in seg[:2] if 0 < t < args.t_end})
    chunks, ok, t0 = {k: [] for k in sensors}, True, time.perf_counter()
    for t_a, t_b in zip(cuts[:-1], cuts[1:]):       # a restart at every jump of the torques
        set_torques(mbs, *torques(0.5 * (t_a + t_b), pulses))
        ti.startTime, ti.endTime = t_a, t_b
        ti.numberOfSteps = int(round((t_b - t_a) / args.h))
        ok = mbs.SolveDynamic(s, solverType=exu.DynamicSolverType.GeneralizedAlpha,
                              updateInitialValues=True) and ok
        for k, v in sensors.items():
            d = mbs.GetSensorStoredData(v)
            chunks[k].append(d if not chunks[k] else d[d[:, 0] > t_a + 0.5 * args.h])
    data = {k: np.vstack(v) for k, v in chunks.items()}
    t = data["B"][:, 0]
    grid = np.arange(int(round(args.t_end / args.out_dt)) + 1) * args.out_dt
    grid = grid[grid <= t[-1] + 1e-12]

    def at(key, col):
        return np.interp(grid, t, data[key][:, col])

    # a slope node's coordinates are displacements from its reference: x, y, x', y' (ref 1, 0)
    upper_end = np.arctan2(at("B", 4), 1.0 + at("B", 3))
    shoulder, elbow = at("hub_s", 3), at("hub_e", 3) - upper_end
    cols = ["t", "shoulder_joint", "elbow_joint", "B_x", "B_y", "T_x", "T_y"]
    out = np.column_stack([grid, shoulder, elbow, L_UPPER + at("B", 1), at("B", 2),
                           L_UPPER + L_FORE + at("T", 1), at("T", 2)])
    np.savetxt(args.out, out, delimiter=",", header=",".join(cols), comments="", fmt="%.12g")
    print(f"exudyn {exu.config.Version()}: elements {elements}, h {args.h:g} s, solve "
          f"{time.perf_counter() - t0:.1f} s -> {args.out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
