"""The ROS commands of ``flexmech``: demo, ros-bench, bag-plot, bag-recover.

They start the nodes as separate processes (:mod:`flexmech_ros.launch`),
always with DDS confined to loopback, and judge the run from its bag.
"""

import json
import os
import random
import time

import numpy as np

from .common import CliError, RunFailed, print_json


def _float_arg(name):
    from .main import _float
    return _float(name)


def add_parsers(sub):
    p = sub.add_parser("demo", help="closed loop over ROS: plant, PID and recorder as three processes")
    p.add_argument("--duration", type=_float_arg("--duration"), default=5.0, help="recorded time after the step [s]")
    p.add_argument("--step", type=_float_arg("--step"), default=0.02, help="set-point step [rad]")
    p.add_argument("--out", default="demo_out", help="output folder (bag directory run/, run.png, summary.json)")
    p.add_argument("--controller", default="pid", choices=["pid", "lqg"],
                   help="pid_controller_node (the default gains) or lqg_controller_node (gain-scheduled LQG)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("ros-bench", help="real-time figures of plant, controller and recorder over ROS")
    p.add_argument("--duration", type=_float_arg("--duration"), default=10.0, help="measured time after the step [s]")
    p.add_argument("--trigger", default="measurement", choices=["measurement", "timer"],
                   help="PID trigger: every joint state, or its own 1 kHz timer")
    p.add_argument("--publish-rate", type=_float_arg("--publish-rate"), default=500.0,
                   help="plant publication rate [Hz] (physics stays at 1 kHz)")
    p.add_argument("--elastic-rate", type=_float_arg("--elastic-rate"), default=None,
                   help="elastic displacement rate [Hz] (default: the publication rate)")
    p.add_argument("--out", default=None, help="folder for the bag and logs (default: a temp folder)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_ros_bench)

    p = sub.add_parser("soak", help="plant + PID + recorder for a long run: memory slopes, lag, faults, verdict")
    p.add_argument("--duration", type=_float_arg("--duration"), default=600.0, help="run time [s]")
    p.add_argument("--busy", type=int, default=0, help="busy-looping processes to start beside the loop")
    p.add_argument("--out", default=None, help="folder for the bag and logs (default: a temp folder)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_soak)

    p = sub.add_parser("bag-plot", help="plot crank angle, torque and midspan displacements of a bag")
    p.add_argument("bag", help="bag directory (or a bare .mcap)")
    p.add_argument("--out", required=True, help="PNG")
    p.set_defaults(func=cmd_bag_plot)

    p = sub.add_parser("bag-recover", help="rebuild a bag cut short (SIGKILL) from its complete chunks")
    p.add_argument("bag", help="bag directory or .mcap, possibly truncated (never modified)")
    p.add_argument("--out", required=True, help="new bag directory (must not exist)")
    p.set_defaults(func=cmd_bag_recover)


def _domain():
    env = os.environ.get("ROS_DOMAIN_ID")
    return int(env) if env else random.randint(1, 101)


#: What a closed-loop run writes into its output folder.
RUN_FILES = ("run", "run.png", "summary.json", "recorder_node.log", "plant_node.log", "pid_controller_node.log",
             "lqg_controller_node.log")


def _fresh_bag(out):
    """``out/run``; the files of a previous run in ``out`` are moved, together, to ``out/previous.<k>``."""
    old = [f for f in RUN_FILES if os.path.exists(os.path.join(out, f))]
    if old:
        k = 1
        while os.path.exists(os.path.join(out, f"previous.{k}")):
            k += 1
        keep = os.path.join(out, f"previous.{k}")
        os.makedirs(keep)
        for f in old:
            os.rename(os.path.join(out, f), os.path.join(keep, f))
        print(f"kept the previous run's files in {keep}")
    return os.path.join(out, "run")


def _bag_bytes(bag):
    try:
        return sum(os.path.getsize(os.path.join(bag, f)) for f in os.listdir(bag) if f.endswith(".mcap"))
    except OSError:
        return 0


def run_closed_loop(out, *, duration, step, step_time=1.0, plant_params=None, pid_params=None,
                    domain_id=None, progress=None, monitor=None, extra=(), controller="pid"):
    """Plant, controller (``pid`` or ``lqg``: ``<controller>_controller_node`` with
    ``pid_params``) and recorder as processes; returns the bag directory.

    The recorder starts first (subscribed before the plant publishes) and stops last.
    ``monitor(procs)`` is called about once a second while the run goes on; ``extra``
    are further commands (argument lists) started beside the loop and stopped with it.
    """
    import subprocess

    from ..launch import NodeGroup, ros_env, wait_for

    os.makedirs(out, exist_ok=True)
    bag = _fresh_bag(out)
    env = ros_env(_domain() if domain_id is None else domain_id)
    say = progress or (lambda msg: None)
    others = []
    with NodeGroup(env, log_dir=out) as group:
        try:
            rec = group.start("recorder_node", {"output": os.path.abspath(bag)})
            if not wait_for(lambda: "subscribed to" in rec.output() or not rec.alive(), timeout=60) or not rec.alive():
                raise CliError(f"the recorder did not start; logs in {out}:\n{rec.output()[-2000:]}")
            plant = group.start("plant_node", plant_params or {})
            say(f"started recorder and plant (ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, DDS on loopback only)")
            if not wait_for(lambda: _bag_bytes(bag) > 20_000 or not plant.alive(), timeout=120) or not plant.alive():
                raise CliError(f"no plant data reached the recorder within 120 s; logs in {out}:\n"
                               f"{plant.output()[-2000:]}")
            others = [subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                       start_new_session=True) for cmd in extra]
            node = f"{controller}_controller_node"
            pid = group.start(node, {"setpoint": (plant_params or {}).get("initial_q", 0.0),
                                     "step_size": step, "step_time": step_time, **(pid_params or {})})
            if not wait_for(lambda: "controlling" in pid.output() or not pid.alive(), timeout=60) or not pid.alive():
                raise CliError(f"the {controller.upper()} controller did not start within 60 s; logs in {out}:\n"
                               f"{pid.output()[-2000:]}")
            say(f"{controller.upper()} controller running; set-point step in {step_time:g} s")
            t_end = time.monotonic() + step_time + duration
            while time.monotonic() < t_end:
                for p in (rec, plant, pid):
                    if not p.alive():
                        raise CliError(f"{p.name} exited early (code {p.proc.returncode}):\n{p.output()[-2000:]}")
                if monitor is not None:
                    monitor({"recorder_node": rec, "plant_node": plant, node: pid})
                say(f"running ... {max(0.0, t_end - time.monotonic()):4.1f} s left")
                time.sleep(min(1.0, max(0.0, t_end - time.monotonic())))
            pid.stop()
            plant.stop()
            time.sleep(0.3)
            rec.stop()
        finally:
            for o in others:
                o.kill()
                o.wait()
    return bag


def verdict(summary):
    """Reasons a closed-loop run failed (empty: it passed): faults, lost messages, divergence."""
    reasons = []
    if summary["plant_faults"]:
        reasons.append(f"the plant faulted {summary['plant_faults']} time(s): {summary['plant_fault']}")
    if summary["joint_states_missing"]:
        reasons.append(f"{summary['joint_states_missing']} joint states missing from the bag")
    if summary["recorder_lost"]:
        reasons.append(f"the recorder lost messages: {summary['recorder_lost']}")
    return reasons


def recorder_lost(out):
    """Messages the recorder reported lost (its exit summary in ``out/recorder_node.log``)."""
    import ast

    try:
        with open(os.path.join(out, "recorder_node.log"), encoding="utf-8", errors="replace") as fh:
            text = fh.read()
    except OSError:
        return {}
    marker = "LOST (sequence gaps): "
    line = next((ln for ln in reversed(text.splitlines()) if marker in ln), None)
    return ast.literal_eval(line.split(marker, 1)[1].split("}", 1)[0] + "}") if line else {}


def summarize(bag, *, step, midspans=(4, 7)):
    """One-screen figures of a closed-loop run from its bag (and the recorder's summary beside it).

    ``midspans``: nodes of the residual vibration (the paper's mesh: the midspans of BC and CD).
    """
    from ..analysis import RecordedRun, missing_stamps, residual_vibration
    from ..core.metrics import step_metrics

    run = RecordedRun(bag)
    # joint states recorded before the recorder heard ground_truth/erls have no q
    live = run.while_controlled() & np.isfinite(run.q)
    moving = np.flatnonzero(run.tau != 0.0)
    t_step = run.t[moving[0]] if len(moving) else run.t[0]
    y0 = run.q[live][0]
    m = step_metrics(run.t[live], run.q[live], t_step=t_step, y_start=y0, y_target=y0 + step)
    peak = {k: float(np.abs(v).max()) for k, v in run.elastic.items()
            if k in [f"node{n}_s_{c}" for n in midspans for c in "xy"]}
    residual, t98 = residual_vibration(run, step=step, nodes=midspans) if step else ({}, float("nan"))
    return {
        "bag": bag,
        "step_rad": step,
        "overshoot_pct": m["overshoot_pct"],
        "settling_time_s": m["settling_time_s"],
        "final_error_pct": m["final_error_pct"],
        "peak_midspan_deflection_m": peak,
        "time_to_98pct_s": t98,
        "residual_vibration_rms_m": {f"node{n}": v for n, v in residual.items()},
        "peak_torque_nm": float(np.abs(run.tau[live]).max()),
        "real_time_factor": float(run.diagnostics.get("real_time_factor_total", "nan")),
        "deadline_overruns": int(run.diagnostics.get("deadline_overruns", "0")),
        "stretched_s": float(run.diagnostics.get("stretched_s", "0")),
        "plant_faults": int(run.diagnostics.get("faults", "0")),
        "plant_fault": run.diagnostics.get("fault", ""),
        "messages": run.counts,
        "joint_states_missing": missing_stamps(run.t),
        "recorder_lost": recorder_lost(os.path.dirname(bag)),
        "controller": run.controller_diagnostics,
    }, run


def cmd_demo(args):
    if args.duration < 1.0:
        raise CliError(f"--duration must be >= 1 s, got {args.duration}")
    bag = run_closed_loop(args.out, duration=args.duration, step=args.step, controller=args.controller,
                          progress=None if args.json else print)
    summary, run = summarize(bag, step=args.step)
    png = os.path.join(args.out, "run.png")
    try:
        from ..analysis import plot_run
        plot_run(run, png, title=f"flexmech demo: set-point step {args.step:g} rad")
        summary["plot"] = png
    except ImportError:
        summary["plot"] = None
    summary["failures"] = verdict(summary)
    with open(os.path.join(args.out, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=2)
    if args.json:
        print_json(summary)
    if summary["failures"]:
        raise RunFailed("; ".join(summary["failures"]))
    if args.json:
        return 0
    if args.controller == "pid":
        from ..nodes.pid_controller_node import PARAMETERS as PID
        law = f"PID kp {PID['kp'].default:g}, kd {PID['kd'].default:g}, y = q"
    else:
        law = "gain-scheduled LQG on the shaft encoder"
    print(f"\nclosed-loop demo: set-point step {args.step:g} rad 1 s after the controller starts ({law})")
    print(f"  overshoot           {summary['overshoot_pct']:.1f} %")
    print(f"  settling time (2 %) {summary['settling_time_s']:.2f} s")
    print(f"  final error         {summary['final_error_pct']:.2f} % of the step")
    for k, v in summary["peak_midspan_deflection_m"].items():
        print(f"  peak {k:10s}     {v * 1e6:.1f} um")
    for k, v in summary["residual_vibration_rms_m"].items():
        print(f"  residual RMS {k:6s} {v * 1e6:.2f} um (after 98 % of the step)")
    print(f"  peak torque         {summary['peak_torque_nm']:.3f} N m")
    print(f"  plant real-time factor {summary['real_time_factor']:.3f}, deadline overruns "
          f"{summary['deadline_overruns']}, simulated time stretched by {summary['stretched_s']:.3f} s")
    c = summary["controller"]
    if c:
        print(f"  controller: {c.get('updates')} updates, CPU {float(c.get('cpu_us_mean', 'nan')):.0f} us per "
              f"update, samples missed {c.get('missed_measurements')}, measurement-loss ramps "
              f"{c.get('fallbacks')}")
    if summary["real_time_factor"] < 0.95 or int(c.get("fallbacks", 0) or 0):
        print("  WARNING: the machine could not keep the loop's timing (real-time factor below 0.95 or "
              "measurement-loss ramps): these are not the figures of the nominal loop")
    print("  messages recorded: " + ", ".join(f"{k} {v}" for k, v in summary["messages"].items()))
    print(f"  joint_states missing from the sequence: {summary['joint_states_missing']}")
    print(f"  bag {bag}" + (f", plot {png}" if summary["plot"] else ", plot skipped (pip install .[plots])"))
    return 0


def ros_bench(*, duration=10.0, trigger="measurement", publish_rate=500.0, elastic_rate=None, out=None,
              progress=None):
    """Real-time figures of the three-process loop at the default rates (README, 'ROS benchmark').

    Loop latency comes from stamps (:func:`flexmech_ros.analysis.loop_latency`):
    exact when a command is applied at the first physics step after the
    measurement; with publication every ``k`` steps a later application is
    seen up to ``k - 1`` steps late, so the figure is then an upper bound.
    """
    import tempfile

    from ..analysis import loop_latency, missing_stamps

    out = out or tempfile.mkdtemp(prefix="flexmech_ros_bench_")
    elastic_rate = publish_rate if not elastic_rate else elastic_rate
    bag = run_closed_loop(out, duration=duration, step=0.02,
                          plant_params={"publish_rate": publish_rate, "elastic_rate": elastic_rate},
                          pid_params={"trigger": trigger, "publish_state": True}, progress=progress)
    from ..analysis import RecordedRun

    run = RecordedRun(bag)
    lat = loop_latency(run, 1e-3) * 1e6
    lat = lat[lat > 0]          # a zero torque before the step matches trivially
    d = run.diagnostics
    dropped = missing_stamps(run.t, 1.0 / publish_rate) + missing_stamps(run.t_el, 1.0 / elastic_rate)
    res = {
        "duration_s": duration,
        "trigger": trigger,
        "publish_rate_hz": publish_rate,
        "elastic_rate_hz": elastic_rate,
        "rtf": float(d.get("real_time_factor_total", "nan")),
        "stamp_lag_us_p50": float(d.get("stamp_lag_us_p50", "nan")),
        "stamp_lag_us_p99": float(d.get("stamp_lag_us_p99", "nan")),
        "step_us_p50": float(d.get("step_us_p50", "nan")),
        "step_us_p99": float(d.get("step_us_p99", "nan")),
        "period_jitter_us_p99": float(d.get("publish_period_jitter_us_p99", "nan")),
        "loop_latency_us_p50": float(np.percentile(lat, 50)) if lat.size else float("nan"),
        "loop_latency_us_p99": float(np.percentile(lat, 99)) if lat.size else float("nan"),
        "loop_latency_samples": int(lat.size),
        "overruns": int(d.get("deadline_overruns", "0")),
        "catch_up_steps": int(d.get("catch_up_steps", "0")),
        "max_lag_ms": float(d.get("max_lag_ms", "nan")),
        "recorder_dropped": dropped,
        "recorder_lost": recorder_lost(out),
        "plant_faults": int(d.get("faults", "0")),
        "plant_fault": d.get("fault", ""),
        "messages": run.counts,
        "bag": bag,
    }
    res["errors"] = verdict({**res, "joint_states_missing": dropped})
    return res


def cmd_ros_bench(args):
    if args.duration < 2.0:
        raise CliError(f"--duration must be >= 2 s, got {args.duration}")
    res = ros_bench(duration=args.duration, trigger=args.trigger, publish_rate=args.publish_rate,
                    elastic_rate=args.elastic_rate, out=args.out,
                    progress=None if args.json else print)
    if args.json:
        print_json(res)
    else:
        _print_bench(res)
    if res["errors"]:
        raise RunFailed("; ".join(res["errors"]))
    return 0


def _print_bench(res):
    print(f"plant physics at 1 kHz, publishing at {res['publish_rate_hz']:g} Hz, PID trigger "
          f"'{res['trigger']}', {res['duration_s']:g} s:")
    print(f"  real-time factor {res['rtf']:.4f}; step p50 {res['step_us_p50']:.0f} us, p99 {res['step_us_p99']:.0f} us")
    print(f"  publication period jitter p99 {res['period_jitter_us_p99']:.0f} us")
    print(f"  loop latency plant->controller->plant p50 {res['loop_latency_us_p50']:.0f} us, "
          f"p99 {res['loop_latency_us_p99']:.0f} us ({res['loop_latency_samples']} commands)")
    print(f"  stamp lag (publication - stamp) p50 {res['stamp_lag_us_p50']:.0f} us, "
          f"p99 {res['stamp_lag_us_p99']:.0f} us")
    print(f"  deadline overruns {res['overruns']} ({res['catch_up_steps']} steps caught up, max lag "
          f"{res['max_lag_ms']:.1f} ms); recorder dropped {res['recorder_dropped']}")


def group_rss_mb(pgid):
    """Resident memory [MB] of every process in process group ``pgid`` (Linux /proc)."""
    total = 0
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
            if int(fields[2]) != pgid:
                continue
            with open(f"/proc/{entry}/status") as fh:
                total += next(int(ln.split()[1]) for ln in fh if ln.startswith("VmRSS:"))
        except (OSError, StopIteration, IndexError, ValueError):
            continue
    return total / 1024.0


def soak(*, duration=600.0, busy=0, out=None, progress=None, sample_period=5.0):
    """The default loop (plant + PID + recorder) for ``duration`` s: memory, lag, faults, stability.

    RSS of each process is sampled every ``sample_period`` s; its slope [MB/min] is the
    least-squares fit after a warm-up (the first third of the run, at most 10 min: the
    recorder's 5000-deep reader histories and the allocators fill up over the first minutes,
    more under load), judged when at least 5 min remain after it. Stable: the crank settles on the set-point and the elastic
    response does not grow (RMS over the last 10 s at most that of 10 s after the step).
    """
    import sys
    import tempfile

    out = out or tempfile.mkdtemp(prefix="flexmech_ros_soak_")
    samples = {}
    t0 = time.monotonic()
    last = [-sample_period]

    def monitor(procs):
        now = time.monotonic() - t0
        if now - last[0] >= sample_period:
            last[0] = now
            for name, p in procs.items():
                samples.setdefault(name, []).append((now, group_rss_mb(p.proc.pid)))

    extra = [[sys.executable, "-c", "while True: pass"]] * busy
    bag = run_closed_loop(out, duration=duration, step=0.02, progress=progress, monitor=monitor, extra=extra)
    summary, run = summarize(bag, step=0.02)
    warm = min(600.0, duration / 3.0)
    slopes, rss = {}, {}
    for name, pts in samples.items():
        arr = np.array([pt for pt in pts if pt[0] >= warm]) if pts else np.zeros((0, 2))
        rss[name] = float(pts[-1][1]) if pts else float("nan")
        slopes[name] = float(np.polyfit(arr[:, 0] / 60.0, arr[:, 1], 1)[0]) if len(arr) >= 3 else float("nan")
    t_rel = run.t_el - run.t[0]
    t_step = 1.0
    mids = [k for k in ("node4_s_y", "node7_s_y") if k in run.elastic]

    def rms(lo, hi):
        m = (t_rel >= lo) & (t_rel < hi)
        return max(float(np.sqrt(np.mean(run.elastic[k][m] ** 2))) for k in mids) if m.any() and mids else 0.0

    end = t_rel[-1] if len(t_rel) else 0.0
    early, late = rms(t_step + 5.0, t_step + 15.0), rms(end - 10.0, end)
    res = {
        "duration_s": duration,
        "busy_processes": busy,
        "rss_mb": rss,
        "rss_slope_mb_per_min": slopes,
        "real_time_factor": summary["real_time_factor"],
        "stretched_s": summary["stretched_s"],
        "max_lag_ms": float(run.diagnostics.get("max_lag_ms", "nan")),
        "plant_faults": summary["plant_faults"],
        "plant_fault": summary["plant_fault"],
        "joint_states_missing": summary["joint_states_missing"],
        "recorder_lost": summary["recorder_lost"],
        "final_error_pct": summary["final_error_pct"],
        "elastic_rms_early_m": early,
        "elastic_rms_late_m": late,
        "bag": bag,
    }
    errors = verdict(res)
    if duration - warm >= 300.0:             # a shorter fit says nothing about a leak
        errors += [f"{n}: RSS grows {v:.3f} MB/min (limit 0.1)" for n, v in slopes.items() if v >= 0.1]
    if not (abs(summary["final_error_pct"]) < 5.0):
        errors.append(f"the crank did not hold the set-point: final error {summary['final_error_pct']:.3g} %")
    if duration >= t_step + 25.0 and late > 1.5 * early + 1e-9:
        errors.append(f"the elastic response grows: RMS {late:.3g} m over the last 10 s, {early:.3g} m early")
    res["errors"] = errors
    res["verdict"] = "stable" if not errors else "FAILED"
    return res


def cmd_soak(args):
    if args.duration < 10.0:
        raise CliError(f"--duration must be >= 10 s, got {args.duration}")
    if args.busy < 0:
        raise CliError(f"--busy must be >= 0, got {args.busy}")
    res = soak(duration=args.duration, busy=args.busy, out=args.out, progress=None if args.json else print)
    if args.json:
        print_json(res)
    else:
        print(f"soak {res['duration_s']:g} s, {res['busy_processes']} busy process(es): {res['verdict']}")
        for name in res["rss_mb"]:
            print(f"  {name:20s} RSS {res['rss_mb'][name]:7.1f} MB, slope {res['rss_slope_mb_per_min'][name]:+.3f} MB/min")
        print(f"  real-time factor {res['real_time_factor']:.3f}, simulated time stretched {res['stretched_s']:.3f} s, "
              f"max lag {res['max_lag_ms']:.1f} ms")
        print(f"  faults {res['plant_faults']}, joint states missing {res['joint_states_missing']}, "
              f"recorder lost {res['recorder_lost'] or 0}")
        print(f"  final error {res['final_error_pct']:.2f} %, elastic RMS early {res['elastic_rms_early_m'] * 1e6:.2f} um, "
              f"late {res['elastic_rms_late_m'] * 1e6:.2f} um")
        for e in res["errors"]:
            print(f"  FAIL: {e}")
    if res["errors"]:
        raise RunFailed("; ".join(res["errors"]))
    return 0


def cmd_bag_plot(args):
    from ..analysis import RecordedRun, plot_run

    if not os.path.exists(args.bag):
        raise CliError(f"no such bag: {args.bag}")
    try:
        run = RecordedRun(args.bag)
    except (ValueError, KeyError) as exc:
        raise CliError(f"cannot read {args.bag}: {exc}") from None
    except Exception as exc:  # rosbags raises its own errors for a file without footer
        raise CliError(f"cannot read {args.bag} ({exc}); if the recorder was killed, "
                       f"run 'flexmech bag-recover {args.bag} --out fixed' first") from None
    plot_run(run, args.out, title=os.path.basename(os.path.normpath(args.bag)))
    print(f"wrote {args.out} ({len(run.t)} joint states)")
    return 0


def cmd_bag_recover(args):
    from ..bags import BagError, recover

    if not os.path.exists(args.bag):
        raise CliError(f"no such bag: {args.bag}")
    try:
        n = recover(args.bag, args.out)
    except BagError as exc:
        raise CliError(str(exc)) from None
    print(f"recovered {n} messages from {args.bag} into {args.out} (the input is unchanged)")
    return 0
