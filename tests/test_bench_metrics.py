"""Bench metrics against responses whose figures are known in closed form."""

import math

import numpy as np
import pytest

from flexmech_ros.bench import (METRICS, Criterion, evaluate, reach_time, residual_vibration,
                                step_response, torque_usage, tracking)
from flexmech_ros.core import ConfigurationError, NonFiniteError

T = 0.2  # time constant of the first-order response [s]
T_STEP = 0.5  # [s]


def first_order(t, *, y_start=0.0, y_target=1.0):
    """y = y_start + (y_target - y_start) (1 - exp(-(t - t_step)/T)) after the step."""
    s = np.clip(t - T_STEP, 0.0, None)
    return y_start + (y_target - y_start) * (1.0 - np.exp(-s / T))


def second_order(t, zeta, wn):
    """Unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2), stepped at T_STEP."""
    s = np.clip(t - T_STEP, 0.0, None)
    wd = wn * math.sqrt(1.0 - zeta**2)
    decay = np.exp(-zeta * wn * s) / math.sqrt(1.0 - zeta**2)
    return 1.0 - decay * np.sin(wd * s + math.acos(zeta))


@pytest.mark.parametrize("y_start, y_target", [(0.0, 1.0), (0.2, -0.1)], ids=["unit", "negative"])
def test_first_order_step(y_start, y_target):
    # Rise 10-90 %: T ln 9; 2 % settling: T ln 50; no overshoot; IAE = |step| T (1 - exp(-L/T)).
    t = np.arange(0.0, 4.0 + 1e-12, 1e-3)
    y = first_order(t, y_start=y_start, y_target=y_target)
    m = step_response(t, y, t_step=T_STEP, y_start=y_start, y_target=y_target)
    size, window = abs(y_target - y_start), 4.0 - T_STEP
    np.testing.assert_allclose(m["rise_time"], T * math.log(9.0), rtol=1e-5, err_msg="rise time")
    np.testing.assert_allclose(m["settling_time"], T * math.log(50.0), rtol=1e-5,
                               err_msg="settling time")
    assert m["overshoot"] == 0.0
    iae = size * T * (1.0 - math.exp(-window / T))
    np.testing.assert_allclose(m["iae"], iae, rtol=1e-5, err_msg="IAE")
    # Steady-state error: |mean of the exponential tail over the last 10 % of the window|.
    a, b = 4.0 - 0.1 * window - T_STEP, window
    sse = size * T * (math.exp(-a / T) - math.exp(-b / T)) / (b - a)
    np.testing.assert_allclose(m["steady_state_error"], sse, rtol=1e-3,
                               err_msg="steady-state error")
    np.testing.assert_allclose(reach_time(t, y, t_step=T_STEP, y_start=y_start, y_target=y_target),
                               T_STEP + T * math.log(50.0), rtol=1e-6, err_msg="reach time")


def test_unit_step_iae_is_the_time_constant():
    # int_0^inf exp(-t/T) dt = T over a long window; the trapezoidal rule's relative error
    # is (dt/T)^2 / 12 = 2.1e-6 at dt = 1 ms.
    dt = 1e-3
    t = np.arange(0.0, T_STEP + 30 * T, dt)
    m = step_response(t, first_order(t), t_step=T_STEP, y_start=0.0, y_target=1.0)
    np.testing.assert_allclose(m["iae"], T, rtol=2 * (dt / T) ** 2 / 12,
                               err_msg="IAE of a unit first-order step")


@pytest.mark.parametrize("zeta", [0.1, 0.3, 0.6], ids=["zeta0.1", "zeta0.3", "zeta0.6"])
def test_second_order_overshoot(zeta):
    # Overshoot: 100 exp(-pi zeta / sqrt(1 - zeta^2)) %.
    t = np.arange(0.0, 6.0, 1e-4)
    m = step_response(t, second_order(t, zeta, 2 * np.pi * 2.0), t_step=T_STEP, y_start=0.0,
                      y_target=1.0)
    expected = 100.0 * math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta**2))
    np.testing.assert_allclose(m["overshoot"], expected, rtol=1e-3, err_msg=f"zeta {zeta}")


def test_settling_time_of_an_underdamped_response_is_its_last_band_exit():
    # Envelope 1 + exp(-zeta wn s)/sqrt(1 - zeta^2) bounds it; the true settling time lies in
    # the last half period before the envelope enters the band.
    zeta, wn = 0.2, 2 * np.pi
    t = np.arange(0.0, 12.0, 1e-4)
    y = second_order(t, zeta, wn)
    settle = step_response(t, y, t_step=T_STEP, y_start=0.0, y_target=1.0)["settling_time"]
    envelope = -math.log(0.02 * math.sqrt(1 - zeta**2)) / (zeta * wn)
    half_period = math.pi / (wn * math.sqrt(1 - zeta**2))
    assert envelope - half_period <= settle <= envelope, (settle, envelope)
    after = t >= T_STEP + settle + 1e-3
    assert np.all(np.abs(y[after] - 1.0) <= 0.02)
    assert np.abs(y[(t > T_STEP + settle - 2e-3) & (t < T_STEP + settle)] - 1.0).max() > 0.02


def test_never_settling_and_never_rising_give_nan():
    t = np.linspace(0.0, 3.0, 3001)
    oscillating = 1.0 + 0.1 * np.cos(2 * np.pi * 3 * t) * (t >= T_STEP)  # 1.1 at the end
    m = step_response(t, oscillating, t_step=T_STEP, y_start=0.0, y_target=1.0)
    assert math.isnan(m["settling_time"])
    stuck = np.full_like(t, 0.5) * (t >= T_STEP)
    m = step_response(t, stuck, t_step=T_STEP, y_start=0.0, y_target=1.0)
    assert math.isnan(m["rise_time"]) and math.isnan(m["settling_time"])
    assert math.isnan(reach_time(t, stuck, t_step=T_STEP, y_start=0.0, y_target=1.0))


def test_uneven_sampling():
    # Random sample times: interpolated crossings and trapezoidal integrals stay accurate.
    rng = np.random.default_rng(1)
    t = np.sort(np.concatenate([[0.0, T_STEP, 6.0], rng.uniform(0.0, 6.0, 20000)]))
    m = step_response(t, first_order(t), t_step=T_STEP, y_start=0.0, y_target=1.0)
    np.testing.assert_allclose(m["rise_time"], T * math.log(9.0), rtol=1e-4, err_msg="rise")
    np.testing.assert_allclose(m["settling_time"], T * math.log(50.0), rtol=1e-4, err_msg="settle")
    np.testing.assert_allclose(m["iae"], T * (1 - math.exp(-5.5 / T)), rtol=1e-4, err_msg="IAE")


def test_t_end_limits_the_window():
    # A second step at 2 s back to 0: the first step's figures ignore it.
    t = np.arange(0.0, 4.0, 1e-3)
    y = first_order(t) - first_order(t + T_STEP - 2.0) * (t >= 2.0)
    m = step_response(t, y, t_step=T_STEP, y_start=0.0, y_target=1.0, t_end=2.0)
    np.testing.assert_allclose(m["settling_time"], T * math.log(50.0), rtol=1e-5)
    np.testing.assert_allclose(m["iae"], T * (1 - math.exp(-1.5 / T)), rtol=1e-5)


def test_tracking_errors_of_a_sinusoidal_error():
    # e = 0.1 sin(2 pi t) over 3 periods: RMS 0.1/sqrt 2, max 0.1, IAE 0.1 * 3 * 2/pi.
    t = np.linspace(0.0, 3.0, 30001)
    ref = 0.3 * t
    m = tracking(t, ref - 0.1 * np.sin(2 * np.pi * t), ref)
    np.testing.assert_allclose(m["rms_error"], 0.1 / math.sqrt(2), rtol=1e-6, err_msg="RMS")
    np.testing.assert_allclose(m["max_error"], 0.1, rtol=1e-6, err_msg="max")
    np.testing.assert_allclose(m["iae"], 0.1 * 3 * 2 / math.pi, rtol=1e-6, err_msg="IAE")


def test_saturation_time_of_a_square_wave():
    # At the limit for the first quarter of each 1 s period, 4 periods: 1.0 s in saturation.
    limit, t = 2.0, np.arange(0.0, 4.0 + 1e-9, 0.01)
    tau = np.where(np.round(t * 100) % 100 < 25, -limit, 0.5 * limit)
    m = torque_usage(t, tau, limit=limit)
    assert m["peak_torque"] == limit
    np.testing.assert_allclose(m["time_in_saturation"], 1.0, rtol=1e-9, err_msg="saturated time")


def test_saturation_counts_each_interval_by_its_left_sample():
    limit = 1.0
    t = np.array([0.0, 1.0, 3.0, 3.5, 6.0])
    tau = np.array([0.0, limit * (1 - 1e-12), 0.999 * limit, -limit, limit])
    # [1, 3) and [3.5, 6) count; the last sample opens no interval.
    assert torque_usage(t, tau, limit=limit)["time_in_saturation"] == 4.5


def test_residual_vibration_of_a_sine():
    # A sin over whole periods after t_from, about an offset: RMS A/sqrt 2, peak A; the transient
    # before and the offset (a static deflection) are not vibration.
    A, t = 3e-4, np.linspace(0.0, 5.0, 50001)
    s = np.where(t < 1.0, 1e-2, 5e-3 + A * np.sin(2 * np.pi * 4.0 * t))   # about a static offset
    m = residual_vibration(t, s, t_from=1.0)
    np.testing.assert_allclose(m["rms"], A / math.sqrt(2), rtol=1e-6, err_msg="RMS")
    np.testing.assert_allclose(m["peak"], A, rtol=1e-6, err_msg="peak")


def test_rms_is_a_time_average_under_uneven_sampling():
    # A sin on [0, 2), 2A sin on [2, 4] sampled 10 times coarser: RMS sqrt((A^2/2 + 2 A^2)/2)
    # = A sqrt(5)/2 = 1.12 A by time (weighting by sample count would give 0.80 A).
    A = 1e-3
    t = np.concatenate([np.arange(0.0, 2.0, 1e-4), np.arange(2.0, 4.0 + 1e-9, 1e-3)])
    s = np.where(t < 2.0, A, 2 * A) * np.sin(2 * np.pi * 4.0 * t)
    expected = A * math.sqrt(5.0) / 2.0
    rms = residual_vibration(t, s, t_from=0.0)["rms"]
    np.testing.assert_allclose(rms, expected, rtol=1e-4, err_msg="residual RMS by time")
    np.testing.assert_allclose(tracking(t, np.zeros_like(t), s)["rms_error"], expected, rtol=1e-4,
                               err_msg="tracking RMS by time")


@pytest.mark.parametrize("call, message", [
    (lambda: step_response([0, 1], [0, 1], t_step=0, y_start=1, y_target=1), "step of size 0"),
    (lambda: step_response([0, 1, 1], [0, 1, 1], t_step=0, y_start=0, y_target=1),
     "t must increase strictly"),
    (lambda: tracking([0, 1], [0, np.nan], [0, 0]), "y[1] is nan"),
    (lambda: tracking([0, 1], [0, 1], [0]), "ref must have the shape of t"),
    (lambda: torque_usage([0, 1], [0, 1], limit=0), "limit [N m] must be finite and > 0"),
    (lambda: residual_vibration([0, 1], [0, 1], t_from=1.0), "holds 1 sample"),
], ids=["zero-step", "time-order", "nan", "shape", "limit", "window"])
def test_bad_signals_are_rejected(call, message):
    with pytest.raises((ValueError, NonFiniteError, ConfigurationError)) as exc:
        call()
    assert message in str(exc.value)


def test_evaluate():
    criteria = [Criterion("overshoot", max=10.0, joint="crank_joint", step=0),
                Criterion("overshoot", max=5.0, joint="crank_joint", step=1),
                Criterion("settling_time", min=0.1, max=1.5, joint="crank_joint", step=0),
                Criterion("peak_torque", min=0.5, joint="crank_joint"),
                Criterion("residual_vibration_rms", max=2e-4, quantity="displacement",
                          link="coupler", position=0.264, t_from=2.0)]
    keys = [c.key for c in criteria]
    assert keys == ["overshoot[crank_joint,step0]", "overshoot[crank_joint,step1]",
                    "settling_time[crank_joint,step0]", "peak_torque[crank_joint]",
                    "residual_vibration_rms[coupler@0.264]"]
    values = dict(zip(keys, [10.0, 5.1, math.nan, 0.4, 1e-4]))
    results = evaluate(criteria, values)
    assert [r.passed for r in results] == [True, False, False, False, True]
    assert [r.bound for r in results[:4]] == ["<= 10", "<= 5", "in [0.1, 1.5]", ">= 0.5"]
    assert results[2].name == "settling_time[crank_joint,step0]" and math.isnan(results[2].value)
    assert not criteria[3].passes(math.inf), "a non-finite value never passes"
    with pytest.raises(KeyError, match=r"peak_torque\[crank_joint\]"):
        evaluate(criteria, {k: v for k, v in values.items() if not k.startswith("peak")})


@pytest.mark.parametrize("pulse, start", [(None, T_STEP + T * math.log(50.0)),
                                          (0.6, T_STEP + T * math.log(50.0)), (2.6, 2.62)],
                         ids=["no pulse", "pulse in the rise", "pulse after"])
def test_residual_vibration_is_judged_after_the_last_event(pulse, start):
    # the later of the last pulse's end and the instant the step first reaches 98 % (an
    # outside trial's pulse during the rise had the bench judge the rise as vibration)
    from flexmech_ros.bench import load_scenario
    from flexmech_ros.bench.judge import RunData, vibration_start

    doc = {"scenario": {"name": "s", "duration": 4.0, "setpoints": {"crank_joint": {
        "initial": 0.0, "segments": [{"type": "step", "time": T_STEP, "value": 1.0}]}},
        "disturbances": [] if pulse is None else [
            {"type": "torque_pulse", "time": pulse, "duration": 0.02, "torque": 0.3}],
        "criteria": {"residual_vibration_rms": {"point": {"link": "coupler", "position": 0.2},
                                                "max": 1e-4}}}}
    scenario = load_scenario(doc)
    t = np.linspace(0.0, 4.0, 40001)
    run = RunData(t=t, joints={"crank_joint": first_order(t)}, effort={}, t_el=t,
                  q=np.zeros((len(t), 1)), u=np.zeros((len(t), 1)), torque_limit=2.0)
    assert vibration_start(scenario, run) == pytest.approx(start, abs=1e-4)
    run.joints["crank_joint"] = 0.97 * first_order(t)
    assert math.isnan(vibration_start(scenario, run)), "never reached: not judged (fails)"
    result = evaluate(scenario.criteria, {scenario.criteria[0].key: 1e-5})[0]
    assert result._replace(t_from=2.62).judged == "<= 0.0001 over t >= 2.62 s"
    assert result.judged == "<= 0.0001"


def test_every_metric_has_a_kind_unit_and_definition():
    assert set(METRICS) == {"rise_time", "overshoot", "settling_time", "steady_state_error", "iae",
                            "peak_torque", "time_in_saturation", "tracking_rms_error",
                            "tracking_max_error", "residual_vibration_rms",
                            "residual_vibration_peak"}
    for name, metric in METRICS.items():
        assert metric.kind in ("step", "joint", "vibration") and metric.unit, name
        assert len(metric.definition) > 20, name


def test_a_bag_that_misses_the_scenarios_start_is_not_judged():
    """An outside trial's real-time run passed falsely: its bag began at t = 2.474 s, after the
    set-point step (the recorder had matched the plant's topics late)."""
    from flexmech_ros.bench import RecordingError, RunData
    from flexmech_ros.bench.harness import recorded_from_start

    def run(t0):
        t = t0 + 0.002 * np.arange(100)
        return RunData(t=t, joints={"crank_joint": np.zeros(100)}, effort={}, t_el=t, q=np.zeros((100, 1)),
                       u=np.zeros((100, 3)), torque_limit=2.0)

    assert recorded_from_start(run(0.0), "bag").t[0] == 0.0
    with pytest.raises(RecordingError, match="the recording starts at t = 2.474 s of the scenario"):
        recorded_from_start(run(2.474), "bag")


def test_a_real_time_run_that_fell_behind_is_reported_so():
    """An outside trial's controller ran at 0.81x real time and passed its plant-faults criterion
    as if it had been tested in real time: the verdict now says so."""
    from flexmech_ros.bench import Report
    from flexmech_ros.bench.harness import slow_run_warnings
    from flexmech_ros.bench.metrics import Result

    assert slow_run_warnings(0.99, 1.0, {}) == [] and slow_run_warnings(None, 1.0, {}) == []
    assert slow_run_warnings(0.49, 0.5, {}) == []              # as fast as asked
    warnings = slow_run_warnings(0.81, 1.0, {"stretched_s": 0.96})
    assert warnings and "0.81x real time (0.96 s of simulated time stretched)" in warnings[0]
    report = Report("step", "ctl", "real-time", [Result("plant_faults", 0.0, "== 0", True)],
                    info={"warnings": warnings})
    lines = report.summary().splitlines()
    assert lines[-2].startswith("WARNING: the plant ran at 0.81x") and lines[-1].startswith("PASSED")


def test_a_value_the_run_has_not_reads_not_reached_or_not_measured():
    # an outside trial's invalid run showed peak torque "not reached": it had not been measured
    from flexmech_ros.bench import Report
    from flexmech_ros.bench.metrics import Result

    nan = float("nan")
    report = Report("step", "ctl", "lockstep", [
        Result("rise_time[crank_joint,step0]", nan, "<= 0.2", False),
        Result("residual_vibration_rms[coupler@0.264]", nan, "<= 1e-4", False),
        Result("peak_torque[crank_joint]", nan, "<= 2", False),
        Result("iae[crank_joint,step0]", 0.0123, "<= 1", True),
        Result("tracking_max_error[left_joint]", 0.05000000001612892, "<= 0.05", False)])
    lines = report.summary().splitlines()[1:6]
    assert [line.split()[2:4] for line in lines] == [
        ["not", "reached"], ["not", "reached"], ["not", "measured"], ["0.0123", "rad"],
        ["0.05000000002", "rad"]], lines       # a failed value that reads as its bound: more digits
