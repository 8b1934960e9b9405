"""Suite-wide fixtures: DDS isolation for tests that use ROS 2."""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator

import pytest

_counter = itertools.count()


def _worker_index() -> int:
    """Index of this pytest-xdist worker ("gw3" -> 3), 0 without xdist."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    return int(worker.removeprefix("gw") or 0)


@pytest.fixture
def ros_env(monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, str]]:
    """Give the test its own ROS_DOMAIN_ID and keep discovery on this host.

    Domains are disjoint per xdist worker (blocks of 50), so tests running in parallel never
    see each other's participants. Returns the environment to hand to child processes.
    """
    domain = 1 + (_worker_index() * 50 + next(_counter) % 50) % 200
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    # Child Python processes must not buffer their output: tests read it as it comes.
    monkeypatch.setenv("PYTHONUNBUFFERED", "1")
    yield dict(os.environ)
