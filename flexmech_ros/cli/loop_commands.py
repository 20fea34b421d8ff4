"""``flexmech loop-analysis``: the sampled, delayed PID loop on the linear model.

Spectral radius, stability, least-damped mode, gain, delay and phase margins of the loop the
ROS nodes run (:mod:`flexmech_ros.core.loop_analysis`), and optionally a stability map
over ``(kp, kd)`` as a PNG.
"""

import math

import numpy as np

from ..core.errors import ConfigurationError
from ..core.pid import DEFAULT_GAINS
from ..core.plant import DEFAULT_DAMPING_RATIO
from .common import CliError, parse_elements, print_json


def add_parser(sub):
    """Add ``loop-analysis`` to the ``flexmech`` subparsers ``sub``."""
    from .main import _add_model_args, _float

    p = sub.add_parser("loop-analysis", help="stability and margins of the sampled, delayed PID loop "
                                             "on the linear model")
    p.add_argument("--controller", default="pid", choices=["pid"], help="the control law (core/pid.py)")
    p.add_argument("--kp", type=_float("--kp"), default=DEFAULT_GAINS["kp"],
                   help="proportional gain [N m/rad] (default: the controller node's)")
    p.add_argument("--ki", type=_float("--ki"), default=0.0, help="integral gain [N m/(rad s)]")
    p.add_argument("--kd", type=_float("--kd"), default=DEFAULT_GAINS["kd"],
                   help="derivative gain, on the measurement [N m s/rad] (default: the controller node's)")
    p.add_argument("--derivative-filter-tc", type=_float("--derivative-filter-tc"), default=0.0,
                   help="derivative filter time constant [s] (0: raw backward difference)")
    p.add_argument("--rate", type=_float("--rate"), default=500.0,
                   help="controller sample rate [Hz] (the plant's joint_states rate)")
    p.add_argument("--delay", type=_float("--delay"), default=0.001,
                   help="sample to torque taking effect [s] (rounded up to a physics step)")
    p.add_argument("--physics-dt", type=_float("--physics-dt"), default=1e-3,
                   help="plant physics step [s]: commands act at its boundaries (0: delay used as given)")
    p.add_argument("--feedback", default="q", choices=["q", "shaft"],
                   help="measured angle: q (ERLS crank angle, the paper) or shaft (q + theta_1)")
    p.add_argument("--q", type=_float("--q"), default=0.0, help="operating point [rad]")
    p.add_argument("--alpha", type=_float("--alpha"), default=None, help="Rayleigh alpha [1/s]")
    p.add_argument("--beta", type=_float("--beta"), default=None, help="Rayleigh beta [s]")
    p.add_argument("--damping-ratio", type=_float("--damping-ratio"), default=None,
                   help="modal damping ratio of the first two elastic modes (Rayleigh alpha, beta fitted; "
                        f"default without --alpha/--beta: the plant node's {DEFAULT_DAMPING_RATIO:g})")
    p.add_argument("--map", default=None, help="write a stability map over (kp, kd) to this PNG")
    p.add_argument("--kp-range", default=None, help="map: kp range a,b (default kp/10,10 kp)")
    p.add_argument("--kd-range", default=None, help="map: kd range a,b (default kd/10,10 kd)")
    p.add_argument("--grid", type=int, default=40, help="map: points per axis")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    _add_model_args(p, gravity=False)
    p.set_defaults(func=cmd_loop_analysis)
    return p


def _range(text, name, centre):
    if text is None:
        if centre > 0:
            return centre / 10.0, centre * 10.0
        return 0.0, 1.0
    try:
        a, b = (float(v) for v in str(text).split(","))
    except ValueError:
        raise CliError(f"{name} must be two numbers a,b, got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b):
        raise CliError(f"{name} must satisfy 0 <= a < b (finite), got {text!r}")
    return a, b


def _axis(lo, hi, n):
    return np.geomspace(lo, hi, n) if lo > 0 else np.linspace(lo, hi, n)


def _check(args):
    for name in ("kp", "ki", "kd", "derivative_filter_tc", "delay", "physics_dt"):
        if getattr(args, name) < 0:
            raise CliError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    if not args.rate > 0:
        raise CliError(f"--rate must be > 0 Hz, got {args.rate}")
    if args.kp == 0 and args.ki == 0 and args.kd == 0:
        raise CliError("the controller needs a gain: --kp, --ki or --kd > 0")
    for name in ("alpha", "beta"):
        v = getattr(args, name)
        if v is not None and v < 0:
            raise CliError(f"--{name} must be >= 0, got {v}")
    if args.damping_ratio is not None:
        if not 0 <= args.damping_ratio < 1:
            raise CliError(f"--damping-ratio must be in [0, 1), got {args.damping_ratio}")
        if args.alpha is not None or args.beta is not None:
            raise CliError("give --damping-ratio or --alpha/--beta, not both")
    if args.map is not None:
        if not args.map.lower().endswith(".png"):
            raise CliError(f"--map must end in .png, got {args.map!r}")
        if not 2 <= args.grid <= 200:
            raise CliError(f"--grid must be in [2, 200], got {args.grid}")
    elif args.kp_range is not None or args.kd_range is not None:
        raise CliError("--kp-range and --kd-range need --map")


def loop_analysis(args):
    """The analysis as a JSON-ready dict (``args``: the parsed namespace of ``loop-analysis``)."""
    from ..core.dynamics import FlexibleModel
    from ..core.loop_analysis import plot_stability_map, sampled_loop, stability_map
    from ..core.mechanism import load_mechanism
    from ..core.modal import rayleigh_for_damping

    _check(args)
    elements = parse_elements(args.elements)
    alpha, beta, zeta = args.alpha, args.beta, args.damping_ratio
    if zeta is None and alpha is None and beta is None:
        zeta = DEFAULT_DAMPING_RATIO
    try:
        if zeta is not None:
            alpha, beta = rayleigh_for_damping(load_mechanism(args.config, elements=elements, alpha=0.0,
                                                              beta=0.0), args.q, zeta)
        mech = load_mechanism(args.config, elements=elements, alpha=alpha, beta=beta)
        model = FlexibleModel(mech)
        kw = dict(ki=args.ki, tf=args.derivative_filter_tc, rate=args.rate, delay=args.delay,
                  feedback=args.feedback, dt_physics=args.physics_dt or None, q=args.q)
        res = sampled_loop(model, kp=args.kp, kd=args.kd, **kw)
        out = res.as_dict()
        out["controller"] = args.controller
        out["damping"] = {"alpha": mech.alpha, "beta": mech.beta, "damping_ratio": zeta}
        out["elements"] = [link.n_elements for link in mech.links]
        if args.map:
            kp_lo, kp_hi = _range(args.kp_range, "--kp-range", args.kp)
            kd_lo, kd_hi = _range(args.kd_range, "--kd-range", args.kd)
            kps, kds = _axis(kp_lo, kp_hi, args.grid), _axis(kd_lo, kd_hi, args.grid)
            rho = stability_map(model, kps, kds, **kw)
            title = (f"{args.feedback} feedback, {args.rate:g} Hz, delay {res.settings['effective_delay'] * 1e3:g} ms"
                     + (f", ki {args.ki:g}" if args.ki else ""))
            plot_stability_map(args.map, kps, kds, rho, mark=(args.kp, args.kd), title=title)
            out["map"] = {"path": args.map, "kp": [kp_lo, kp_hi], "kd": [kd_lo, kd_hi], "grid": args.grid,
                          "rho_min": float(rho.min()), "rho_max": float(rho.max()),
                          "stable_fraction": float(np.mean(rho < 1.0))}
    except ConfigurationError as exc:
        raise CliError(str(exc)) from None
    return out


def _fmt_margin(value, unit_scale=1.0, unit="", none="none"):
    return none if value is None else f"{value * unit_scale:.4g}{unit}"


def _describe(mode):
    origin = mode["plant_mode_hz"]
    return (f"{mode['frequency_hz']:.2f} Hz, zeta {mode['zeta']:.4g} (|z| = {mode['magnitude']:.6f}, "
            + (f"from the plant mode at {origin:.2f} Hz)" if origin is not None else "a controller/delay state)"))


def cmd_loop_analysis(args):
    out = loop_analysis(args)
    if args.json:
        print_json(out)
        return 0
    s, ld = out["settings"], out["least_damped"]
    d = out["damping"]
    print(f"PID kp {s['kp']:g}, ki {s['ki']:g}, kd {s['kd']:g} (derivative filter {s['tf']:g} s) on "
          f"{s['feedback']}, {s['rate']:g} Hz, delay {s['delay'] * 1e3:g} ms (effective "
          f"{s['effective_delay'] * 1e3:g} ms), q = {s['q']:g} rad, elements {out['elements']}, "
          f"Rayleigh alpha {d['alpha']:.4g} 1/s, beta {d['beta']:.4g} s")
    print(f"spectral radius: {out['spectral_radius']:.6f} per sample ({1e3 / s['rate']:g} ms)")
    print(f"stable: {'yes' if out['stable'] else 'no'}")
    print(f"least damped mode (largest |z|): {_describe(ld)}")
    if out["lowest_zeta"] and out["lowest_zeta"] != ld:
        print(f"lowest damping ratio: {_describe(out['lowest_zeta'])}")
    print(f"  (frequencies are of z = exp(s T), folded into 0..{s['rate'] / 2:g} Hz; 'from' names the "
          "open-loop mode it continues)")
    kmax = 1e3
    if out["stable"]:
        print(f"gain margin: {_fmt_margin(out['gain_margin'], none=f'> {kmax:g}')} "
              f"(lower: {_fmt_margin(out['gain_margin_lower'], none=f'none down to {1 / kmax:g}')})")
        dm = out["delay_margin_s"]
        mode = out["delay_margin_mode"]
        print(f"delay margin: {_fmt_margin(dm, 1e3, ' ms', none='> the scanned 25 samples')}"
              + (f" (the mode at {mode['frequency_hz']:.2f} Hz goes unstable)" if mode else ""))
        if out["phase_margin_deg"] is not None:
            print(f"phase margin: {out['phase_margin_deg']:.2f} deg at {out['crossover_hz']:.3f} Hz "
                  f"({len(out['crossovers'])} gain crossover(s))")
    else:
        ranges = ", ".join(f"[{a:.4g}, {b:.4g}]" for a, b in out["stable_gain_ranges"])
        print("gain margin: unstable; " + (f"stable for controller factors k in {ranges}" if ranges else
                                           f"stable for no factor k in [{1 / kmax:g}, {kmax:g}]"))
        print("delay margin: 0 (unstable)")
    if "map" in out:
        m = out["map"]
        print(f"map: {m['path']} ({m['grid']} x {m['grid']}, rho {m['rho_min']:.4f}..{m['rho_max']:.4f}, "
              f"{100 * m['stable_fraction']:.0f} % stable)")
    return 0
