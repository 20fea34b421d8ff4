#!/usr/bin/env python
"""Peak-normalised pointwise errors between four-bar runs (Exudyn and flexmech CSVs).

Every file is reduced to the same four signals on its own time column:

    q             absolute angle of the crank's chord A->B [rad]
    shaft_angle   rotation of the crank's cross-section at A [rad]
    defl_coupler  deflection of the coupler's midspan node from the chord B->C, perpendicular
                  to it, positive to the left of B->C [m]
    defl_rocker   the same for the rocker's midspan node and the chord C->D [m]

Accepted layouts (recognised from the header):
  * exudyn_fourbar.py output (has the four columns already);
  * `flexmech simulate --experiment` output (absolute positions B_x.. midCD_y and shaft_angle);
  * flexmech_outputs.py output (the same four columns, reconstructed from the nodal elastic
    displacements of `flexmech simulate --inputs`).

The error of a test run against the reference, per signal y, is

    max_{t in window} |y_test(t) - y_ref(t)| / max_{t in window} |y_ref(t)|

on the reference's time samples in the window (the test run is linearly interpolated onto
them if its samples differ). Usage:

    python compare.py REF.csv TEST1.csv [TEST2.csv ...] [--window 0.6] [--t0 0]
"""

import argparse
import os

import numpy as np

SIGNALS = ("q", "shaft_angle", "defl_coupler", "defl_rocker")
D = (-0.332, 0.0)           # rocker's ground pivot (flexmech's D, used when D is not in the file)


def _deflection(p0x, p0y, p1x, p1y, mx, my):
    ex, ey = p1x - p0x, p1y - p0y
    return (ex * (my - p0y) - ey * (mx - p0x)) / np.hypot(ex, ey)


def load(path):
    """``(t, {signal: array})`` of one CSV."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    names = data.dtype.names
    t = data["t"]
    if all(s in names for s in SIGNALS):
        return t, {s: np.asarray(data[s], float) for s in SIGNALS}
    needed = ("B_x", "B_y", "C_x", "C_y", "midBC_x", "midBC_y", "midCD_x", "midCD_y", "shaft_angle")
    if all(n in names for n in needed):          # flexmech --experiment layout
        bx, by, cx, cy = data["B_x"], data["B_y"], data["C_x"], data["C_y"]
        out = {
            "q": np.unwrap(np.arctan2(by, bx)),  # A is the fixed pivot at the origin
            "shaft_angle": np.asarray(data["shaft_angle"], float),
            "defl_coupler": _deflection(bx, by, cx, cy, data["midBC_x"], data["midBC_y"]),
            "defl_rocker": _deflection(cx, cy, D[0], D[1], data["midCD_x"], data["midCD_y"]),
        }
        return t, out
    raise SystemExit(f"{path}: unrecognised columns {names[:12]}...")


def errors(ref, test, window, t0=0.0):
    """``{signal: (error, peak_ref, max_abs_diff)}`` over ``t0 <= t <= window``."""
    t_r, y_r = ref
    t_t, y_t = test
    sel = (t_r >= t0 - 1e-12) & (t_r <= window + 1e-12)
    if t_t[-1] < window - 1e-9:
        raise SystemExit(f"test run ends at {t_t[-1]} s, before the window end {window} s")
    tr = t_r[sel]
    same = len(t_t) >= len(t_r) and np.allclose(t_t[:len(t_r)][sel], tr, rtol=0, atol=1e-9)
    out = {}
    for s in SIGNALS:
        a = y_r[s][sel]
        b = y_t[s][:len(t_r)][sel] if same else np.interp(tr, t_t, y_t[s])
        peak = np.max(np.abs(a))
        diff = np.max(np.abs(b - a))
        out[s] = (diff / peak if peak > 0 else np.inf, peak, diff)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description="peak-normalised pointwise errors against a reference run")
    p.add_argument("ref")
    p.add_argument("tests", nargs="+")
    p.add_argument("--window", type=float, default=0.6, help="end of the compared interval [s]")
    p.add_argument("--t0", type=float, default=0.0, help="start of the compared interval [s]")
    p.add_argument("--peaks", action="store_true", help="also print the reference peaks")
    args = p.parse_args(argv)
    ref = load(args.ref)
    print(f"reference: {args.ref}; window [{args.t0:g}, {args.window:g}] s; "
          "error = max|test - ref| / max|ref| (percent)")
    if args.peaks:
        e = errors(ref, ref, args.window, args.t0)
        print("reference peaks: " + ", ".join(f"{s} {e[s][1]:.6g}" for s in SIGNALS))
    width = max(len(os.path.basename(t)) for t in args.tests)
    print(f"{'run':<{width}}  " + "  ".join(f"{s:>13}" for s in SIGNALS))
    for path in args.tests:
        e = errors(ref, load(path), args.window, args.t0)
        print(f"{os.path.basename(path):<{width}}  " + "  ".join(f"{100 * e[s][0]:12.4f}%" for s in SIGNALS))


if __name__ == "__main__":
    main()
