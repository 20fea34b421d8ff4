"""The ROS commands of ``flexmech``: demo, ros-bench, bag-plot, bag-recover.

They start the nodes as separate processes (:mod:`flexmech_ros.launch`),
always with DDS confined to loopback, and judge the run from its bag.
"""

import json
import os
import random
import time

import numpy as np

from .common import CliError, print_json


def _float_arg(name):
    from .main import _float
    return _float(name)


def add_parsers(sub):
    p = sub.add_parser("demo", help="closed loop over ROS: plant, PID and recorder as three processes")
    p.add_argument("--duration", type=_float_arg("--duration"), default=5.0, help="recorded time after the step [s]")
    p.add_argument("--step", type=_float_arg("--step"), default=0.02, help="set-point step [rad]")
    p.add_argument("--out", default="demo_out", help="output folder (run.mcap, run.png, summary.json)")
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

    p = sub.add_parser("bag-plot", help="plot crank angle, torque and midspan displacements of a bag")
    p.add_argument("bag", help="run.mcap")
    p.add_argument("--out", required=True, help="PNG")
    p.set_defaults(func=cmd_bag_plot)

    p = sub.add_parser("bag-recover", help="rewrite a bag cut short (SIGKILL) from its complete chunks")
    p.add_argument("bag", help="truncated .mcap")
    p.add_argument("--out", required=True, help="recovered .mcap")
    p.set_defaults(func=cmd_bag_recover)


def _domain():
    env = os.environ.get("ROS_DOMAIN_ID")
    return int(env) if env else random.randint(1, 101)


def run_closed_loop(out, *, duration, step, step_time=1.0, plant_params=None, pid_params=None,
                    domain_id=None, progress=None):
    """Plant, PID controller and recorder as three processes; returns the bag path.

    The recorder starts first and stops last so that it holds the whole run.
    """
    from ..launch import NodeGroup, ros_env, wait_for

    os.makedirs(out, exist_ok=True)
    bag = os.path.join(out, "run.mcap")
    if os.path.exists(bag):
        os.remove(bag)
    env = ros_env(_domain() if domain_id is None else domain_id)
    say = progress or (lambda msg: None)
    with NodeGroup(env, log_dir=out) as group:
        rec = group.start("recorder_node", {"output": os.path.abspath(bag)})
        plant = group.start("plant_node", plant_params or {})
        say(f"started recorder and plant (ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, DDS on loopback only)")
        # The controller starts once the recorder holds plant data, so the bag has the whole step.
        if not wait_for(lambda: os.path.exists(bag) and os.path.getsize(bag) > 20_000, timeout=60):
            raise CliError(f"no data reached the recorder within 60 s; logs in {out}")
        pid = group.start("pid_controller_node", {"step_size": step, "step_time": step_time, **(pid_params or {})})
        if not wait_for(lambda: "controlling" in pid.output(), timeout=60):
            raise CliError(f"the PID controller did not start within 60 s; logs in {out}")
        say(f"PID controller running; set-point step in {step_time:g} s")
        t_end = time.monotonic() + step_time + duration
        while time.monotonic() < t_end:
            for p in (rec, plant, pid):
                if not p.alive():
                    raise CliError(f"{p.name} exited early (code {p.proc.returncode}):\n{p.output()[-2000:]}")
            say(f"running ... {max(0.0, t_end - time.monotonic()):4.1f} s left")
            time.sleep(min(1.0, max(0.0, t_end - time.monotonic())))
        pid.stop()
        plant.stop()
        time.sleep(0.3)
        rec.stop()
    return bag


def summarize(bag, *, step):
    """One-screen figures of a closed-loop run from its bag."""
    from ..analysis import RecordedRun, missing_stamps
    from ..core.metrics import step_metrics

    run = RecordedRun(bag)
    live = run.while_controlled()
    moving = np.flatnonzero(run.tau != 0.0)
    t_step = run.t[moving[0]] if len(moving) else run.t[0]
    y0 = run.q[0]
    m = step_metrics(run.t[live], run.q[live], t_step=t_step, y_start=y0, y_target=y0 + step)
    peak = {k: float(np.abs(v).max()) for k, v in run.elastic.items()
            if k in ("node4_s_x", "node4_s_y", "node7_s_x", "node7_s_y")}
    return {
        "bag": bag,
        "step_rad": step,
        "overshoot_pct": m["overshoot_pct"],
        "settling_time_s": m["settling_time_s"],
        "final_error_pct": m["final_error_pct"],
        "peak_midspan_deflection_m": peak,
        "real_time_factor": float(run.diagnostics.get("real_time_factor", "nan")),
        "deadline_overruns": int(run.diagnostics.get("deadline_overruns", "0")),
        "messages": run.counts,
        "joint_states_missing": missing_stamps(run.t),
    }, run


def cmd_demo(args):
    if args.duration < 1.0:
        raise CliError(f"--duration must be >= 1 s, got {args.duration}")
    bag = run_closed_loop(args.out, duration=args.duration, step=args.step,
                          progress=None if args.json else print)
    summary, run = summarize(bag, step=args.step)
    png = os.path.join(args.out, "run.png")
    try:
        from ..analysis import plot_run
        plot_run(run, png, title=f"flexmech demo: set-point step {args.step:g} rad")
        summary["plot"] = png
    except ImportError:
        summary["plot"] = None
    with open(os.path.join(args.out, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=2)
    if args.json:
        print_json(summary)
        return 0
    print(f"\nclosed-loop demo: set-point step {args.step:g} rad 1 s after the controller starts (PID Kp=10, Kd=0.1, y = q)")
    print(f"  overshoot           {summary['overshoot_pct']:.1f} %")
    print(f"  settling time (2 %) {summary['settling_time_s']:.2f} s")
    print(f"  final error         {summary['final_error_pct']:.2f} % of the step")
    for k, v in summary["peak_midspan_deflection_m"].items():
        print(f"  peak {k:10s}     {v * 1e6:.1f} um")
    print(f"  plant real-time factor {summary['real_time_factor']:.3f}, deadline overruns "
          f"{summary['deadline_overruns']} (caught up)")
    print("  messages recorded: " + ", ".join(f"{k} {v}" for k, v in summary["messages"].items()))
    print(f"  /joint_states missing from the sequence: {summary['joint_states_missing']}")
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
    return {
        "duration_s": duration,
        "trigger": trigger,
        "publish_rate_hz": publish_rate,
        "elastic_rate_hz": elastic_rate,
        "rtf": float(d.get("real_time_factor", "nan")),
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
        "messages": run.counts,
        "bag": bag,
    }


def cmd_ros_bench(args):
    if args.duration < 2.0:
        raise CliError(f"--duration must be >= 2 s, got {args.duration}")
    res = ros_bench(duration=args.duration, trigger=args.trigger, publish_rate=args.publish_rate,
                    elastic_rate=args.elastic_rate, out=args.out,
                    progress=None if args.json else print)
    if args.json:
        print_json(res)
        return 0
    print(f"plant physics at 1 kHz, publishing at {res['publish_rate_hz']:g} Hz, PID trigger "
          f"'{res['trigger']}', {res['duration_s']:g} s:")
    print(f"  real-time factor {res['rtf']:.4f}; step p50 {res['step_us_p50']:.0f} us, p99 {res['step_us_p99']:.0f} us")
    print(f"  publication period jitter p99 {res['period_jitter_us_p99']:.0f} us")
    print(f"  loop latency plant->controller->plant p50 {res['loop_latency_us_p50']:.0f} us, "
          f"p99 {res['loop_latency_us_p99']:.0f} us ({res['loop_latency_samples']} commands)")
    print(f"  deadline overruns {res['overruns']} ({res['catch_up_steps']} steps caught up, max lag "
          f"{res['max_lag_ms']:.1f} ms); recorder dropped {res['recorder_dropped']}")
    return 0


def cmd_bag_plot(args):
    from ..analysis import RecordedRun, plot_run

    try:
        run = RecordedRun(args.bag)
    except (ValueError, KeyError) as exc:
        raise CliError(f"cannot read {args.bag}: {exc}") from None
    except Exception as exc:  # rosbags raises its own errors for a file without footer
        raise CliError(f"cannot read {args.bag} ({exc}); if the recorder was killed, "
                       f"run 'flexmech bag-recover {args.bag} --out fixed.mcap' first") from None
    plot_run(run, args.out, title=os.path.basename(args.bag))
    print(f"wrote {args.out} ({len(run.t)} joint states)")
    return 0


def cmd_bag_recover(args):
    from ..bags import recover

    if not os.path.isfile(args.bag):
        raise CliError(f"no such bag: {args.bag}")
    n = recover(args.bag, args.out)
    print(f"recovered {n} messages from {args.bag} into {args.out}")
    return 0
