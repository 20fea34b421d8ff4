"""``flexmech design-lqg``: an LQG design (or a schedule of them) written to a ``.npz``.

The file holds, per operating point, the gains, the observer, the discrete and continuous
reduced model, its basis, and the poles; ``lqg_controller_node --ros-args -p
design_file:=FILE`` runs it. The summary printed (or ``--json``) gives the reduced model's
frequencies and frequency-response error, the design poles, and the closed-loop spectral
radius of each design on the full linear model of its mesh.
"""

import math

import numpy as np

from ..core import lqg
from ..core.errors import ConfigurationError
from ..core.plant import DEFAULT_DAMPING_RATIO
from .common import CliError, parse_elements, print_json


def add_parser(sub):
    from .main import _add_model_args, _float

    p = sub.add_parser("design-lqg", help="LQG vibration controller from the linearized model (.npz)")
    p.add_argument("--q", default="0.0",
                   help="operating point [rad], or a schedule 'a:b:step' (negative: --q=-1.5:1.5:0.25)")
    p.add_argument("--modes", type=int, default=4, help="elastic modes of the reduced model")
    p.add_argument("--method", default="balanced", choices=["balanced", "modal"], help="model reduction")
    p.add_argument("--rate", type=_float("--rate"), default=500.0, help="controller rate [Hz]")
    p.add_argument("--delay", type=_float("--delay"), default=0.002,
                   help="loop delay of the design [s] (over ROS 2-3 ms)")
    p.add_argument("--damping-ratio", type=_float("--damping-ratio"), default=DEFAULT_DAMPING_RATIO,
                   help="modal damping ratio of the design model's first two elastic modes")
    for k, doc in lqg.WEIGHT_DOCS.items():           # --weight-angle ... (the node's weight_<name>)
        flag = f"--weight-{k.replace('_', '-')}"
        p.add_argument(flag, dest=f"weight_{k}", type=_float(flag), default=getattr(lqg.LqgWeights(), k),
                       help=doc)
    p.add_argument("--out", required=True, help="design file (.npz)")
    p.add_argument("--json", action="store_true")
    _add_model_args(p, gravity=False)
    p.set_defaults(func=cmd_design_lqg)
    return p


def _points(text):
    try:
        parts = [float(x) for x in text.split(":")]
    except ValueError:
        raise CliError(f"--q must be an angle or 'a:b:step' [rad], got {text!r}") from None
    if len(parts) == 1 and math.isfinite(parts[0]):
        return np.array(parts)
    if len(parts) == 3 and all(map(math.isfinite, parts)) and parts[2] > 0 and parts[1] >= parts[0]:
        return np.arange(parts[0], parts[1] + 1e-9, parts[2])
    raise CliError(f"--q must be an angle or 'a:b:step' with a <= b and step > 0, got {text!r}")


def design(args):
    from ..core.dynamics import FlexibleModel
    from ..core.linearization import linearize
    from ..core.mechanism import load_mechanism
    from ..core.modal import rayleigh_for_damping

    q = _points(args.q)
    els = parse_elements(args.elements)
    if not 0 < args.damping_ratio < 1:
        raise CliError(f"--damping-ratio must be in (0, 1), got {args.damping_ratio}")
    mech = load_mechanism(args.config, elements=els)
    alpha, beta = rayleigh_for_damping(mech, float(np.median(q)), args.damping_ratio)
    model = FlexibleModel(load_mechanism(args.config, elements=els, alpha=alpha, beta=beta))
    weights = lqg.LqgWeights(**{k: getattr(args, f"weight_{k}") for k in lqg.WEIGHT_DOCS})
    if not 1 <= args.modes <= 50:
        raise CliError(f"--modes must be in [1, 50], got {args.modes}")
    try:
        weights.check()
        sched = lqg.design_schedule(model, q, modes=args.modes, method=args.method, rate=args.rate,
                                    delay=args.delay, weights=weights)
    except ConfigurationError as exc:
        raise CliError(str(exc)) from None
    lqg.save_design(args.out, sched)
    rows = []
    for d in sched.designs:
        lin = linearize(model, [d.q])
        fr = lqg.frequency_response_error(lin, d.reduced)
        poles = lqg.closed_loop_poles(d, lin)
        rho = float(np.max(np.abs(poles)))
        oscillatory = np.abs(poles)[np.abs(poles.imag) > 1e-9]
        rows.append({"q": d.q, "order": d.order, "frequencies_hz": d.reduced.frequencies_hz.tolist(),
                     "frequency_response_error": fr["max"],
                     "error_bound": d.reduced.error_bound,
                     "regulator_radius": float(np.max(np.abs(d.poles_regulator))),
                     "estimator_radius": float(np.max(np.abs(d.poles_estimator))),
                     "closed_loop_radius": rho,
                     "least_damped_oscillation": float(oscillatory.max()) if oscillatory.size else None,
                     "K": d.K[0].tolist()})
    return {"out": args.out, "designs": rows, "rate": args.rate, "delay": args.delay,
            "damping": {"ratio": args.damping_ratio, "alpha": alpha, "beta": beta},
            "elements": [link.n_elements for link in model.mech.links], "weights": dict(vars(weights))}


def cmd_design_lqg(args):
    out = design(args)
    if args.json:
        print_json(out)
        return 0
    print(f"LQG design: {len(out['designs'])} operating point(s), {out['rate']:g} Hz, delay "
          f"{out['delay'] * 1e3:g} ms, design mesh {out['elements']}, damping ratio {out['damping']['ratio']:g}")
    for r in out["designs"]:
        print(f"  q {r['q']:+.3f} rad: order {r['order']}, modes "
              + ", ".join(f"{f:.1f}" for f in r["frequencies_hz"])
              + f" Hz, frequency-response error {r['frequency_response_error']:.2%}, closed-loop radius "
              f"{r['closed_loop_radius']:.6f} (regulator {r['regulator_radius']:.6f}, estimator "
              f"{r['estimator_radius']:.6f}), least damped oscillatory pole |z| "
              f"{r['least_damped_oscillation']:.5f}")
    print("  (the radius is the integral's real pole, a time constant of 1 / (rate (1 - radius)) s;"
          " the integral only removes what the state feedback leaves)")
    print(f"written: {out['out']}")
    return 0
