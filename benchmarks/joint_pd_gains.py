#!/usr/bin/env python
"""Joint PD gains for a mechanism with several motors, from the sampled, delayed loop.

For each gain set of a grid (the same pair of gains shape for every motor would not fit a
shoulder and an elbow: one grid per motor), the spectral radius of the sampled joint PD loop
(:func:`flexmech_ros.core.loop_analysis.joint_pd_radius`: the linear model at the YAML's
reference configuration with 1 % damping, 500 Hz, each delay of ``--delays``), its worst over
the delays; prints the gain sets with the smallest worst radius (below 1: stable at every
delay; the closer to 0, the faster the loop settles). Usage:

    python benchmarks/joint_pd_gains.py [--config config/two_link_arm.yaml] [--delays 1,2,3] [--top 5]
"""

import argparse
import itertools
import math
import os

from flexmech_ros.core.dynamics import FlexibleModel
from flexmech_ros.core.loop_analysis import joint_pd_radius
from flexmech_ros.core.mechanism import Mechanism, config_dir, load_mechanism, with_overrides
from flexmech_ros.core.modal import rayleigh_for_damping

KP = (0.03, 0.1, 0.3, 1.0, 3.0)
KD = (0.003, 0.01, 0.03, 0.1, 0.3)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=os.path.join(config_dir(), "two_link_arm.yaml"))
    ap.add_argument("--delays", default="1,2,3", help="delays from sample to torque [ms]")
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--top", type=int, default=5)
    args = ap.parse_args(argv)
    mech = load_mechanism(args.config)
    alpha, beta = rayleigh_for_damping(mech, mech.reference_q, 0.01)
    model = FlexibleModel(Mechanism(with_overrides(mech.description, alpha=alpha, beta=beta)))
    delays = [float(d) * 1e-3 for d in args.delays.split(",")]
    per_motor = list(itertools.product(KP, KD))
    rows = []
    for gains in itertools.product(per_motor, repeat=mech.n_in):
        kp, kd = [g[0] for g in gains], [g[1] for g in gains]
        rho = max(joint_pd_radius(model, kp=kp, kd=kd, rate=args.rate, delay=d) for d in delays)
        rows.append((rho, kp, kd))
    rows.sort(key=lambda r: r[0])
    print(f"{mech.name}: {len(rows)} gain sets, {args.rate:g} Hz, delays {args.delays} ms, 1 % damping")
    print("worst radius  settles to 2 % in [s]  kp [N m/rad]  kd [N m s/rad]")
    for rho, kp, kd in rows[:args.top]:
        settle = math.log(0.02) / math.log(rho) / args.rate if rho < 1 else math.inf
        print(f"{rho:11.5f}  {settle:19.2f}  {kp}  {kd}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
