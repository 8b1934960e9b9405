"""The stack's one shutdown scheme: SIGINT and SIGTERM set a stop event, nothing more.

Every process of the stack (the nodes through ``ros_util.run_node``, the recorder, the HIL
emulator, the launcher) installs these handlers *first*, before any import or set-up that a
signal could interrupt, so a signal at any moment of start-up or run is a clean stop. A handler
that only sets an event never interrupts a write, a take or a cleanup half-way; the process's
own loop sees the event at its next turn (keep loop timeouts short) and exits 0.

Nodes spun by rclpy keep rclpy's signal handler as well (``run_node``): it shuts the context
down from C, which wakes a wait blocked inside the middleware, where a Python handler would
not run until the wait returned. No rclpy here: the emulator and the launcher use this too.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def install_stop_handlers(on_stop: Callable[[], None] | None = None) -> threading.Event:
    """Make SIGINT and SIGTERM set (and only set) the returned event.

    Parameters
    ----------
    on_stop : callable, optional
        Called in the handler after the event is set; it must be as small (a flag
        assignment), since it runs between two bytecodes of whatever the main thread does.

    Returns
    -------
    threading.Event
        Set once a stop signal arrived.
    """
    stop = threading.Event()

    def handler(_signum: int, _frame: Any) -> None:
        stop.set()
        if on_stop is not None:
            on_stop()

    for sig in STOP_SIGNALS:
        signal.signal(sig, handler)
    return stop


@contextmanager
def stop_signals(on_stop: Callable[[], None] | None = None) -> Iterator[threading.Event]:
    """``install_stop_handlers`` for a block; the previous handlers come back after it (for
    library calls such as the launcher's ``run`` that may run inside another program)."""
    old = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    try:
        yield install_stop_handlers(on_stop)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
