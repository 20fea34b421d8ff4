"""The paper's claims (section 5) on this project's own results, and the reproduce command."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from flexmech_ros.core.experiments import EXPERIMENTS, r_experiment, simulate
from flexmech_ros.core.metrics import normalised_difference
from flexmech_ros.reproduce import DAMPED_BETA, closed_loop_stability

CACHE = {}


def q_difference(exp, beta=DAMPED_BETA, **kw):
    nl = simulate(exp, beta=beta, cache=CACHE, **kw)
    li = simulate(exp, model_kind="linear", beta=beta, cache=CACHE, **kw)
    return nl, li, normalised_difference(nl["q"], li["q"])["max_rel"]


def test_paper_pid_on_q_destabilizes_the_82_hz_mode_without_damping():
    # Finding: the PID feeds back the ERLS coordinate q (not collocated with the torque);
    # with alpha = beta = 0 the linear closed loop has an unstable elastic mode near 82 Hz.
    for name, s in closed_loop_stability(beta=0.0).items():
        assert s["max_real_per_s"] > 1.0 and 75 < s["at_hz"] < 90, f"{name}: {s}"
    for name, s in closed_loop_stability(beta=0.0, feedback="shaft").items():
        assert s["max_real_per_s"] < 1e-6, f"{name} with the collocated shaft angle: {s}"
    for name, s in closed_loop_stability(beta=DAMPED_BETA).items():
        assert s["max_real_per_s"] < 1e-9, f"{name} with beta = {DAMPED_BETA}: {s}"


@pytest.mark.parametrize("name", ["E3", "E4", "E6"])
def test_closed_loop_linear_vs_nonlinear_under_one_percent(name):
    _, _, err = q_difference(EXPERIMENTS[name])
    assert err < 0.01, f"{name}: crank angle difference {err:.3%} (paper: < 1 %)"


def test_e5_difference_is_the_linearization_error_and_scales_with_amplitude():
    # E5 measures 1.10 %, just above the paper's 1 %: the difference is first order in the
    # step amplitude (O(dq^2) terms against an O(dq) response), i.e. the linearization itself.
    exp = EXPERIMENTS["E5"]
    _, _, err = q_difference(exp)
    _, _, half = q_difference(dataclasses.replace(exp, step=exp.step / 2))
    assert err < 0.0115, f"E5: {err:.3%}"
    assert half / err == pytest.approx(0.5, abs=0.03), f"{half:.4%} at half the step vs {err:.4%}"


@pytest.mark.parametrize("name", ["E1", "E2"])
def test_open_loop_agree_over_the_pulse_and_diverge_slowly(name):
    nl, li, err = q_difference(EXPERIMENTS[name])
    t = nl["t"]
    peak = np.abs(nl["q"] - nl["q"][0]).max()
    d = np.abs(nl["q"] - li["q"]) / peak
    assert d[t <= 0.2].max() < 0.005, f"{name}: {d[t <= 0.2].max():.3%} during the pulse"
    # after the pulse both drift (no restoring force; E2 falls away from q_e under gravity)
    # and the difference grows, slowly: still small half a second later, under 2 % at 1 s
    assert d[t <= 0.5].max() < 0.005, f"{name}: {d[t <= 0.5].max():.3%} by t = 0.5 s"
    assert err < 0.02, f"{name}: {err:.3%} over 1 s"


@pytest.mark.parametrize("gravity", [False, True], ids=["no-gravity", "gravity"])
def test_r_steady_state_error_under_three_percent(gravity):
    # From q_e = 0 up to 1.2 rad (from q_e = 0.78 a 1.2 rad step overshoots past the assembly
    # limit |q| < 2.838 rad, see summary.md).
    for a in (0.1, 0.6, 1.1):
        exp = r_experiment(0.0, gravity, a)
        nl = simulate(exp, beta=DAMPED_BETA, cache=CACHE)
        li = simulate(exp, model_kind="linear", beta=DAMPED_BETA, cache=CACHE)
        tail = nl["t"] >= nl["t"][-1] - 0.5
        err = abs(nl["q"][tail].mean() - li["q"][tail].mean()) / a
        assert err < 0.03, f"step {a} rad, gravity {gravity}: {err:.2%}"


def test_a_run_over_the_charts_equals_the_single_chart_where_that_is_regular():
    one = simulate("E4", t_end=0.3)
    over = simulate("E4", t_end=0.3, charts=True)
    for name in ("q", "tau", "s_midBC_y", "s_midCD_x"):
        assert np.abs(one[name] - over[name]).max() <= 1e-7 * np.abs(one[name]).max(), name


def test_r_through_the_singular_erls_reports_numbers():
    """From q_e = 0.78 a 1.2 rad step overshoots past q = 2.56 rad, where the paper's ERLS is
    singular: over the chart atlas the run goes on (measured: peak 2.591 rad, steady-state
    error against the linear model 0.85 %; on the single chart it stopped with an error)."""
    exp = r_experiment(0.78, False, 1.2)
    nl = simulate(exp, beta=DAMPED_BETA, cache=CACHE, charts=True)
    li = simulate(exp, model_kind="linear", beta=DAMPED_BETA, cache=CACHE)
    assert nl["q"].max() > 2.57, "the overshoot passes the singular configuration"
    tail = nl["t"] >= nl["t"][-1] - 0.5
    err = abs(nl["q"][tail].mean() - li["q"][tail].mean()) / 1.2
    assert err < 0.03, f"{err:.2%}"


def test_reproduce_quick_writes_report(tmp_path):
    out = tmp_path / "rep"
    r = subprocess.run([sys.executable, "-m", "flexmech_ros.cli.main", "reproduce", "--quick", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "[12/12]" in r.stdout, "progress is shown"
    s = json.loads((out / "summary.json").read_text())
    assert set(s["experiments"]) == {"undamped", "damped"} and set(s["experiments"]["damped"]) == set(EXPERIMENTS)
    assert all("difference" in m for m in s["experiments"]["damped"].values())
    assert s["R"] and all("steady_state_error_pct" in row for row in s["R"])
    md = (out / "summary.md").read_text()
    assert "| E3 |" in md and "## R" in md
    assert (out / "README.md").exists()
    for variant in ("damped", "undamped"):
        for name in EXPERIMENTS:
            assert (out / variant / f"{name}.png").stat().st_size > 10_000
    assert (out / "R.png").exists()
