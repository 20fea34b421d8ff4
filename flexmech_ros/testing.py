"""A pytest plugin: test a controller against a scenario from your own package's tests.

Installed with flexmech_ros (entry point ``pytest11``), it gives the fixture
``flexmech_scenario``::

    def test_my_controller(flexmech_scenario):
        report = flexmech_scenario("step.yaml", controller="ros2 run my_pkg my_controller")
        assert report.passed, report.summary()

``flexmech_scenario(scenario, controller, *, lockstep=True, plant=None)`` runs
:func:`flexmech_ros.bench.harness.run_controller` (what ``flexmech test-controller`` does)
in a fresh folder under the test's ``tmp_path``, on a ROS_DOMAIN_ID of its own (DDS on
loopback), and returns the :class:`~flexmech_ros.bench.report.Report`: ``passed``,
``results`` (name, value, bound, passed per criterion), ``invalid`` (why a run does not test
the controller, or None: a lockstep run whose publications went unanswered), ``summary()``,
``info``. The domain is one no other test of this machine holds (a lock file), taken from
``FLEXMECH_DOMAIN_IDS`` (``150-159``, ``7,9,20-29``: ids 0-232) or the pytest ini option
``flexmech_domain_ids``, else from 1-101. A scenario given by a bare name is one of the package's
(``config/scenarios/<name>``). Lockstep is the default in tests: the verdict does not depend
on the machine's load; ``lockstep="sensors/encoders"`` for a controller that answers the
encoders' readings, not ``joint_states``. Every process the run
starts is stopped when it returns (or fails: a controller that does not start raises
:class:`~flexmech_ros.bench.harness.ControllerError`, a bag that misses the scenario's start
:class:`~flexmech_ros.bench.harness.RecordingError`).
"""

import os

import pytest


def _scenario_path(scenario):
    if os.path.exists(scenario):
        return scenario
    from .core.mechanism import config_dir

    shipped = os.path.join(config_dir(), "scenarios", scenario)
    if os.path.exists(shipped):
        return shipped
    raise FileNotFoundError(f"scenario {scenario!r}: no such file, nor in {os.path.dirname(shipped)}")


#: The domains the fixture takes from unless told (``FLEXMECH_DOMAIN_IDS``, ``flexmech_domain_ids``).
DEFAULT_DOMAIN_IDS = "1-101"


def pytest_addoption(parser):
    parser.addini("flexmech_domain_ids", "ROS_DOMAIN_IDs the flexmech_scenario fixture may take "
                  f"(e.g. 150-159 or 7,9,20-29; default {DEFAULT_DOMAIN_IDS}; the environment's "
                  "FLEXMECH_DOMAIN_IDS wins)", default="")


def domain_ids(spec):
    """The ids of a spec such as ``150-159`` or ``7,9,20-29`` (ROS allows 0-232), in order;
    ValueError naming what is wrong."""
    ids = []
    for part in str(spec).replace(" ", "").split(","):
        lo, dash, hi = part.partition("-")
        try:
            a, b = int(lo), int(hi if dash else lo)
        except ValueError:
            raise ValueError(f"domain ids {spec!r}: {part!r} is not an id or a range a-b") from None
        if not 0 <= a <= b <= 232:
            raise ValueError(f"domain ids {spec!r}: {part!r} is not within 0-232, low to high")
        ids += [d for d in range(a, b + 1) if d not in ids]
    return ids


def free_domain_id(configured=None, avoid=()):
    """A ROS_DOMAIN_ID that no other process of this machine's tests holds (a lock file):
    ``(id, the lock's open file)``; of ``FLEXMECH_DOMAIN_IDS``, else of ``configured`` (the ini
    option's spec), else of :data:`DEFAULT_DOMAIN_IDS` (specs: :func:`domain_ids`); those in
    ``avoid`` (e.g. the caller's last ones) only when no other is free."""
    import fcntl
    import random
    import tempfile

    spec = os.environ.get("FLEXMECH_DOMAIN_IDS") or configured or DEFAULT_DOMAIN_IDS
    ids = domain_ids(spec)
    random.shuffle(ids)
    ids.sort(key=lambda d: d in avoid)            # stable: random within each part
    for d in ids:
        fh = open(os.path.join(tempfile.gettempdir(), f"flexmech-domain-{d}.lock"), "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        return d, fh
    raise RuntimeError(f"no free ROS_DOMAIN_ID in {spec} (each is held by a test of this machine)")


@pytest.fixture
def flexmech_scenario(tmp_path, request):
    """``run(scenario, controller, *, lockstep=True, plant=None) -> Report`` (see the module)."""
    from .bench.harness import run_controller

    domain, lock = free_domain_id(request.config.getini("flexmech_domain_ids") or None)
    count = [0]

    def run(scenario, controller, *, lockstep=True, plant=None):
        count[0] += 1
        out = tmp_path / f"flexmech_run{count[0]}"
        return run_controller(_scenario_path(str(scenario)), controller, str(out), lockstep=lockstep,
                               domain_id=domain, plant_overrides=plant)

    yield run
    lock.close()
