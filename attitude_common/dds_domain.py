"""Exclusive DDS domains for everything here that starts ROS processes (tests, benchmarks).

Each ROS_DOMAIN_ID is an flock'ed file in one folder shared by every pytest session and
benchmark on this machine; the lock lives as long as the returned handle, so a crashed run
frees its domain. Two runs that share a domain would see each other's participants.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path
from typing import IO

# Fast DDS maps a domain to UDP ports; ids up to 232 are valid. 0 is the users' default.
DOMAIN_IDS = range(1, 230)
LOCK_DIR = Path(tempfile.gettempdir()) / "attitude_stack_test_domains"


def acquire_domain() -> tuple[int, IO[str]]:
    """A domain nobody else on this machine holds, and the handle that holds it; raises
    RuntimeError when every domain is taken."""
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
