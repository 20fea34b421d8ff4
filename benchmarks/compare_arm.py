#!/usr/bin/env python
"""The two-link flexible arm (config/two_link_arm.yaml) against Exudyn: natural frequencies and
the response to two torque pulses, side by side.

Runs ``benchmarks/exudyn_arm.py`` with ``--exudyn-python`` (a Python that has Exudyn 1.13; it
is not a dependency) and the same arm in flexmech_ros (``Plant``, undamped, its 1 ms step,
the torques given per step), then prints the frequencies of both and, per signal, the largest
pointwise difference over the run divided by the signal's peak: the shoulder and elbow angles
and the tip's offset, across the forearm, from the rigid arm at those angles (the links'
elastic deflection seen at the tip: the vibration). Usage:

    .venv/bin/python benchmarks/compare_arm.py --exudyn-python /path/to/exudyn/venv/bin/python
        [--elements 8,8] [--h 2e-5] [--t-end 0.5]
"""

import argparse
import os
import subprocess
import sys
import tempfile

import numpy as np

from flexmech_ros.core.mechanism import config_dir
from flexmech_ros.cli.commands import modes
from flexmech_ros.core.plant import Plant

HERE = os.path.dirname(os.path.abspath(__file__))
#: Shoulder and elbow torques [N m] on [t0, t1) s (the default of exudyn_arm.py).
PULSES = ((0.0, 0.1, 0.05, 0.02), (0.1, 0.2, -0.05, -0.02))


def _torques(t):
    for t0, t1, s, e in PULSES:
        if t0 <= t < t1:
            return [s, e]
    return [0.0, 0.0]


def ours(elements, t_end, dt=1e-3):
    """Rows t, shoulder, elbow, T_x, T_y of the plant, every ``dt`` (1 ms: the output grid)."""
    plant = Plant(config=os.path.join(config_dir(), "two_link_arm.yaml"), elements=elements,
                  command_timeout=1e3, torque_limit=10.0, dt=dt)
    tip = 3 * plant.mech.link_nodes[-1][-1]
    names = plant.joint_names
    rows, every = [], int(round(1e-3 / dt))
    for k in range(int(round(t_end / dt)) + 1):
        if k % every == 0:
            m = plant.kinematics(accelerations=False)
            pos = dict(zip(names, m["joint_position"]))
            rows.append((plant.t, pos["shoulder_joint"], pos["elbow_joint"], m["b"][tip],
                         m["b"][tip + 1]))
        plant.step(torque=_torques((k + 0.5) * dt))
    return np.array(rows)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--exudyn-python", required=True)
    p.add_argument("--elements", default="8,8")
    p.add_argument("--h", default="2e-5")
    p.add_argument("--t-end", type=float, default=0.5)
    p.add_argument("--dt", type=float, default=1e-3, help="flexmech_ros's step [s] (divides 1 ms)")
    args = p.parse_args(argv)
    elements = [int(e) for e in args.elements.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "exudyn_arm.csv")
        pulses = [f"--pulse={','.join(str(v) for v in seg)}" for seg in PULSES]
        run = subprocess.run([args.exudyn_python, os.path.join(HERE, "exudyn_arm.py"),
                              "--elements", args.elements, "--h", args.h, "--t-end", str(args.t_end),
                              "--eigen", "6", "--out", out, *pulses],
                             capture_output=True, text=True, check=True)
        print(run.stdout.strip())
        ref = np.loadtxt(out, delimiter=",", skiprows=1)
    arm = os.path.join(config_dir(), "two_link_arm.yaml")
    freqs = modes(q=[0.0, 0.0], config=arm, elements=elements, count=6)["frequencies_hz"]
    print("flexmech_ros natural frequencies at q = (0, 0) [Hz]:", " ".join(f"{f:.4f}" for f in freqs))
    mine = ours(elements, args.t_end, args.dt)
    n = min(len(ref), len(mine))
    ref, mine = ref[:n], mine[:n]
    assert np.allclose(ref[:, 0], mine[:, 0], atol=1e-9), "time grids differ"

    def deflection(shoulder, elbow, tx, ty):
        """The tip's offset, across the forearm, from the rigid arm at the measured joint angles
        (the links' elastic deflection seen at the tip)."""
        a = shoulder + elbow
        rx = 0.40 * np.cos(shoulder) + 0.30 * np.cos(a)
        ry = 0.40 * np.sin(shoulder) + 0.30 * np.sin(a)
        return -np.sin(a) * (tx - rx) + np.cos(a) * (ty - ry)

    signals = {"shoulder angle": (ref[:, 1], mine[:, 1]), "elbow angle": (ref[:, 2], mine[:, 2]),
               "tip deflection": (deflection(*ref[:, [1, 2, 5, 6]].T),
                                  deflection(*mine[:, 1:5].T))}
    print(f"flexmech_ros: elements {elements}, step {args.dt:g} s; {n} samples over {args.t_end:g} s")
    for name, (a, b) in signals.items():
        peak = np.max(np.abs(a))
        print(f"  {name:30s} peak {peak:.4g}, largest difference {np.max(np.abs(a - b)) / peak:.3%} of it")
    return 0


if __name__ == "__main__":
    sys.exit(main())
