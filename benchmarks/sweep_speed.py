#!/usr/bin/env python
"""Throughput of ``flexmech sweep`` on local Dask clusters of 1 and 2 workers (runs/s).

A 1 s variant of config/scenarios/step.yaml (the step at 0.2 s, the rig's sensors, the PID on
the encoder) swept over kp x kd x Monte Carlo seeds: 5 x 4 x 10 = 200 runs by default, on a
:func:`~flexmech_ros.bench.sweep.local_cluster` (127.0.0.1 only) of each worker count. The
runs/s count from the first submission to the last result; the cluster's start is printed
apart. The plant's tables are built once beforehand (a fresh cache folder), so neither
count pays their cold build. The runs of every count must give the same numbers (checked).
The machine may be shared: each count prints the cores the sweep's processes used and the
cores other processes kept busy meanwhile (from /proc/stat), which the speed-up does not
correct for. Usage:

    python benchmarks/sweep_speed.py [--workers 1,2] [--monte-carlo 10]
"""

import argparse
import os
import shutil
import tempfile
import time

import psutil
import yaml

HERE = os.path.dirname(os.path.abspath(__file__))
STEP = os.path.join(HERE, "..", "config", "scenarios", "step.yaml")
GRID = {"kp": [4.0, 6.0, 8.0, 10.0, 12.0], "kd": [0.1, 0.2, 0.3, 0.4]}
FIXED = {"feedback_joint": "crank_joint"}


def scenario(folder, duration):
    """The step scenario cut to ``duration`` [s], written into ``folder``."""
    with open(STEP, encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    s = data["scenario"]
    s.update(name="step_short", duration=duration, sensors="rig")
    s["setpoints"]["crank_joint"]["segments"][0]["time"] = 0.2
    s["criteria"]["settling_time"] = {"max": duration - 0.2}
    s["criteria"]["residual_vibration_rms"]["from"] = 0.7 * duration
    path = os.path.join(folder, "step_short.yaml")
    with open(path, "w", encoding="utf-8") as fh:
        yaml.safe_dump(data, fh, sort_keys=False)
    return path


def busy_seconds():
    """CPU time [s] the whole machine has spent busy (all cores, from /proc/stat)."""
    t = psutil.cpu_times()
    return t.user + t.nice + t.system + t.irq + t.softirq + t.steal


def own_seconds():
    """CPU time [s] of this process and its children alive (the cluster's workers)."""
    me = psutil.Process()
    total = 0.0
    for p in [me, *me.children(recursive=True)]:
        try:
            c = p.cpu_times()
        except psutil.NoSuchProcess:
            continue
        total += c.user + c.system
    return total


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", default="1,2", help="worker counts, comma-separated")
    ap.add_argument("--monte-carlo", type=int, default=10, help="seeds per grid point")
    ap.add_argument("--duration", type=float, default=1.0, help="simulated time per run [s]")
    args = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="flexmech_sweep_speed_")
    os.environ["FLEXMECH_CACHE_DIR"] = os.path.join(tmp, "cache")   # the workers inherit it
    try:
        from flexmech_ros.bench import sweep
        from flexmech_ros.bench.offline import scenario_plant
        from flexmech_ros.bench.scenario import load_scenario

        path = scenario(tmp, args.duration)
        t0 = time.perf_counter()
        scenario_plant(load_scenario(path))
        print(f"plant tables built (cold) in {time.perf_counter() - t0:.1f} s; "
              f"{os.cpu_count()} cores")
        rates, reference = {}, None
        for k in [int(v) for v in args.workers.split(",")]:
            sampled = {}

            def progress(done, total, elapsed):
                if done == 1 or done == total:  # the runs' span, the cluster's start excluded
                    sampled[done == total] = (time.perf_counter(), busy_seconds(), own_seconds())

            r = sweep.run_sweep(path, grid=GRID, fixed=FIXED, monte_carlo=args.monte_carlo,
                                seed=1, workers=k, progress=progress)
            (t_a, busy_a, own_a), (t_b, busy_b, own_b) = sampled[False], sampled[True]
            span = t_b - t_a
            own, other = (own_b - own_a) / span, (busy_b - busy_a - (own_b - own_a)) / span
            numbers = [{c: repr(v) for c, v in row.items() if c != "wall_time_s"}
                       for row in r.rows]
            assert reference is None or numbers == reference, "the numbers depend on the engine"
            reference = numbers
            mean = sum(row["wall_time_s"] for row in r.rows) / len(r.rows)
            rates[k] = r.runs_per_s
            print(f"{k} worker(s): {len(r.rows)} runs in {r.elapsed:.1f} s = {r.runs_per_s:.2f} "
                  f"runs/s (start-up {r.startup:.1f} s, mean run {mean:.3f} s); cores used by "
                  f"the sweep {own:.2f}, by other processes {max(other, 0.0):.2f}", flush=True)
        base = min(rates)
        for k, rate in rates.items():
            if k != base:
                print(f"speed-up {k} vs {base} worker(s): {rate / rates[base]:.2f}x")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
