"""Mechanisms other than the paper's four-bar: the rotating flexible beam and a crank-rocker."""

import os
import resource

import numpy as np
import pytest
import scipy.optimize

from flexmech_ros.core.dynamics import FlexibleModel
from flexmech_ros.core.errors import IntegrationError
from flexmech_ros.core.mechanism import config_dir, load_description, load_mechanism
from flexmech_ros.core.modal import modal_analysis
from flexmech_ros.core.plant import Plant

SINGLE = os.path.join(config_dir(), "single_link.yaml")
CRANK_ROCKER = os.path.join(config_dir(), "crank_rocker.yaml")


def beam_frequencies(*, EJ, mu, L, hub_inertia, tip_mass, clamped, count):
    r"""Euler-Bernoulli frequencies [Hz] of a beam on a hub with a tip mass (no tip inertia).

    :math:`W = a\cos\beta x + b\sin\beta x + c\cosh\beta x + d\sinh\beta x`,
    :math:`\omega^2 = \beta^4 EJ/\mu`. At the hub ``W(0) = 0`` and either
    ``W'(0) = 0`` (clamped) or the hub's balance ``EJ W''(0) + J_h omega^2 W'(0) = 0``
    (pinned, free to turn); at the tip ``W''(L) = 0`` and ``EJ W'''(L) + m omega^2 W(L) = 0``.
    """
    def det(beta):
        w2 = beta**4 * EJ / mu
        s, c, sh, ch = np.sin(beta * L), np.cos(beta * L), np.sinh(beta * L), np.cosh(beta * L)
        W = np.array([c, s, ch, sh])
        d2 = beta**2 * np.array([-c, -s, ch, sh])
        d3 = beta**3 * np.array([s, -c, sh, ch])
        rows = [[1.0, 0.0, 1.0, 0.0]]
        slope0 = beta * np.array([0.0, 1.0, 0.0, 1.0])
        if clamped:
            rows.append(slope0)
        else:
            rows.append(EJ * beta**2 * np.array([-1.0, 0.0, 1.0, 0.0]) + hub_inertia * w2 * slope0)
        rows += [d2, EJ * d3 + tip_mass * w2 * W]
        M = np.array(rows)
        return np.linalg.det(M / np.abs(M).max(axis=1, keepdims=True))

    grid = np.linspace(0.05, 40.0, 8000) / L
    vals = [det(b) for b in grid]
    roots = [scipy.optimize.brentq(det, grid[i], grid[i + 1]) for i in range(len(grid) - 1)
             if np.sign(vals[i]) != np.sign(vals[i + 1])]
    return np.array([b**2 * np.sqrt(EJ / mu) / (2 * np.pi) for b in roots[:count]])


def single_link_data():
    d = load_description(SINGLE)
    link = d["links"][0]
    return dict(EJ=float(d["material"]["EJ"]), mu=float(d["material"]["mu"]), L=link["length"],
                hub_inertia=d["rotary_inertias"][0]["inertia"], tip_mass=d["point_masses"][0]["mass"])


def test_beam_theory_reference_is_right_in_its_limits():
    # Cantilever (beta L = 1.8751, 4.6941) and pinned-free beam without hub inertia
    # (tan beta L = tanh beta L: beta L = 3.9266, 7.0686).
    EJ, mu, L = 20.0, 0.3, 0.5
    to_bl = lambda f: np.sqrt(2 * np.pi * f / np.sqrt(EJ / mu)) * L   # noqa: E731
    cl = beam_frequencies(EJ=EJ, mu=mu, L=L, hub_inertia=0, tip_mass=0, clamped=True, count=2)
    np.testing.assert_allclose(to_bl(cl), [1.8751, 4.6941], rtol=1e-4, err_msg="cantilever")
    pf = beam_frequencies(EJ=EJ, mu=mu, L=L, hub_inertia=0, tip_mass=0, clamped=False, count=2)
    np.testing.assert_allclose(to_bl(pf), [3.9266, 7.0686], rtol=1e-4, err_msg="pinned-free")


@pytest.mark.parametrize("clamped", [False, True], ids=["pinned hub", "clamped hub"])
def test_single_link_frequencies_match_euler_bernoulli(clamped):
    model = FlexibleModel(load_mechanism(SINGLE))
    assert model.mech.links[0].n_elements == 8
    modes = modal_analysis(model, [0.0], clamp_crank=clamped).frequencies_hz
    bending = [f for f in modes if f < 2000.0][:3]            # the axial modes are far above
    exact = beam_frequencies(**single_link_data(), clamped=clamped, count=3)
    np.testing.assert_allclose(bending, exact, rtol=5e-3,
                               err_msg=f"{'clamped' if clamped else 'pinned'} hub: model vs theory")


def test_single_link_turns_rigidly_under_a_torque_step():
    # Rigid body: J = J_hub + mu L^3 / 3 + m L^2, q = tau t^2 / (2 J). Stiff links make the
    # flexible model that rigid body (the elastic lag at 1e3 x stiffness is ~1e-6 rad).
    d = single_link_data()
    J = d["hub_inertia"] + d["mu"] * d["L"] ** 3 / 3 + d["tip_mass"] * d["L"] ** 2
    tau = 0.02
    desc_scale = 1e3
    plant = Plant(config=_scaled(SINGLE, desc_scale), torque_limit=1.0, command_timeout=10.0)
    for _ in range(1000):
        plant.command([tau])
        assert plant.step(), plant.error
    t = plant.t - plant.dt                       # the first step applies zero (latched command)
    q_rigid = tau * t**2 / (2 * J)
    assert abs(plant.q - q_rigid) < 1e-4 * q_rigid + 1e-7, f"q = {plant.q}, rigid {q_rigid}"


#: First flapwise frequency of a uniform cantilever spinning about its root, lambda = omega
#: sqrt(mu L^4 / EJ) at the spin T = Omega sqrt(mu L^4 / EJ) (Hodges and Rutkowski 1981;
#: Wright et al. 1982). In the plane of rotation (lead-lag) lambda^2 = lambda_flap^2 - T^2.
FLAPWISE = {0.0: 3.5160, 2.0: 4.1373, 3.0: 4.7973, 5.0: 6.4495}


def _spinning_link(T, stiffening, t_end=2.0):
    """The shipped single link without its tip mass on a hub of 1e3 kg m^2 (the spin stays
    constant), started in its steady rotation at ``T`` with a small tip deflection: the first
    in-plane bending frequency (dimensionless, FFT of the tip's transverse displacement in the
    rotating frame) and the largest deflection."""
    from flexmech_ros.core.integration import ExponentialIntegrator
    from flexmech_ros.core.mechanism import Mechanism
    from flexmech_ros.core.systems import NonlinearSystem
    from flexmech_ros.core.tables import Grid, TermTable

    desc = load_description(SINGLE)
    desc["point_masses"] = []
    desc["rotary_inertias"][0]["inertia"] = 1.0e3
    desc["geometric_stiffening"] = stiffening
    mech = Mechanism(desc)
    model = FlexibleModel(mech)
    d = single_link_data()
    scale = np.sqrt(d["EJ"] / (d["mu"] * d["L"] ** 4))
    spin = T * scale
    n, nu = model.n, model.n_u
    turn = np.zeros((nu, nu))                            # d/dt of a vector fixed to the link
    for node in range(mech.n_nodes):
        ix, iy = mech.dofmap[3 * node], mech.dofmap[3 * node + 1]
        if ix >= 0 and iy >= 0:
            turn[ix, iy], turn[iy, ix] = -1.0, 1.0

    def state(u):
        x = model.rest_state([0.0], u)
        x[:nu], x[nu] = spin * turn @ u, spin
        return x

    def residual(u):                                     # steady: u fixed in the rotating frame
        return model.rhs(state(u), np.zeros(1))[:nu] - spin**2 * turn @ turn @ u

    u = np.zeros(nu)
    for _ in range(4):                                   # Newton (nearly linear in u)
        r0 = residual(u)
        jac = np.array([(residual(u + 1e-9 * e) - r0) / 1e-9 for e in np.eye(nu)]).T
        u = u - np.linalg.solve(jac, r0)
    tip = mech.n_nodes - 1
    load = np.zeros(nu)
    load[mech.dofmap[3 * tip + 1]] = 1e-3
    x = state(u + np.linalg.solve(model.terms([0.0]).K[:nu], load))
    integ = ExponentialIntegrator(NonlinearSystem(model, TermTable(model, Grid.periodic(0.01))), 1e-3)
    ix, iy = mech.dofmap[3 * tip], mech.dofmap[3 * tip + 1]
    v = []
    for _ in range(int(round(t_end / 1e-3))):
        x = integ.step(x, np.zeros(1))
        q = x[n + nu]
        v.append(-np.sin(q) * x[n + ix] + np.cos(q) * x[n + iy])
    v = np.array(v)
    pad = 16 * len(v)
    spectrum = np.abs(np.fft.rfft((v - v.mean()) * np.hanning(len(v)), pad))
    freq = np.fft.rfftfreq(pad, 1e-3)[np.argmax(spectrum)]
    return 2 * np.pi * freq / scale, np.abs(v).max()


def test_spinning_link_softens_without_and_stiffens_with_geometric_stiffening(T=3.0):
    """The paper's linear elasticity: omega^2 = omega_0^2 - Omega^2 in the plane of rotation
    (spin softening). With ``geometric_stiffening``: the rotating-beam frequencies of the
    literature. Measured: T = 2: 2.8914 / 3.6252 (theory 2.8921 / 3.6218); T = 3: 1.8345 /
    3.7457 (theory 1.8336 / 3.7436)."""
    soft, _ = _spinning_link(T, False)
    np.testing.assert_allclose(soft, np.sqrt(FLAPWISE[0.0] ** 2 - T**2), rtol=3e-3)
    stiff, _ = _spinning_link(T, True)
    np.testing.assert_allclose(stiff, np.sqrt(FLAPWISE[T] ** 2 - T**2), rtol=3e-3)


def test_spinning_link_past_its_frequency_buckles_without_stiffening_only():
    """T = 5 > lambda_0: the linear model buckles (the classic failure of the spin-up problem);
    with stiffening the link vibrates at the literature's frequency (4.0825 against 4.0740)."""
    stiff, peak = _spinning_link(5.0, True)
    np.testing.assert_allclose(stiff, np.sqrt(FLAPWISE[5.0] ** 2 - 25.0), rtol=5e-3)
    assert peak < 1e-5
    with pytest.raises(IntegrationError):
        _spinning_link(5.0, False, t_end=1.0)


def test_geometric_stiffening_leaves_a_slow_motion_alone():
    """A 0.05 N m pulse on the single link (below 0.4 rad/s): the option's terms are of the
    order of the slopes squared, so the tip deflection must not change (at a 0.1 ms step: 0.19 %
    of its peak). The cubic term alone, without the quartic one, made it soften: 67 %."""
    from flexmech_ros.core.integration import ExponentialIntegrator
    from flexmech_ros.core.mechanism import Mechanism
    from flexmech_ros.core.systems import NonlinearSystem
    from flexmech_ros.core.tables import Grid, TermTable

    tips = []
    for stiffening in (False, True):
        desc = load_description(SINGLE)
        desc["geometric_stiffening"] = stiffening
        model = FlexibleModel(Mechanism(desc))
        integ = ExponentialIntegrator(NonlinearSystem(model, TermTable(model, Grid.periodic(0.01))), 1e-4)
        tip = model.n + model.mech.dofmap[3 * (model.mech.n_nodes - 1) + 1]
        x, y = model.rest_state([0.0]), []
        for k in range(3000):
            x = integ.step(x, np.array([0.05 if k < 2000 else 0.0]))
            y.append(x[tip])
        tips.append(np.array(y))
    assert np.abs(tips[1] - tips[0]).max() < 5e-3 * np.abs(tips[0]).max()


def test_static_equilibrium_with_geometric_stiffening_under_gravity_converges():
    # the fixed-point iteration on the geometric force diverged here (NaN): the plant then
    # started from a non-finite state
    from flexmech_ros.core.linearization import static_equilibrium

    model = FlexibleModel(load_mechanism(os.path.join(config_dir(), "two_link_arm.yaml"), elements=[8, 8],
                                         gravity=True, geometric_stiffening=True))
    q = np.array([0.0, 0.0])
    u, tau = static_equilibrium(model, q)
    t = model.terms(q)
    residual = t.g + model.geometric_force(t.r, t.S, u) - np.hstack([t.K, -t.B[:, :2]]) @ np.concatenate([u, tau])
    assert np.max(np.abs(residual)) < 1e-9 * np.max(np.abs(t.g))
    plain = static_equilibrium(FlexibleModel(load_mechanism(os.path.join(config_dir(), "two_link_arm.yaml"),
                                                            elements=[8, 8], gravity=True)), q)
    np.testing.assert_allclose(u, plain[0], rtol=0, atol=1e-2 * np.max(np.abs(u)))   # a small correction


def test_geometric_forces_are_the_gradient_of_the_strain_energy():
    from flexmech_ros.core.mechanism import Mechanism

    desc = load_description(SINGLE)
    desc["geometric_stiffening"] = True
    model = FlexibleModel(Mechanism(desc))
    t = model.terms([0.4])
    u = np.random.default_rng(0).normal(size=model.n_u) * 1e-3
    force = model.geometric_force(t.r, t.S, u)[:model.n_u]
    h = 1e-7
    grad = np.array([model.geometric_energy(t.r, u + h * e) - model.geometric_energy(t.r, u - h * e)
                     for e in np.eye(model.n_u)]) / (2 * h)
    np.testing.assert_allclose(force, -grad, atol=1e-8 * np.abs(force).max())

    def strain_energy(q):                       # U_e + U_G at fixed (world-frame) u
        return model.energy(model.terms([q]), model.rest_state([q], u))[1]

    dU_dq = (strain_energy(0.4 + 1e-6) - strain_energy(0.4 - 1e-6)) / 2e-6
    q_row = model.geometric_force(t.r, t.S, u)[model.n_u:]
    np.testing.assert_allclose(q_row, [-dU_dq], rtol=1e-6)
    assert not FlexibleModel(load_mechanism(SINGLE)).geometric, "off by default"


def _scaled(path, scale):
    """A copy of a mechanism YAML with EJ and EA times ``scale`` (in a temporary file)."""
    import tempfile

    import yaml

    with open(path, encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    mat = data["mechanism"]["material"]
    for key in ("EJ", "EA"):
        mat[key] = float(mat[key]) * scale          # YAML 1.1 reads 6.714e6 as a string
    fd, out = tempfile.mkstemp(suffix=".yaml")
    with os.fdopen(fd, "w") as fh:
        yaml.safe_dump(data, fh)
    return out


def _energy(plant):
    chart = plant.atlas.charts[plant.sim.chart]
    system = plant.atlas.systems[plant.sim.chart]
    return sum(chart.model.energy(system.table.at(plant.x[system.q_index]), plant.x))


def _spin_up(plant, torque=0.05, turns=1.0):
    while plant.measurements()["joint_position"][0] < 2 * np.pi * turns:
        plant.command([torque])
        assert plant.step(), plant.error


def test_crank_rocker_coasts_100_revolutions_with_flat_memory():
    # Undamped and coasting after a spin-up (~10-12 rad/s): the energy changes only by the
    # integrator's error; measured -1.3 % over the 100 turns (-3.3 % with an earlier step). It is the 1 ms step's truncation
    # error at this speed, not the model: over 1 s the Radau reference on the same model holds
    # the energy to 0.08 %, the fixed step dips by 3.0 % (0.67 % at 0.5 ms, 0.10 % at 0.25 ms);
    # with geometric stiffening on, -5.1 %.
    plant = Plant(config=CRANK_ROCKER, torque_limit=1.0, command_timeout=1e3)
    assert len(plant.atlas.charts) == 1 and plant.atlas.charts[0].periodic
    _spin_up(plant)
    e0, turn0 = _energy(plant), plant.measurements()["joint_position"][0] / (2 * np.pi)
    rss, k = [], 0
    while plant.measurements()["joint_position"][0] / (2 * np.pi) - turn0 < 100:
        plant.command([0.0])
        assert plant.step(), plant.error
        k += 1
        if k % 2000 == 0:
            rss.append(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    drift = (_energy(plant) - e0) / e0
    assert abs(drift) < 0.05, f"energy changed by {drift:.1%} over 100 turns"
    half = len(rss) // 2
    assert rss[-1] - rss[half] < 5_000, f"memory grew {rss[-1] - rss[half]} kB in the second half"


def test_crank_rocker_in_the_papers_erls_changes_chart_at_the_rocker_toggles():
    desc = load_description(CRANK_ROCKER)
    desc["erls_zero"] = [{"joint": "C", "component": "x"}]
    import tempfile

    import yaml

    fd, path = tempfile.mkstemp(suffix=".yaml")
    with os.fdopen(fd, "w") as fh:
        yaml.safe_dump({"mechanism": desc}, fh)
    plant = Plant(config=path, torque_limit=1.0, command_timeout=1e3)
    assert len(plant.atlas.charts) > 1
    _spin_up(plant, turns=3.0)
    assert plant.atlas.switches >= 6, plant.atlas.switches
