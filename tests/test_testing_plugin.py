"""The pytest plugin's choice of ROS_DOMAIN_ID (no ROS started here)."""

import pytest

from flexmech_ros.testing import domain_ids, free_domain_id


def test_domain_ids_of_a_spec_and_what_is_wrong():
    assert domain_ids("150-152") == [150, 151, 152]
    assert domain_ids("7, 9,20-21,9") == [7, 9, 20, 21]
    for spec, words in (("150-", "not an id"), ("a", "not an id"), ("159-150", "low to high"),
                        ("230-240", "within 0-232")):
        with pytest.raises(ValueError, match=words):
            domain_ids(spec)


def test_a_free_domain_comes_from_the_spec_or_the_environment_and_is_held(monkeypatch):
    # ids at the top of ROS's range, away from the default (1-101) the other tests take
    monkeypatch.delenv("FLEXMECH_DOMAIN_IDS", raising=False)     # it would win over the spec
    for _ in range(5):                     # a domain to avoid (the caller's last) comes last
        d, held = free_domain_id("231-232", avoid={231})
        held.close()
        assert d == 232
    first, lock = free_domain_id("231-232")
    try:
        other = 231 + 232 - first
        d, held = free_domain_id("231-232", avoid={other})
        held.close()
        assert d == other, "an avoided domain is taken when no other is free"
        second, lock2 = free_domain_id("231-232")
        assert {first, second} == {231, 232}, "one test's domain is not another's"
        with pytest.raises(RuntimeError, match="no free ROS_DOMAIN_ID in 231-232"):
            free_domain_id("231-232")
        lock2.close()                                     # frees the second
        monkeypatch.setenv("FLEXMECH_DOMAIN_IDS", str(second))
        again, lock2 = free_domain_id()
        assert again == second
        lock2.close()
    finally:
        lock.close()
