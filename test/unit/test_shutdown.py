"""attitude_common.shutdown: real signals to this process set the stop event, run the
callback, raise nothing, and the previous handlers come back after the block (~0.1 s)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from attitude_common.shutdown import stop_signals


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_signal_only_sets_the_event(sig: int) -> None:
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    calls: list[int] = []
    with stop_signals(lambda: calls.append(1)) as stop:
        assert not stop.is_set()
        os.kill(os.getpid(), sig)   # delivered to the main thread at the next bytecode
        deadline = time.monotonic() + 5.0
        while not stop.is_set() and time.monotonic() < deadline:
            time.sleep(0.001)
        assert stop.is_set() and calls == [1]
    assert {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)} == before


def test_a_process_stopped_by_sigterm_exits_0_through_its_loop() -> None:
    """A child whose loop watches the event: SIGTERM ends it with its own exit code 0,
    not the default handler's death by signal."""
    code = ("import sys, time\n"
            "from attitude_common.shutdown import install_stop_handlers\n"
            "stop = install_stop_handlers()\n"
            "print('ready', flush=True)\n"
            "while not stop.wait(0.05): pass\n"
            "print('stopped', flush=True)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0 and out.strip() == "stopped"


def test_a_signal_during_a_tight_wait_loop_never_hangs_the_process() -> None:
    """``threading.Event.set()`` in a signal handler deadlocks when the signal lands while
    the main thread holds the event's lock inside ``wait()`` (a child looping on
    ``Event.wait(0)`` hung on 7 of 10 SIGINTs; a recorder hung until the launcher's SIGKILL).
    The stack's StopEvent takes no lock: 10 of 10 children in that loop exit 0 (~1 s)."""
    code = ("from attitude_common.shutdown import install_stop_handlers\n"
            "stop = install_stop_handlers()\n"
            "print('ready', flush=True)\n"
            "while not stop.wait(0): pass\n"
            "print('stopped', flush=True)\n")
    for _ in range(10):
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                                text=True)
        try:
            assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
            time.sleep(0.02)   # inside the loop: most of its time is in wait()
            proc.send_signal(signal.SIGINT)
            out, _ = proc.communicate(timeout=20)   # a deadlock never ends: this fails
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 0 and out.strip() == "stopped"


def test_stop_event_wakes_a_waiting_thread_and_stays_set() -> None:
    import threading

    from attitude_common.shutdown import StopEvent

    stop = StopEvent()
    assert not stop.is_set() and stop.wait(0.01) is False
    woke: list[bool] = []
    waiter = threading.Thread(target=lambda: woke.append(stop.wait(30.0)))
    waiter.start()
    stop.set()
    waiter.join(10.0)
    assert woke == [True]
    stop.set()   # twice is harmless
    assert stop.is_set() and stop.wait(0) is True and stop.wait(None) is True

