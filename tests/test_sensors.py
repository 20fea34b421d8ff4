"""Sensor models against beam theory, rigid-body kinematics and the statistics of their noise."""

import os

import numpy as np
import pytest

from flexmech_ros.core.beam import (assemble_straight_beam, hermite_derivatives, rotation,
                                    shape_functions)
from flexmech_ros.core.errors import ConfigurationError, NonFiniteError
from flexmech_ros.core.mechanism import config_dir, load_mechanism
from flexmech_ros.core.sensors import ROTATION_PARTS, SensorSuite, SensorUsageError

DT = 1e-3
RIG = os.path.join(config_dir(), "rig.yaml")
# The single link of config/single_link.yaml: steel 6 mm x 6 mm, 0.6 m, 8 elements.
L, EJ, EA, MU = 0.6, 20.142, 6.714e6, 0.272
C = np.sqrt(3 * EJ / EA)                        # half-height of a solid square section [m]


@pytest.fixture(scope="module")
def link():
    return load_mechanism(os.path.join(config_dir(), "single_link.yaml"))


@pytest.fixture(scope="module")
def fourbar():
    return load_mechanism()


def rot(phi):
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, -s], [s, c]])


def rigid_kin(mech, phi, w=0.0, alpha=0.0, pivot=(0.0, 0.0)):
    """A rigid link at angle phi about its start, rate w [rad/s], angular acceleration alpha."""
    s = mech.node_xi * L
    p = s[:, None] * np.array([np.cos(phi), np.sin(phi)])     # node positions from the pivot
    J = np.array([[0.0, -1.0], [1.0, 0.0]])
    full = lambda xy, th: np.column_stack([xy, np.full(len(s), th)]).ravel()  # noqa: E731
    r = full(p + pivot, phi)
    return {"r": r, "u": np.zeros_like(r), "b": r.copy(), "bd": full(w * p @ J.T, w),
            "bdd": full(p @ (alpha * J - w**2 * np.eye(2)).T, alpha),
            "joint_position": np.array([phi]), "joint_velocity": np.array([w])}


def bend(mech, kin, phi, k):
    """Add the elastic field w = k x^2 across the link at angle phi (curvature 2 k)."""
    x = mech.node_xi * L
    u = kin["u"].reshape(-1, 3)
    u[:, :2] += np.outer(k * x**2, [-np.sin(phi), np.cos(phi)])
    u[:, 2] += 2 * k * x
    return kin


def run(suite, kins, start=1):
    """Update a reset suite at steps start, start + 1, ...: the readings of each step."""
    return [suite.update(k * DT, kin) for k, kin in enumerate(kins, start)]


# -- strain --------------------------------------------------------------------------------
def test_hermite_derivatives_differentiate_the_shape_functions():
    # Central differences of a cubic: exact for the 2nd derivative, h^2 w'''/6 off for the 1st.
    h1, h2, Le = 1e-6, 1e-4, 0.075
    w = lambda x: shape_functions(x / Le, Le)[1]          # noqa: E731
    for xi in (0.0, 0.3, 0.5, 1.0):
        x = xi * Le
        fd = [(w(x + h1) - w(x - h1)) / (2 * h1), (w(x + h2) - 2 * w(x) + w(x - h2)) / h2**2]
        np.testing.assert_allclose(hermite_derivatives(xi, Le), fd, rtol=1e-6, atol=1e-7 / Le,
                                   err_msg=f"dN/dx, d2N/dx2 at xi = {xi}")


def test_rotation_parts_compose_the_element_rotation():
    for phi in (0.0, 0.4, 2.0, -2.9):
        parts = np.tensordot([np.cos(phi), np.sin(phi), 1.0], ROTATION_PARTS, 1)
        np.testing.assert_allclose(parts, rotation(phi), atol=1e-15, err_msg=f"T({phi})")


@pytest.mark.parametrize("phi", [0.0, 0.7, 2.5, -2.0], ids=["0", "0.7", "2.5", "-2.0"])
def test_cantilever_gauge_strain_is_minus_c_times_the_bending_curvature(link, phi):
    # Clamped at x = 0, tip force P: M(x) = P (L - x), surface strain -c P (L - x) / EJ.
    P = 3.0
    M, K = assemble_straight_beam(8, L, EJ, EA, MU)
    f = np.zeros(K.shape[0])
    f[-2] = P
    local = np.zeros_like(f)
    local[3:] = np.linalg.solve(K[3:, 3:], f[3:])
    kin = rigid_kin(link, phi, pivot=(0.2, -0.1))
    u = local.reshape(-1, 3)
    u[:, :2] = u[:, :2] @ rot(phi).T                      # the beam's frame to the world
    delta, shift = 2e-3, np.array([1e-3, -4e-3])          # a rigid-body motion: no strain
    p = kin["r"].reshape(-1, 3)[:, :2] - (0.2, -0.1)
    u[:, :2] += delta * p @ np.array([[0.0, 1.0], [-1.0, 0.0]]) + shift
    u[:, 2] += delta
    kin["u"] = u.ravel()
    x = np.array([0.0, 0.05, 0.15, 0.3, 0.41, 0.5999, L])    # 0.15, 0.3: at interior nodes
    suite = SensorSuite({"encoders": [], "strain_gauges": [
        {"link": "link", "position": float(xi)} for xi in x]}, link, DT)
    suite.reset(kin)
    (reading,) = suite.update(DT, kin)
    expected = -C * P * (L - x) / EJ
    np.testing.assert_allclose(reading.value, expected, rtol=1e-10, atol=1e-10 * C * P * L / EJ,
                               err_msg=f"gauge strain along a cantilever at {phi} rad")


def test_a_quarter_bridge_reports_its_output_voltage(link):
    k = 1e-4
    kin = bend(link, rigid_kin(link, 0.4), 0.4, k)
    gauges = [{"link": "link", "position": 0.3},
              {"link": "link", "position": 0.3, "name": "bridged", "gauge_factor": 2.1,
               "bridge": {"excitation": 5.0, "type": "quarter"}, "half_height": 0.004}]
    suite = SensorSuite({"strain_gauges": gauges}, link, DT)
    suite.reset(kin)
    strain, volts = suite.update(DT, kin)[1].value
    np.testing.assert_allclose([strain, volts], [-C * 2 * k, 5.0 * 2.1 * (-0.004 * 2 * k) / 4],
                               rtol=1e-9, err_msg="strain [-] and quarter-bridge output [V]")
    assert suite.gauges[1].unit == "V" and suite.gauges[0].unit == "strain"


# -- encoders ------------------------------------------------------------------------------
def encoder_kin(angles, rates=None):
    rates = np.zeros_like(angles) if rates is None else rates
    return [{"joint_position": np.array([a, 0.0, np.pi]), "joint_velocity": np.array([v, 0, 0])}
            for a, v in zip(angles, rates)]


def test_encoder_counts_from_the_reset_angle_and_starts_at_the_true_angle(fourbar):
    res, a0 = 2 * np.pi / 4096, 0.3
    suite = SensorSuite({"encoders": [{"joint": "crank_joint", "counts_per_rev": 4096}]},
                        fourbar, DT)
    suite.reset(encoder_kin([a0])[0])
    offsets = np.array([0.0, 0.5, 3.5, 10.5, 7.5, -2.5, -0.5])     # [counts], mid-count
    counts = np.array([0, 0, 3, 10, 7, -3, -1])                    # floor
    out = [r[0] for r in run(suite, encoder_kin(a0 + offsets * res))]
    np.testing.assert_array_equal([r.position[0] for r in out], a0 + counts * res,
                                  err_msg="position = reset angle + counts * resolution")
    assert out[0].position[0] == a0, "an incremental encoder starts at the true angle"
    np.testing.assert_allclose([r.velocity[0] for r in out], np.diff(counts, prepend=0) * res / DT,
                               rtol=1e-12, err_msg="velocity = count difference / sample time")
    assert out[0].names == ["crank_joint"] and out[0].kind == "encoders"


def test_encoder_velocity_over_a_window_of_samples(fourbar):
    res, a0 = 2 * np.pi / 1000, -1.0
    suite = SensorSuite({"encoders": [{"joint": "crank_joint", "counts_per_rev": 1000,
                                       "velocity_window": 4, "rate": 500.0}]}, fourbar, DT)
    suite.reset(encoder_kin([a0])[0])
    steps = np.arange(1, 13)
    readings = run(suite, encoder_kin(a0 + (1.5 * steps + 0.5) * res))   # 3 counts per sample
    out = [r[0] for r in readings if r]
    assert [r.stamp for r in out] == pytest.approx(DT * steps[1::2]), "500 Hz: every 2nd step"
    counts = 3 * np.arange(1, 7)
    window = np.concatenate([[0, 0, 0, 0], counts])
    expected = (counts - window[:-4][:6]) * res / (4 * 2 * DT)
    np.testing.assert_allclose([r.velocity[0] for r in out], expected, rtol=1e-12,
                               err_msg="count difference over 4 samples / 8 ms")
    assert out[-1].velocity[0] == pytest.approx(3 * res / (2 * DT), rel=1e-12)


def test_default_suite_is_an_ideal_encoder_on_each_motor_joint(fourbar):
    suite = SensorSuite(None, fourbar, DT)
    assert [e.name for e in suite.encoders] == ["crank_joint"]
    assert not suite.gauges and not suite.accelerometers
    kin = encoder_kin([0.123456789], [4.2])[0]
    suite.reset(kin)
    (r,) = suite.update(DT, kin)
    assert (r.position[0], r.velocity[0]) == (0.123456789, 4.2)


# -- accelerometers ------------------------------------------------------------------------
RIGID = [(0.0, 0.0, 0.0, (0.0, -9.81)), (0.6, 7.0, -30.0, (0.0, 0.0)),
         (2.4, -12.0, 55.0, (0.0, -9.81)), (-1.3, 3.0, 4.0, (1.0, 2.0))]


@pytest.mark.parametrize("phi, w, alpha, g", RIGID, ids=["rest", "turning", "fast", "tilted-g"])
def test_accelerometer_of_a_rigid_rotation(link, phi, w, alpha, g):
    # At distance s from the pivot: (-w^2 s, alpha s) - R(phi)^T g, the gyro reads w.
    s = np.array([0.0, 0.075, 0.1, 0.33, 0.45, L])          # 0.075, 0.45: at nodes
    suite = SensorSuite({"accelerometers": [{"link": "link", "position": float(x), "gyro": True}
                                            for x in s]}, link, DT, gravity=g)
    kin = rigid_kin(link, phi, w, alpha, pivot=(0.5, 0.25))
    suite.reset(kin)
    out = suite.update(DT, kin)[1:]
    expected = np.column_stack([-w**2 * s, alpha * s]) - rot(phi).T @ np.array(g)
    scale = 1e-12 * max(1.0, w**2 * L, abs(alpha) * L)
    np.testing.assert_allclose([r.value for r in out], expected, rtol=1e-12, atol=scale,
                               err_msg="specific force in the link frame")
    np.testing.assert_allclose([r.angular_rate for r in out], w, rtol=1e-12, atol=1e-12)
    assert [r.names for r in out] == [[a.name] for a in suite.accelerometers]


def test_accelerometer_turns_with_the_elastic_slope_and_adds_a_translation(link):
    phi, w, alpha, delta, delta_rate = 0.9, 5.0, 12.0, 0.01, 0.7
    a0, g = np.array([0.8, -1.7]), np.array([0.0, -9.81])
    kin = rigid_kin(link, phi, w, alpha)
    p = kin["r"].reshape(-1, 3)[:, :2]
    J = np.array([[0.0, -1.0], [1.0, 0.0]])
    for key, value in (("u", delta), ("bd", delta_rate)):   # an elastic field of slope delta
        v = kin[key].reshape(-1, 3)
        v[:, :2] += value * p @ J.T
        v[:, 2] += value
    kin["bdd"].reshape(-1, 3)[:, :2] += a0                   # a translation of the nodes
    s = np.array([0.1, 0.3, 0.5])
    suite = SensorSuite({"accelerometers": [{"link": "link", "position": float(x), "gyro": True}
                                            for x in s]}, link, DT, gravity=g)
    suite.reset(kin)
    out = suite.update(DT, kin)[1:]
    local = np.column_stack([-w**2 * s, alpha * s]) + rot(phi).T @ (a0 - g)
    np.testing.assert_allclose([r.value for r in out], local @ rot(delta), rtol=1e-12,
                               err_msg="R(-delta) applied to the element-frame specific force")
    np.testing.assert_allclose([r.angular_rate for r in out], w + delta_rate, rtol=1e-12)


def test_default_gravity_is_the_mechanism_s(link):
    assert SensorSuite(None, link, DT).gravity.tolist() == [0.0, 0.0]
    on = load_mechanism(os.path.join(config_dir(), "single_link.yaml"), gravity=True)
    suite = SensorSuite({"accelerometers": [{"link": "link", "position": 0.2}]}, on, DT)
    assert suite.gravity.tolist() == [0.0, -9.81]
    kin = rigid_kin(on, 0.0)
    suite.reset(kin)
    np.testing.assert_allclose(suite.update(DT, kin)[1].value, [0.0, 9.81], atol=1e-15,
                               err_msg="at rest it reads +g upwards")


# -- noise, seeds, streams -----------------------------------------------------------------
def gauge(name, **kw):
    return {"name": name, "link": "link", "position": 0.3, **kw}


def strain_series(mech, gauges, n, seed=0, name=None):
    suite = SensorSuite({"encoders": [], "strain_gauges": gauges}, mech, DT, seed=seed)
    kin = rigid_kin(mech, 0.0)
    suite.reset(kin)
    col = [g["name"] for g in gauges].index(name or gauges[0]["name"])
    return np.array([suite.update(k * DT, kin)[0].value[col] for k in range(1, n + 1)])


def test_noise_has_the_configured_bias_and_standard_deviation(link):
    n, sigma, bias = 20000, 2e-6, 5e-6
    x = strain_series(link, [gauge("g", noise=sigma, bias=bias)], n)
    assert abs(x.mean() - bias) < 3 * sigma / np.sqrt(n), f"mean {x.mean()} vs bias {bias}"
    assert abs(x.std(ddof=1) - sigma) < 3 * sigma / np.sqrt(2 * n), f"std {x.std()} vs {sigma}"
    suite = SensorSuite({"accelerometers": [{"link": "link", "position": 0.3, "noise": [0.05, 0.1],
                                             "bias": [0.02, -0.03]}]}, link, DT, seed=4)
    kin = rigid_kin(link, 0.0)
    suite.reset(kin)
    a = np.array([suite.update(k * DT, kin)[1].value for k in range(1, n + 1)])
    for axis, (s, b) in enumerate([(0.05, 0.02), (0.1, -0.03)]):
        assert abs(a[:, axis].mean() - b) < 3 * s / np.sqrt(n), f"accel axis {axis} mean"
        assert abs(a[:, axis].std(ddof=1) - s) < 3 * s / np.sqrt(2 * n), f"accel axis {axis} std"


def test_seeds_and_independent_streams(link):
    n = 4000
    a = gauge("a", noise=1.0)
    b = gauge("b", noise=1.0)
    first = strain_series(link, [a], n, seed=7)
    np.testing.assert_array_equal(strain_series(link, [a], n, seed=7), first,
                                  err_msg="the same seed gives the same noise")
    assert not np.allclose(strain_series(link, [a], n, seed=8), first), "another seed, other noise"
    np.testing.assert_array_equal(strain_series(link, [b, a], n, seed=7, name="a"), first,
                                  err_msg="adding a sensor leaves the others' noise unchanged")
    other = strain_series(link, [b, a], n, seed=7, name="b")
    rho = np.corrcoef(first, other)[0, 1]
    assert abs(rho) < 4 / np.sqrt(n), f"two sensors' noise correlated: rho = {rho}"


# -- rates, delays, grouping ---------------------------------------------------------------
def test_a_500_hz_sensor_with_a_2_ms_delay(link):
    suite = SensorSuite({"strain_gauges": [gauge("slow", rate=500.0, delay=0.002),
                                           gauge("late", delay=0.0015)],
                         "encoders": []}, link, DT)
    kin = rigid_kin(link, 0.0)
    suite.reset(kin)
    out = run(suite, [kin] * 10)
    slow = [(k, r.stamp) for k, rs in enumerate(out, 1) for r in rs if "slow" in r.names]
    assert slow == [(k, pytest.approx((k - 2) * DT)) for k in (4, 6, 8, 10)], \
        "sampled every 2nd step, released 2 steps later with the sampling stamp"
    late = [(k, r.stamp) for k, rs in enumerate(out, 1) for r in rs if "late" in r.names]
    assert late == [(k, pytest.approx((k - 2) * DT)) for k in range(3, 11)], \
        "a 1.5 ms delay rounds up to 2 steps"
    assert [r.names for r in out[3]] == [["slow", "late"]], "one instant, one kind: one Reading"
    assert [r.names for r in out[4]] == [["late"]]


def test_readings_of_one_step_come_in_stamp_then_kind_order(fourbar):
    suite = SensorSuite({"encoders": [{"joint": "crank_joint", "delay": 0.002},
                                      {"joint": "rocker_joint", "name": "rocker_enc"}]},
                        fourbar, DT)
    kin = encoder_kin([0.0])[0]
    suite.reset(kin)
    out = run(suite, [kin] * 3)
    assert [(r.stamp, r.names) for r in out[2]] == [
        (pytest.approx(DT), ["crank_joint"]), (pytest.approx(3 * DT), ["rocker_enc"])]


# -- faults --------------------------------------------------------------------------------
def test_faults_dead_stuck_offset_noisy(link):
    suite = SensorSuite({"strain_gauges": [gauge("g"), gauge("n", noise=1e-6, bias=2e-6)]},
                        link, DT)
    kins = []
    for k in range(8):
        kins.append(bend(link, rigid_kin(link, 0.0), 0.0, 1e-4 * (k + 1)))   # growing curvature
    truth = [-C * 2e-4 * (k + 1) for k in range(8)]
    suite.reset(kins[0])
    value = lambda k: suite.update((k + 1) * DT, kins[k])[1].value   # noqa: E731
    assert value(0)[0] == pytest.approx(truth[0], rel=1e-9)
    suite.set_fault("g", "stuck")
    assert value(1)[0] == value(2)[0] == pytest.approx(truth[0], rel=1e-9), "holds the last"
    suite.set_fault("g", "offset", 1e-3)
    assert value(3)[0] == pytest.approx(truth[3] + 1e-3, rel=1e-9)
    suite.set_fault("g", "dead")
    suite.set_fault("n", "noisy", 0.0)
    dead, quiet = value(4)
    assert dead == 0.0 and quiet == pytest.approx(truth[4] + 2e-6, rel=1e-9), "noise x 0"
    suite.set_fault("g", None)
    assert value(5)[0] == pytest.approx(truth[5], rel=1e-9), "cleared"
    for args, match in [(("x", "dead"), "no sensor named 'x'"), (("g", "melted"), "unknown mode"),
                        (("g", "dead", 1.0), "takes no value"), (("n", "noisy", -1), ">= 0")]:
        with pytest.raises(ConfigurationError, match=match):
            suite.set_fault(*args)


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
@pytest.mark.parametrize("mode", ["dead", "stuck"])
def test_a_fault_acts_from_the_next_sample_not_on_those_in_the_delay(link, compiled, mode):
    # an outside trial: a gauge's fault set at 2.0 s read dead from its sample stamped 1.999 s,
    # released after 2.0 s (2 ms of delay); a fault acts on what is sampled from its instant on
    suite = SensorSuite({"strain_gauges": [gauge("g", delay=2 * DT)]}, link, DT, compiled=compiled)
    kins = [bend(link, rigid_kin(link, 0.0), 0.0, 1e-4 * (k + 1)) for k in range(8)]
    truth = [-C * 2e-4 * (k + 1) for k in range(8)]
    suite.reset(kins[0])
    released = {}
    for k in range(8):
        if k == 4:                              # samples 2 and 3 are in the delay
            suite.set_fault("g", mode)
        for r in suite.update((k + 1) * DT, kins[k]):
            if r.kind == "strain":
                released[round(r.stamp / DT) - 1] = r.value[0]
    assert sorted(released) == [0, 1, 2, 3, 4, 5]
    for k in range(4):
        assert released[k] == pytest.approx(truth[k], rel=1e-9), f"sample {k}: taken before the fault"
    held = 0.0 if mode == "dead" else truth[3]
    assert released[4] == pytest.approx(held, rel=1e-9) and released[5] == pytest.approx(held, rel=1e-9)


# -- configuration -------------------------------------------------------------------------
BAD = [
    ({"sensor": []}, "sensors: unknown key 'sensor'"),
    ({"encoders": [{"joint": "crank_joint", "countz": 1}]},
     r"encoders\[0\]: unknown key 'countz'"),
    ({"encoders": [{"joint": "B_joint"}]}, "unknown joint 'B_joint'"),
    ({"encoders": [{"joint": "crank_joint", "counts_per_rev": 0}]}, "integer >= 1"),
    ({"encoders": [{"joint": "crank_joint", "velocity_window": 4}]}, "needs counts_per_rev"),
    ({"strain_gauges": [{"link": "arm", "position": 0.1}]}, "unknown link 'arm'"),
    ({"strain_gauges": [{"link": "coupler", "position": 0.6}]}, "outside the link coupler"),
    ({"strain_gauges": [{"link": "coupler"}]}, "position .m. is required"),
    ({"strain_gauges": [{"link": "coupler", "position": 0.1, "noise": -1e-6}]},
     "noise must be >= 0"),
    ({"strain_gauges": [{"link": "coupler", "position": 0.1, "rate": 300}]}, "whole number"),
    ({"strain_gauges": [{"link": "coupler", "position": 0.1, "rate": 2000}]}, "whole number"),
    ({"strain_gauges": [{"link": "coupler", "position": 0.1, "bridge": {"excitation": 5}}]},
     "go together"),
    ({"strain_gauges": [{"link": "coupler", "position": 0.1, "gauge_factor": 2,
                         "bridge": {"excitation": 5, "kind": "half"}}]},
     r"strain_gauges\[0\].bridge: unknown key 'kind'"),
    ({"accelerometers": [{"link": "rocker", "position": 0.1, "gyro": {"nois": 1}}]},
     r"accelerometers\[0\].gyro: unknown key 'nois'"),
    ({"accelerometers": [{"link": "rocker", "position": 0.1, "bias": [1, 2, 3]}]},
     "a number or a list of 2"),
    ({"links": {"arm": {"half_height": 0.003}}}, "sensors.links: unknown key 'arm'"),
    ({"links": {"crank": {"half_height": -1}}}, "half_height .m. must be finite and > 0"),
    ({"strain_gauges": [{"link": "crank", "position": 0.1, "name": "crank_joint"}]}, "used twice"),
]


@pytest.mark.parametrize("config, match", BAD, ids=[m for _, m in BAD])
def test_strict_configuration_names_what_is_wrong(fourbar, config, match):
    with pytest.raises(ConfigurationError, match=match):
        SensorSuite(config, fourbar, DT)


def test_rig_file_sections_and_usage_errors(fourbar, tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_text("sensors: {encoders: []}\ndrive: {}\nsensorz: {}\n")
    with pytest.raises(ConfigurationError, match="unknown top-level key 'sensorz'"):
        SensorSuite.from_yaml(str(path), fourbar, DT)
    suite = SensorSuite.from_yaml(RIG, fourbar, DT)
    assert [s.name for s in suite.gauges] == ["crank_root_gauge", "coupler_mid_gauge",
                                              "rocker_mid_gauge"]
    kin = encoder_kin([0.0])[0]
    with pytest.raises(SensorUsageError, match="before reset"):
        SensorSuite(None, fourbar, DT).update(DT, kin)
    plain = SensorSuite(None, fourbar, DT)
    plain.reset(kin)
    plain.update(DT, kin)
    with pytest.raises(SensorUsageError, match="once per physics step"):
        plain.update(DT, kin)
    with pytest.raises(SensorUsageError, match="not at a physics step"):
        plain.update(2.5 * DT, kin)
    gauges = SensorSuite({"strain_gauges": [{"link": "crank", "position": 0.1}]}, fourbar, DT)
    gauges.reset(kin)
    with pytest.raises(ConfigurationError, match="kin has no 'r'"):
        gauges.update(DT, kin)
    bad = {"r": np.arange(24.0), "u": np.full(24, np.nan), **kin}
    with pytest.raises(NonFiniteError, match="non-finite"):
        gauges.update(2 * DT, bad)
    with pytest.raises(ConfigurationError, match=r"kin\['u'\] must have shape \(24,\)"):
        gauges.update(3 * DT, {**bad, "u": np.zeros(3)})


# -- end to end ----------------------------------------------------------------------------
def test_the_rig_on_the_stepped_plant():
    from flexmech_ros.core.plant import Plant

    plant = Plant(prebuild=False)
    rig = SensorSuite.from_yaml(RIG, plant.mech, plant.dt, seed=3)
    ideal = SensorSuite({"strain_gauges": [{"link": s.link.name, "position": s.position,
                                            "name": s.name} for s in rig.gauges],
                         "accelerometers": [{"link": a.link.name, "position": a.position,
                                             "gyro": True, "name": a.name}
                                            for a in rig.accelerometers]},
                        plant.mech, plant.dt)
    states = []
    for _ in range(400):
        m = plant.measurements()
        m["bd"] = plant._nodal()[1]
        states.append((plant.t, m))
        plant.step(torque=[0.1])
    states[0][1]["bdd"] = np.zeros(plant.mech.n_full)
    rig.reset(states[0][1])
    ideal.reset(states[0][1])
    readings, true = [], {}
    for (_, before), (t, kin), (_, after) in zip(states, states[1:], states[2:]):
        kin["bdd"] = (after["bd"] - before["bd"]) / (2 * plant.dt)   # central difference
        readings += rig.update(t, kin)
        true.update({(r.names[0], round(r.stamp / plant.dt)): r for r in ideal.update(t, kin)})
    assert {r.kind for r in readings} == {"encoders", "strain", "accel"}
    for r in readings:
        for v in (r.position, r.velocity, r.value, r.angular_rate):
            assert v is None or np.all(np.isfinite(v)), r
    at = lambda r: true[(r.names[0], round(r.stamp / plant.dt))]   # noqa: E731
    enc = [r for r in readings if r.kind == "encoders"]
    err = [r.position[0] - at(r).position[0] for r in enc]
    assert np.max(np.abs(err)) <= 2 * np.pi / 4096, "the angle at the stamp, to one count"
    gauge = [r for r in readings if r.kind == "strain"]
    strain = np.array([at(r).value for r in gauge])
    assert 1e-6 < np.max(np.abs(strain[:, 0])) < 1e-4, "crank root strain of a 0.1 N m start"
    volts = np.array([r.value for r in gauge]) / rig.gauges[0].sensitivity
    np.testing.assert_allclose(volts, strain, atol=5 * 2.6e-6 / rig.gauges[0].sensitivity,
                               err_msg="bridge readings = the strain within 5 sigma")
    accel = [r for r in readings if r.kind == "accel"]
    a = np.array([at(r).value for r in accel])
    assert 0.5 < np.max(np.abs(a)) < 100.0, f"m/s^2 of a 0.1 N m start: {np.max(np.abs(a))}"
    np.testing.assert_allclose([r.value for r in accel], a, atol=5 * 0.05 + 0.03 + 0.005,
                               err_msg="IMU readings = specific force within bias + 5 sigma")
    rate = [at(r).angular_rate for r in accel]
    np.testing.assert_allclose([r.angular_rate for r in accel], rate, atol=5 * 0.004 + 0.0005,
                               err_msg="gyro within 5 sigma")
