"""Test configuration: DDS confined to loopback before anything can import rclpy.

Each test session gets its own ROS_DOMAIN_ID base (from the process id), and
cross-process tests take their own domain from :func:`domain_id`.
"""

import atexit
import itertools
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

_domains = itertools.count((os.getpid() * 7) % 60)


@pytest.fixture
def domain_id():
    """A ROS_DOMAIN_ID of this test alone (0..101, never reused within the run)."""
    return 20 + next(_domains) % 80
