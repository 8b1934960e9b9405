"""Exclusive DDS domains for everything here that starts ROS processes (tests, benchmarks).

A thin front of ``attitude_common.domains``: each ROS_DOMAIN_ID is reserved by an flock'ed
file in the folder that every run, campaign, pytest session and benchmark on this machine
shares, so a test's domain is never one a user's run flies on, and the reverse. The lock
lives as long as the returned handle, so a crashed run frees its domain.
"""

from __future__ import annotations

from attitude_common.domains import AUTO_DOMAIN_IDS as DOMAIN_IDS
from attitude_common.domains import Reservation, lock_dir, reserve_domain

__all__ = ["DOMAIN_IDS", "acquire_domain", "lock_dir"]


def acquire_domain() -> tuple[int, Reservation]:
    """A domain nobody else on this machine holds, and the handle that holds it; raises
    ``domains.DomainBusyError`` (a RuntimeError) when every domain is taken."""
    return reserve_domain()
