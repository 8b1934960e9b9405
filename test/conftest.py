"""Suite-wide fixtures: DDS isolation for tests that use ROS 2."""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import IO

import pytest

# Fast DDS maps a domain to UDP ports; ids up to 232 are valid. 0 is the users' default.
DOMAIN_IDS = range(1, 230)
LOCK_DIR = Path(tempfile.gettempdir()) / "attitude_stack_test_domains"


def _acquire_domain() -> tuple[int, IO[str]]:
    """Take a DDS domain no other test on this machine holds (any pytest session).

    Each domain is an flock'ed file; the lock lives as long as the returned handle, so a
    crashed test frees its domain. Raises RuntimeError when every domain is taken.
    """
    LOCK_DIR.mkdir(exist_ok=True)
    start = os.getpid() % len(DOMAIN_IDS)  # spread sessions over the range
    for i in range(len(DOMAIN_IDS)):
        domain = DOMAIN_IDS[(start + i) % len(DOMAIN_IDS)]
        handle = open(LOCK_DIR / f"{domain}.lock", "w")  # noqa: SIM115 - held while in use
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            continue
        return domain, handle
    raise RuntimeError("every ROS_DOMAIN_ID is in use by other tests")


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
            domain, handle = _acquire_domain()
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
    domain, handle = _acquire_domain()
    env = ros_environment(domain)
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION",
                "PYTHONUNBUFFERED"):
        monkeypatch.setenv(key, env[key])
    try:
        yield env
    finally:
        handle.close()
