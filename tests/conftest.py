"""Test configuration: DDS confined to loopback before anything can import rclpy.

Cross-process tests take a domain of their own from :func:`domain_id`, under a lock file.
"""

import atexit
import collections
import os
import shutil
import tempfile

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", os.path.join(REPO, "config", "fastdds-loopback.xml"))
os.environ.pop("ROS_LOCALHOST_ONLY", None)
# The plant's table cache: one per test session, never shared with another session or the user.
os.environ["FLEXMECH_CACHE_DIR"] = tempfile.mkdtemp(prefix="flexmech_test_cache_")
atexit.register(shutil.rmtree, os.environ["FLEXMECH_CACHE_DIR"], True)

#: The domains this process's last tests held (a new test takes another while it can).
_recent = collections.deque(maxlen=20)


@pytest.fixture
def domain_id():
    """A ROS_DOMAIN_ID of this test alone: held under a lock file while the test runs, so that
    tests in parallel (``pytest -n``, other sessions, the plugin's runs) never share one
    (:func:`flexmech_ros.testing.free_domain_id`); not one of this process's last 20 while
    another is free."""
    from flexmech_ros.testing import free_domain_id

    d, lock = free_domain_id(avoid=set(_recent))
    _recent.append(d)
    yield d
    lock.close()
