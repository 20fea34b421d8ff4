#!/usr/bin/env python
"""The plant beyond the model's range: abuses of the paper's four-bar, and a soft PD holding it.

Runs each case for ``--seconds`` of simulated time (30 by default) on the core plant, with the
plant node's 1 % damping and undamped, and prints the energy balance's events
(``Plant.model_limit_events``), the first fault if any, and the wall time. The cases:

- ``held``: 2 N m (the torque limit) held 0.3 s, then none;
- ``bang-bang``: +-2 N m at 1 Hz;
- ``free fall``: no torque, gravity;
- ``random``: a uniform torque in +-2 N m drawn every step (seed 0);
- ``soft PD``: a PD on the crank's shaft angle (kp 0.5 N m/rad, kd 0.01 N m s/rad) at 500 Hz,
  its command one step late, holding 0.1 rad from 1 s on (a user's controller: the balance
  must not act on it).

Then the five-bar (``config/five_bar.yaml``, 1 % damping) under random bang-bang torques on both
motors (switching every 50-300 steps, seed 0) of ``--five-bar`` amplitudes for 10 s, with a
``reset`` after each fault: its faults by kind, its events and how many steps halted at the end
of its range (the loop no longer closing).

Usage::

    python benchmarks/model_range.py [--seconds 30] [--cases held,soft PD] [--five-bar 0.1,0.3,0.5]
"""

import os

import argparse
import collections
import time

import numpy as np

from flexmech_ros.core.mechanism import config_dir
from flexmech_ros.core.plant import Plant

TAU = 2.0


def _soft_pd(plant):
    crank, held = plant.joint_names.index("crank_joint"), [0.0]

    def torque(k):
        if k % 2 == 0:                      # 500 Hz; the command takes effect a step later
            sp = 0.1 if k * plant.dt >= 1.0 else 0.0
            held[0] = max(-1.0, min(1.0, 0.5 * (sp - plant._pos[crank]) - 0.01 * plant._vel[crank]))
        return held[0]
    return torque


CASES = {
    "held": (False, lambda plant: lambda k: TAU if k * plant.dt < 0.3 else 0.0),
    "bang-bang": (False, lambda plant: lambda k: TAU if (k * plant.dt) % 1.0 < 0.5 else -TAU),
    "free fall": (True, lambda plant: lambda k: 0.0),
    "random": (False, lambda plant: (lambda rng: lambda k: rng.uniform(-TAU, TAU))(np.random.default_rng(0))),
    "soft PD": (False, _soft_pd),
}


def five_bar(amplitude, steps=10000):
    """``(faults by kind, events, halted steps)`` of the five-bar under random bang-bang."""
    plant = Plant(config=os.path.join(config_dir(), "five_bar.yaml"), damping_ratio=0.01,
                  command_timeout=100, torque_limit=amplitude)
    rng, tau, switch = np.random.default_rng(0), np.zeros(2), 0
    faults, halted = collections.Counter(), 0
    for k in range(steps):
        if k >= switch:
            tau, switch = rng.choice([-amplitude, amplitude], 2), k + rng.integers(50, 300)
        plant.command(tau)
        t = plant.t
        plant.step()
        halted += plant.model_limit.startswith(f"t = {t:.4f} s: the step reached the end")
        if plant.error:
            faults[plant.error.split(": ")[1].split(" (")[0][:40]] += 1
            plant.reset()
    return faults, plant.model_limit_events, halted


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--cases", default=",".join(CASES), help="comma-separated, of: " + ", ".join(CASES))
    parser.add_argument("--five-bar", default="0.1,0.3,0.5", help="torque amplitudes [N m] ('': none)")
    args = parser.parse_args(argv)
    cases = [c.strip() for c in args.cases.split(",")]
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        parser.error(f"unknown case {unknown[0]!r} (cases: {', '.join(CASES)})")
    print(f"{'case':10s} {'damping':>8s} {'events':>7s}  outcome")
    for name in cases:
        gravity, make = CASES[name]
        for zeta in (0.01, 0.0):
            plant = Plant(gravity=gravity, damping_ratio=zeta, command_timeout=100)
            torque = make(plant)
            t0 = time.perf_counter()
            for k in range(int(round(args.seconds / plant.dt))):
                plant.command([torque(k)])
                plant.step()
                if plant.error:
                    break
            outcome = f"fault at {plant.t:.2f} s: {plant.error}" if plant.error else f"ran {plant.t:g} s"
            print(f"{name:10s} {zeta:8.2f} {plant.model_limit_events:7d}  {outcome} "
                  f"({time.perf_counter() - t0:.1f} s wall)")
    try:
        amplitudes = [float(a) for a in args.five_bar.split(",") if a.strip()]
    except ValueError:
        parser.error(f"--five-bar {args.five_bar!r}: give torque amplitudes [N m], comma-separated")
    if amplitudes:
        print(f"\nfive-bar, random bang-bang 10 s\n{'N m':>6s} {'events':>7s} {'halted':>7s}  faults")
    for a in amplitudes:
        faults, events, halted = five_bar(a)
        print(f"{a:6.2f} {events:7d} {halted:7d}  {sum(faults.values())} {dict(faults) or ''}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
