#!/usr/bin/env python
"""Per-step cost of the real-time plant on the paper's four-bar, in microseconds.

Prints the cost of ``Plant.step`` plain, with the rig's sensors (config/rig.yaml) and with the
rig's sensors and drive, and apart from it the cost of taking each step's readings as the plant
node takes them to publish them (``Plant.take_released``: the unpacking into the messages'
lists, as ``Plant.measurements``, also timed, is for ``joint_states``; the physics step leaves
them in the suite's buffers) and as Readings (``take_readings``); then of the stages those add, alone
(``Plant.kinematics`` with accelerations, ``SensorSuite.update`` on those kinematics,
``SensorSuite.sense`` from the plant's state as the end of ``Plant.step`` calls it when the read
could not sample, the read of ``Plant.step`` without sensors, ``kernels.read_state``, and with
them, ``SensorSuite.read_sense`` and ``take``, ``Drives.step``); then of ``Plant.step`` on the
two mechanisms with two free coordinates, the two-link arm and the five-bar (the exact step:
terms and modes at every step), each with a tenth of the steps. Every figure is the minimum
over ``--repeats`` runs of ``--steps`` steps under a torque that flips sign every 0.25 s (the
four-bar plants' runs interleaved; in them the step and the take are timed apart, call by
call). Usage:

    python benchmarks/step_cost.py [--steps 2000] [--repeats 3]
"""

import argparse
import os
import time

import numpy as np

from flexmech_ros.core import kernels
from flexmech_ros.core.mechanism import config_dir
from flexmech_ros.core.plant import JointReadout, Plant
from flexmech_ros.core.sensors import SensorSuite

RIG = os.path.join(config_dir(), "rig.yaml")
#: Torque amplitude [N m] and steps between its sign flips.
TORQUE, FLIP = 0.1, 250


def _per_call(fn, steps, repeats, before=None):
    """Minimum over ``repeats`` runs of the mean wall time of ``fn(k)``, k = 0..steps-1 [us]."""
    best = np.inf
    for _ in range(repeats):
        if before is not None:
            before()
        t0 = time.perf_counter()
        for k in range(steps):
            fn(k)
        best = min(best, (time.perf_counter() - t0) / steps)
    return 1e6 * best


def _stepping(plant, n_in=1):
    """A step of ``plant``, its readings taken as the plant node takes them."""
    def step(k):
        if k % FLIP == 0:
            plant.command([TORQUE if (k // FLIP) % 2 == 0 else -TORQUE] * n_in)
        plant.step()
        plant.take_released()
    return step


def _step_and_take(plant, steps, take):
    """Mean wall time [us] of ``plant.step()`` and of the ``take`` of its readings that follows
    it, over ``steps`` steps from a reset, each call timed apart."""
    taken, clock = getattr(plant, take), time.perf_counter
    plant.reset()
    in_step = in_take = 0.0
    for k in range(steps):
        if k % FLIP == 0:
            plant.command([TORQUE if (k // FLIP) % 2 == 0 else -TORQUE])
        t0 = clock()
        plant.step()
        t1 = clock()
        taken()
        t2 = clock()
        in_step += t1 - t0
        in_take += t2 - t1
    return 1e6 * in_step / steps, 1e6 * in_take / steps


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    n, r = args.steps, args.repeats
    plants = {"plain": Plant(command_timeout=1e3),
              "rig sensors": Plant(command_timeout=1e3, sensors=RIG),
              "rig sensors + drive": Plant(command_timeout=1e3, sensors=RIG, drive=RIG)}
    runs = [(label, plant, "take_released") for label, plant in plants.items()]
    runs.append(("rig sensors, as Readings", plants["rig sensors"], "take_readings"))
    step_us, take_us = {key: np.inf for key, _, _ in runs}, {key: np.inf for key, _, _ in runs}
    for _ in range(r):                        # interleaved: a shared machine's load hits all alike
        for key, plant, take in runs:
            a, b = _step_and_take(plant, n, take)
            step_us[key], take_us[key] = min(step_us[key], a), min(take_us[key], b)
    plain = step_us["plain"]
    figures = {f"Plant.step, {key}": us for key, us in step_us.items() if "Readings" not in key}
    figures["  take_released (the rig's, a step's)"] = take_us["rig sensors"]
    figures["  take_readings (the rig's, a step's)"] = take_us["rig sensors, as Readings"]
    figures["  Plant.measurements (joint_states')"] = _per_call(
        lambda k: plants["plain"].measurements(), n, r)
    plant = plants["rig sensors"]
    plant.reset()
    for k in range(FLIP // 2):                # a moving state, not the rest one
        _stepping(plant)(k)
    figures["Plant.kinematics (with bdd)"] = _per_call(lambda k: plant.kinematics(), n, r)
    kin = plant.kinematics()
    suite = SensorSuite.from_yaml(RIG, plant.mech, plant.dt)
    figures["SensorSuite.update (rig)"] = _per_call(
        lambda k: suite.update((k + 1) * plant.dt, kin), n, r, lambda: suite.reset(kin))
    state = (plant._jet, plant._pos, plant._vel, plant.x, plant._inputs(),
             plant.atlas.systems[plant.sim.chart].table.kernels)
    figures["SensorSuite.sense (rig, state)"] = _per_call(
        lambda k: suite.sense((k + 1) * plant.dt, *state), n, r, lambda: suite.reset(kin))
    tables, readout = state[-1].read_tables(), JointReadout(plant.mech)
    jet, pv = np.empty((5, plant.mech.n_full)), np.empty((2, len(readout.names)))
    figures["kernels.read_state (the read)"] = _per_call(
        lambda k: kernels.read_state(plant.x, *tables, readout.ri, readout.rf, False, jet, pv), n, r)

    def read_sense(k):                        # as Plant.step: a refill of the noise at its end
        status = suite.read_sense(k + 1, False, plant.x, tables, readout, jet, pv, state[4])
        if status < 0:
            return suite.sense((k + 1) * plant.dt, jet, pv[0], pv[1], *state[3:])
        return suite.take()
    figures["read_sense + take (rig)"] = _per_call(read_sense, n, r, lambda: suite.reset(kin))
    drives = plants["rig sensors + drive"].drives
    torque, rate, inertia = np.array([TORQUE]), np.array([1.0]), np.array([1e-3])
    figures["Drives.step (rig)"] = _per_call(lambda k: drives.step(torque, rate, inertia), n, r)
    for name in ("two_link_arm", "five_bar"):
        plant = Plant(config=os.path.join(config_dir(), f"{name}.yaml"), command_timeout=1e3)
        figures[f"Plant.step, {name} ({type(plant.sim.integrator).__name__})"] = _per_call(
            _stepping(plant, plant.mech.n_in), max(100, n // 10), r, plant.reset)
    for label, us in figures.items():
        if label.startswith("Plant.step, rig"):
            extra = f"  (+{100 * (us - plain) / plain:.0f} % of plain)"
        elif label.startswith("  take"):
            extra = f"  ({100 * us / plain:.0f} % of plain)"
        elif label.startswith("Plant.step, ") and us != plain:
            extra = f"  ({1e6 * plant.dt / us:.2f}x real time)"
        else:
            extra = ""
        print(f"{label:38s} {us:8.1f} us{extra}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
