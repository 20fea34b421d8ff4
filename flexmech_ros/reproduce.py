"""``flexmech reproduce``: the paper's validation, linear vs non-linear, E1-E6 and R.

Runs every experiment of ``docs/mechanisms.md`` with the non-linear and the
linearized model (same mesh, same fixed-step integrator at its default step),
and writes figures, ``summary.json``, ``summary.md`` and a ``README.md``.

Finding that shapes the output: with the spec's default damping (alpha = beta
= 0) the paper's PID, which feeds back the ERLS coordinate q (non-collocated
with the crank torque), destabilizes the elastic mode near 82 Hz (closed-loop
eigenvalue with Re > 0, :func:`closed_loop_stability`); both models then
diverge and the comparison measures the divergence. The experiments are
therefore run twice: as specified (undamped), and with light Rayleigh damping
``beta = 5e-5 s`` (1.3 % of critical at 82 Hz), the smallest round value that
makes every closed loop of E3-E6 stable; R only with damping.
"""

import json
import os
import time

import numpy as np

from .core.dynamics import FlexibleModel
from .core.errors import FlexmechError
from .core.experiments import EXPERIMENTS, R_AMPLITUDES, r_experiment, simulate
from .core.systems import ClosedLoop, LinearSystem
from .core.linearization import linearize
from .core.mechanism import load_mechanism
from .core.metrics import normalised_difference, step_metrics

SIGNALS = (("q", "crank angle q [rad]"), ("s_midBC_x", "node 4 s_x [m]"), ("s_midBC_y", "node 4 s_y [m]"),
           ("s_midCD_x", "node 7 s_x [m]"), ("s_midCD_y", "node 7 s_y [m]"))
DAMPED_BETA = 5e-5
VARIANTS = (("undamped", 0.0), ("damped", DAMPED_BETA))


def closed_loop_stability(*, beta=0.0, elements=None, feedback="q"):
    """Largest real part [1/s] and its frequency [Hz] of the linear closed loops of E3-E6."""
    out = {}
    for name in ("E3", "E4", "E5", "E6"):
        exp = EXPERIMENTS[name]
        model = FlexibleModel(load_mechanism(elements=elements, gravity=exp.gravity, beta=beta))
        lin = linearize(model, [exp.q_e])
        loop = ClosedLoop(LinearSystem(lin), kp=exp.kp, ki=exp.ki, kd=exp.kd, feedback=feedback, model=model)
        J = loop.jacobian(exp.q_e)[0]
        if exp.ki == 0:
            J = J[:-1, :-1]              # the integral state is decoupled: its zero eigenvalue is no mode
        ev = np.linalg.eigvals(J)
        k = int(np.argmax(ev.real))
        out[name] = {"max_real_per_s": float(ev.real[k]), "at_hz": float(abs(ev.imag[k]) / (2 * np.pi))}
    return out


def compare_runs(nl, li):
    """Peak-normalised differences of every signal, linear against non-linear."""
    return {col: normalised_difference(nl[col], li[col]) for col, _ in SIGNALS}


def _closed_loop_metrics(res, exp):
    return step_metrics(res["t"], res["q"], t_step=0.0, y_start=exp.q_e, y_target=exp.q_e + exp.step)


def run_e(exp, *, beta, elements, t_end, cache):
    """Both models of one experiment; returns (results, metrics) or raises FlexmechError."""
    kw = dict(elements=elements, beta=beta, t_end=t_end, cache=cache)
    nl = simulate(exp, **kw)
    li = simulate(exp, model_kind="linear", **kw)
    m = {"difference": compare_runs(nl, li)}
    if exp.loop == "closed":
        m["nonlinear"] = _closed_loop_metrics(nl, exp)
        m["linear"] = _closed_loop_metrics(li, exp)
    else:
        pulse = nl["t"] <= 0.2 + 1e-9
        m["difference_during_pulse"] = normalised_difference(nl["q"][pulse], li["q"][pulse])
        m["difference_during_pulse"]["max_rel"] = float(
            np.abs(nl["q"][pulse] - li["q"][pulse]).max() / np.abs(nl["q"] - nl["q"][0]).max())
    return (nl, li), m


def run_r(*, amplitudes, operating_points, gravities, beta, elements, t_end, cache, progress):
    """Steady-state error of the linear model against the non-linear one, per step amplitude."""
    rows = []
    for g in gravities:
        for q_e in operating_points:
            for a in amplitudes:
                exp = r_experiment(q_e, g, a, t_end=t_end)
                row = {"q_e": q_e, "gravity": g, "amplitude": a}
                t0 = time.perf_counter()
                try:
                    nl = simulate(exp, elements=elements, beta=beta, cache=cache, charts=True)
                    li = simulate(exp, model_kind="linear", elements=elements, beta=beta, cache=cache)
                    tail = nl["t"] >= nl["t"][-1] - 0.5
                    q_nl, q_li = nl["q"][tail].mean(), li["q"][tail].mean()
                    row.update(q_final_nonlinear=float(q_nl), q_final_linear=float(q_li),
                               steady_state_error_pct=float(abs(q_li - q_nl) / a * 100),
                               q_max_nonlinear=float(nl["q"].max()))
                except FlexmechError as exc:
                    row.update(steady_state_error_pct=None, failed=str(exc))
                rows.append(row)
                if progress:
                    e = row["steady_state_error_pct"]
                    progress(f"R q_e={q_e:g} gravity={'on' if g else 'off'} step {a:g} rad: "
                             + (f"{e:.3f} %" if e is not None else "FAILED: " + row["failed"][:90])
                             + f" ({time.perf_counter() - t0:.1f} s)")
    return rows


def _plot_experiment(path, exp, nl, li, variant):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sigs = SIGNALS if exp.loop == "closed" else SIGNALS[:1]
    fig, axes = plt.subplots(len(sigs), 2, figsize=(11, 2.4 * len(sigs) + 0.8), squeeze=False)
    t = nl["t"]
    for row, (col, label) in enumerate(sigs):
        scale, unit = (1.0, "") if col == "q" else (1e6, " [um]")
        lab = label if col == "q" else label.replace(" [m]", unit)
        ax = axes[row, 0]
        ax.plot(t, nl[col] * scale, ":", lw=1.6, label="non-linear")
        ax.plot(t, li[col] * scale, "-", lw=0.9, label="linearized")
        ax.set_ylabel(lab)
        ax.legend(fontsize=8, loc="best")
        ax = axes[row, 1]
        ax.plot(t, (li[col] - nl[col]) * scale, color="C3", lw=0.9)
        ax.set_ylabel("linear - non-linear" + (" [rad]" if col == "q" else unit))
        for a in axes[row]:
            a.grid(True, alpha=0.3)
    for a in axes[-1]:
        a.set_xlabel("time [s]")
    damping = "beta = 0 (spec default)" if variant == "undamped" else f"beta = {DAMPED_BETA:g} s"
    fig.suptitle(f"{exp.id} (paper Fig. {exp.figure}): {exp.description}; {damping}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _plot_r(path, rows):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for g in (False, True):
        for q_e in sorted({r["q_e"] for r in rows}):
            sel = [r for r in rows if r["gravity"] == g and r["q_e"] == q_e and r["steady_state_error_pct"] is not None]
            if sel:
                ax.plot([r["amplitude"] for r in sel], [r["steady_state_error_pct"] for r in sel], "o-",
                        label=f"q_e = {q_e:g} rad, gravity {'on' if g else 'off'}")
    ax.axhline(3.0, color="k", ls="--", lw=0.8, label="paper: < 3 %")
    ax.set_xlabel("set-point step [rad]")
    ax.set_ylabel("steady-state |q_lin - q_nl| / step [%]")
    ax.set_title(f"R: range of validity of the linearization (beta = {DAMPED_BETA:g} s)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def reproduce(out, *, quick=False, elements=None, progress=print):
    """Run everything and write the report into ``out``; returns the summary dict."""
    try:
        import matplotlib  # noqa: F401
        plots = True
    except ImportError:
        plots = False
        progress("matplotlib is not installed: plots skipped (pip install .[plots]); numbers are written")
    os.makedirs(out, exist_ok=True)
    summary = {"elements": elements or [1, 2, 2], "dt": 1e-3, "quick": quick, "damped_beta": DAMPED_BETA,
               "stability": {}, "experiments": {}, "R": None}
    cache = {}
    names = list(EXPERIMENTS)
    total = len(names) * len(VARIANTS)
    k = 0
    for variant, beta in VARIANTS:
        summary["stability"][variant] = closed_loop_stability(beta=beta, elements=elements)
        summary["experiments"][variant] = {}
        for name in names:
            exp = EXPERIMENTS[name]
            k += 1
            t0 = time.perf_counter()
            t_end = min(exp.t_end, 0.5) if quick else exp.t_end
            try:
                (nl, li), m = run_e(exp, beta=beta, elements=elements, t_end=t_end, cache=cache)
            except FlexmechError as exc:
                summary["experiments"][variant][name] = {"failed": str(exc)}
                progress(f"[{k:2d}/{total}] {name} {variant}: FAILED {exc}")
                continue
            summary["experiments"][variant][name] = m
            if plots:
                os.makedirs(os.path.join(out, variant), exist_ok=True)
                _plot_experiment(os.path.join(out, variant, f"{name}.png"), exp, nl, li, variant)
            progress(f"[{k:2d}/{total}] {name} {variant}: crank angle difference "
                     f"{m['difference']['q']['max_rel'] * 100:.3f} % ({time.perf_counter() - t0:.1f} s)")
    amps = (0.1, 1.2) if quick else R_AMPLITUDES
    rows = run_r(amplitudes=amps, operating_points=(0.0,) if quick else (0.0, 0.78),
                 gravities=(False,) if quick else (False, True), beta=DAMPED_BETA, elements=elements,
                 t_end=2.0 if quick else 6.0, cache=cache, progress=progress)
    summary["R"] = rows
    if plots:
        _plot_r(os.path.join(out, "R.png"), rows)
    with open(os.path.join(out, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=2)
    with open(os.path.join(out, "summary.md"), "w") as fh:
        fh.write(summary_markdown(summary))
    with open(os.path.join(out, "README.md"), "w") as fh:
        fh.write(METHOD)
    progress(f"wrote {out}/summary.md, summary.json, README.md" + (", figures" if plots else " (no figures)"))
    return summary


def _pct(x):
    return "n/a" if x is None or x != x else f"{x * 100:.2f}"


def summary_markdown(s):
    lines = ["# Linear vs non-linear model: the paper's validation reproduced", ""]
    lines += [f"Mesh {s['elements']} elements per link, fixed step {s['dt'] * 1e3:g} ms"
              + (" (quick run: shortened)" if s["quick"] else "") + ".", ""]
    lines += ["## Closed-loop stability of the paper's PID (y = q), linear model", "",
              "| experiment | undamped: max Re [1/s] at [Hz] | beta = %g s: max Re [1/s] at [Hz] |" % s["damped_beta"],
              "| --- | --- | --- |"]
    for name in ("E3", "E4", "E5", "E6"):
        u, d = s["stability"]["undamped"][name], s["stability"]["damped"][name]
        lines.append(f"| {name} | {u['max_real_per_s']:+.3f} at {u['at_hz']:.1f} | "
                     f"{d['max_real_per_s']:+.3f} at {d['at_hz']:.1f} |")
    lines += ["", "Without damping the loop is unstable (Re > 0): the paper's PID feeds back the ERLS",
              "coordinate q, which is not collocated with the crank torque, and destabilizes the elastic",
              "mode near 82 Hz. The paper's claims are therefore judged on the damped variant.", ""]
    for variant in ("damped", "undamped"):
        lines += [f"## E1-E6, {variant}" + (f" (beta = {s['damped_beta']:g} s)" if variant == "damped" else
                                             " (alpha = beta = 0, the spec default)"), "",
                  "Peak-normalised difference linear - non-linear, max (RMS) in %; closed loop: overshoot and "
                  "2 % settling time of q (non-linear / linear).", "",
                  "| exp | q | node 4 x | node 4 y | node 7 x | node 7 y | overshoot [%] | settling [s] |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        for name, m in s["experiments"][variant].items():
            if "failed" in m:
                lines.append(f"| {name} | failed: {m['failed']} | | | | | | |")
                continue
            cells = [f"{_pct(m['difference'][c]['max_rel'])} ({_pct(m['difference'][c]['rms_rel'])})"
                     for c, _ in SIGNALS]
            if "nonlinear" in m:
                ov = f"{m['nonlinear']['overshoot_pct']:.1f} / {m['linear']['overshoot_pct']:.1f}"
                st = f"{m['nonlinear']['settling_time_s']:.2f} / {m['linear']['settling_time_s']:.2f}"
            else:
                ov = st = "open loop"
            lines.append(f"| {name} | " + " | ".join(cells) + f" | {ov} | {st} |")
        lines.append("")
    lines += [f"## R: steady-state error of the linear model (beta = {s['damped_beta']:g} s)", "",
              "| q_e [rad] | gravity | step [rad] | q final non-linear | q final linear | error [% of step] |",
              "| --- | --- | --- | --- | --- | --- |"]
    for r in s["R"]:
        if r["steady_state_error_pct"] is None:
            lines.append(f"| {r['q_e']:g} | {'on' if r['gravity'] else 'off'} | {r['amplitude']:g} | "
                         f"failed: {r['failed']} | | |")
        else:
            lines.append(f"| {r['q_e']:g} | {'on' if r['gravity'] else 'off'} | {r['amplitude']:g} | "
                         f"{r['q_final_nonlinear']:.4f} | {r['q_final_linear']:.4f} | "
                         f"{r['steady_state_error_pct']:.3f} |")
    lines.append("")
    return "\n".join(lines)


METHOD = """# How the numbers were obtained

- Models: the non-linear model of Gasparetto (2001), eqs. (29)-(31), and its linearization about the
  static equilibrium at q_e, eqs. (37)-(47), both from `flexmech_ros.core`; the same mesh and the same
  fixed-step exponential integrator (1 ms) for both; the linear model steps exactly (zero-order hold).
- Experiments: as defined in docs/mechanisms.md of flexmech_ros. Open loop (E1, E2): torque pulse P (plus the
  holding torque tau_e with gravity). Closed loop (E3-E6, R): the PID acts in continuous time inside the
  integrated dynamics, y = q, derivative on the measurement, tau_e as feed-forward; the set-point steps at
  t = 0. Every run starts at rest in the static equilibrium of q_e.
- Differences: for each signal, max |linear - non-linear| and its RMS, both divided by the peak excursion
  of the non-linear signal, max |y(t) - y(0)|. Nodes 4 and 7 are the midspans of the coupler and rocker.
- Overshoot and settling time: of q, relative to the step, with a 2 % band.
- R: set-point steps 0.1 ... 1.2 rad from q_e = 0 and 0.78, gravity off and on, 6 s runs; steady state =
  the mean of q over the last 0.5 s; error = |q_lin - q_nl| / step. The non-linear runs step over the
  chart atlas of the plant: they pass the singularity of the paper's ERLS (s_x(C) at q = 2.56 rad)
  and the linkage's toggles (|q| = 2.838 rad) as the real linkage does, and report numbers there.
- Stability: eigenvalues of the linear closed loop (plant F, G with the PID) of E3-E6.
- Damping: the spec's default is alpha = beta = 0; every experiment is also run with beta = 5e-5 s
  (Rayleigh, stiffness-proportional: 1.3 % of critical at 82 Hz, 0.6 % at 35 Hz), the smallest round
  value that makes the closed loops stable. It is not from the paper, which gives no damping.

Regenerate: `flexmech reproduce --out DIR` (add `--quick` for a short smoke run).
"""
