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
``info``. A scenario given by a bare name is one of the package's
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


def free_domain_id():
    """A ROS_DOMAIN_ID in 1..101 that no other process of this machine's tests holds (a lock file)."""
    import fcntl
    import random
    import tempfile

    ids = list(range(1, 102))
    random.shuffle(ids)
    for d in ids:
        fh = open(os.path.join(tempfile.gettempdir(), f"flexmech-domain-{d}.lock"), "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        return d, fh
    raise RuntimeError("no free ROS_DOMAIN_ID in 1..101")


@pytest.fixture
def flexmech_scenario(tmp_path):
    """``run(scenario, controller, *, lockstep=True, plant=None) -> Report`` (see the module)."""
    from .bench.harness import run_controller

    domain, lock = free_domain_id()
    count = [0]

    def run(scenario, controller, *, lockstep=True, plant=None):
        count[0] += 1
        out = tmp_path / f"flexmech_run{count[0]}"
        return run_controller(_scenario_path(str(scenario)), controller, str(out), lockstep=lockstep,
                               domain_id=domain, plant_overrides=plant)

    yield run
    lock.close()
