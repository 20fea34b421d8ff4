#!/usr/bin/env python3
"""Side by side with Exudyn: undamped E1 of the four-bar at 8,8,8 for 6 s, whole processes.

Runs, one after the other on this machine:

1. ``flexmech simulate --experiment E1 --elements 8,8,8 --t-end 6`` (the 1 ms exponential step);
2. ``exudyn_fourbar.py`` (ANCF cable elements, generalized-alpha, fixed step ``--h``, restarted at
   the torque's jumps) with the Python of an environment where Exudyn is installed;
3. with ``--reference-h``, Exudyn again at that (much smaller) step as the converged solution;

then prints the wall time of each whole process (imports and table builds included), their
ratio, and the peak-normalised pointwise errors (``compare.py``) over the first ``--window``
seconds. Not part of the tests (Exudyn is not a dependency). Setup of the peer:

    python3 -m venv /tmp/exu && /tmp/exu/bin/pip install exudyn==1.13.6 numpy
    .venv/bin/python benchmarks/peer_exudyn.py --exudyn-python /tmp/exu/bin/python [--reference-h 3.125e-6]

(``.venv/bin/python``: the Python of this package, which runs ``flexmech simulate``.)
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import compare  # noqa: E402


def timed(cmd, env=None):
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if r.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{r.stderr[-2000:]}")
    return time.perf_counter() - t0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--exudyn-python", required=True, help="a Python with exudyn installed")
    p.add_argument("--h", type=float, default=4e-5, help="Exudyn's step [s] (its coarsest within 1 %%)")
    p.add_argument("--reference-h", type=float, help="also run Exudyn at this step as the converged solution")
    p.add_argument("--t-end", type=float, default=6.0)
    p.add_argument("--window", type=float, default=0.6, help="compared interval [s]")
    p.add_argument("--repeat", type=int, default=3, help="timed runs of each (the minimum is kept)")
    args = p.parse_args(argv)
    out = tempfile.mkdtemp(prefix="peer_exudyn_")
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1",
               FLEXMECH_CACHE_DIR=os.path.join(out, "cache"))
    ours = os.path.join(out, "flexmech.csv")
    peer = os.path.join(out, "exudyn.csv")
    flexmech = [sys.executable, "-m", "flexmech_ros.cli.main", "simulate", "--experiment", "E1",
                "--elements", "8,8,8", "--t-end", str(args.t_end), "--out", ours]
    exudyn = [args.exudyn_python, os.path.join(HERE, "exudyn_fourbar.py"), "--h", str(args.h),
              "--t-end", str(args.t_end), "--restart", "--fast", "--solver", "sparse", "--out", peer]
    t_ours = min(timed(flexmech, env) for _ in range(args.repeat))
    t_peer = min(timed(exudyn, env) for _ in range(args.repeat))
    print(f"whole process, {args.t_end:g} s simulated (best of {args.repeat}):")
    print(f"  flexmech simulate (1 ms step)      {t_ours:7.2f} s")
    print(f"  Exudyn (h = {args.h:g} s)           {t_peer:7.2f} s   ratio {t_peer / t_ours:.1f}x")
    ref_path, ref_name = peer, f"Exudyn h = {args.h:g}"
    if args.reference_h:
        ref_path = os.path.join(out, "exudyn_reference.csv")
        exudyn_ref = exudyn[:3] + [str(args.reference_h)] + exudyn[4:-1] + [ref_path]
        timed(exudyn_ref, env)
        ref_name = f"Exudyn h = {args.reference_h:g} (converged)"
    ref = compare.load(ref_path)
    print(f"peak-normalised error over [0, {args.window:g}] s against {ref_name}:")
    runs = [("flexmech 8,8,8", ours)] + ([(f"Exudyn h = {args.h:g}", peer)] if args.reference_h else [])
    for name, path in runs:
        e = compare.errors(ref, compare.load(path), args.window)
        print(f"  {name:<18} " + "  ".join(f"{s} {100 * e[s][0]:.3f} %" for s in compare.SIGNALS))
    print(f"CSVs in {out}")


if __name__ == "__main__":
    main()
