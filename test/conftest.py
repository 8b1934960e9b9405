"""Suite-wide fixtures: DDS isolation for tests that use ROS 2."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import ExitStack

import pytest
from hypothesis import settings

from attitude_common.domains import reserve_domain

# No hypothesis deadline anywhere: a property test's verdict must not depend on how busy the
# machine is (test_cdr's reference round trip took 430 ms of a 200 ms deadline beside two
# other test sessions and failed). Tests still set their own max_examples.
settings.register_profile("attitude_stack", deadline=None)
settings.load_profile("attitude_stack")


def ros_environment(domain: int) -> dict[str, str]:
    """The environment a test and its child processes run with on ``domain``."""
    return dict(os.environ, ROS_DOMAIN_ID=str(domain),
                ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", RMW_IMPLEMENTATION="rmw_fastrtps_cpp",
                PYTHONUNBUFFERED="1")


@pytest.fixture(scope="session")
def domain_env_factory() -> Iterator[Callable[[], dict[str, str]]]:
    """Make environments on fresh, exclusive domains (for module- and session-scoped runs)."""
    with ExitStack() as stack:
        def make() -> dict[str, str]:
            domain, handle = reserve_domain()
            stack.callback(handle.close)
            return ros_environment(domain)

        yield make


@pytest.fixture
def ros_env(monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, str]]:
    """Give the test its own ROS_DOMAIN_ID and keep discovery on this host.

    The domain is exclusive on this machine while the test runs (lock files), so tests in
    parallel, and other pytest sessions, never see each other's participants. Returns the
    environment to hand to child processes; the test's own process is switched to it too.
    """
    domain, handle = reserve_domain()
    env = ros_environment(domain)
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION",
                "PYTHONUNBUFFERED"):
        monkeypatch.setenv(key, env[key])
    try:
        yield env
    finally:
        handle.close()
