"""Stopping a child process the way a terminal does, for the launcher, the log tools and tests.

SIGINT first (every node of the stack exits cleanly on it, flushing what it holds), SIGKILL
only when the child has not exited ``timeout_s`` later.
"""

from __future__ import annotations

import signal
import subprocess


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> int | None:
    """SIGINT ``proc`` if it still runs, wait up to ``timeout_s`` [s], then SIGKILL it and
    reap it; its exit code (negative: the signal that ended it)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    return proc.returncode
