"""The stack's one shutdown scheme: SIGINT and SIGTERM set a stop event, nothing more.

Every process of the stack (the nodes through ``ros_util.run_node``, the recorder, the HIL
emulator, the launcher) installs these handlers *first*, before any import or set-up that a
signal could interrupt, so a signal at any moment of start-up or run is a clean stop. A handler
that only sets an event never interrupts a write, a take or a cleanup half-way; the process's
own loop sees the event at its next turn (keep loop timeouts short) and exits 0.

Nodes spun by rclpy keep rclpy's signal handler as well (``run_node``): it shuts the context
down from C, which wakes a wait blocked inside the middleware, where a Python handler would
not run until the wait returned. No rclpy here: the emulator and the launcher use this too.

The event is a ``StopEvent``, not a ``threading.Event``: ``Event.set()`` takes the event's
lock, and a Python signal handler runs in the main thread between two bytecodes, also while
that thread holds the same lock inside ``Event.wait()``. The handler then waits for itself
forever. Seen: a recorder stopped with SIGINT hung until the launcher's SIGKILL 15 s later
(its loop calls ``stop.wait(0.01)`` 100 times a second); a child looping on
``Event.wait(0)`` hung on 7 of 10 SIGINTs.
"""

from __future__ import annotations

import os
import select
import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from typing import Any

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopEvent:
    """A one-way stop latch that a signal handler may set: ``set()`` takes no lock.

    The part of ``threading.Event``'s interface the stack uses (``set``, ``is_set``,
    ``wait``). ``wait`` sleeps in ``select`` on a pipe that ``set`` writes one byte to, so a
    set from a signal handler or from another thread ends every wait at once; the pipe is
    never drained (set stays set).
    """

    def __init__(self) -> None:
        self._flag = False
        self._read_fd, self._write_fd = os.pipe()
        os.set_blocking(self._write_fd, False)

    def set(self) -> None:
        """Set the latch and wake every waiter; safe in a signal handler."""
        self._flag = True
        with suppress(OSError):   # a byte is there already, or the pipe is gone at exit
            os.write(self._write_fd, b"s")

    def is_set(self) -> bool:
        return self._flag

    def wait(self, timeout: float | None = None) -> bool:
        """Return once set (True) or after ``timeout`` [s] (False; ``None``: no timeout)."""
        if not self._flag:
            select.select([self._read_fd], [], [], timeout)
        return self._flag

    def __del__(self) -> None:
        for fd in (self._read_fd, self._write_fd):
            with suppress(OSError):
                os.close(fd)


def install_stop_handlers(on_stop: Callable[[], None] | None = None) -> StopEvent:
    """Make SIGINT and SIGTERM set (and only set) the returned event.

    Parameters
    ----------
    on_stop : callable, optional
        Called in the handler after the event is set; it must be as small (a flag
        assignment), since it runs between two bytecodes of whatever the main thread does.

    Returns
    -------
    StopEvent
        Set once a stop signal arrived.
    """
    stop = StopEvent()

    def handler(_signum: int, _frame: Any) -> None:
        stop.set()
        if on_stop is not None:
            on_stop()

    for sig in STOP_SIGNALS:
        signal.signal(sig, handler)
    return stop


def ignore_stop_signals() -> None:
    """For a process whose work is done and that is about to exit: ignore SIGINT and SIGTERM.

    Python's finalization puts every signal with a Python handler back to the default
    action, and the default action of SIGINT is death by that signal. A stop request that
    lands in the interpreter's teardown (a launcher stopping the nodes while the plant,
    done with its run, is still exiting: slow under load) then turns a clean exit 0 into
    exit code -2 (seen in a fresh-clone pass). An ignored signal stays ignored through
    finalization, and stopping is already under way.
    """
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


@contextmanager
def stop_signals(on_stop: Callable[[], None] | None = None) -> Iterator[StopEvent]:
    """``install_stop_handlers`` for a block; the previous handlers come back after it (for
    library calls such as the launcher's ``run`` that may run inside another program)."""
    old = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    try:
        yield install_stop_handlers(on_stop)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
