"""``flexmech sweep``: a scenario run offline over a grid of controller and plant parameters.

Every run is the scenario offline (no ROS) with the controller class; the runs go to a Dask
cluster: by default a local one, one single-threaded worker process per core, bound to
127.0.0.1 only (``--workers K``; ``--workers 0`` runs in this process, without Dask;
``--scheduler ADDRESS`` uses a running cluster). A progress line on stderr, a summary on
stdout; ``DIR/results.csv`` (a row per run), ``summary.json`` and a ``metric_vs_<name>.png``
per grid parameter. Exit codes: 0 the sweep ran (whatever its runs' verdicts), 2 bad input or
a failed run.
"""

import sys
import time

from ..bench import sweep
from .common import CliError


def add_parser(sub):
    p = sub.add_parser("sweep", help="run a scenario offline over a grid of controller and plant "
                                     "parameters, with Monte Carlo, on Dask; CSV, summary, plots")
    p.add_argument("--scenario", required=True,
                   help="scenario YAML (e.g. config/scenarios/step.yaml)")
    p.add_argument("--controller", default=sweep.DEFAULT_CONTROLLER,
                   help="controller class, package.module:Class (default: %(default)s)")
    p.add_argument("--grid", action="append", default=[], metavar="NAME=V1,V2,...",
                   help="values of a controller keyword or a plant parameter an offline run "
                        "reads (repeatable: the cartesian product), e.g. --grid kp=5,10,20 "
                        "--grid stiffness_scale=0.9,1.1")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="a controller keyword or plant parameter for every run (repeatable)")
    p.add_argument("--monte-carlo", type=int, default=None, metavar="N",
                   help="runs per grid point, each with its own sensors' noise seed (sensor_seed)")
    p.add_argument("--seed", type=int, default=None, metavar="S",
                   help="root of the Monte Carlo seeds: run i takes child i of "
                        "numpy.random.SeedSequence(S) (default 0; the same S, the same seeds)")
    engine = p.add_mutually_exclusive_group()
    engine.add_argument("--workers", type=int, default=None, metavar="K",
                        help="local Dask worker processes on 127.0.0.1 (default: one per core; "
                             "0: in this process, no Dask)")
    engine.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="a running Dask scheduler to use instead, e.g. tcp://127.0.0.1:8786")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (new or empty)")
    p.set_defaults(func=cmd_sweep)
    return p


class ProgressLine:
    """``done/total runs, runs/s, ETA`` on ``stream``: in place on a terminal, else a line
    every ``every`` seconds and at the end."""

    def __init__(self, stream=None, every=10.0):
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.every, self._last = every, -float("inf")

    def __call__(self, done, total, elapsed):
        rate = done / elapsed if elapsed > 0 else float("nan")
        eta = (total - done) / rate if rate > 0 else float("nan")
        text = f"sweep: {done}/{total} runs, {rate:.2f} runs/s, ETA {eta:.0f} s"
        if self.tty:
            print(f"\r{text}", end="\n" if done == total else "", file=self.stream, flush=True)
        elif done == total or time.monotonic() - self._last >= self.every:
            self._last = time.monotonic()
            print(text, file=self.stream, flush=True)


def _check(args):
    if args.workers is not None and args.workers < 0:
        raise CliError(f"--workers must be >= 0, got {args.workers}")
    if args.monte_carlo is not None and args.monte_carlo < 1:
        raise CliError(f"--monte-carlo must be >= 1, got {args.monte_carlo}")
    if args.seed is not None and args.monte_carlo is None:
        raise CliError("--seed needs --monte-carlo (it draws the runs' sensor seeds)")
    if args.seed is not None and args.seed < 0:
        raise CliError(f"--seed must be >= 0, got {args.seed}")


def _engine(args):
    """``(run_sweep keywords, client or None)``."""
    if args.scheduler is None:
        return {"workers": args.workers}, None
    return {}, sweep.connect(args.scheduler)


def cmd_sweep(args):
    _check(args)
    sweep.check_out_dir(args.out)                 # before the runs, not after
    grid = sweep.parse_grid(args.grid, controller=args.controller)
    fixed = sweep.parse_fixed(args.set, controller=args.controller)
    sweep.plan(args.scenario, args.controller, grid, fixed, monte_carlo=args.monte_carlo,
               seed=args.seed)                    # bad input: before a cluster starts
    engine, client = _engine(args)
    where = (f"the Dask cluster at {args.scheduler}" if client is not None else "this process"
             if args.workers == 0 else "a local Dask cluster on 127.0.0.1")
    print(f"sweep: {args.scenario} on {where}", file=sys.stderr, flush=True)
    try:
        result = sweep.run_sweep(args.scenario, args.controller, grid, fixed,
                                 monte_carlo=args.monte_carlo, seed=args.seed, client=client,
                                 progress=ProgressLine(), **engine)
    finally:
        if client is not None:
            client.close()
    written = sweep.write_results(result, args.out)
    s = result.summary()
    c = s["counts"]
    print(f"sweep: {c['runs']} runs ({c['grid_points']} grid points x {s['monte_carlo'] or 1}), "
          f"{c['passed']} passed every criterion, {c['failed']} failed; {result.elapsed:.1f} s, "
          f"{result.runs_per_s:.2f} runs/s "
          + ("in this process (serial)" if result.engine == "serial"
             else f"on {result.workers} {result.engine} worker(s)")
          + (f" (start-up {result.startup:.1f} s)" if result.startup >= 0.05 else ""))
    for key, v in s["criteria"].items():
        print(f"  {key} {v['bound']}: {v['passed']}/{c['runs']} pass")
    for note in result.notes:
        print(f"  note: {note}")
    print(f"written: {', '.join(written)}")
    return 0
