"""The stack's shutdown scheme in a real node process (DDS): moved out of the unit tier,
which starts no middleware."""

from __future__ import annotations

import subprocess
import sys

import pytest

pytestmark = [pytest.mark.ros]


def test_a_stop_signal_in_the_teardown_of_a_finished_node_does_not_kill_it(
        ros_env: dict[str, str]) -> None:
    """A node done with its run, still exiting (slow under load), gets the launcher's stop
    SIGINT inside the interpreter's finalization, which had put the signal back to its
    default action: death by SIGINT, exit code -2 (a fresh-clone pass). ``run_node`` now
    leaves the stop signals ignored once the node is down: the process exits with its code."""
    code = ("import os, signal, sys, time\n"
            "from rclpy.node import Node\n"
            "from attitude_common.ros_util import run_node\n"
            "class Late:\n"
            "    def __del__(self):  # runs in the interpreter's teardown\n"
            "        os.kill(os.getpid(), signal.SIGINT)\n"
            "        time.sleep(0.2)\n"
            "        os.write(1, b'survived\\n')\n"
            "late = Late()\n"
            "sys.exit(run_node(lambda: Node('late_stop_probe'), 'late_stop_probe', ['x'],\n"
            "                  spin=lambda node: None))\n")
    proc = subprocess.run([sys.executable, "-c", code], env=ros_env, capture_output=True,
                          text=True, timeout=60, check=False)
    assert proc.returncode == 0 and proc.stdout.strip() == "survived", (
        proc.returncode, proc.stdout, proc.stderr)
