"""The model commands of ``flexmech``: modes, linearize, simulate, bench, reproduce."""

import json
import os
import time

import numpy as np

from ..core.dynamics import FlexibleModel
from ..core.experiments import get_experiment, simulate, write_csv
from ..core.integration import ExponentialIntegrator
from ..core.systems import LinearSystem, NonlinearSystem
from ..core.linearization import linearize, static_equilibrium
from ..core.mechanism import load_mechanism
from ..core.modal import modal_analysis
from .common import CliError, parse_elements, print_json


def cmd_modes(args):
    if args.count < 6:
        raise CliError(f"--count must be >= 6, got {args.count}")
    result = modes(q=args.q, clamp_crank=args.clamp_crank, gravity=args.gravity,
                   elements=parse_elements(args.elements), config=args.config,
                   count=args.count, shapes=args.shapes, branch=args.branch)
    if args.json:
        print_json(result)
    else:
        kind = "clamped" if args.clamp_crank else "free"
        print(f"q = {result['q']} rad (branch {args.branch}), crank {kind}, elements {result['elements']}")
        for k, f in enumerate(result["frequencies_hz"], 1):
            print(f"  mode {k:2d}: {f:10.3f} Hz")
    return 0


def _on_branch(mech, q, branch):
    if branch == 0:
        return mech
    if mech.n_q != 1:
        raise CliError(f"--branch is for one free coordinate; {mech.name} has {mech.n_q}")
    from ..core.atlas import mechanism_on_branch
    return mechanism_on_branch(mech, float(q[0]), branch)


def _operating_point(mech, q):
    """``q`` (a number, a list, or None: the YAML's reference_q) as one angle per coordinate."""
    qv = np.array(mech.reference_q if q is None else np.atleast_1d(q), dtype=float)
    if qv.shape != (mech.n_q,):
        names = ", ".join(mech.q_names)
        raise CliError(f"--q needs {mech.n_q} angle(s) [rad], one per free coordinate ({names}), "
                       f"comma-separated; got {qv.tolist()}")
    return qv


def modes(*, q, clamp_crank=False, gravity=False, elements=None, config=None, count=10, shapes=False,
          branch=0):
    """Natural frequencies (and shapes) as a JSON-ready dict; ``branch``: the assembly branch at ``q``
    (0: the YAML's)."""
    mech = load_mechanism(config, elements=elements, gravity=gravity)
    qv = _operating_point(mech, q)
    mech = _on_branch(mech, qv, branch)
    model = FlexibleModel(mech)
    u_e, tau_e = static_equilibrium(model, qv) if gravity else (None, None)
    res = modal_analysis(model, qv, clamp_crank=clamp_crank, u=u_e, tau=tau_e)
    out = {"q": float(qv[0]) if mech.n_q == 1 else qv.tolist(), "branch": int(branch), "clamped": bool(clamp_crank), "gravity": bool(gravity),
           "elements": [link.n_elements for link in mech.links],
           "frequencies_hz": [float(f) for f in res.frequencies_hz[:count]]}
    if shapes:
        out["coordinates"] = res.names
        out["shapes"] = res.shapes[:, :count].T.tolist()
    return out


def cmd_linearize(args):
    out = args.out
    if not (out.endswith(".npz") or out.endswith(".mat")):
        raise CliError(f"--out must end in .npz or .mat, got {out!r}")
    mech = load_mechanism(args.config, elements=parse_elements(args.elements), gravity=args.gravity)
    qv = _operating_point(mech, args.q)
    lin = linearize(FlexibleModel(_on_branch(mech, qv, args.branch)), qv)
    data = lin.as_dict()
    data["q_e"] = qv
    data["branch"] = np.array(args.branch)
    if out.endswith(".mat"):
        import scipy.io
        scipy.io.savemat(out, data)
    else:
        np.savez(out, **data)
    eig = np.linalg.eigvals(lin.F)
    print(f"wrote {out}: {lin.F.shape[0]} states, {lin.G.shape[1]} input, {lin.H.shape[0]} outputs; "
          f"tau_e = {lin.v_e[0]:.6g} N m; max Re(eig F) = {eig.real.max():.3g} 1/s")
    return 0


def cmd_simulate(args):
    if args.inputs:
        return _simulate_inputs(args)
    exp = get_experiment(args.experiment)
    res = simulate(exp, model_kind=args.model, feedback=args.feedback,
                   elements=parse_elements(args.elements), dt=args.dt, t_end=args.t_end,
                   config=args.config, reference=args.reference, energy=args.energy, charts=args.charts)
    res.to_csv(args.out)
    print(f"{exp.id} ({exp.description}), {args.model} model: {len(res.data)} rows -> {args.out}")
    return 0


def _simulate_inputs(args):
    from ..core.driven import InputTable, simulate_inputs

    if args.t_end is None:
        raise CliError("--inputs needs --t-end (the duration [s])")
    if args.model != "nonlinear" or args.reference:
        raise CliError("--inputs runs the non-linear model with the fixed step "
                       "(no --model linear, no --reference)")
    mech = load_mechanism(args.config, elements=parse_elements(args.elements))
    table = InputTable.from_csv(args.inputs, mech.input_names)
    columns, data = simulate_inputs(mech, table, t_end=args.t_end, dt=args.dt, energy=args.energy)
    write_csv(args.out, columns, data)
    print(f"{mech.name} driven by {args.inputs}: {len(data)} rows, {len(columns)} columns -> {args.out}")
    return 0


def _time_steps(integ, x, v, steps):
    """Per-step wall times [us] of ``steps`` steps from state ``x``.

    The torque ``v`` changes sign every 0.5 s, so the crank swings back and forth
    (bounded) with the non-linear terms active.
    """
    times = np.empty(steps)
    clock = time.perf_counter
    flip = max(1, int(round(0.5 / integ.dt)))
    for k in range(steps):
        vk = v if (k // flip) % 2 == 0 else -v
        t0 = clock()
        x = integ.step(x, vk)
        times[k] = clock() - t0
    return times * 1e6, x


def bench(*, dt=1e-3, steps=3000, max_elements=16, startup_meshes=((1, 2, 2), (4, 4, 4), (8, 8, 8)),
          progress=None):
    """Step-time benchmark of the non-linear and linear fixed-step integrators.

    The non-linear case drives the paper's mesh with a +-0.01 N m crank torque
    from rest at q = 0 (see :func:`_time_steps`). A first, untimed pass over the same trajectory
    fills the tables and propagators, so the figures are those of the real-time
    loop (the plant prefills its tables at start-up the same way). ``startup`` and
    ``rss_mb``: see :func:`startup`.
    """
    mech = load_mechanism()
    model = FlexibleModel(mech)
    v = np.array([0.01])
    out = {}
    nl = NonlinearSystem(model)
    integ = ExponentialIntegrator(nl, dt)
    x0 = model.rest_state([0.0])
    _time_steps(integ, x0, v, steps)
    times, _ = _time_steps(integ, x0, v, steps)
    out["nonlinear"] = _stats(times, dt)
    out["compiled"] = integ._compiled is not None
    lin = LinearSystem(linearize(model, [0.0]))
    integ_l = ExponentialIntegrator(lin, dt)
    integ_l.prefill(0, 0)
    times, _ = _time_steps(integ_l, lin.lin.x_e.copy(), v, steps)
    out["linear"] = _stats(times, dt)
    scaling = []
    n_el = 1
    while n_el <= max_elements:
        els = [n_el] * len(mech.links)
        m = FlexibleModel(load_mechanism(elements=els))
        integ_s = ExponentialIntegrator(NonlinearSystem(m), dt)
        n_steps = max(100, steps // 10)
        _time_steps(integ_s, m.rest_state([0.0]), v, n_steps)
        t, _ = _time_steps(integ_s, m.rest_state([0.0]), v, n_steps)
        p50 = float(np.percentile(t, 50))
        scaling.append({"elements": els, "n_states": m.n_state, "step_us_p50": p50,
                        "rtf_p50": dt / (p50 * 1e-6)})
        if progress:
            progress(f"scaling: {els} elements per link, {m.n_state} states, "
                     f"p50 {p50:.1f} us ({dt / (p50 * 1e-6):.0f}x real time)")
        n_el *= 2
    out["scaling"] = scaling
    out["startup"] = startup(startup_meshes, progress=progress)
    out["rss_mb"] = {k: v["rss_mb"] for k, v in out["startup"].items()}
    return out


_STARTUP = """
import json, os, sys, time
t0 = time.perf_counter()
from flexmech_ros.core.plant import Plant
t1 = time.perf_counter()
plant = Plant(elements={elements})
t2 = time.perf_counter()
for _ in range(1000):
    plant.step()
rss = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmRSS:")) / 1024
print(json.dumps({{"import_s": t1 - t0, "plant_s": t2 - t1, "rss_mb": rss, "cached": plant.tables["cached"],
                  "charts": len(plant.atlas)}}))
"""


def startup(meshes, progress=None):
    """Start-up of the plant per mesh, each in a fresh process: cold (an empty table cache) and
    from the cache (a second start); seconds to build the plant, seconds of imports, resident
    memory [MB] after 1000 steps."""
    import subprocess
    import sys
    import tempfile

    out = {}
    with tempfile.TemporaryDirectory(prefix="flexmech_bench_cache_") as cache:
        env = dict(os.environ, FLEXMECH_CACHE_DIR=cache)
        for mesh in meshes:
            runs = []
            for kind in ("cold", "cached"):
                t0 = time.perf_counter()
                r = subprocess.run([sys.executable, "-c", _STARTUP.format(elements=list(mesh))], env=env,
                                   capture_output=True, text=True, timeout=1800)
                if r.returncode != 0:
                    raise CliError(f"start-up benchmark of mesh {mesh} failed:\n{r.stderr[-2000:]}")
                res = json.loads(r.stdout.strip().splitlines()[-1])
                res["process_s"] = time.perf_counter() - t0
                runs.append(res)
                if progress:
                    progress(f"start-up {','.join(map(str, mesh))} {kind}: plant {res['plant_s']:.2f} s, "
                             f"process {res['process_s']:.2f} s, RSS {res['rss_mb']:.0f} MB")
            out[",".join(map(str, mesh))] = {"cold_s": runs[0]["plant_s"], "cached_s": runs[1]["plant_s"],
                                             "cold_process_s": runs[0]["process_s"],
                                             "cached_process_s": runs[1]["process_s"],
                                             "import_s": runs[1]["import_s"], "rss_mb": runs[1]["rss_mb"]}
    return out


def _stats(times_us, dt):
    return {"dt": dt, "steps": int(times_us.size),
            "step_us_p50": float(np.percentile(times_us, 50)),
            "step_us_p99": float(np.percentile(times_us, 99)),
            "rtf": float(times_us.size * dt / (times_us.sum() * 1e-6))}


def cmd_bench(args):
    if args.steps < 100:
        raise CliError(f"--steps must be >= 100, got {args.steps}")
    meshes = [parse_elements(m) for m in args.startup_meshes.split(";") if m.strip()]
    res = bench(dt=args.dt, steps=args.steps, max_elements=args.max_elements, startup_meshes=meshes,
                progress=None if args.json else print)
    if args.json:
        print_json(res)
        return 0
    print(f"non-linear step: {'compiled (numba)' if res['compiled'] else 'Python (numba not installed)'}")
    for key in ("nonlinear", "linear"):
        r = res[key]
        print(f"{key:9s}: dt {r['dt'] * 1e3:g} ms, step p50 {r['step_us_p50']:.1f} us, "
              f"p99 {r['step_us_p99']:.1f} us, real-time factor {r['rtf']:.0f}x")
    for mesh, r in res["startup"].items():
        print(f"start-up {mesh:8s}: cold {r['cold_s']:.2f} s, cached {r['cached_s']:.2f} s (+ {r['import_s']:.2f} s "
              f"imports), RSS {r['rss_mb']:.0f} MB")
    return 0


def cmd_reproduce(args):
    from ..reproduce import reproduce

    os.makedirs(args.out, exist_ok=True)
    reproduce(args.out, quick=args.quick, elements=parse_elements(args.elements))
    return 0
