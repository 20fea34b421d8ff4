"""Model-based vibration control (core/lqg.py): reduction, LQR/Kalman, scheduling, the loop."""

import math

import numpy as np
import pytest

from flexmech_ros.core import lqg
from flexmech_ros.core.dynamics import FlexibleModel
from flexmech_ros.core.errors import ConfigurationError
from flexmech_ros.core.linearization import linearize
from flexmech_ros.core.mechanism import Mechanism, default_config_path, load_description, with_overrides
from flexmech_ros.core.modal import rayleigh_for_damping
from flexmech_ros.core.pid import DEFAULT_GAINS, Pid
from flexmech_ros.core.plant import Plant


def _model(q=0.0, elements=None, stiffness_scale=None, mass_c=1.0, zeta=0.01):
    desc = load_description(default_config_path())
    for pm in desc["point_masses"]:
        if pm["joint"] == "C":
            pm["mass"] *= mass_c
    alpha, beta = rayleigh_for_damping(Mechanism(with_overrides(desc, elements=elements)), q, zeta)
    return FlexibleModel(Mechanism(with_overrides(desc, elements=elements, alpha=alpha, beta=beta,
                                                  stiffness_scale=stiffness_scale)))


@pytest.fixture(scope="module")
def design_model():
    return _model()


@pytest.fixture(scope="module")
def schedule(design_model):
    return lqg.design_schedule(design_model, np.arange(-1.5, 1.51, 0.5))


# -- reduction ------------------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["balanced", "modal"])
def test_reduced_model_matches_the_full_frequency_response(design_model, method):
    lin = linearize(design_model, [0.0])
    outputs = ["shaft_angle"] + lqg.midspan_outputs(design_model.mech)
    errors = [lqg.frequency_response_error(lin, lqg.reduce_model(lin, modes=k, method=method,
                                                                 outputs=outputs))["max"]
              for k in (1, 3, 4)]
    # one mode misses the 49 and 83 Hz resonances; three modes are within 2 % of the peak
    assert errors[0] > 0.3 and errors[1] < 0.02 and errors[2] < 0.02, errors
    red = lqg.reduce_model(lin, modes=3, method=method, outputs=outputs)
    np.testing.assert_allclose(red.frequencies_hz[:3], [34.60, 48.79, 82.72], rtol=2e-3)
    # the rigid block is the full model's, exactly: [q - q_e, q_dot] rows of the basis are I
    n = lin.F.shape[0] // 2
    q_rows = [lin.q_index, lin.q_index - n]
    np.testing.assert_allclose(red.V[q_rows, :2], np.eye(2), atol=1e-9)
    np.testing.assert_allclose(red.W @ red.V, np.eye(red.order), atol=1e-8)
    if method == "balanced":
        assert red.error_bound > 0 and np.all(np.diff(red.hsv) <= 0)


def test_balanced_truncation_needs_damping():
    lin = linearize(FlexibleModel(Mechanism(load_description(default_config_path()))), [0.0])  # undamped
    with pytest.raises(ConfigurationError, match="damped"):
        lqg.reduce_model(lin, modes=2)


# -- LQR and Kalman against closed forms ----------------------------------------------------------

@pytest.mark.parametrize("omega", [0.0, 5.0])
def test_lqr_tends_to_the_continuous_closed_form_of_a_mode(omega):
    """x'' + w^2 x = u, cost q x^2 + r u^2: K = [sqrt(w^4 + q/r) - w^2, sqrt(2 K1)] (w = 0: the
    double integrator). The sampled design at a small T tends to it."""
    q, r, T = 4.0, 0.25, 1e-5
    A = np.array([[0.0, 1.0], [-omega ** 2, 0.0]])
    B = np.array([[0.0], [1.0]])
    import scipy.linalg
    Phi = scipy.linalg.expm(A * T)
    Gam = np.linalg.solve(A, (Phi - np.eye(2)) @ B) if omega else np.array([[T * T / 2], [T]])
    K = lqg.lqr_gain(Phi, Gam, np.diag([q, 0.0]) * T, np.array([[r]]) * T)
    k1 = math.sqrt(omega ** 4 + q / r) - omega ** 2
    np.testing.assert_allclose(K[0], [k1, math.sqrt(2 * k1)], rtol=2e-3)


def test_lqr_and_kalman_of_a_scalar_random_walk():
    q, r = 2.0, 0.5
    P = (q + math.sqrt(q * q + 4 * q * r)) / 2                 # x+ = x + u: P^2 - q P - q r = 0
    K = lqg.lqr_gain(np.eye(1), np.eye(1), np.array([[q]]), np.array([[r]]))
    assert K[0, 0] == pytest.approx(P / (r + P), rel=1e-10)
    L = lqg.kalman_gain(np.eye(1), np.eye(1), np.array([[q]]), np.array([[r]]))   # x+ = x + w
    assert L[0, 0] == pytest.approx(P / (P + r), rel=1e-10)


# -- the designs ----------------------------------------------------------------------------------

def test_every_scheduled_design_is_stable_on_plants_it_was_not_designed_on(schedule):
    """Closed-loop poles of the sampled, delayed loop (design on the paper's mesh) on the full
    linear model of the paper's mesh and of the 4,4,4 mesh, with the link stiffness -+10 % and the
    point mass at C +20 %, at every scheduled point and midway to the next."""
    worst = 0.0
    for d in schedule.designs:
        assert np.max(np.abs(d.poles_regulator)) < 1 and np.max(np.abs(d.poles_estimator)) < 1
        for q, kw in ((d.q, {}), (d.q, {"elements": [4, 4, 4]}),
                      (d.q, {"elements": [4, 4, 4], "stiffness_scale": 0.9}),
                      (d.q, {"elements": [4, 4, 4], "stiffness_scale": 1.1}),
                      (d.q, {"elements": [4, 4, 4], "mass_c": 1.2}),
                      (d.q + 0.25, {"elements": [4, 4, 4]})):
            rho = np.max(np.abs(lqg.closed_loop_poles(d, linearize(_model(q, **kw), [q]))))
            worst = max(worst, rho)
    assert worst < 1.0, worst


def test_design_file_round_trip_gives_the_same_commands(schedule, tmp_path):
    path = tmp_path / "gains.npz"
    lqg.save_design(str(path), schedule)
    again = lqg.load_design(str(path))
    a, b = lqg.LqgController(schedule), lqg.LqgController(again)
    rng = np.random.default_rng(1)
    for k in range(200):
        y = [0.3 * math.sin(k / 40) + 1e-4 * rng.standard_normal()]
        assert a.update(0.2, y) == pytest.approx(b.update(0.2, y), rel=1e-12, abs=1e-15)
    with pytest.raises(ConfigurationError, match="not an LQG design"):
        np.savez(tmp_path / "other.npz", x=np.zeros(2))
        lqg.load_design(str(tmp_path / "other.npz"))


def test_saturated_integral_does_not_wind_up(schedule):
    c = lqg.LqgController(schedule, u_min=-0.01, u_max=0.01)
    for _ in range(500):                          # a blocked crank: the error stays
        u = c.update(0.5, [0.0])
    assert u == 0.01 and c.saturated
    assert abs(c.z) < 0.01                       # integrated only while not pushing further


def test_a_design_change_keeps_the_command_continuous(schedule):
    c = lqg.LqgController(schedule)
    us, switches = [], []
    for q in np.linspace(0.0, 0.9, 900):          # a slow sweep across scheduled points
        us.append(c.update(q + 0.01, [q]))
        switches.append(c.switches)
    du = np.abs(np.diff(us))
    at = np.flatnonzero(np.diff(switches)) + 1     # the samples at which the design changed
    assert len(at) >= 2
    for k in at:      # bumpless: < 1e-3 N m at the change (measured 1e-5, 5e-4; unblended 0.013)
        assert du[k - 1] <= 1e-3, (k, du[k - 1], du[k - 11:k - 1])
    assert du[20:].max() < 0.01                    # nor later: 0.5 % of the torque limit


# -- against the PID, on the non-linear plant of a refined mesh (offline, the ROS timing) ----------

def _loop(plant, controller, step, *, kind, t_end=3.0, delay_steps=2):
    """The sampled loop of the ROS nodes: 500 Hz, the command applied ``delay_steps`` physics steps
    after its sample (2 ms: over ROS 2-3 ms). Returns step metrics and residual RMS per midspan."""
    from flexmech_ros.core.metrics import step_metrics

    plant.reset()
    mech = plant.mech
    mids = [mech.midspan_node(l.name) for l in mech.links]
    r0, queue, t, y, tau, vib = None, [], [], [], [], []
    n = int(round(t_end / plant.dt))
    for k in range(n):
        while queue and queue[0][0] <= k:
            plant.command([queue.pop(0)[1]])
        m = plant.measurements()
        shaft = m["joint_position"][0]
        r0 = shaft if r0 is None else r0
        r = r0 + (step if k >= 200 else 0.0)
        if k % 2 == 0:
            u = (controller.update(r, [shaft]) if kind == "lqg"
                 else controller.update(r, m["erls_position"][0], 2e-3))
            queue.append((k + delay_steps - 1, u))
        t.append(k * plant.dt)
        y.append(shaft)
        tau.append(plant.applied_torque()[0])
        vib.append([np.hypot(m["u"][3 * i], m["u"][3 * i + 1]) for i in mids])
        assert plant.step(), plant.error
    t, y, vib = np.array(t), np.array(y), np.array(vib)
    hit = np.flatnonzero((t >= 0.2) & ((y - r0) / step >= 0.98))[0]
    out = step_metrics(t, y, t_step=0.2, y_start=r0, y_target=r0 + step)
    out["residual"] = np.sqrt(np.mean(vib[hit:] ** 2, axis=0))
    out["peak_torque"] = float(np.max(np.abs(tau)))
    return out


@pytest.fixture(scope="module")
def refined_plant():
    return Plant(elements=[4, 4, 4], damping_ratio=0.01, prebuild=False)


@pytest.mark.parametrize("step", [0.02, 0.5])
def test_lqg_leaves_5x_less_residual_vibration_than_the_pid(schedule, refined_plant, step):
    pid = _loop(refined_plant, Pid(u_min=-2.0, u_max=2.0, **DEFAULT_GAINS), step, kind="pid")
    lq = _loop(refined_plant, lqg.LqgController(schedule), step, kind="lqg")
    ratio = pid["residual"] / lq["residual"]
    # measured (this mesh, 2 ms): 12-25x at every midspan for both moves
    assert np.all(ratio >= 5.0), ratio
    assert lq["settling_time_s"] <= pid["settling_time_s"], (lq, pid)
    assert lq["peak_torque"] <= 2.0 and abs(lq["final_error_pct"]) < 2.0


@pytest.mark.parametrize("kw", [{"stiffness_scale": 0.9}, {"stiffness_scale": 1.1}, {"mass_c": 1.2}])
def test_lqg_gains_hold_on_a_stiffer_softer_or_heavier_plant(schedule, kw):
    desc = load_description(default_config_path())
    for pm in desc["point_masses"]:
        if pm["joint"] == "C":
            pm["mass"] *= kw.get("mass_c", 1.0)
    desc = with_overrides(desc, stiffness_scale=kw.get("stiffness_scale"))
    plant = Plant(mechanism=desc, elements=[4, 4, 4], damping_ratio=0.01, prebuild=False)
    out = _loop(plant, lqg.LqgController(schedule), 0.5, kind="lqg")
    assert out["settling_time_s"] < 1.5 and abs(out["final_error_pct"]) < 2.0, out
    assert np.all(out["residual"] < 30e-6), out["residual"]
