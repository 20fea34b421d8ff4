#!/usr/bin/env python
"""A mechanism YAML of flexmech_ros against Exudyn: natural frequencies and the response to
torque pulses on every input, side by side.

Writes the mechanism as JSON (the joints' positions at its reference configuration, its links,
masses, rotors and inputs), runs ``benchmarks/exudyn_mechanism.py`` on it with
``--exudyn-python`` (a Python that has Exudyn 1.13; it is not a dependency), and the same
mechanism in flexmech_ros (``Plant``, undamped, no gravity, the torques given per step). Each
input gets ``+TAU`` on [0, 0.1) s and ``-TAU`` on [0.1, 0.2) s, then nothing (or the pulses of
``--pulse``). Prints both sets of
frequencies and, per signal, the largest pointwise difference over the run divided by the
signal's peak: every input's shaft angle (the rotation of the section it drives, from its
start) and every link's midspan deflection (the midspan node's offset from the chord of the
link's end nodes: the vibration). Usage:

    .venv/bin/python benchmarks/compare_mechanism.py --exudyn-python PY \\
        [--config config/two_link_arm.yaml] [--elements 8] [--torque 0.05,0.02] [--h 5e-6]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

from flexmech_ros.cli.commands import modes
from flexmech_ros.core.mechanism import config_dir, load_mechanism
from flexmech_ros.core.plant import Plant

HERE = os.path.dirname(os.path.abspath(__file__))
PULSE = ((0.0, 0.1, 1.0), (0.1, 0.2, -1.0))


def _plant(config, elements, dt=1e-3, gravity=False):
    """The plant of ``config`` with ``elements`` per link, at rest at its reference configuration
    (with gravity: in its static deflection there, every input held)."""
    mech = load_mechanism(config)
    mech = load_mechanism(config, elements=[elements] * len(mech.links), gravity=gravity)
    q0 = float(mech.reference_q[0]) if mech.n_q == 1 else 0.0   # several: the plant's start
    return Plant(mechanism=mech, command_timeout=1e3, torque_limit=100.0, dt=dt, initial_q=q0)


def description(plant, taus, pulse=PULSE):
    """The JSON model of :mod:`exudyn_mechanism` for ``plant``'s mechanism at its start."""
    mech, desc = plant.mech, plant.mech.description
    if mech.alpha or mech.beta:
        raise SystemExit("the comparison is undamped")
    r = plant.kinematics(accelerations=False)["r"]
    joints = {name: {"position": [float(r[3 * nodes[0]]), float(r[3 * nodes[0] + 1])],
                     "ground": "ground" in mech.joints[name]} for name, nodes in mech.joint_nodes.items()}

    def link_end(spec):
        return {"link": spec["link"], "end": spec.get("end", "start")}

    masses = []
    for pm in desc.get("point_masses", []):
        if "joint" not in pm:
            raise SystemExit(f"point mass {pm}: only masses at joints are compared")
        masses.append({"joint": pm["joint"], "mass": float(pm["mass"])})
    return {
        "material": {k: float(v) for k, v in desc["material"].items()},
        "joints": joints,
        "links": [{"name": link.name, "from": link.start, "to": link.end,
                   "elements": link.n_elements} for link in mech.links],
        "point_masses": masses,
        "rotary_inertias": [{**link_end(ri), "inertia": float(ri["inertia"])}
                            for ri in desc.get("rotary_inertias", [])],
        "inputs": [{**link_end(i), "reaction": link_end(i["reaction"]) if i.get("reaction") else None}
                   for i in desc["inputs"]],
        "pulses": [[t0, t1, [sign * tau for tau in taus]] for t0, t1, sign in pulse],
        "gravity": mech.g if mech.gravity_on else 0.0,
    }


def ours(plant, taus, t_end, pulse=PULSE):
    """Columns as exudyn_mechanism.py writes them, every 1 ms."""
    mech, every = plant.mech, int(round(1e-3 / plant.dt))
    picks = [(link.name, k, nodes[k]) for link, nodes in zip(mech.links, mech.link_nodes)
             for k in (0, len(nodes) // 2, len(nodes) - 1)]
    rows = []
    for k in range(int(round(t_end / plant.dt)) + 1):
        if k % every == 0:
            b = plant.kinematics(accelerations=False)["b"]
            rows.append([plant.t] + [b[3 * n + c] for _, _, n in picks for c in range(3)])
        t = (k + 0.5) * plant.dt
        sign = next((s for t0, t1, s in pulse if t0 <= t < t1), 0.0)
        plant.step(torque=[sign * tau for tau in taus])
    cols = ["t"] + [f"{name}_{k}_{c}" for name, k, _ in picks for c in ("x", "y", "phi")]
    return cols, np.array(rows)


def signals(cols, data, model):
    """Every input's shaft angle from its start and every link's midspan deflection."""
    col = {c: data[:, i] for i, c in enumerate(cols)}
    out = {}
    ends = {link["name"]: link["elements"] for link in model["links"]}
    for i, spec in enumerate(model["inputs"]):
        k = 0 if spec["end"] == "start" else ends[spec["link"]]
        phi = np.unwrap(col[f"{spec['link']}_{k}_phi"])
        out[f"input {i} shaft angle [rad]"] = phi - phi[0]
    for link in model["links"]:
        n = link["elements"]
        p0, pm, p1 = ([col[f"{link['name']}_{k}_x"], col[f"{link['name']}_{k}_y"]]
                      for k in (0, n // 2, n))
        ex, ey = p1[0] - p0[0], p1[1] - p0[1]
        out[f"{link['name']} midspan deflection [m]"] = \
            (ex * (pm[1] - p0[1]) - ey * (pm[0] - p0[0])) / np.hypot(ex, ey)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--exudyn-python", required=True)
    p.add_argument("--config", default=os.path.join(config_dir(), "two_link_arm.yaml"))
    p.add_argument("--elements", type=int, default=8, help="elements per link (even)")
    p.add_argument("--torque", default="0.05,0.02", help="pulse amplitude per input [N m]")
    p.add_argument("--pulse", action="append", metavar="T0,T1,SCALE",
                   help="the torques TAU x SCALE on [T0, T1) s instead of the two pulses (repeatable)")
    p.add_argument("--gravity", action="store_true",
                   help="gravity (-y) on: both start in the static deflection with every input held")
    p.add_argument("--h", default="5e-6", help="Exudyn's step [s]")
    p.add_argument("--t-end", type=float, default=0.5)
    p.add_argument("--dt", type=float, default=1e-3, help="flexmech_ros's step [s] (divides 1 ms)")
    args = p.parse_args(argv)
    if args.elements % 2:
        raise SystemExit("--elements must be even (a node at midspan)")
    plant = _plant(args.config, args.elements, args.dt, args.gravity)
    taus = [float(v) for v in args.torque.split(",")]
    if len(taus) != plant.mech.n_in:
        raise SystemExit(f"--torque needs {plant.mech.n_in} values, one per input")
    pulse = PULSE if not args.pulse else [tuple(float(v) for v in s.split(",")) for s in args.pulse]
    model = description(plant, taus, pulse)
    with tempfile.TemporaryDirectory() as tmp:
        path, out = os.path.join(tmp, "model.json"), os.path.join(tmp, "exudyn.csv")
        with open(path, "w", encoding="utf-8") as fh:
            json.dump(model, fh)
        run = subprocess.run([args.exudyn_python, os.path.join(HERE, "exudyn_mechanism.py"),
                              "--model", path, "--h", args.h, "--t-end", str(args.t_end),
                              *(() if args.gravity else ("--eigen", "6")), "--out", out],
                             capture_output=True, text=True)
        if run.returncode:
            raise SystemExit(f"exudyn_mechanism.py failed:\n{run.stdout}{run.stderr}")
        print(run.stdout.strip())
        with open(out, encoding="utf-8") as fh:
            ref_cols = fh.readline().strip().split(",")
        ref = np.loadtxt(out, delimiter=",", skiprows=1)
    q = plant.mech.reference_q.tolist()
    if not args.gravity:             # (Exudyn's would be with the motors held)
        freqs = modes(q=q, config=args.config, elements=[args.elements] * len(plant.mech.links),
                      count=6)["frequencies_hz"]
        print("flexmech_ros natural frequencies at the reference configuration [Hz]:",
              " ".join(f"{f:.4f}" for f in freqs))
    cols, mine = ours(plant, taus, args.t_end, pulse)
    n = min(len(ref), len(mine))
    if not np.allclose(ref[:n, 0], mine[:n, 0], atol=1e-9):
        raise SystemExit("the time grids differ")
    a, b = signals(ref_cols, ref[:n], model), signals(cols, mine[:n], model)
    print(f"{plant.mech.name}: {args.elements} elements per link, step {args.dt:g} s against "
          f"Exudyn's {args.h} s; {n} samples over {args.t_end:g} s, torques {taus} N m x "
          f"{[list(seg) for seg in pulse]}")
    for name in a:
        peak = np.max(np.abs(a[name]))
        print(f"  {name:36s} peak {peak:.4g}, largest difference "
              f"{np.max(np.abs(a[name] - b[name])) / peak:.3%} of it")
    return 0


if __name__ == "__main__":
    sys.exit(main())
