#!/usr/bin/env python
"""A planar flexible mechanism described in JSON, in Exudyn, for an independent check.

Run it with a Python that has Exudyn (it is not a dependency of flexmech_ros; this script
imports nothing of it). ``benchmarks/compare_mechanism.py`` writes the JSON from a mechanism
YAML of flexmech_ros (the joints' positions at its reference configuration), runs this script
and compares. The model (SI units, no end stops, undamped; with ``gravity`` in the JSON,
``g`` [m/s^2] along -y on the beams, the point masses and the moving rotors, and the run starts
from the static deflection with every input's rotation held, released at t = 0):

* each link a chain of planar ANCF cable elements (ObjectANCFCable2D: Euler-Bernoulli, axial and
  bending, no rotary inertia of the section) from its start joint to its end joint;
* a pin joins the positions of the link ends meeting at it (ObjectConnectorCoordinate on x and
  y; the sections' rotations stay independent), a ground pin joins them to the ground;
* a point mass on the first link end at its joint (a 4x4 mass matrix diag(m, m, 0, 0) on the
  node's coordinates);
* a rotary inertia J at a link end: a planar rigid body (a rotor) at the node attached rigidly
  to its section (ObjectJointGeneric on x, y and the rotation; its reference angle the
  link's); at a moving joint its mass,
  1e-3 kg, is taken from the point mass there when there is one (else it adds to the joint);
* an input's torque on its rotor's angle (LoadCoordinate) or, without a rotor at its link end,
  as a torque vector on the node's section; its reaction, when it has one, as the opposite
  torque vector on the reaction's link end section.

The torques of ``pulses`` in the JSON (``[t0, t1, [tau per input]]``) are constant between their
jumps, where the solver restarts (consistent accelerations). Output CSV, one row every
``--out-dt``: ``t`` and, for the first, middle and last node of every link (its ``nodes`` in the
JSON: 0, n/2, n), ``<link>_<k>_x``, ``_y`` (position [m]) and ``_phi`` (the section's angle
[rad], continuous).

Example: python exudyn_mechanism.py --model arm.json --h 5e-6 --t-end 0.5 --eigen 6 --out arm.csv
"""

import argparse
import json
import math
import os
import sys
import time

M_HUB = 1e-3          # a rotor's own mass [kg]


def build(mbs, exu, eii, np, model):
    """The mechanism in ``mbs``; returns ``(set_torques, sensors)``."""
    mat = model["material"]
    pos = {name: j["position"] for name, j in model["joints"].items()}
    ground = mbs.AddNode(eii.NodePointGround(referenceCoordinates=[0.0, 0.0, 0.0]))

    def coord(node, i):
        return mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=node, coordinate=i))

    g = model.get("gravity", 0.0)

    def weigh(marker):
        if g:
            mbs.AddLoad(eii.LoadMassProportional(markerNumber=mbs.AddMarker(marker), loadVector=[0.0, -g, 0.0]))

    links, at_joint = {}, {name: [] for name in pos}
    for link in model["links"]:
        p0, p1, n_el = pos[link["from"]], pos[link["to"]], link["elements"]
        length = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
        ex, ey = (p1[0] - p0[0]) / length, (p1[1] - p0[1]) / length
        nodes = [mbs.AddNode(eii.NodePoint2DSlope1(referenceCoordinates=[
            p0[0] + length * k / n_el * ex, p0[1] + length * k / n_el * ey, ex, ey]))
            for k in range(n_el + 1)]
        for k in range(n_el):
            element = mbs.AddObject(eii.ObjectANCFCable2D(
                length=length / n_el, massPerLength=mat["mu"], bendingStiffness=mat["EJ"],
                axialStiffness=mat["EA"], nodeNumbers=[nodes[k], nodes[k + 1]]))
            weigh(eii.MarkerBodyMass(bodyNumber=element))
        links[link["name"]] = (nodes, (ex, ey))
        at_joint[link["from"]].append(nodes[0])
        at_joint[link["to"]].append(nodes[-1])
    for name, nodes in at_joint.items():
        first = [ground] if model["joints"][name]["ground"] else nodes[:1]
        for node in (nodes if model["joints"][name]["ground"] else nodes[1:]):
            for i in (0, 1):
                mbs.AddObject(eii.ObjectConnectorCoordinate(markerNumbers=[coord(first[0], i),
                                                                           coord(node, i)]))

    def end_node(spec):
        nodes, _ = links[spec["link"]]
        return nodes[0] if spec["end"] == "start" else nodes[-1]

    def joint_of(spec):
        link = next(l for l in model["links"] if l["name"] == spec["link"])
        return link["from"] if spec["end"] == "start" else link["to"]

    masses = {pm["joint"]: pm["mass"] for pm in model["point_masses"]}
    rotors = {}
    for ri in model["rotary_inertias"]:
        joint = joint_of(ri)
        mass = M_HUB
        if not model["joints"][joint]["ground"] and masses.get(joint, 0.0) > 2 * M_HUB:
            masses[joint] -= M_HUB
        node = end_node(ri)
        p, (ex, ey) = pos[joint], links[ri["link"]][1]
        hub = mbs.AddNode(eii.NodeRigidBody2D(referenceCoordinates=[p[0], p[1], math.atan2(ey, ex)]))
        body = mbs.AddObject(eii.ObjectRigidBody2D(nodeNumber=hub, mass=mass, inertia=ri["inertia"]))
        if not model["joints"][joint]["ground"]:
            weigh(eii.MarkerBodyMass(bodyNumber=body))
        mbs.AddObject(eii.ObjectJointGeneric(
            markerNumbers=[mbs.AddMarker(eii.MarkerBodyRigid(bodyNumber=body)),
                           mbs.AddMarker(eii.MarkerNodeRigid(nodeNumber=node))],
            constrainedAxes=[1, 1, 0, 0, 0, 1]))
        rotors[(ri["link"], ri["end"])] = (coord(hub, 2), body)
    for joint, m in masses.items():
        node = at_joint[joint][0]
        mbs.AddObject(eii.ObjectGenericODE2(nodeNumbers=[node], massMatrix=np.diag([m, m, 0.0, 0.0])))
        if g:
            mbs.AddLoad(eii.LoadForceVector(markerNumber=mbs.AddMarker(eii.MarkerNodePosition(nodeNumber=node)),
                                            loadVector=[0.0, -m * g, 0.0]))
    holds = []                 # every input's rotation held (a static start under gravity)
    for spec in model["inputs"] if g else []:
        angle, body = rotors[(spec["link"], spec["end"])]
        if spec.get("reaction"):
            other = mbs.AddMarker(eii.MarkerNodeRigid(nodeNumber=end_node(spec["reaction"])))
            holds.append(mbs.AddObject(eii.ObjectJointGeneric(
                markerNumbers=[mbs.AddMarker(eii.MarkerBodyRigid(bodyNumber=body)), other],
                constrainedAxes=[0, 0, 0, 0, 0, 1])))
        else:
            holds.append(mbs.AddObject(eii.ObjectConnectorCoordinate(markerNumbers=[coord(ground, 2), angle])))

    setters = []

    def torque_on(spec, sign):
        key = (spec["link"], spec["end"])
        if key in rotors:
            load = mbs.AddLoad(eii.LoadCoordinate(markerNumber=rotors[key][0], load=0.0))
            return lambda m, tau: m.SetLoadParameter(load, "load", sign * tau)
        marker = mbs.AddMarker(eii.MarkerNodeRigid(nodeNumber=end_node(spec)))
        load = mbs.AddLoad(eii.LoadTorqueVector(markerNumber=marker, loadVector=[0.0, 0.0, 0.0]))
        return lambda m, tau: m.SetLoadParameter(load, "loadVector", [0.0, 0.0, sign * tau])

    for spec in model["inputs"]:
        parts = [torque_on(spec, 1.0)] + ([torque_on(spec["reaction"], -1.0)]
                                          if spec.get("reaction") else [])
        setters.append(parts)

    def set_torques(m, taus):
        for parts, tau in zip(setters, taus):
            for part in parts:
                part(m, tau)

    sensors = {}
    for link in model["links"]:
        nodes, _ = links[link["name"]]
        for k in (0, len(nodes) // 2, len(nodes) - 1):
            sensors[(link["name"], k)] = mbs.AddSensor(eii.SensorNode(
                nodeNumber=nodes[k], storeInternal=True, writeToFile=False,
                outputVariableType=exu.OutputVariableType.Coordinates))
    return set_torques, sensors, links, holds


def eigenfrequencies(mbs, exu, np, n):
    """The lowest ``n`` non-zero natural frequencies [Hz] of the linearised constrained system."""
    values, _ = mbs.ComputeODE2Eigenvalues(simulationSettings=exu.SimulationSettings(),
                                           useSparseSolver=False, numberOfEigenvalues=0,
                                           constrainedCoordinates=[], convert2Frequencies=False,
                                           useAbsoluteValues=True, computeComplexEigenvalues=False)
    f = np.sqrt(np.clip(np.sort(np.asarray(values).real), 0, None)) / (2 * np.pi)
    return f[f > 1e-2][:n]                  # the rigid modes (free rotors) dropped


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", required=True, help="the mechanism as JSON (see module notes)")
    p.add_argument("--h", type=float, default=5e-6, help="fixed step [s]")
    p.add_argument("--t-end", type=float, default=0.5, help="simulated time [s]")
    p.add_argument("--out-dt", type=float, default=1e-3, help="output spacing [s]")
    p.add_argument("--rho", type=float, default=0.9, help="rho_inf of generalized-alpha")
    p.add_argument("--eigen", type=int, default=0, help="print the lowest N natural frequencies")
    p.add_argument("--out", help="output CSV (none: no time run)")
    args = p.parse_args(argv)
    import numpy as np
    import exudyn as exu
    import exudyn.itemInterface as eii

    with open(args.model, encoding="utf-8") as fh:
        model = json.load(fh)
    SC = exu.SystemContainer()
    mbs = SC.AddSystem()
    set_torques, sensors, links, holds = build(mbs, exu, eii, np, model)
    mbs.Assemble()
    if args.eigen:
        print("natural frequencies at the reference configuration [Hz]:",
              " ".join(f"{f:.4f}" for f in eigenfrequencies(mbs, exu, np, args.eigen)))
    if not args.out:
        return 0
    s = exu.SimulationSettings()
    ti = s.timeIntegration
    ti.adaptiveStep = ti.automaticStepSize = False
    ti.verboseMode = int(os.environ.get("EXU_VERBOSE", "0"))
    ti.generalizedAlpha.spectralRadius = args.rho
    ti.generalizedAlpha.computeInitialAccelerations = True
    # the error of a Newton iteration measured on its increment (residualMode 1): once the
    # torques are off, the residual's own goal, relative to a tiny initial residual, stalls at
    # 1.2e-6 (the single link at 0.2015 s)
    ti.newton.relativeTolerance, ti.newton.absoluteTolerance = 1e-6, 1e-10
    ti.newton.residualMode = 1
    s.solution.file.write = False
    s.solution.sensors.writePeriod = args.out_dt
    s.show.statistics = s.show.computationTime = False
    s.staticSolver.verboseMode = 0
    pulses = model["pulses"]
    n_in = len(model["inputs"])

    def torques(t):
        return next((taus for t0, t1, taus in pulses if t0 <= t < t1), [0.0] * n_in)

    if holds:                                        # the held static deflection, then released
        mbs.SolveStatic(s, updateInitialValues=True)       # (s: no solution file written)
        for obj in holds:
            mbs.SetObjectParameter(obj, "activeConnector", False)
    cuts = sorted({0.0, args.t_end} | {t for seg in pulses for t in seg[:2] if 0 < t < args.t_end})
    chunks, ok, t0 = {k: [] for k in sensors}, True, time.perf_counter()
    for t_a, t_b in zip(cuts[:-1], cuts[1:]):       # a restart at every jump of the torques
        set_torques(mbs, torques(0.5 * (t_a + t_b)))
        ti.startTime, ti.endTime = t_a, t_b
        ti.numberOfSteps = int(round((t_b - t_a) / args.h))
        ok = mbs.SolveDynamic(s, solverType=exu.DynamicSolverType.GeneralizedAlpha,
                              updateInitialValues=True) and ok
        for k, v in sensors.items():
            d = mbs.GetSensorStoredData(v)
            chunks[k].append(d if not chunks[k] else d[d[:, 0] > t_a + 0.5 * args.h])
    data = {k: np.vstack(v) for k, v in chunks.items()}
    t = next(iter(data.values()))[:, 0]
    grid = np.arange(int(round(args.t_end / args.out_dt)) + 1) * args.out_dt
    grid = grid[grid <= t[-1] + 1e-12]
    cols, out = ["t"], [grid]
    for (name, k), d in data.items():
        nodes, (ex, ey) = links[name]
        ref = mbs.GetNodeParameter(nodes[k], "referenceCoordinates")
        # a slope node's coordinates are displacements from its reference (x, y, x', y')
        x, y = (np.interp(grid, t, d[:, 1]) + ref[0], np.interp(grid, t, d[:, 2]) + ref[1])
        phi = np.unwrap(np.arctan2(ey + np.interp(grid, t, d[:, 4]), ex + np.interp(grid, t, d[:, 3])))
        cols += [f"{name}_{k}_x", f"{name}_{k}_y", f"{name}_{k}_phi"]
        out += [x, y, phi]
    np.savetxt(args.out, np.column_stack(out), delimiter=",", header=",".join(cols), comments="",
               fmt="%.12g")
    print(f"exudyn {exu.config.Version()}: h {args.h:g} s, solve {time.perf_counter() - t0:.1f} s "
          f"-> {args.out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
