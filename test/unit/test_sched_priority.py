"""apply_sched_priority: every thread of the process under SCHED_FIFO, or a clear error."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

CHILD = textwrap.dedent("""
    import os, sys, threading
    from attitude_common.params import NodeConfigError, apply_sched_priority
    if sys.argv[1] == "nobody":
        os.setgid(65534); os.setuid(65534)
    ev = threading.Event()
    t = threading.Thread(target=ev.wait, daemon=True); t.start()   # a thread started before
    try:
        n = apply_sched_priority(int(sys.argv[2]))
    except NodeConfigError as exc:
        print("ERROR", exc); sys.exit(2)
    late = []
    t2 = threading.Thread(target=lambda: late.append(os.sched_getscheduler(0))); t2.start()
    t2.join()                                                        # and one started after
    policies, prios, alive = set(), set(), 0
    for tid in (int(x) for x in os.listdir("/proc/self/task")):
        try:   # a thread of some library may end between the listing and the query
            policy, prio = os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority
        except ProcessLookupError:
            continue
        policies.add(policy); prios.add(prio); alive += 1
    print(n, alive, policies == {os.SCHED_FIFO}, prios, late == [os.SCHED_FIFO])
    ev.set()
""")


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", CHILD, *args], capture_output=True, text=True,
                          check=False, timeout=60)


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root (CI runs as root)")
def test_every_thread_gets_sched_fifo() -> None:
    out = _run("root", "10")
    assert out.returncode == 0, out.stderr
    n, n_tids, all_fifo, prios, late = out.stdout.split(maxsplit=4)
    assert int(n) >= 2 and int(n_tids) >= 2 and all_fifo == "True" and prios == "{10}", \
        out.stdout
    assert late.strip().endswith("True"), out.stdout


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to drop to an unprivileged user")
def test_refused_sched_fifo_names_the_parameter() -> None:
    out = _run("nobody", "10")
    assert out.returncode == 2 and "sched_priority: 10 needs root or CAP_SYS_NICE" in out.stdout


def test_zero_leaves_the_scheduler_alone() -> None:
    from attitude_common.params import apply_sched_priority

    before = os.sched_getscheduler(0)
    assert apply_sched_priority(0) == 0
    assert os.sched_getscheduler(0) == before
