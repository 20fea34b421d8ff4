"""The verdict of a scenario run, written as ``report.json``, ``report.md``, ``report.png`` and
``junit.xml`` (one test case per criterion: CI systems show it as a test suite)."""

import json
import math
import os
import textwrap
from dataclasses import asdict, dataclass, field
from xml.sax.saxutils import escape, quoteattr

from .metrics import METRICS


@dataclass
class Report:
    """What a run of a scenario gives.

    Attributes
    ----------
    scenario : str
        The scenario's name (``path``: its file).
    controller : str
        The controller that ran (a command or a class).
    mode : str
        ``'lockstep'``, ``'real-time'`` or ``'offline'``.
    results : list of :class:`~flexmech_ros.bench.metrics.Result`
    info : dict
        Figures of the run (wall time, overhead, the plant's diagnostics, files).
    """

    scenario: str
    controller: str
    mode: str
    results: list
    path: str = None
    info: dict = field(default_factory=dict)
    #: Why the run does not test the controller (a lockstep run with unanswered publications),
    #: or None; an invalid run does not pass.
    invalid: str = None

    @property
    def passed(self):
        return self.invalid is None and all(r.passed for r in self.results)

    @property
    def failed(self):
        return [r for r in self.results if not r.passed]

    def summary(self):
        """The one-screen verdict."""
        lines = [f"scenario {self.scenario} ({self.mode}), controller: {self.controller}"]
        if self.info.get("out_dir"):
            lines.append(f"files: {self.info['out_dir']} (report.md, report.json, report.png, "
                         "junit.xml, the bag run/, the processes' logs)")
        width = max(len(r.name) for r in self.results)
        for r in self.results:
            lines.append(f"  {'PASS' if r.passed else 'FAIL'}  {r.name:<{width}}  {_valued(r):>12} "
                         f"{_shown_unit(r):<6} {r.judged}")
        lines += [f"WARNING: {w}" for w in self.info.get("warnings", [])]
        n_fail = len(self.failed)
        met = f"{len(self.results) - n_fail} of {len(self.results)} criteria met" + (
            f"; failed: {', '.join(r.name for r in self.failed)}" if n_fail else "")
        if self.invalid:                  # its criteria are no verdict on the controller
            lines.append(f"INVALID: {self.invalid} (no verdict; on this run {met})")
        else:
            lines.append(f"{'PASSED' if not n_fail else 'FAILED'}: {met}")
        return "\n".join(lines)

    def as_dict(self):
        return {"scenario": self.scenario, "scenario_file": self.path, "controller": self.controller,
                "mode": self.mode, "passed": self.passed, "invalid": self.invalid,
                "criteria": [dict(asdict(r) if hasattr(r, "__dataclass_fields__") else r._asdict(),
                                  unit=_unit(r), definition=_definition(r.name)) for r in self.results],
                **self.info}


def _metric(name):
    return name.split("[", 1)[0]


def _unit(r):
    """The unit of a result's value: its own (a gauge's), else by its key (see
    :attr:`Criterion.key`)."""
    if r.unit:
        return r.unit
    name = r.name
    m = METRICS.get(_metric(name))
    if m is None:
        return "-"
    if m.kind == "vibration":
        return "m" if "@" in name else "m/s^2" if "[acceleration:" in name else "-|V"
    return m.unit


def _definition(name):
    m = METRICS.get(_metric(name))
    return m.definition if m else FAULTS_DEFINITION


#: The criterion every run has: the plant latched no fault.
FAULTS_DEFINITION = "faults the plant latched (overspeed, overdeflection, divergence): none allowed"


#: Metrics whose value is an instant or follows one (the joint reaching its target): without a
#: value they were not reached; any other was not measured (a run stopped before its end).
REACHED = ("rise_time", "settling_time", "residual_vibration_rms", "residual_vibration_peak")


def _fmt(v, name=""):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "not reached" if _metric(name) in REACHED else "not measured"
    return f"{v:.4g}"


def _valued(r):
    """A result's value as shown: with the digits that set it apart from its bound when it
    failed but reads as the bound (the five-bar's tracking error 0.05000000002 rad failed <= 0.05)."""
    text = _fmt(r.value, r.name)
    if not r.passed and text in r.judged.split():
        text = f"{r.value:.10g}"
    return text


def _shown_unit(r):
    """The unit shown after a result's value: none when it has none."""
    return "" if _valued(r).startswith("not ") else _unit(r)


def _measured(r):
    """A result's value with its unit."""
    return f"{_valued(r)} {_shown_unit(r)}".rstrip()


def _json_value(v):
    """``v`` with every non-finite float (a metric that could not be measured) as None, so
    that the file is strict JSON."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_value(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_value(x) for x in v]
    return v


def write_report(report, out_dir, run=None, scenario=None, mech=None):
    """``report.json``, ``report.md``, ``junit.xml`` and (with ``run``: the
    :class:`~flexmech_ros.bench.judge.RunData`, its scenario and mechanism, and matplotlib)
    ``report.png`` in ``out_dir``."""
    os.makedirs(out_dir, exist_ok=True)
    d = _json_value(report.as_dict())
    with open(os.path.join(out_dir, "report.json"), "w") as fh:
        json.dump(d, fh, indent=2, default=str, allow_nan=False)
    rows = "\n".join(f"| {r.name} | {_valued(r)} | {_unit(r)} | {r.judged} | "
                     f"{'pass' if r.passed else '**FAIL**'} |" for r in report.results)
    info = "\n".join(f"- {k}: {v}" for k, v in report.info.items() if not isinstance(v, (dict, list)))
    with open(os.path.join(out_dir, "report.md"), "w") as fh:
        verdict = "INVALID" if report.invalid else "PASSED" if report.passed else "FAILED"
        fh.write(f"# Scenario `{report.scenario}`: {verdict}\n\n"
                 f"Controller: `{report.controller}`, mode: {report.mode}\n\n"
                 + (f"**The run is invalid:** {report.invalid}\n\n" if report.invalid else "") +
                 f"| criterion | value | unit | bound | verdict |\n|---|---|---|---|---|\n{rows}\n\n"
                 + "".join(f"**Warning:** {w}\n\n" for w in report.info.get("warnings", [])) + f"{info}\n")
    cases = []
    for r in report.results:
        body = "" if r.passed else (f"<failure message={quoteattr(f'{_measured(r)}, bound {r.judged}')}>"
                                    f"</failure>")
        cases.append(f'  <testcase classname={quoteattr("flexmech." + report.scenario)} name={quoteattr(r.name)} '
                     f'time="0">{body}</testcase>')
    if report.invalid:                           # the run itself: an error of the suite
        cases.append(f'  <testcase classname={quoteattr("flexmech." + report.scenario)} name="run" time="0">'
                     f'<error message={quoteattr(report.invalid)}></error></testcase>')
    warnings = report.info.get("warnings", [])
    out = "" if not warnings else ("\n  <system-out>" + escape("\n".join(f"WARNING: {w}" for w in warnings))
                                   + "</system-out>")
    with open(os.path.join(out_dir, "junit.xml"), "w") as fh:
        fh.write(f'<?xml version="1.0" encoding="utf-8"?>\n<testsuite name={quoteattr("flexmech." + report.scenario)} '
                 f'tests="{len(cases)}" failures="{len(report.failed)}" errors="{int(bool(report.invalid))}">\n'
                 + "\n".join(cases) + out + "\n</testsuite>\n")
    if run is not None:
        plot_run(run, scenario, mech, os.path.join(out_dir, "report.png"),
                 title=report.summary().splitlines()[-1])


def write_error_report(out_dir, scenario, controller, error):
    """``report.json`` and ``junit.xml`` of a run that ended in ``error`` (exit 2: a controller
    that did not start, exited or never published, a run that cannot be judged) in
    ``out_dir``: no criterion judged, the run one test case in error."""
    message = str(error)
    with open(os.path.join(out_dir, "report.json"), "w") as fh:
        json.dump({"scenario": scenario, "controller": controller, "passed": False, "invalid": None,
                   "error": message, "error_type": type(error).__name__, "criteria": []}, fh, indent=2)
    name = quoteattr("flexmech." + scenario)
    with open(os.path.join(out_dir, "junit.xml"), "w") as fh:
        fh.write(f'<?xml version="1.0" encoding="utf-8"?>\n<testsuite name={name} tests="1" failures="0" '
                 f'errors="1">\n  <testcase classname={name} name="run" time="0"><error '
                 f'message={quoteattr(message.splitlines()[0])}>{escape(message)}</error></testcase>\n'
                 "</testsuite>\n")


def plot_run(run, scenario, mech, path, *, title=""):
    """Joints and set-points, motor torques, and the judged displacements of a run."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    from .judge import transverse_displacement
    from .scenario import Setpoints

    sp = Setpoints(scenario)
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True, layout="constrained")
    for i, j in enumerate(sp.joint_names):
        ax[0].plot(run.t, run.joints[j], label=f"{j}")
        ax[0].plot(run.t, sp.value(run.t)[:, i], "--", label=f"{j} set-point")
        ax[1].plot(run.t, run.effort[j], label=f"{j} motor torque")
    ax[1].axhline(run.torque_limit, color="grey", lw=0.5)
    ax[1].axhline(-run.torque_limit, color="grey", lw=0.5)
    points = {(c.link, c.position) for c in scenario.criteria if c.quantity == "displacement"}
    if points and len(run.t_el):
        for link, pos in sorted(points):
            ax[2].plot(run.t_el, transverse_displacement(mech, link, pos, run.q, run.u) * 1e6, label=f"{link}@{pos:g} m")
    ax[0].set_ylabel("joint [rad]")
    ax[1].set_ylabel("torque [N m]")
    ax[2].set_ylabel("transverse elastic\ndisplacement [um]")
    ax[2].set_xlabel("simulated time [s]")
    for a in ax:
        a.grid(True, lw=0.3)
        if a.lines:
            a.legend(fontsize=7, loc="best")
    fig.suptitle(textwrap.fill(f"{scenario.name}: {title}", 120), fontsize=9)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
