"""The sampled, delayed PID loop on the linear model (core/loop_analysis.py), Rayleigh damping
from modal ratios (core/modal.py) and ``flexmech loop-analysis`` (cli/loop_commands.py)."""

import json
import os
import math

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from flexmech_ros.core.dynamics import FlexibleModel
from flexmech_ros.core.linearization import discretize_zoh, linearize, static_equilibrium
from flexmech_ros.core.loop_analysis import (SampledLoop, effective_delay, plot_stability_map,
                                             sampled_loop, stability_map)
from flexmech_ros.core.mechanism import load_mechanism
from flexmech_ros.core.modal import modal_analysis, rayleigh_for_damping, rayleigh_from_ratios
from flexmech_ros.core.pid import Pid

RATE = 500.0
T = 1.0 / RATE
J = 0.01                                       # rigid inertia [kg m^2]
RIGID = (np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([1.0 / J, 0.0]), np.array([0.0, 1.0]))  # [v, theta]


@pytest.fixture(scope="module")
def fourbar_beta():
    return FlexibleModel(load_mechanism(beta=5e-5))


@pytest.fixture(scope="module")
def fourbar_undamped():
    return FlexibleModel(load_mechanism())


def _same_roots(a, b, tol):
    a, b = np.asarray(a, dtype=complex), np.asarray(b, dtype=complex)
    assert a.size == b.size, (a, b)
    r, c = linear_sum_assignment(np.abs(a[:, None] - b[None, :]))
    assert np.max(np.abs(a[r] - b[c])) < tol, (np.sort_complex(a), np.sort_complex(b))


# -- closed forms ----------------------------------------------------------------------------

@pytest.mark.parametrize("samples", [0, 1, 2, 0.5, 2.5])
def test_rigid_inertia_pd_poles_match_the_hand_derived_polynomial(samples):
    r"""J theta'' = u, sampled PD with the backward-difference derivative, delay = samples * T.

    ZOH plant: ``P(z) = T^2/(2J) (z+1)/(z-1)^2``; a delay of ``m`` whole samples multiplies by
    ``z^-m``; a delay of ``(m + 1/2) T`` gives the modified z-transform
    ``T^2/(8J) (z^2 + 6z + 1) / (z^{m+1} (z-1)^2)`` (split ZOH: ``Gam0 = [T/2J, T^2/8J]``,
    ``Gam1 = e^{F T/2} [T/2J, T^2/8J] = [T/2J, 3T^2/8J]``). The PD, ``u = -C(z) y`` with
    ``C = kp + kd (z-1)/(T z) = ((kp + kd/T) z - kd/T) / z``. Characteristic polynomial
    ``z^{m+1} (z-1)^2 z^{[frac]} + num_P(z) ((kp + kd/T) z - kd/T)``.
    """
    kp, kd = 10.0, 0.1
    ctrl = np.array([kp + kd / T, -kd / T])
    m = int(math.floor(samples))
    if samples == m:
        num = T ** 2 / (2 * J) * np.array([1.0, 1.0])
        lead = m + 1
    else:
        num = T ** 2 / (8 * J) * np.array([1.0, 6.0, 1.0])
        lead = m + 2
    den = np.polymul(np.r_[1.0, np.zeros(lead)], np.polymul([1.0, -1.0], [1.0, -1.0]))
    poly = np.polyadd(den, np.polymul(num, ctrl))
    loop = SampledLoop(RIGID, kp=kp, kd=kd, rate=RATE, delay=samples * T, dt_physics=None)
    ev = loop.eigenvalues()
    assert ev.size == poly.size - 1           # the lifted state is minimal here
    _same_roots(ev, np.roots(poly), 1e-9)
    res = sampled_loop(RIGID, kp=kp, kd=kd, rate=RATE, delay=samples * T, dt_physics=None, margins=False)
    assert res.spectral_radius == pytest.approx(np.abs(np.roots(poly)).max(), abs=1e-10)


def test_filtered_derivative_and_integral_poles_match_the_hand_derived_polynomial():
    r"""PID with the filtered derivative, zero delay: ``C = kp + ki T z/(z-1) + kd a (z-1)/(T(z-(1-a)))``.

    ``(z-1)^3 (z-b) + T^2/(2J) (z+1) [kp (z-1)(z-b) + ki T z (z-b) + kd a/T (z-1)^2]`` with
    ``b = 1 - a``; the lifted loop has one more state (``y_{j-1}`` beside the filter): a pole at 0.
    """
    kp, ki, kd, tf = 10.0, 4.0, 0.1, 1.5e-3
    a = T / (tf + T)
    b = 1 - a
    zm1, zmb = np.array([1.0, -1.0]), np.array([1.0, -b])
    den = np.polymul(np.polymul(np.polymul(zm1, zm1), zm1), zmb)
    ctrl = np.polyadd(np.polyadd(kp * np.polymul(zm1, zmb), ki * T * np.polymul([1.0, 0.0], zmb)),
                      kd * a / T * np.polymul(zm1, zm1))
    poly = np.polyadd(den, T ** 2 / (2 * J) * np.polymul([1.0, 1.0], ctrl))
    ev = SampledLoop(RIGID, kp=kp, ki=ki, kd=kd, tf=tf, rate=RATE, delay=0.0, dt_physics=None).eigenvalues()
    _same_roots(ev, np.r_[np.roots(poly), 0.0], 1e-9)


def test_delay_rounds_up_to_the_physics_step():
    assert effective_delay(0.001, 1e-3) == pytest.approx(0.001)          # exactly one step stays one
    assert effective_delay(0.0012, 1e-3) == pytest.approx(0.002)
    assert effective_delay(0.0012, None) == 0.0012
    a = SampledLoop(RIGID, kp=10, kd=0.1, delay=0.0012).spectral_radius()
    b = SampledLoop(RIGID, kp=10, kd=0.1, delay=0.002, dt_physics=None).spectral_radius()
    c = SampledLoop(RIGID, kp=10, kd=0.1, delay=0.0012, dt_physics=None).spectral_radius()
    assert a == pytest.approx(b, abs=1e-12) and abs(a - c) > 1e-6


# -- against a time simulation ---------------------------------------------------------------

def _simulate(F, g, c, pid, T_s, tau, n, x0):
    """The loop in time: exact ZOH pieces between events, :class:`Pid` itself at the samples,
    each command acting from ``t_j + tau`` (independent of the lifted construction)."""
    G = g.reshape(-1, 1)
    cache = {}

    def prop(x, u, h):
        if h <= 1e-15:
            return x
        key = round(h, 12)
        if key not in cache:
            cache[key] = discretize_zoh(F, G, h)
        Ad, Bd = cache[key]
        return Ad @ x + Bd[:, 0] * u

    x, t, u_now, pending, ys = x0.copy(), 0.0, 0.0, [], []
    for j in range(n):
        ts = j * T_s
        while pending and pending[0][0] <= ts + 1e-12:
            te, u_new = pending.pop(0)
            x, t, u_now = prop(x, u_now, te - t), te, u_new
        x, t = prop(x, u_now, ts - t), ts
        y = float(c @ x)
        ys.append(y)
        pending.append((ts + tau, pid.update(0.0, y, T_s)))
    return np.array(ys)


def _growth_per_sample(y, start):
    """Slope of log |y| over its local maxima from sample ``start`` on."""
    a = np.abs(y)
    k = np.flatnonzero((a[1:-1] >= a[:-2]) & (a[1:-1] > a[2:])) + 1
    k = k[k >= start]
    return np.polyfit(k, np.log(a[k]), 1)[0]


@pytest.mark.parametrize("case", ["fourbar_shaft_growing", "rigid_decaying"])
def test_spectral_radius_is_the_growth_rate_of_a_time_simulation(case, fourbar_beta):
    if case == "fourbar_shaft_growing":        # PID with filter, a delay of 0.65 samples
        gains = dict(kp=10.0, ki=5.0, kd=0.1, tf=5e-4)
        loop = SampledLoop(fourbar_beta, feedback="shaft", delay=0.0013, dt_physics=None, **gains)
        n, start = 400, 100
        x0 = 1e-6 * np.random.default_rng(1).standard_normal(loop.F.shape[0])
    else:                                      # delay longer than a sample period
        gains = dict(kp=10.0, ki=0.0, kd=0.1, tf=1e-3)
        loop = SampledLoop(RIGID, delay=0.0025, dt_physics=None, **gains)
        n, start = 1500, 300
        x0 = np.array([0.0, 0.01])
    rho = loop.spectral_radius()
    assert (rho > 1.0) == (case == "fourbar_shaft_growing")
    pid = Pid(gains["kp"], gains["ki"], gains["kd"], tf=gains["tf"])
    y = _simulate(loop.F, loop.g, loop.c, pid, loop.T, loop.tau, n, x0)
    assert _growth_per_sample(y, start) == pytest.approx(math.log(rho), rel=0.02)


# -- the four-bar: the issue report ----------------------------------------------------------

@pytest.mark.parametrize("delay, rho", [(0.001, 1.03174), (0.002, 1.08249), (0.003, 1.10259)])
def test_fourbar_pd_on_the_shaft_angle_is_unstable_with_1_to_3_ms(fourbar_beta, delay, rho):
    """beta = 5e-5 s, q = 0, 500 Hz, PD 10 / 0.1 on the shaft encoder: the 82.7 Hz mode (the
    third elastic one) goes unstable, moved to 85-94 Hz by the loop; rho 1.03-1.10 (the report
    said 1.04-1.10)."""
    res = sampled_loop(fourbar_beta, kp=10, kd=0.1, rate=RATE, delay=delay, feedback="shaft", margins=False)
    assert not res.stable
    assert res.spectral_radius == pytest.approx(rho, abs=2e-5)
    ld = res.least_damped
    assert ld.plant_mode_hz == pytest.approx(82.722, abs=0.01)
    assert 85.0 < ld.frequency_hz < 94.0 and ld.zeta < 0


@pytest.mark.parametrize("delay", [0.001, 0.002, 0.003])
def test_fourbar_pd_on_q_is_stable_and_its_margins_are_consistent(fourbar_beta, delay):
    res = sampled_loop(fourbar_beta, kp=10, kd=0.1, rate=RATE, delay=delay, feedback="q")
    assert res.stable and 0.9977 < res.spectral_radius < 0.9984
    ld = res.least_damped                      # the rigid-body mode of the loop itself
    assert ld.plant_mode_hz == pytest.approx(0.0, abs=1e-6)
    assert ld.frequency_hz == pytest.approx(2.66, abs=0.02) and 0.05 < ld.zeta < 0.07
    assert res.lowest_zeta.plant_mode_hz == pytest.approx(34.6, abs=0.1)   # the first elastic mode
    loop = SampledLoop(fourbar_beta, kp=10, kd=0.1, rate=RATE, delay=delay, feedback="q")
    gm = res.gain_margin
    assert 20 < gm < 40 and res.gain_margin_lower is None
    assert loop.spectral_radius(gm) == pytest.approx(1.0, abs=1e-5)
    assert loop.spectral_radius(gm * 0.999) < 1.0 < loop.spectral_radius(gm * 1.001)
    dm = res.delay_margin
    assert dm == pytest.approx(0.0089 - delay, abs=2e-4)     # ~7.6 deg of phase at 2.68 Hz, less the delay
    assert loop.spectral_radius(1.0, dm) == pytest.approx(1.0, abs=1e-6)
    assert loop.spectral_radius(1.0, 0.99 * dm) < 1.0
    assert res.crossover_hz == pytest.approx(2.68, abs=0.01)
    assert res.phase_margin_deg == pytest.approx(math.degrees(2 * math.pi * res.crossover_hz * dm), rel=0.02)


@pytest.mark.parametrize("delay, rho", [(0.001, 1.0000166), (0.002, 1.0001415)])
def test_fourbar_undamped_pd_on_q_has_an_aliased_unstable_mode(fourbar_undamped, delay, rho):
    """Zero damping: the 256.1 Hz mode (the sixth elastic one) aliases to 500 - 256.1 = 243.9 Hz
    and grows by 1.7e-5 (1 ms) to 1.4e-4 (2 ms) per 2 ms sample (the report said 243.8 Hz,
    1.00004-1.0002). No damping, no stable gain: the loop is unstable for every factor."""
    res = sampled_loop(fourbar_undamped, kp=10, kd=0.1, rate=RATE, delay=delay, feedback="q")
    assert not res.stable
    assert res.spectral_radius == pytest.approx(rho, abs=2e-7)
    ld = res.least_damped
    assert ld.plant_mode_hz == pytest.approx(256.14, abs=0.01)
    assert ld.frequency_hz == pytest.approx(RATE - 256.14, abs=0.1)
    assert ld.growth_per_s == pytest.approx(math.log(res.spectral_radius) * RATE, rel=1e-9)
    assert res.stable_gain_ranges == [] and res.delay_margin == 0.0 and res.phase_margin_deg is None


def test_a_little_structural_damping_stabilises_the_q_loop():
    mech = load_mechanism()
    for zeta in (0.005, 0.01):
        a, b = rayleigh_for_damping(mech, 0.0, zeta)
        model = FlexibleModel(load_mechanism(alpha=a, beta=b))
        for delay in (0.001, 0.002):
            res = sampled_loop(model, kp=10, kd=0.1, rate=RATE, delay=delay, margins=False)
            assert res.stable and res.least_damped.plant_mode_hz == pytest.approx(0.0, abs=1e-6)


# -- gain margin on a closed form ------------------------------------------------------------

def test_gain_margin_of_the_rigid_inertia_is_where_rho_crosses_one():
    res = sampled_loop(RIGID, kp=10, kd=0.1, rate=RATE, delay=0.002, dt_physics=None)
    loop = SampledLoop(RIGID, kp=10, kd=0.1, rate=RATE, delay=0.002, dt_physics=None)
    gm = res.gain_margin
    assert res.stable and gm is not None and gm > 1
    assert loop.spectral_radius(gm) == pytest.approx(1.0, abs=1e-6)
    assert loop.spectral_radius(0.99 * gm) < 1.0 < loop.spectral_radius(1.01 * gm)
    # the stable range reaches down to the scan limit: a PD on an inertia is stable for any small gain
    assert res.gain_margin_lower is None and res.stable_gain_ranges[0][0] == pytest.approx(1e-3)
    assert res.delay_margin > 0 and loop.spectral_radius(1.0, res.delay_margin) == pytest.approx(1.0, abs=1e-6)


# -- Rayleigh damping from modal ratios ------------------------------------------------------

def _zetas(model, q, freqs_hz):
    ev = np.linalg.eigvals(linearize(model, [q]).F)
    ev = ev[ev.imag > 1e-6]
    picked = np.array([ev[np.argmin(np.abs(np.abs(ev) - 2 * np.pi * f))] for f in freqs_hz])
    return -picked.real / np.abs(picked)


@pytest.mark.parametrize("zeta, modes, gravity, q", [
    (0.01, (1, 2), False, 0.0), ((0.01, 0.012), (1, 2), False, 0.4), (0.02, (2, 3), False, 0.0),
    (0.005, (1, 2), True, 0.7)])
def test_rayleigh_for_damping_gives_zeta_at_the_chosen_modes(zeta, modes, gravity, q):
    mech = load_mechanism(gravity=gravity)
    alpha, beta = rayleigh_for_damping(mech, q, zeta, modes)
    assert alpha > 0 and beta > 0
    model = FlexibleModel(load_mechanism(gravity=gravity, alpha=alpha, beta=beta))
    m0 = FlexibleModel(mech)
    u, tau = static_equilibrium(m0, np.array([q])) if gravity else (None, None)
    f = modal_analysis(m0, [q], u=u, tau=tau).frequencies_hz
    got = _zetas(model, q, [f[modes[0] - 1], f[modes[1] - 1]])
    np.testing.assert_allclose(got, np.broadcast_to(zeta, (2,)), atol=1e-10)
    other = _zetas(model, q, [f[3]])[0]          # a higher mode: Rayleigh gives it more (beta dominates)
    assert other > max(np.atleast_1d(zeta))


def test_rayleigh_from_ratios_is_the_two_frequency_formula():
    alpha, beta = rayleigh_from_ratios([10.0, 100.0], 0.02)
    for f in (10.0, 100.0):
        w = 2 * np.pi * f
        assert alpha / (2 * w) + beta * w / 2 == pytest.approx(0.02, rel=1e-12)
    assert rayleigh_for_damping(load_mechanism(), 0.0, 0.0) == (0.0, 0.0)
    with pytest.raises(ValueError):
        rayleigh_from_ratios([10.0, 10.0], 0.01)
    with pytest.raises(ValueError):
        rayleigh_for_damping(load_mechanism(), 0.0, (0.01, 0.02))     # would need alpha < 0


# -- stability map ---------------------------------------------------------------------------

def test_stability_map_matches_the_single_loop_and_plots(fourbar_beta, tmp_path):
    kps, kds = np.array([1.0, 10.0, 30.0]), np.array([0.02, 0.1])
    rho = stability_map(fourbar_beta, kps, kds, rate=RATE, delay=0.001, feedback="shaft")
    assert rho.shape == (3, 2)
    one = sampled_loop(fourbar_beta, kp=10.0, kd=0.1, rate=RATE, delay=0.001, feedback="shaft", margins=False)
    assert rho[1, 1] == pytest.approx(one.spectral_radius, abs=1e-12)
    assert rho[0, 0] < 1.0 < rho[2, 1]                     # low gains are stable on the shaft angle
    path = tmp_path / "map.png"
    plot_stability_map(str(path), kps, kds, rho, mark=(10.0, 0.1))
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# -- CLI --------------------------------------------------------------------------------------

def _parse(*argv):
    from flexmech_ros.cli import loop_commands
    from flexmech_ros.cli.main import _Parser

    parser = _Parser(prog="flexmech")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    loop_commands.add_parser(sub)
    return parser.parse_args(["loop-analysis", *argv])


def test_cli_loop_analysis_json(capsys):
    args = _parse("--controller", "pid", "--kp", "10", "--kd", "0.1", "--rate", "500", "--delay", "0.002",
                  "--feedback", "shaft", "--beta", "5e-5", "--json")
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["stable"] is False
    assert out["spectral_radius"] == pytest.approx(1.08249, abs=2e-5)
    assert out["least_damped"]["plant_mode_hz"] == pytest.approx(82.72, abs=0.01)
    assert out["damping"]["beta"] == 5e-5 and out["settings"]["effective_delay"] == pytest.approx(0.002)


def test_cli_loop_analysis_text_damping_ratio_and_map(capsys, tmp_path):
    png = tmp_path / "map.png"
    args = _parse("--damping-ratio", "0.01", "--delay", "0.001", "--map", str(png), "--kp-range", "1,50",
                  "--kd-range", "0.01,0.5", "--grid", "6")
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "stable: yes" in text and "gain margin:" in text and "delay margin:" in text
    assert "least damped mode" in text and "Hz, zeta" in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    a, b = rayleigh_for_damping(load_mechanism(), 0.0, 0.01)
    assert f"alpha {a:.4g}" in text


@pytest.mark.parametrize("argv, message", [
    (("--damping-ratio", "0.01", "--beta", "1e-5"), "not both"),
    (("--rate", "0"), "--rate"),
    (("--rate", "300"), "multiple of dt_physics"),
    (("--map", "x.png", "--kp-range", "5"), "--kp-range"),
    (("--kd-range", "0,1"), "need --map"),
    (("--damping-ratio", "1.5"), "--damping-ratio"),
    (("--kd", "-1"), "--kd"),
    (("--elements", "1,2"), "elements"),
])
def test_cli_loop_analysis_bad_input(argv, message):
    from flexmech_ros.cli.common import CliError

    args = _parse(*argv)
    with pytest.raises(CliError, match=message):
        args.func(args)


def test_joint_pd_radius_of_two_motors_predicts_the_non_linear_arm():
    """The two-link arm (1 % damping) under a joint PD on both motors sampled at 500 Hz, gains
    (1, 0.1) N m/rad and (0.3, 0.02) N m s/rad: the sampled loop's radius is below 1 with the
    torque 1 ms after the sample and above 1 with 3 ms; the non-linear plant stepped with that
    loop settles on a 0.3 rad step with the first and runs away with the second."""
    import collections

    from flexmech_ros.core.loop_analysis import joint_pd_radius
    from flexmech_ros.core.mechanism import Mechanism, config_dir, with_overrides
    from flexmech_ros.core.plant import Plant

    arm = os.path.join(config_dir(), "two_link_arm.yaml")
    mech = load_mechanism(arm)
    alpha, beta = rayleigh_for_damping(mech, mech.reference_q, 0.01)
    model = FlexibleModel(Mechanism(with_overrides(mech.description, alpha=alpha, beta=beta)))
    kp, kd = np.array([1.0, 0.1]), np.array([0.3, 0.02])
    assert joint_pd_radius(model, kp=kp, kd=kd, delay=1e-3) < 1.0
    assert joint_pd_radius(model, kp=kp, kd=kd, delay=3e-3) > 1.0
    with pytest.raises(Exception, match="one gain per motor"):
        joint_pd_radius(model, kp=[1.0], kd=kd)

    def run(age):
        """Measurements ``age`` steps old; a command acts from the next step (+1 ms)."""
        plant = Plant(config=arm, damping_ratio=0.01, command_timeout=10.0)
        target = plant.measurements()["joint_position"] + 0.3
        seen, tau = collections.deque(maxlen=age + 1), np.zeros(2)
        for k in range(3000):
            m = plant.measurements()
            seen.append((m["joint_position"].copy(), m["joint_velocity"].copy()))
            if k % 2 == 0:
                pos, vel = seen[0]
                tau = kp * (target - pos) - kd * vel
            plant.command(tau)
            plant.step()
            if plant.status != "running":
                return math.inf
        return float(np.abs(target - plant.measurements()["joint_position"]).max())

    assert run(0) < 0.02
    assert run(2) > 0.2
